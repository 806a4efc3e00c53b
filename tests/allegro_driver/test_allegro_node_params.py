"""Bad parameters stop allegro_node at start with a message naming the parameter (exit 2), before
any bus is opened; a missing bus does not stop it (reported, retried, exit 0 on SIGINT)."""
import os
import signal
import subprocess
import time

import pytest


def exe():
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix("allegro_driver"), "lib", "allegro_driver", "allegro_node")


@pytest.mark.parametrize("args,name", [
    (["-p", "gains.kp:=[100.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]"], "gains.kp"),
    (["-p", "can_interface:=carrier_pigeon"], "can_interface"),
    (["-p", "unit_torque_limit:=2.0"], "unit_torque_limit"),
])
def test_bad_parameter_exits_naming_it(args, name):
    p = subprocess.run([exe(), "--ros-args", *args], capture_output=True, text=True, timeout=30,
                       env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    out = p.stdout + p.stderr
    assert p.returncode == 2 and name in out and "Traceback" not in out, out


def test_missing_bus_is_reported_and_retried(tmp_path):
    # virtual bus with no hand on it: configure fails for lack of hand info, and is retried
    p = subprocess.Popen([exe(), "--ros-args", "-p", "can_interface:=virtual", "-p", "can_channel:=nobody",
                          "-p", "retry_s:=0.5", "-p", "configure_timeout_s:=0.2"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    time.sleep(5.0)
    assert p.poll() is None
    p.send_signal(signal.SIGINT)
    out = p.communicate(timeout=20)[0]
    assert p.returncode == 0 and "Traceback" not in out, out
    assert "configure failed" in out and "no hand info" in out, out

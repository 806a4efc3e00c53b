"""Every node executable resolves the way `ros2 run` does (package prefix from the ament index,
then lib/<pkg>/<exe>), starts, spins and exits cleanly on SIGINT."""
import os
import signal
import subprocess
import time

import pytest
from ament_index_python.packages import get_package_prefix

EXECUTABLES = [
    ("reskin_driver", "reskin_node"),
    ("reskin_driver", "binarizer_node"),
    ("allegro_driver", "allegro_node"),
    ("translation_policy", "policy_node"),
    ("sim_bridge", "sim_node"),
    ("iht_bringup", "recorder_node"),
    ("iht_bringup", "viewer_node"),
]
# Nodes whose default parameters need hardware get parameters that point at something harmless.
EXTRA_ARGS: dict[str, list[str]] = {}


def ros2_run_path(pkg: str, exe: str) -> str:
    prefix = get_package_prefix(pkg)
    path = os.path.join(prefix, "lib", pkg, exe)
    assert os.access(path, os.X_OK), f"{path} is not an executable"
    return path


@pytest.mark.parametrize("pkg,exe", EXECUTABLES)
def test_node_starts_spins_and_stops_on_sigint(pkg, exe, tmp_path):
    path = ros2_run_path(pkg, exe)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))
    proc = subprocess.Popen([path, *EXTRA_ARGS.get(exe, [])], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(3.0)
        assert proc.poll() is None, f"{exe} exited early:\n{proc.stdout.read()}"
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, f"{exe} exit code {proc.returncode}:\n{out}"
    assert "Traceback" not in out, out


# A parameter of each node that expects a number.
NUMBER_PARAMETER = {"reskin_node": "stale_timeout_s", "binarizer_node": "reset_gap_s",
                    "allegro_node": "command_timeout_s", "policy_node": "stale_s", "sim_node": "real_time_factor",
                    "recorder_node": "flush_interval_s", "viewer_node": "hand_hz"}


@pytest.mark.parametrize("pkg,exe", EXECUTABLES)
def test_node_refuses_unknown_and_wrong_typed_parameters_in_one_line(pkg, exe, tmp_path):
    path = ros2_run_path(pkg, exe)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))
    number = NUMBER_PARAMETER[exe]
    cases = [(["-p", "stale_timeout:=0.2"], f"unknown parameter for {exe}: 'stale_timeout'"),
             (["-p", f"{number}:=fast"], f"'{number}' must be a number (default ")]
    for args, expected in cases:
        p = subprocess.run([path, "--ros-args", *args], env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=60)
        out = (p.stdout + p.stderr).strip()
        errors = [line for line in out.splitlines() if "[error]" in line]
        assert p.returncode == 2 and "Traceback" not in out, out
        assert len(errors) == 1 and expected in errors[0], out
    assert not list(tmp_path.iterdir()) or all(x.name.startswith(".") for x in tmp_path.iterdir()), \
        f"{exe} left files behind: {list(tmp_path.iterdir())}"

"""reskin_node and binarizer_node end to end, each in its own process, against the ReSkin board
emulator (a pty, its own process): raw field in tesla with the baseline removed, the binarizer's
shear sign after a scripted step, re-zero service, and unplug/replug recovery."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from iht_ros.rosutil import SENSOR_QOS, cloud_fields  # noqa: E402

pytestmark = pytest.mark.slow


def exe(pkg, name):
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix(pkg), "lib", pkg, name)


@pytest.fixture
def graph(tmp_path):
    link = str(tmp_path / "reskin0")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    procs = [subprocess.Popen([sys.executable, "-m", "tactile_iht.hw.reskin_emulator", "--link", link,
                               "--step", "5.0:50", "--fault", "unplug@8.0:0.5", "--seed", "1"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)]
    time.sleep(0.3)
    procs.append(subprocess.Popen([exe("reskin_driver", "reskin_node"), "--ros-args", "-p", f"port:={link}",
                                   "-p", "baseline_samples:=10", "-p", "reconnect_max_s:=0.2"],
                                  env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    procs.append(subprocess.Popen([exe("reskin_driver", "binarizer_node")], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    rclpy.init()
    node = rclpy.create_node("reskin_graph_test")
    yield node, procs
    node.destroy_node()
    rclpy.shutdown()
    outs = []
    for p in reversed(procs):
        p.send_signal(signal.SIGINT)
        try:
            # (30 s: on this shared machine a clean exit took >10 s once, right after a demo run)
            outs.append(p.communicate(timeout=30)[0])
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGUSR1)   # the nodes' run_node prints their stacks: where it hung
            time.sleep(0.5)
            p.kill()
            outs.append("killed; output with stacks:\n" + p.communicate()[0][-4000:])
    for p, out in zip(reversed(procs), outs):
        assert p.returncode == 0, out
        assert "Traceback" not in out, out


def test_serial_to_tactile_graph(graph):
    node, procs = graph
    raw, tac, diags = [], [], []
    node.create_subscription(PointCloud2, "/reskin/raw", lambda m: raw.append((time.monotonic(), m)), SENSOR_QOS)
    node.create_subscription(PointCloud2, "/reskin/tactile", lambda m: tac.append((time.monotonic(), m)), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.append(m), 10)
    cli = node.create_client(Trigger, "/reskin_node/rezero")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    t0 = time.monotonic()
    rezero_done = None
    while time.monotonic() - t0 < 11.0:
        ex.spin_once(timeout_sec=0.01)
        # after the step (emulator t = 5 s) and before the unplug (8 s): re-zero once
        if rezero_done is None and time.monotonic() - t0 > 6.5 and cli.service_is_ready():
            fut = cli.call_async(Trigger.Request())
            ex.spin_until_future_complete(fut, timeout_sec=2.0)
            assert fut.result().success
            rezero_done = time.monotonic()
    assert len(raw) > 200, [p.poll() for p in procs]
    b = np.array([cloud_fields(m, ("bx", "by", "bz")) for _, m in raw])
    assert raw[0][1].width == 16 and raw[0][1].header.frame_id == "reskin_pad"
    # baseline removed: the first second of field is noise around 0 (emulator noise 0.2 uT)
    assert np.abs(b[:50]).max() < 2e-6
    # the 50 uT step on Bx arrives in tesla
    assert np.any(np.abs(b[:, :, 0].mean(1) - 50e-6) < 2e-6)
    # re-zero: after it, the field is back around zero
    late = [cloud_fields(m, ("bx",)) for t, m in raw if rezero_done and rezero_done + 0.5 < t < rezero_done + 1.0]
    assert late and np.abs(np.array(late)).max() < 2e-6
    # binarizer: +x shear on (nearly) every taxel after the step, and signs in the allowed sets
    s = np.array([cloud_fields(m, ("sx", "sy", "sz")) for _, m in tac])
    assert set(np.unique(s[:, :, :2])) <= {-1.0, 0.0, 1.0} and set(np.unique(s[:, :, 2])) <= {0.0, 1.0}
    assert (s[:, :, 0] == 1).all(axis=0).sum() == 0 and (s[:, :, 0] == 1).any(axis=0).sum() >= 15
    # stamps: the tactile message carries its raw sample's stamp
    raw_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in raw}
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) in raw_stamps for _, m in tac[-20:])
    # unplug at 8 s for 0.5 s: a gap, then data again without restarting the node
    ts = np.array([t for t, _ in raw])
    gaps = np.diff(ts)
    assert gaps.max() > 0.4 and ts[-1] > ts[np.argmax(gaps)] + 1.0
    vals = {kv.key: kv.value for d in diags for st in d.status if "reskin_node" in st.name for kv in st.values}
    assert int(vals["reconnects"]) >= 1
    # the unplug came at rest (field constant since the re-zero): the baseline was re-taken, and
    # /diagnostics says so
    assert vals["rezeroed_at_reconnect"] == "1" and vals["baseline"].startswith("re-zeroed"), vals


@pytest.mark.parametrize("args,name", [(["-p", "num_chips:=0"], "num_chips"), (["-p", "format:=hex"], "format"),
                                       (["-p", "baudrate:=-1"], "baudrate")])
def test_bad_parameter_exits_naming_it(args, name):
    p = subprocess.run([exe("reskin_driver", "reskin_node"), "--ros-args", *args], capture_output=True, text=True,
                       timeout=30, env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert p.returncode == 2 and name in p.stdout + p.stderr, p.stdout + p.stderr
    assert "Traceback" not in p.stdout + p.stderr

"""viewer_node: live from the graph (the contract publisher) into an .rrd with one joint row per
received message, --bag replay without ROS, and a clear error for a configuration with nowhere
to send the view."""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix

from tactile_iht.io import synth
from tactile_iht.viz.server import rerun_executable

ROOT = Path(__file__).resolve().parents[2]
VIEWER = Path(get_package_prefix("iht_bringup")) / "lib" / "iht_bringup" / "viewer_node"


def _env(tmp_path):
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))


def scalar_rows(rrd: Path, entity: str) -> int:
    out = subprocess.run([rerun_executable(), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=60, check=True, env=dict(os.environ, HOME=str(rrd.parent))).stdout
    return sum(int(m.group(1)) for m in re.finditer(rf"with (\d+) rows .* - {re.escape(entity)} - data columns: "
                                                    r"\[[^\]]*Scalars:scalars", out))


@pytest.mark.slow
def test_live_view_of_the_graph(tmp_path):
    rrd = tmp_path / "live.rrd"
    viewer = subprocess.Popen([str(VIEWER), "--ros-args", "-p", f"rrd_path:={rrd}"], env=_env(tmp_path), cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("viewing the graph" in ln for ln in lines):
            lines.append(viewer.stdout.readline())  # the scene and rerun load after start-up
        assert any("viewing the graph" in ln for ln in lines), "".join(lines)
        pub = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "recorder_publisher.py"), "--seconds", "3",
                              "--wait-subscribers", "20", "--wait-topics", "/allegro/joint_states", "/allegro/joint_cmd",
                              "/reskin/tactile", "/object/pose"], env=_env(tmp_path), capture_output=True, text=True, timeout=60)
        assert pub.returncode == 0, pub.stderr
        viewer.send_signal(signal.SIGINT)
        out, _ = viewer.communicate(timeout=30)
    finally:
        if viewer.poll() is None:
            viewer.kill()
    assert viewer.returncode == 0 and "Traceback" not in out, out
    rows = scalar_rows(rrd, "/joints/position")
    # best effort: a viewer may miss a message, but not many (901 published at 300 Hz)
    assert 850 <= rows <= 901, rows
    assert 55 <= scalar_rows(rrd, "/joints/target") <= 61


def test_bag_replay_needs_no_graph(tmp_path):
    synth.write_synthetic_bag(tmp_path / "bag", duration_s=1.0, topics=["/allegro/joint_states", "/object/pose"])
    r = subprocess.run([str(VIEWER), "--bag", str(tmp_path / "bag"), "--rrd", str(tmp_path / "r.rrd")],
                       env=_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert scalar_rows(tmp_path / "r.rrd", "/joints/position") == 301


def test_nowhere_to_send_is_a_clear_error(tmp_path):
    r = subprocess.run([str(VIEWER), "--ros-args", "-p", 'rrd_path:=""', "-p", "serve:=false"], env=_env(tmp_path),
                       cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "set at least one of rrd_path, connect_url, serve" in r.stdout + r.stderr

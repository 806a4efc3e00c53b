"""viewer_node: live from the graph (the contract publisher) into an .rrd with one joint row per
received message, compacted when it stops; the simulated graph's viewer.rrd seen in rerun's
headless viewer (at the start and mid-episode the 3D view shows the hand, the object and the
taxels, the heatmap holds the taxels, the time axis reads seconds of sim time); --bag replay
without ROS, and a clear error for a configuration with nowhere to send the view."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix

from tactile_iht.io import synth
from tactile_iht.viz.headless import vulkan_missing
from tactile_iht.viz.rrd import chunk_count, chunk_summary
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
    # nice 0: this measures what the viewer keeps up with; at its default niceness (+10) it yields
    # to every normal process, and on a loaded machine skips more (834 of 901 beside the test suite)
    viewer = subprocess.Popen([str(VIEWER), "--ros-args", "-p", f"rrd_path:={rrd}", "-p", "nice:=0"], env=_env(tmp_path),
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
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
    # compacted at the stop: about one chunk per entity path, not one per entity every 200 ms
    m = re.search(r"\[viewer_node\] wrote .*: (\d+) chunks \(compacted from (\d+)\)", out)
    assert m, out
    after, before = int(m.group(1)), int(m.group(2))
    chunks = chunk_summary(rrd)
    assert chunk_count(rrd) == after == chunks["recording"] + chunks["blueprint"]
    assert chunks["recording"] <= 1.5 * chunks["parts"] and before >= 3 * after, (before, chunks)
    print(f"live viewer .rrd: {before} chunks as written, {after} compacted ({chunks})")


def test_the_viewer_yields_the_cpu_to_the_control_path(tmp_path):
    viewer = subprocess.Popen([str(VIEWER), "--ros-args", "-p", f"rrd_path:={tmp_path / 'v.rrd'}"], env=_env(tmp_path),
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("viewing the graph" in ln for ln in lines):
            lines.append(viewer.stdout.readline())
        assert any("viewing the graph" in ln for ln in lines), "".join(lines)
        # every thread, DDS's (started before the node) and rerun's, at niceness +10
        nices = {int(open(f"/proc/{viewer.pid}/task/{t}/stat").read().rsplit(")", 1)[1].split()[16])
                 for t in os.listdir(f"/proc/{viewer.pid}/task")}
        assert nices == {min(19, os.nice(0) + 10)}, nices
        viewer.send_signal(signal.SIGINT)
        out, _ = viewer.communicate(timeout=30)
    finally:
        if viewer.poll() is None:
            viewer.kill()
    assert viewer.returncode == 0, out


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
    r = subprocess.run([str(VIEWER), "--ros-args", "-p", "nice:=20"], env=_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nice must be in [0, 19], got 20" in r.stdout + r.stderr, r.stdout + r.stderr


def _changed(a, b) -> float:
    """Fraction of pixels that differ visibly between two renders of one view."""
    return float(np.mean(np.abs(a - b).max(axis=2) > 0.12))


def _colourful(img) -> float:
    """Fraction of saturated, not dark pixels (a colour-mapped tensor; an empty view is grey)."""
    from matplotlib.colors import rgb_to_hsv
    hsv = rgb_to_hsv(np.clip(img, 0, 1))
    return float(np.mean((hsv[..., 1] > 0.35) & (hsv[..., 2] > 0.2)))


@pytest.mark.slow
@pytest.mark.skipif(bool(vulkan_missing()), reason=vulkan_missing() or "vulkan present")
def test_the_graphs_recording_shows_hand_object_and_taxels_from_the_start(tmp_path):
    """sim_graph --viewer (lockstep, 3 s episode, random test policy), then its viewer.rrd in
    rerun's headless viewer (CPU renderer): opened as it is, on the blueprint the recording
    carries, at the first time on its timeline and mid-episode. Each part of the 3D view is
    shown to be there by rendering the view without it (the view's entity query changed) and
    counting the pixels that change; the heatmap view is colour-mapped, not "(empty)"."""
    from tactile_iht.policy import make_test_checkpoint
    from tactile_iht.viz.headless import HeadlessViewer
    ckpt = make_test_checkpoint(tmp_path / "test_s3.pt", modality="s3_axis")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--checkpoint", str(ckpt), "--viewer", "--fast",
                        "--episode-s", "3", "--out", str(out)], env=_env(tmp_path), capture_output=True, text=True,
                       timeout=200)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    rrd = out / "viewer.rrd"
    chunks = chunk_summary(rrd)
    assert chunks["recording"] <= 1.5 * chunks["parts"], chunks
    mid = summary["policy_first_action_s"] + 1.5
    with HeadlessViewer(log=tmp_path / "rerun.log") as v:
        v.open(rrd)
        tl = v.timeline("time")
        # seconds of sim time from its start (sim_node's clock starts at 0), not a 1970 date
        assert tl.time_type == "duration" and 0 < tl.start / 1e9 < 0.2, tl
        # to the episode's end (the viewer, stopped first, may miss its last moments)
        assert summary["episode_end_s"] - 0.5 <= tl.end / 1e9 < summary["episode_end_s"] + 5, (tl, summary)
        view3d, heat = v.view("3D", "/world"), v.view("Tensor", "/tactile/heatmap")
        assert not view3d.reports and not heat.reports, (view3d.reports, heat.reports)
        for when, t in (("start", tl.start / 1e9), ("mid-episode", mid)):
            full = v.screenshot(view3d, t)
            parts = {}
            for part, rules in (("taxels", ["+ $origin/**", "- /world/taxels/**"]),
                                ("object", ["+ $origin/**", "- /world/object/**"]),
                                ("hand", ["+ /world/object/**", "+ /world/taxels/**"])):
                v.set_contents(view3d, rules)
                parts[part] = _changed(v.screenshot(view3d, t), full)
            v.set_contents(view3d, ["$origin/**"])
            assert _changed(v.screenshot(view3d, t), full) < 0.001     # restored: the same picture
            heat_colour = _colourful(v.screenshot(heat, t))
            print(f"{when} (t = {t:.3f} s): pixels of the 3D view owed to {parts}; heatmap colour-mapped {heat_colour:.2f}")
            # measured here: taxels 0.5-0.8 %, object 10-16 %, hand 6-8 % of the view; heatmap 0.87.
            # The taxels' share is small because they are: a camera that re-framed the view when
            # they went (no fixed eye in the blueprint) would change far more (3-5 % measured).
            assert 0.002 < parts["taxels"] < 0.025, (when, parts)
            assert parts["object"] > 0.02 and parts["hand"] > 0.02, (when, parts)
            assert heat_colour > 0.5, (when, heat_colour)

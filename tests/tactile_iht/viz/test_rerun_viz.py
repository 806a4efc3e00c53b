"""Rerun logging: colours of the heatmap, an .rrd replayed from a bag holds one row per message
on the scalar entities (read back with `rerun rrd print`), the local server binds 127.0.0.1
only, and a headless render of the recording is not blank."""
import ctypes.util
import glob
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.io import synth
from tactile_iht.viz import RerunLogger, heat_colors, log_bag
from tactile_iht.viz.server import free_port, rerun_executable, start_server, stop_server


@pytest.fixture(autouse=True)
def private_home(tmp_path, monkeypatch):
    """rerun writes analytics settings under HOME: keep them in the test's directory."""
    monkeypatch.setenv("HOME", str(tmp_path))
    subprocess.run([rerun_executable(), "analytics", "disable"], capture_output=True, timeout=30)


def rows_per_entity(rrd: Path) -> dict[str, int]:
    out = subprocess.run([rerun_executable(), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    rows: dict[str, int] = {}
    for m in re.finditer(r"with (\d+) rows .* - (\S+) - data columns: \[(.*)\]", out):
        for col in m.group(3).split():
            key = f"{m.group(2)} {col.split('@')[-1]}"  # logged columns carry an entity@ prefix
            rows[key] = rows.get(key, 0) + int(m.group(1))
    return rows


def test_heat_colors():
    c = heat_colors(np.array([-1.0, 0.0, 1.0, 2.0]), vmax=1.0)
    np.testing.assert_array_equal(c, [[0, 0, 255], [255, 255, 255], [255, 0, 0], [255, 0, 0]])


def test_logger_needs_a_destination():
    with pytest.raises(ValueError, match="rrd_path and/or connect_url"):
        RerunLogger(scene=False)


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("viz")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HOME", str(d))
        counts = synth.write_synthetic_bag(d / "bag", duration_s=2.0)
        logger = RerunLogger(rrd_path=d / "bag.rrd")
        logged = log_bag(d / "bag", logger, hand_hz=30.0)
        logger.close()
    return d / "bag.rrd", counts, logged


def test_replay_logs_every_joint_message(replayed):
    rrd, counts, logged = replayed
    rows = rows_per_entity(rrd)
    assert rows["/joints/position Scalars:scalars"] == counts[C.TOPIC_JOINT_STATES] == 601
    assert rows["/joints/target Scalars:scalars"] == counts[C.TOPIC_JOINT_CMD] == 41
    assert rows["/policy/extrinsics Scalars:scalars"] == 41
    assert rows["/world/taxels Points3D:positions"] == counts[C.TOPIC_RESKIN_TACTILE] == 157  # every message
    assert logged["hand"] == 61                                # 30 Hz of 2 s, plus t = 0
    assert rows["/world/ff_tip/ff_tip_col Capsules3D:radii"] == 1   # the scene's geometry, static
    assert rows["/world/ff_tip Transform3D:translation"] == 61 + 1  # posed at 30 Hz (+ the home pose)


def test_server_binds_localhost_only_and_receives(tmp_path):
    import psutil
    port = free_port()
    proc, url = start_server(grpc_port=port, web=False, memory_limit="200MB")
    try:
        time.sleep(0.5)
        procs = [psutil.Process(proc.pid)] + psutil.Process(proc.pid).children(recursive=True)  # the CLI wraps a binary
        listening = [c.laddr for p in procs for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
        logger = RerunLogger(connect_url=url, rrd_path=tmp_path / "also.rrd", scene=False)
        logger.log_joint_state(1.0, np.zeros(16))
        logger.close()
        assert proc.poll() is None
    finally:
        stop_server(proc)
    assert not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in procs), "server left running"


def _vulkan_missing() -> str:
    if ctypes.util.find_library("vulkan") is None:
        return "libvulkan1 is not installed (apt-get install libvulkan1 mesa-vulkan-drivers)"
    if not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"):
        return "no Vulkan driver (apt-get install mesa-vulkan-drivers: the lavapipe software renderer)"
    return ""


@pytest.mark.slow
@pytest.mark.skipif(bool(_vulkan_missing()), reason=_vulkan_missing() or "vulkan present")
def test_headless_render_is_not_blank(replayed, tmp_path):
    """rerun's own headless viewer (lavapipe, CPU) renders the replayed recording to a PNG."""
    rrd = replayed[0]
    png = tmp_path / "shot.png"
    for attempt in range(2):  # the software renderer can time out on a loaded machine: retry once
        r = subprocess.run([rerun_executable(), str(rrd), "--headless", "--renderer", "vulkan",
                            "--bind", "127.0.0.1", "--port", str(free_port()),  # its gRPC server: localhost only
                            "--window-size", "800x500", "--screenshot-to", str(png)],
                           capture_output=True, text=True, timeout=90)
        if png.exists():
            break
    assert png.exists(), r.stdout[-2000:] + r.stderr[-2000:]
    import matplotlib.image as mpimg
    img = mpimg.imread(png)[..., :3]
    h, w = img.shape[:2]
    assert (h, w) in ((500, 800), (1000, 1600))                  # logical points x pixel ratio
    assert img.std() > 0.05                                       # not one colour
    # The 3D view (left part of the viewport) shows the object in its own colour: pixels of the
    # object's hue, saturated, cover a visible part of it (a failed load shows an empty panel).
    from matplotlib.colors import rgb_to_hsv
    from tactile_iht.sim.objects import get_object
    hue = rgb_to_hsv(np.array(get_object("cylinder_train").parts[0].rgba[:3]))[0]
    view3d = rgb_to_hsv(img[int(0.15 * h):int(0.9 * h), int(0.27 * w):int(0.65 * w)])
    dh = np.abs(((view3d[..., 0] - hue) + 0.5) % 1.0 - 0.5)
    frac = np.mean((dh < 0.04) & (view3d[..., 1] > 0.4) & (view3d[..., 2] > 0.2))
    assert frac > 0.02, f"object colour covers {frac:.3%} of the 3D view"

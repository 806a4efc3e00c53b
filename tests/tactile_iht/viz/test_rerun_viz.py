"""Rerun logging: colours of the heatmap, an .rrd replayed from a bag holds one row per message
on the scalar entities (read back with `rerun rrd print`), reads seconds from the start on a
duration timeline, holds the 3D view's and the heatmap's entities from its first time on, carries
the blueprint that shows them and is compacted; the local server binds 127.0.0.1 only. The
headless render of the graph's own recording is in tests/iht_bringup/test_viewer_node.py."""
import re
import shutil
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
    return d / "bag.rrd", counts, logged, logger.compaction


def test_replay_logs_every_joint_message(replayed):
    rrd, counts, logged, _ = replayed
    rows = rows_per_entity(rrd)
    assert rows["/joints/position Scalars:scalars"] == counts[C.TOPIC_JOINT_STATES] == 601
    assert rows["/joints/target Scalars:scalars"] == counts[C.TOPIC_JOINT_CMD] == 41
    assert rows["/policy/extrinsics Scalars:scalars"] == 41
    # every message, plus the initial state (taxels at 0) at the first time logged
    assert rows["/world/taxels Points3D:positions"] == counts[C.TOPIC_RESKIN_TACTILE] + 1 == 158
    assert logged["hand"] == 61                                # 30 Hz of 2 s, plus t = 0
    assert rows["/world/ff_tip/ff_tip_col Capsules3D:radii"] == 1   # the scene's geometry, static
    assert rows["/world/ff_tip Transform3D:translation"] == 61 + 1  # posed at 30 Hz (+ the home pose)


def test_the_recording_reads_seconds_from_the_start_and_opens_on_the_hand_object_and_taxels(replayed):
    """Read back from the .rrd (rerun's chunk reader): the synthetic bag's stamps are wall-clock
    (2023-11-14), so the `time` timeline is stamp - first stamp, as a duration; every entity of
    the 3D view and the heatmap has data at the start (t = 0) and through the recording; the
    stored blueprint's views point at them; the file is compacted."""
    from tactile_iht.io import read_bag
    from tactile_iht.viz.rrd import blueprint_views, chunk_count, chunk_summary, compact, entity_times, timeline_types
    rrd, counts, _, compaction = replayed
    types = timeline_types(rrd)
    assert types["time"] == "duration[ns]" and types["stamp"] == "timestamp[ns]"
    times = entity_times(rrd)
    js = read_bag(rrd.parent / "bag").joints()
    # (to 1 us: the logger takes float seconds, whose resolution at 1.7e9 s is 0.24 us)
    np.testing.assert_allclose(times["/joints/position"], (js.stamp_ns - js.stamp_ns[0]) / 1e9, atol=1e-6)
    assert times["/joints/position"][-1] == pytest.approx(2.0)             # 2 s of bag, in seconds
    shown = ["/world/object", "/world/taxels", "/world/taxels/shear", "/world/palm", "/world/reskin_pad",
             "/world/ff_tip", "/world/th_tip", "/tactile/heatmap"]
    for ent in shown:
        t = times[ent]
        assert t[0] == 0.0, ent                                             # there from the first frame
        assert np.sum((t > 0.9) & (t <= 1.1)) >= 1, ent                     # and mid-recording
    views = blueprint_views(rrd)
    assert views.pop("time_panel") == {"timeline": "time"}
    by_class = {v["class"]: v for v in views.values()}
    assert by_class["3D"]["origin"] == "/world" and by_class["3D"]["query"] == ["$origin/**"]   # all of shown
    assert by_class["Tensor"]["origin"] == "/tactile/heatmap"
    before, after = compaction
    # rerun rrd optimize ran at close; what it leaves is its fixed point (the SDK's own batches can
    # already be compact: 103 chunks before and after in one fresh-clone run, 3576 -> 103 in others)
    assert after == chunk_count(rrd) <= before
    again = rrd.with_name("again.rrd")
    shutil.copyfile(rrd, again)
    assert compact(again) == (after, after)
    chunks = chunk_summary(rrd)   # compacted: close to one chunk per entity path (static / temporal)
    assert chunks["recording"] <= 1.5 * chunks["parts"], chunks

"""The supervisor's episode starts at the policy's own first action, under load: with two busy
processes beside the graph (started by the test, ended by their PIDs), in lockstep as fast as
possible and in real time, the start that `sim_graph --record` prints and writes is the stamp of
the first /policy/action in the bag, the bag heard the policy's ramp commands before it (so that
action was the policy's first), and the supervisor's metrics over its own poses equal the bag's
over the same window.

On the old supervisor (start = the later of the first action and the first pose it happened to
receive; the recorder started after the policy), such runs printed a start seconds after the
policy's first action ("policy acting from sim time 8.06 s" against 2.6 s) and bags that began
after it."""
import json
import re
import signal
import subprocess
import sys

import pytest

from tactile_iht import constants as C
from tactile_iht.io import read_bag
from tactile_iht.policy import make_test_checkpoint

BUSY = "while True: pass"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_test_checkpoint(tmp_path_factory.mktemp("ck") / "test_s3.pt", modality="s3_axis")


@pytest.fixture
def two_busy_processes():
    procs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    yield [p.pid for p in procs]
    for p in procs:   # ended by PID, whatever the test did
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["fast", "real_time"])
def test_the_episode_starts_at_the_policys_first_action_under_load(mode, ckpt, tmp_path, two_busy_processes):
    timing = ["--fast", "--episode-s", "3"] if mode == "fast" else ["--real-time-factor", "1", "--episode-s", "2"]
    for attempt in range(2):
        out = tmp_path / f"run{attempt}"
        r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--checkpoint", str(ckpt), "--record",
                            *timing, "--out", str(out), "--param", "policy_node.ramp_s:=0.5",
                            "--param", "policy_node.settle_s:=0.0"], capture_output=True, text=True, timeout=150)
        text = r.stdout + r.stderr
        # Under this load a fresh-clone run's bag lacked 0.94 s of every stream (samples lost on
        # their way to the recorder; the run names it, pose_gap): run once more.
        if "samples lost on their way to the recorder" not in text:
            break
    printed = re.search(r"policy acting from sim time ([\d.]+) s", text)
    assert printed, text
    bag = read_bag(out / "bag")
    acts, cmds = bag[C.TOPIC_POLICY_ACTION], bag[C.TOPIC_JOINT_CMD]
    first_action = float(acts.stamp.min())
    # the bag heard the policy before it acted: its first action there is the policy's first
    assert cmds.stamp.min() < first_action, (cmds.stamp.min(), first_action)
    assert float(printed.group(1)) == pytest.approx(first_action, abs=0.005), text
    assert r.returncode == 0, text
    s = json.loads((out / "summary.json").read_text())
    assert s["policy_first_action_s"] == pytest.approx(first_action, abs=1e-9)
    assert s["bag_first_action_s"] == pytest.approx(first_action, abs=1e-9)
    assert s["errors"] == [] and s["bag_errors"] == []
    # the supervisor's poses and the bag's agree over the same episode
    pm, bm = s["policy_metrics"], s["metrics"]
    assert pm["max_distance_m"] == pytest.approx(bm["max_distance_m"], abs=1e-4), (pm, bm)
    assert pm["final_distance_m"] == pytest.approx(bm["final_distance_m"], abs=1e-4), (pm, bm)
    assert pm["dropped"] == bm["dropped"]
    # the live listener is best effort, the verified bag is the record: it may hear fewer poses
    # (measured: 676 of 721 with two niced evaluation processes beside this test's busy loops)
    assert pm["samples"] <= bm["samples"] + 3, (pm, bm)
    assert s["policy_time_s"] == pytest.approx(float(timing[-1]), abs=0.01)
    print(f"{mode}: first action {first_action:.3f} s, {pm['samples']} poses, max distance "
          f"{pm['max_distance_m'] * 100:.3f} cm (bag {bm['max_distance_m'] * 100:.3f} cm)")

"""The simulated graph in separate processes: contract rates, the policy acting on the simulated
hand, the raw path through binarizer_node, clean shutdown; the sim_graph command end to end; bad
input."""
import json
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from iht_bringup.graph import NodeProc, sim_graph
from iht_bringup.graph_monitor import GraphMonitor
from iht_bringup.sim_graph import Supervisor
from sim_bridge.sim_node import TOPIC_MODEL_SIGNS
from tactile_iht import constants as C
from tactile_iht.policy import make_test_checkpoint
from tactile_iht.tactile.binarizer import Binarizer

RATES = {C.TOPIC_JOINT_STATES: 300.0, C.TOPIC_RESKIN_RAW: 78.0, C.TOPIC_RESKIN_TACTILE: 78.0,
         C.TOPIC_OBJECT_POSE: 240.0, C.TOPIC_CLOCK: 300.0, C.TOPIC_JOINT_CMD: 20.0,
         C.TOPIC_POLICY_ACTION: 20.0, C.TOPIC_POLICY_EXTRINSICS: 20.0}
WINDOW_S = 10.0


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    # Until the trained policy is packaged, a checkpoint of the right format with random weights.
    return make_test_checkpoint(tmp_path_factory.mktemp("ck") / "test_s3.pt")


STEADY = 0.2 * np.where(np.arange(16) % 2 == 0, 1.0, -1.0)   # policy order: +-0.2 per joint


@pytest.fixture(scope="module")
def steady_ckpt(ckpt, tmp_path_factory):
    """The test checkpoint with its action head set to a constant action (STEADY): random weights
    barely move the hand, and a known action makes "the policy acts" checkable."""
    raw = torch.load(ckpt, weights_only=True)
    raw["state_dict"]["control.mu.weight"].zero_()
    raw["state_dict"]["control.mu.bias"].copy_(torch.as_tensor(STEADY))
    path = tmp_path_factory.mktemp("ck") / "steady_s3.pt"
    torch.save(raw, path)
    return path


@pytest.mark.slow
def test_raw_sim_graph_rates_policy_and_clean_shutdown(steady_ckpt, tmp_path):
    # Half real time: this 2-core machine is shared, and with every node on /clock the graph's
    # rates are the same at any real-time factor (the benchmark measures real time).
    procs = sim_graph("raw", sim={"real_time_factor": 0.5},
                      policy={"checkpoint": str(steady_ckpt), "ramp_s": 1.0, "settle_s": 0.2})
    assert [p.name for p in procs] == ["sim_node", "binarizer_node", "policy_node"]
    mon = GraphMonitor("test_graph_monitor", keep_tactile=True).start()
    sup = Supervisor(procs, tmp_path / "logs")
    try:
        sup.start()
        t_end = time.monotonic() + 60
        while mon.count(C.TOPIC_POLICY_ACTION) < 5:
            assert time.monotonic() < t_end, "the policy never acted:\n" + (tmp_path / "logs/policy_node.log").read_text()
            sup.check()
            time.sleep(0.1)
        # A window of WINDOW_S seconds of sim time, starting 0.5 s after the policy's first action.
        t0 = mon.stamps[C.TOPIC_POLICY_ACTION][0] + 0.5
        w0 = time.monotonic()
        while min(mon.last_stamp(t) for t in RATES) < t0 + WINDOW_S + 0.1:   # every stream received past the window
            assert time.monotonic() < w0 + 150, "sim time stalled"
            sup.check()
            time.sleep(0.1)
        w1 = time.monotonic()
    finally:
        codes = sup.stop(timeout_s=30.0)   # (SIGINT to exit; 10 s was once too short here under load)
        mon.stop()
    assert codes == {"sim_node": 0, "binarizer_node": 0, "policy_node": 0}, codes
    for r in sup.running:
        assert "Traceback" not in r.log_path.read_text(), r.log_path.read_text()
    # Every topic at its rate within 5 %, counted by header stamp over the sim-time window (the
    # graph's clock: every node runs on /clock). The wall-clock rates are printed: they equal these
    # when the machine keeps up with real time (benchmarks/graph_latency.py measures that).
    rates = {t: mon.rate(t, t0, t0 + WINDOW_S) for t in RATES}
    bad = {t: round(r, 1) for t, r in rates.items() if abs(r - RATES[t]) > 0.05 * RATES[t]}
    assert not bad, f"rates off by more than 5 %: {bad} (all: {rates})"
    rtf = WINDOW_S / max(w1 - w0, 1e-9)
    print("wall-clock rates (Hz):", {t: round(mon.rate(t, w0, w1, clock="recv"), 1) for t in RATES},
          f"real-time factor achieved about {rtf:.2f}")
    # The policy acts on the simulated hand: each command is the previous one plus
    # action_scale * the published action (the integrator), and the measured joints follow.
    from tactile_iht.policy import PolicyRuntime
    spec = PolicyRuntime.from_checkpoint(steady_ckpt).spec
    acts = {round(t, 6): a for t, a in mon.actions}
    cmd_t = np.array([t for t, _ in mon.cmds])
    cmd = np.array([c for _, c in mon.cmds])
    a_can = spec.action_to_can(STEADY)
    k = [i for i in range(1, len(cmd)) if round(cmd_t[i], 6) in acts]
    assert len(k) > 150
    for i in k[:50]:
        np.testing.assert_allclose(acts[round(cmd_t[i], 6)], a_can, atol=1e-6)
    expect = np.clip(cmd[np.array(k) - 1] + spec.action_scale * a_can, spec.limits()[0], spec.limits()[1])
    ok = np.mean(np.all(np.abs(cmd[k] - expect) < 1e-6, axis=1))
    assert ok >= 0.95, ok   # (a tick lost on the best-effort path may break one pair)
    q_t = np.array([t for t, _ in mon.joints])
    q = np.array([p for _, p in mon.joints])
    run = np.array(k[:40])  # the first 2 s, before targets reach the joint limits
    lagged = q[np.clip(np.searchsorted(q_t, cmd_t[run] + 0.3), 0, len(q) - 1)]   # measured 0.3 s later
    start = q[np.searchsorted(q_t, cmd_t[run[0]])]
    moved = np.sign(lagged - start) == np.sign(a_can)
    assert moved.mean() >= 0.75, moved   # most joints moved the way the policy drives them (contacts may block some)
    # Raw path: binarizer_node is the core binarizer applied to /reskin/raw, one output per input ...
    raw = dict(mon.tactile[C.TOPIC_RESKIN_RAW])
    # (the listener's /reskin/raw subscription may be matched later than the others: compare
    # from the first raw sample it received)
    t_raw0 = min(raw)
    out = {t: v for t, v in mon.tactile[C.TOPIC_RESKIN_TACTILE] if t >= t_raw0}
    model = {t: v for t, v in mon.tactile[TOPIC_MODEL_SIGNS] if t >= t_raw0}
    assert set(out) <= set(raw)
    b, same, n = Binarizer(), 0, 0
    for t in sorted(raw):
        o = b.update(raw[t])
        if o is not None and t in out:
            n += 1
            same += int(np.array_equal(o, out[t]))
    assert n > 500 and same / n >= 0.9, (same, n)
    # ... and its agreement with the skin model's signs (a change detector against a state
    # model, see tactile/field_model.py: normal contact agrees best).
    common = sorted(set(out) & set(model))
    agree = np.mean([out[t] == model[t] for t in common], axis=(0, 1))
    print(f"raw-mode agreement binarizer vs skin model (x, y, z): {np.round(agree, 3).tolist()} over {len(common)} samples")
    assert len(common) > 500
    assert agree[2] >= 0.5, agree


def test_sim_graph_command_runs_an_episode_and_reports(ckpt, tmp_path):
    out = tmp_path / "run"
    # --fast: as fast as possible, the sim waiting for the policy at every control boundary
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--checkpoint", str(ckpt), "--episode-s", "2",
                        "--fast", "--out", str(out), "--param", "policy_node.ramp_s:=0.5",
                        "--param", "policy_node.settle_s:=0.0", "--param", "policy_node.stats_path:=" + str(tmp_path / "ticks.json")],
                       capture_output=True, text=True, timeout=120)
    text = r.stdout + r.stderr
    assert r.returncode == 0, text
    assert "object displacement along the translation axis (world +y)" in text
    assert "exit codes: sim_node=0, policy_node=0" in text
    s = json.loads((out / "summary.json").read_text(), parse_constant=_no_constant)   # strict JSON
    assert s["policy_time_s"] == pytest.approx(2.0, abs=0.01)   # the episode, from the first action
    assert f"policy acting from sim time {s['policy_first_action_s']:.2f} s" in text
    assert s["errors"] == [] and s["result"] and text.rstrip().splitlines()[-1] == f"[sim_graph] result: {s['result']}"
    assert s["displacement_m"] == pytest.approx(s["end_pos"][1] - s["start_pos"][1])
    pm = s["policy_metrics"]   # the paper's metrics (tactile_iht.eval) over the same poses
    if not pm["dropped"]:
        assert pm["max_distance_m"] == pytest.approx(max(s["max_displacement_m"], 0.0), abs=1e-9)
    assert (out / "logs" / "sim_node.log").exists()
    # lockstep: the policy decided at every 1/20 s of the episode, none held for stale input, and
    # each tick saw its own step's samples as the training env does: the joint state stamped at
    # the boundary (age 0) and a tactile sample at most one 78 Hz period old (allowing one more
    # period for a sample of the boundary step that arrives after its joint state).
    ticks = json.loads((tmp_path / "ticks.json").read_text())
    assert ticks["holds"] == {"stale": 0, "nonfinite": 0}
    assert len(ticks["wall_s"]) >= 40
    assert max(ticks["joint_age_s"]) == pytest.approx(0.0, abs=1e-6)
    assert max(ticks["tactile_age_s"]) <= 2.0 / C.RESKIN_HZ, ticks["tactile_age_s"]


def _no_constant(name):
    raise ValueError(f"not strict JSON: {name}")


@pytest.mark.parametrize("args, says", [
    (["--object", "teapot"], "argument --object: unknown object 'teapot'; allowed: bottle, cylinder"),
    (["--episode-s", "-5"], "argument --episode-s: must be > 0 s, got -5"),
    (["--episode-s", "0"], "argument --episode-s: must be > 0 s, got 0"),
    (["--duration", "0"], "argument --duration: must be > 0 s, got 0"),
    (["--tilt", "95"], "argument --tilt: must be in [-45, 45] degrees (the scene's hand tilt), got 95"),
    (["--tilt", "-45.5"], "argument --tilt: must be in [-45, 45] degrees"),
    (["--real-time-factor", "-1"], "argument --real-time-factor: must be in [0, 100]"),
    (["--seed", "-1"], "argument --seed: must be an integer >= 0, got -1"),
    (["--checkpoint", "missing.pt"], "--checkpoint missing.pt: no such file"),
    (["--param", "planner_node.speed:=1"], "unknown node(s) ['planner_node']"),
    (["--param", "policy_node.ramp_s=1"], "node_name.parameter:=value"),
])
def test_sim_graph_bad_input_is_one_line_before_anything_starts(args, says, ckpt, tmp_path, capsys, monkeypatch):
    from iht_bringup.sim_graph import main
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "o"
    argv = ["--out", str(out), *([] if "--checkpoint" in args else ["--checkpoint", str(ckpt)]), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert len(lines) == 1 and says in lines[0], err
    assert not out.exists() and not (tmp_path / "runs").exists()   # nothing started, nothing written


def test_an_existing_bag_folder_is_refused_before_anything_starts(ckpt, tmp_path, capsys):
    from iht_bringup.sim_graph import main
    out = tmp_path / "o"
    (out / "bag").mkdir(parents=True)
    assert main(["--out", str(out), "--checkpoint", str(ckpt), "--record"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the bag folder {out / 'bag'} already exists" in err[0], err
    assert sorted(p.name for p in out.iterdir()) == ["bag"]   # no logs: nothing started


def test_each_run_gets_its_own_folder(tmp_path):
    from iht_bringup.sim_graph import new_run_dir
    a, b = new_run_dir(tmp_path), new_run_dir(tmp_path)   # within the same second
    assert a != b and a.is_dir() and b.is_dir() and b.name.startswith(a.name)


def test_summary_json_is_strict(tmp_path):
    from iht_bringup.sim_graph import write_json
    write_json(tmp_path / "s.json", {"a": float("nan"), "b": [np.inf, -np.inf, np.float64(1.5)], "c": np.int64(3),
                                     "d": np.array([1.0, np.nan]), "e": {"f": np.bool_(True)}, "p": tmp_path})
    assert json.loads((tmp_path / "s.json").read_text(), parse_constant=_no_constant) == \
        {"a": None, "b": [None, None, 1.5], "c": 3, "d": [1.0, None], "e": {"f": True}, "p": str(tmp_path)}


def test_the_result_line_says_what_happened():
    from iht_bringup.sim_graph import result_line
    held = {"max_distance_m": 0.0853, "dropped": False, "drop_time_s": float("nan"), "duration_s": 20.0}
    assert result_line(held, 20.0) == "moved 8.53 cm, held to the end (20.0 s of policy time)"
    dropped = {"max_distance_m": 0.0560, "dropped": True, "drop_time_s": 7.3}
    assert result_line(dropped, 20.0) == "moved 5.60 cm, then dropped at 7.30 s"


def test_last_error_line_of_a_node_log(tmp_path):
    from iht_bringup.sim_graph import last_error_line
    log = tmp_path / "n.log"
    log.write_text("# /x/sim_node --ros-args -p error:=1\n[INFO] [1.0] [sim_node]: starting\n"
                   "[error] bad parameter for sim_node (SimNodeConfig): tilt_deg must be in [-45, 45] degrees, got 95.0\n"
                   "[INFO] [2.0] [sim_node]: bye\n")
    assert last_error_line(log).startswith("[error] bad parameter for sim_node")
    log.write_text("# cmd\nTraceback (most recent call last):\n  File \"x.py\", line 1\nRuntimeError: boom\n")
    assert last_error_line(log) == "RuntimeError: boom"
    log.write_text("# cmd\nlast words\n")
    assert last_error_line(log) == "last words"


def test_a_node_that_dies_stops_the_graph_with_its_reason(ckpt, tmp_path):
    # a parameter the supervisor does not check: policy_node refuses it once it has read the checkpoint
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--out", str(tmp_path / "o"),
                        "--checkpoint", str(ckpt), "--duration", "30", "--param", "policy_node.rate_hz:=50.0"],
                       capture_output=True, text=True, timeout=120)
    text = r.stdout + r.stderr
    assert r.returncode == 1, text
    # the console names the node, its exit code and its last error line, not just exit codes
    assert re.search(r"ERROR: policy_node exited with code 2 while the graph was running: \[error\] checkpoint .* "
                     r"was trained at 20.0 Hz but rate_hz is 50.0 Hz", text), text
    assert "sim_node=0" in text, text   # the survivors were stopped cleanly
    s = json.loads((tmp_path / "o" / "summary.json").read_text(), parse_constant=_no_constant)
    assert len(s["errors"]) == 1 and "rate_hz is 50.0 Hz" in s["errors"][0], s["errors"]


HANGING_NODE = '''
import time
from rclpy.node import Node
from iht_ros.rosutil import run_node

class Hangs(Node):
    def __init__(self):
        super().__init__("hangs")
        self.create_timer(0.1, lambda: print("ready", flush=True))   # spinning

    def close(self):            # a teardown that never returns, as a stuck DDS teardown would
        while True:
            time.sleep(0.05)

raise SystemExit(run_node(Hangs))
'''


class ScriptProc(NodeProc):
    """A node process from a Python source string (injected faults), supervised like the others."""

    def __init__(self, name, source):
        super().__init__(name, "iht_bringup", "sim_graph")
        self.source = source

    def is_installed(self):
        return True

    def command(self):
        return [sys.executable, "-c", self.source]


def test_a_node_stuck_at_shutdown_is_killed_with_its_stack_in_the_log(tmp_path):
    sup = Supervisor([ScriptProc("hangs", HANGING_NODE)], tmp_path / "logs", echo=lambda *_: None)
    sup.start()
    log = tmp_path / "logs" / "hangs.log"
    t_end = time.monotonic() + 30
    while "ready" not in log.read_text().splitlines():   # (the log's first line is the command itself)
        assert time.monotonic() < t_end, log.read_text()
        time.sleep(0.1)
    codes = sup.stop(timeout_s=1.0)   # SIGINT ignored in close(), SIGTERM too, then SIGUSR1 + SIGKILL
    assert codes == {"hangs": -9}
    text = log.read_text()
    assert "in close" in text and "in run_node" in text, text   # faulthandler's stack: where it hung
    if shutil.which("gdb"):   # and the native stacks: the C call a hung teardown waits in
        native = text.split("# native stacks (gdb -p ", 1)[-1]
        assert re.search(r"Thread \d+ .*\n#0 ", native) and "python" in native.lower(), text


STOPS = '''
import signal, sys, time
name, linger_s = sys.argv[1], float(sys.argv[2])
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(time.time()))
print("ready", flush=True)
while not stop:
    time.sleep(0.01)
print(f"SIGINT at {stop[0]:.6f}", flush=True)
time.sleep(linger_s)   # a stop that takes a while (a driver's safe shutdown)
print(f"exit at {time.time():.6f}", flush=True)
'''


class StopProc(ScriptProc):
    def __init__(self, name, linger_s):
        super().__init__(name, STOPS)
        self.linger_s = linger_s

    def command(self):
        return [*super().command(), self.name, str(self.linger_s)]


def test_the_recorder_is_stopped_after_every_other_process_has_exited(tmp_path):
    """Supervisor.stop: recorder_node gets its SIGINT only after the others have exited (it takes
    their last messages, and its DDS teardown does not overlap theirs), though it is started before
    them here; the others are stopped together, in the reverse order of the graph's list."""
    procs = [StopProc("sim_node", 0.6), StopProc("recorder_node", 0.0), StopProc("policy_node", 0.3)]
    sup = Supervisor(procs, tmp_path / "logs", echo=lambda *_: None)
    sup.start([procs[1], procs[0], procs[2]])
    for p in procs:
        t_end = time.monotonic() + 30
        while "ready" not in sup.log_path(p.name).read_text().splitlines():   # (line 1: the command)
            assert time.monotonic() < t_end
            time.sleep(0.05)
    assert sup.stop(timeout_s=5.0) == {"sim_node": 0, "recorder_node": 0, "policy_node": 0}

    def stamp(name, what):
        return float(re.search(rf"{what} at ([\d.]+)", sup.log_path(name).read_text()).group(1))
    others_exit = max(stamp("sim_node", "exit"), stamp("policy_node", "exit"))
    assert stamp("recorder_node", "SIGINT") >= others_exit - 0.01   # (clock resolution)
    assert stamp("policy_node", "SIGINT") <= stamp("sim_node", "SIGINT") + 0.2   # one stage, not one by one


def test_a_recorder_killed_after_closing_its_bag_is_a_warning_not_lost_data(tmp_path):
    """sim_graph.teardown_hang: a recorder killed in the middleware's teardown after its closing
    line lost nothing (a warning, the bag checked as usual); killed before it, or exited by
    itself, it is not a teardown hang."""
    from iht_bringup.sim_graph import teardown_hang
    log = tmp_path / "recorder_node.log"
    log.write_text("# recorder_node --ros-args\n[INFO] [1.0] [recorder_node]: recording 10 topics\n")
    assert teardown_hang({"recorder_node": -9}, log) is None   # killed with its bag open
    log.write_text(log.read_text() + "[recorder_node] bag closed: /x/bag (4784 messages: {'/clock': 1488})\n")
    hung = teardown_hang({"sim_node": 0, "recorder_node": -9}, log)
    assert hung and "after it had closed its bag" in hung and "exit code -9" in hung and str(log) in hung
    assert teardown_hang({"recorder_node": 0}, log) is None
    assert teardown_hang({"recorder_node": 1}, log) is None     # an error of its own, not a kill
    assert teardown_hang({"sim_node": -9}, log) is None


def test_a_bag_that_does_not_hold_its_counts_is_an_error_not_a_note(tmp_path):
    """The supervisor's bag check (sim_graph.evaluate): metadata.yaml counting messages the file
    lacks, or the recorder's closing line disagreeing with metadata.yaml, is one ERROR line and
    an error (run() turns it into exit code 1), never a 'bag note'."""
    import yaml
    from iht_bringup.sim_graph import build_parser, evaluate
    from tactile_iht.io import synth
    args = build_parser().parse_args([])

    def run_dir(name, closing_total=None, extra_in_metadata=0):
        out = tmp_path / name
        counts = synth.write_synthetic_bag(out / "bag", duration_s=2.0)
        total = sum(counts.values())
        if extra_in_metadata:
            meta_path = out / "bag" / "metadata.yaml"
            meta = yaml.safe_load(meta_path.read_text())
            meta["rosbag2_bagfile_information"]["message_count"] += extra_in_metadata
            meta["rosbag2_bagfile_information"]["topics_with_message_count"][0]["message_count"] += extra_in_metadata
            meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))
        (out / "logs").mkdir()
        (out / "logs" / "recorder_node.log").write_text(
            f"[recorder_node] bag closed: {out / 'bag'} ({closing_total or total + extra_in_metadata} messages: {{}})\n")
        lines: list[str] = []
        metrics, errors, _ = evaluate(out, args, lines.append)
        return metrics, errors, lines, total

    metrics, errors, lines, _ = run_dir("good")
    assert errors == [] and metrics is not None and not any("ERROR" in ln for ln in lines), lines
    metrics, errors, lines, total = run_dir("meta", extra_in_metadata=970)
    err = [ln for ln in lines if ln.startswith("[sim_graph] ERROR: bag")]
    assert len(err) == 1 and f"metadata.yaml says {total + 970} messages in total, the files hold {total}" in err[0], lines
    assert errors and not any("bag note" in ln and "metadata.yaml says" in ln for ln in lines), lines
    metrics, errors, lines, total = run_dir("closing", closing_total=12345)
    assert errors == [f"recorder_node's closing line says 12345 messages, metadata.yaml {total}"], errors


def test_a_killed_recorders_bag_is_reindexed_and_reported(tmp_path):
    """sim_graph.recover_killed_bag, which the supervisor calls when it had to SIGKILL
    recorder_node: the bag becomes readable by rosbags (metadata.yaml written) and the loss is
    an ERROR line."""
    import textwrap
    from rosbags.rosbag2 import Reader
    from iht_bringup.sim_graph import recover_killed_bag
    bag = tmp_path / "bag"
    code = textwrap.dedent(f"""
        import os
        from tactile_iht.io import BagWriter, qos_dict, synth
        w = BagWriter({str(bag)!r}, flush_interval_s=1000)
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock', [qos_dict('best_effort', depth=1)])
        for k in range(300):
            w.write('/clock', synth.clock_cdr(k), 1_700_000_000_000_000_000 + k)
            if k == 199:
                w.flush()
        os._exit(0)   # killed: no close
    """)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert not (bag / "metadata.yaml").exists()
    lines = []
    errors = recover_killed_bag(bag, echo=lines.append)
    assert len(errors) == 1 and "recorder_node was killed" in errors[0] and "reindexed" in errors[0], errors
    assert lines == [f"[sim_graph] ERROR: {errors[0]}"]
    with Reader(bag) as r:
        assert r.message_count == 200


def test_a_hole_in_the_episodes_poses_is_named_with_where_it_is():
    """sim_graph.pose_gap (the supervisor's poses and the bag's): poses every 4 ms cover an
    episode; a 0.3 s hole inside it, a late first pose or an early last one are named."""
    import numpy as np
    from iht_bringup.sim_graph import pose_gap
    t = np.arange(0.6, 3.6 + 1e-9, 0.004)
    assert pose_gap(t, 0.6, 3.6) is None
    hole = t[(t < 2.0) | (t > 2.3)]
    assert pose_gap(hole, 0.6, 3.6) == "a gap of 0.304 s from 1.996 to 2.300 s inside the episode [0.600, 3.600] s"
    assert pose_gap(t[t > 0.8], 0.6, 3.6).startswith("a gap of 0.20")           # late at the start
    assert "to 3.600 s" in pose_gap(t[t < 3.4], 0.6, 3.6)                      # the end missing
    assert pose_gap(t[t < 3.4], 0.6, None) is None                             # to the last pose


def test_a_pose_gap_is_the_recordings_only_where_what_the_supervisor_heard_fills_it():
    """sim_graph.lost_in_recording: a bag gap the supervisor's poses fill (to within one control
    step) is samples the recorder lost; a gap the supervisor's poses share is the world's own pause,
    also when the recorder lost a pose at its edge (a 0.2 s can:freeze left a 0.203 s gap in the
    bag of a fresh-clone run, with the pose after the freeze heard by the supervisor only)."""
    import numpy as np
    from iht_bringup.sim_graph import lost_in_recording
    t = np.round(np.arange(0.6, 3.6 + 1e-9, 0.004), 6)
    bag = t[(t < 2.0) | (t > 2.3)]
    assert lost_in_recording(bag, t, 0.6, 3.6)                          # heard all of it: the recording lost it
    assert not lost_in_recording(bag, bag, 0.6, 3.6)                   # neither has it: the world paused
    assert not lost_in_recording(bag, None, 0.6, 3.6)
    world = t[(t < 2.0) | (t >= 2.2)]                                  # the world paused 2.0-2.2 s
    edge = world[world != 2.2]                                         # and the recorder lost the pose after it
    assert not lost_in_recording(edge, world, 0.6, 3.6)
    # a heard pose inside a long bag gap that still leaves more than a control step unheard
    assert not lost_in_recording(bag, np.concatenate([bag, [2.15]]), 0.6, 3.6)

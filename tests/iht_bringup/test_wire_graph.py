"""`sim_graph --wire`: the robot's graph (graph.hardware_graph: reskin_node, binarizer_node,
allegro_node with its PD over CAN, policy_node, recorder, viewer) against wire_world_node (the
World of sim_node behind the CAN and serial emulators), one command, in a private network
namespace. A short episode with the packaged policy: the object moves, the bag holds every
stream, every process exits 0 and none is left running. Bad input is refused before anything
starts."""
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.io import read_bag


def netns_ok() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(["unshare", "-n", "true"]).returncode == 0


def sim_graph(*args, timeout=240):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def acting_ticks(out) -> tuple[int, int]:
    """(ticks on which the policy published an action, policy ticks) over the episode, from the bag."""
    s = json.loads((out / "summary.json").read_text())
    acts = read_bag(out / "bag", topics=[C.TOPIC_POLICY_ACTION])[C.TOPIC_POLICY_ACTION].stamp
    acting = np.count_nonzero((acts >= s["policy_first_action_s"]) & (acts <= s["episode_end_s"]))
    return acting, round((s["episode_end_s"] - s["policy_first_action_s"]) * C.POLICY_HZ)


def starved(out) -> str:
    """Why the run says nothing about the graph, or "": the policy held on stale inputs (older than
    its stale_s) on more than 90 % of its ticks and said so. At normal scheduling beside the
    world's and the driver's real-time threads (about 0.85 of the 2 cores, most of it python-can's
    udp_multicast), that happened once in a CI run: 1 action in 80 ticks (docs/sim_graph.md
    "Stale inputs", open)."""
    s = json.loads((out / "summary.json").read_text())
    if s.get("policy_first_action_s") is None or not (out / "bag").exists():
        return ""
    acting, ticks = acting_ticks(out)
    stale = [e for e in s.get("device_events", []) if e["status"].startswith("policy") and "stale input" in e["message"]]
    return f"the policy acted on {acting} of {ticks} ticks ({stale[0]['message']})" if acting < 0.1 * ticks and stale else ""


def world_lagged(out) -> str:
    """Why the run says nothing about the drivers' stream rates, or "": the world reported pauses
    of its own position reports and allegro_node's /allegro/joint_states (published only with
    fresh positions) fell below 90 % of 300 Hz (a fresh-clone CI run: 249 Hz)."""
    s = json.loads((out / "summary.json").read_text())
    if not s.get("world_pauses") or not (out / "bag").exists():
        return ""
    st = read_bag(out / "bag", topics=[C.TOPIC_JOINT_STATES])[C.TOPIC_JOINT_STATES].stamp
    rate = (len(st) - 1) / (st[-1] - st[0]) if len(st) > 1 else 0.0
    return (f"/allegro/joint_states at {rate:.0f} Hz while the world paused its reports "
            f"{len(s['world_pauses'])} times (up to {max(p['ms'] for p in s['world_pauses']):.0f} ms)") if rate < 270 else ""


def wire_episode(out, *args, tries=3, retry_if=lambda out: ""):
    """sim_graph --wire ... --out OUT, run again (at most `tries` times) only when the run says
    nothing about the graph: exit 3, a driver fault that followed the world's own pause (the
    simulator, this test's stand-in for the hand, did not keep real time; sim_graph's docstring;
    a fresh-clone CI run: 101.6 ms without positions, +2.29 s into the episode), or what
    `retry_if(out)` names. Any other result is the result."""
    for k in range(tries):
        r = sim_graph("--wire", *args, "--out", str(out))
        if r.returncode == 3:
            why = next(ln for ln in r.stdout.splitlines() if "world paused" in ln)
        elif r.returncode == 0 and (why := retry_if(out)):
            pass
        else:
            return r
        print(f"try {k + 1} of {tries} says nothing about the graph: {why}")
        if k + 1 < tries:
            shutil.rmtree(out)
    return r


@pytest.mark.slow
@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_a_short_wire_level_episode(tmp_path):
    out = tmp_path / "run"
    r = wire_episode(out, "--episode-s", "4", "--record", "--viewer", "--can-port", "43141",
                     retry_if=lambda out: starved(out) or world_lagged(out))
    text = r.stdout + r.stderr
    assert r.returncode == 0, text[-4000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "wire" and s["errors"] == [] and s["bag_errors"] == [], s
    names = ["wire_world_node", "reskin_node", "binarizer_node", "allegro_node", "policy_node", "recorder_node",
             "viewer_node"]
    assert s["exit_codes"] == {n: 0 for n in names}, s["exit_codes"]
    # every process is gone (they are not children of this test: check their pids)
    pids = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", text)]
    assert len(pids) == len(names)
    for pid in pids:
        assert not os.path.exists(f"/proc/{pid}") or "zombie" in open(f"/proc/{pid}/status").read(), pid
    m = s["metrics"]
    assert m["duration_s"] == pytest.approx(4.0, abs=0.05) and not m["dropped"], m   # the bag's (the record)
    bag = read_bag(out / "bag")
    # the object moved under the policy's fingers: > 1 mm (10x the motion capture noise) on the
    # bag's poses over the episode; how far along +y depends on the run (docs/sim_graph.md)
    poses = bag[C.TOPIC_OBJECT_POSE]
    pos = poses.position[poses.stamp >= s["policy_first_action_s"]]
    assert np.linalg.norm(pos - pos[0], axis=1).max() > 0.001, m
    js = bag[C.TOPIC_JOINT_STATES]
    q = js.position[js.stamp >= s["policy_first_action_s"]]
    assert np.ptp(q, axis=0).max() > 0.05          # and the hand moved, driven over CAN
    for topic in (C.TOPIC_RESKIN_RAW, C.TOPIC_RESKIN_TACTILE, C.TOPIC_JOINT_STATES, C.TOPIC_JOINT_CMD,
                  C.TOPIC_OBJECT_POSE, "/sim/reskin/model_tactile"):
        assert topic in bag.topics and len(bag[topic]) > 50, topic
    # The policy acted, repeatedly (with the object's and the hand's motion above: the loop is
    # closed). On a stale input (older than stale_s 0.1 s) it holds its target and publishes no
    # action: on a quiet machine it acts on (nearly) every tick; beside other load its control
    # path, at normal scheduling, held on 39-96 % of the ticks (docs/sim_graph.md "Stale inputs",
    # open), which this liveness bound does not hide.
    acting, ticks = acting_ticks(out)
    print(f"policy acted on {acting} of {ticks} ticks")
    assert acting >= 8, (acting, ticks)
    # wall-time rates of the drivers' and the world's streams over the whole recording: the stamps
    # are receipt times, and inside the 4 s episode alone a stall with its catch-up burst read
    # 86 Hz for the 78 Hz skin (a fresh-clone CI run, the policy acting on 41 of 80 ticks)
    for topic, hz in ((C.TOPIC_JOINT_STATES, 300.0), (C.TOPIC_RESKIN_RAW, 78.0), (C.TOPIC_OBJECT_POSE, 240.0)):
        st = bag[topic].stamp
        rate = (len(st) - 1) / (st[-1] - st[0])
        assert abs(rate - hz) < 0.1 * hz, (topic, rate)
    world_log = (out / "logs" / "wire_world_node.log").read_text()
    rtf = float(re.search(r"real-time factor ([\d.]+)", world_log).group(1))
    assert rtf > 0.9, world_log[-500:]
    assert (out / "viewer.rrd").stat().st_size > 0


@pytest.mark.parametrize("args, words", [
    (["--object", "banana"], "banana"),
    (["--can-interface", "socketcan", "--can-channel", "can9"], "can9"),
    (["--can-channel", "10.0.0.1"], "10.0.0.1"),
    (["--reskin-link", "/nonexistent/dir/reskin0"], "/nonexistent/dir"),
    (["--fault", "usb:stall@1:1"], "usb:stall@1:1"),
    (["--fast"], "--fast"),
])
def test_bad_input_is_one_line_and_nothing_starts(tmp_path, args, words):
    out = tmp_path / "run"
    r = sim_graph("--wire", "--out", str(out), *args, timeout=60)
    # one error line (argparse's "sim_graph: error: ..." after its usage lines, or the supervisor's)
    err = [ln for ln in (r.stdout + r.stderr).splitlines() if "error:" in ln]
    assert r.returncode == 2, r.stdout + r.stderr
    assert len(err) == 1 and words in err[0], err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_device_faults_with_the_policy_running(tmp_path):
    """A ReSkin unplug (1.5 s, so that reskin_node's 1 Hz diagnostics see it), a short CAN stall and a foreign transmitter during the episode: the drivers
    do what docs/drivers.md's fault table says (reskin_node: not connected, then streaming again
    with the baseline kept in contact; allegro_node: a 60 ms stall is late feedback, not a fault;
    another transmitter faults it: zero torque, System OFF), the bag's /diagnostics records it and
    the summary lists it; injected faults do not make the run an error."""
    out = tmp_path / "run"
    r = wire_episode(out, "--episode-s", "8", "--record", "--can-port", "43142",
                     "--fault", "reskin:unplug@2:1.5", "--fault", "can:stall@5:0.06", "--fault", "can:foreign@7:0")
    text = r.stdout + r.stderr
    assert r.returncode == 0, text[-4000:]
    s = json.loads((out / "summary.json").read_text())
    assert set(s["exit_codes"].values()) == {0}, s["exit_codes"]
    ev = s["device_events"]
    reskin = [e for e in ev if e["status"].startswith("reskin_node")]
    allegro = [e for e in ev if e["status"].startswith("allegro_node")]
    unplugged = [i for i, e in enumerate(reskin) if e["level"] == "ERROR" and "not connected" in e["message"]]
    assert unplugged and any(e["level"] == "OK" and "streaming" in e["message"] for e in reskin[unplugged[0]:]), reskin
    fault = [e for e in allegro if e["level"] == "ERROR" and "another transmitter" in e["message"]]
    assert fault, allegro
    assert not any("feedback dead" in e["message"] for e in allegro), allegro   # the stall stayed below 100 ms
    log = (out / "logs" / "allegro_node.log").read_text()
    assert "another transmitter" in log and "System OFF" in log, log[-2000:]
    assert f"{fault[0]['status']}: ERROR at" in text   # and on the console


def test_a_feedback_fault_after_the_worlds_own_pause_is_told_apart():
    """wire_graph.world_stall_behind: a driver's feedback fault is the world's stall when the world
    reported a pause within 1.5 s of it at least half the silence the driver saw (hand-made events)."""
    from iht_bringup.wire_graph import world_stall_behind
    fault = {"status": "allegro_node: Allegro V4", "level": "ERROR", "t_s": 2.29,
             "message": "fault: feedback dead: no full position set for 101.6 ms (feedback_timeout_s=0.1)"}
    assert world_stall_behind(fault, [(1.9, 98.0)]) == 98.0
    assert world_stall_behind(fault, [(0.5, 30.0), (3.2, 60.0)]) == 60.0     # 60 >= 50.8, 0.91 s after
    assert world_stall_behind(fault, [(2.0, 40.0)]) is None                 # too short: not the cause
    assert world_stall_behind(fault, [(0.7, 120.0)]) is None                # 1.59 s before: another one
    assert world_stall_behind(fault, []) is None
    other = dict(fault, message="fault: another transmitter on the bus (id 0x180)")
    assert world_stall_behind(other, [(2.0, 150.0)]) is None                # not a feedback fault


@pytest.mark.slow
@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_the_worlds_own_stall_is_exit_code_3_not_a_driver_error(tmp_path):
    """can:freeze stops the world for 0.2 s inside the episode (as an overloaded machine does):
    allegro_node's watchdog faults the hand (it must), and the run says the simulator stalled
    (world_pauses, the error line) with exit code 3, not 1."""
    out = tmp_path / "run"
    r = sim_graph("--wire", "--episode-s", "4", "--record", "--out", str(out), "--can-port", "43143",
                  "--fault", "can:freeze@5:0.2")
    text = r.stdout + r.stderr
    assert r.returncode == 3, text[-4000:]
    s = json.loads((out / "summary.json").read_text())
    assert set(s["exit_codes"].values()) == {0}, s["exit_codes"]
    assert any(180 <= p["ms"] <= 300 for p in s["world_pauses"]), s["world_pauses"]
    dead = [e for e in s["device_events"] if e["status"].startswith("allegro_node") and "feedback dead" in e["message"]]
    assert dead, s["device_events"]
    assert len(s["errors"]) == 1 and "world paused the hand's position reports" in s["errors"][0], s["errors"]

"""allegro_node end to end against the Allegro emulator in separate processes, over python-can
udp_multicast inside a private network namespace (unshare -n), with the shipped parameters:
bring-up without a lifecycle manager, PD tracking of by-name targets, bad commands rejected,
command staleness, warnings in /diagnostics (hand status warning bit, implausible temperature,
40 ms feedback gaps: WARN, never a fault), and the SIGTERM shutdown sequence zero torque ->
System OFF -> period 0 seen on the wire.

The loop rate is only sanity-checked here (the emulator, the node, this test and other jobs
share two cores); benchmarks/drivers_pd_loop.py measures rate, jitter and gaps."""
import json
import os
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow
HERE = os.path.dirname(os.path.abspath(__file__))


def netns_ok() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(["unshare", "-n", "true"]).returncode == 0


def run_check(script: str, work, port: int, *extra: str) -> dict:
    """`script` of this folder (argv: work dir, udp port, the installed allegro_node, `extra`) in a
    private network namespace with loopback multicast; its last ``RESULT <json>``, without an error."""
    from ament_index_python.packages import get_package_prefix
    exe = os.path.join(get_package_prefix("allegro_driver"), "lib", "allegro_driver", "allegro_node")
    script = (f"ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; "
              f"exec {sys.executable} {HERE}/{script} {work} {port} {exe} {' '.join(extra)}")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = subprocess.run(["unshare", "-n", "bash", "-c", script], env=env, capture_output=True, text=True, timeout=150)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(lines[-1][7:])
    assert "error" not in r, r
    return r


@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_allegro_node_against_emulator(tmp_path):
    r = run_check("allegro_graph_check.py", tmp_path, 43120)
    assert r["first_state_s"] < 8.0
    assert 100.0 < r["state_rate_hz"] < 310.0, r
    assert r["diag_last"]["state"] == "active", r["diag_last"]
    assert r["tracking_err_max"] < 0.05 and r["effort_max"] > 0, r
    assert r["err_after_bad"] < 0.05, r
    assert int(r["diag_last"]["rejected_commands"]) == 3, r["diag_last"]
    assert r["stale_seen"] and r["err_when_stale"] < 0.05, r["diag_last"]   # hold: still at the last target
    # warnings, not faults: the 40 ms gaps (feedback_warn_s 10 ms < 40 ms < feedback_timeout_s 100 ms),
    # the status warning bit and the 246 deg C glitch; every message after bring-up is WARN
    d = r["diag_last"]
    assert d["_level"] == 1 and 2 not in r["diag_levels"][-3:], (r["diag_levels"], d["_msg"])
    assert "status warning bits 0x04" in d["_msg"] and "bit 2" in d["_msg"], d["_msg"]
    assert "implausible temperature" in d["_msg"] and "246 deg C" in d["_msg"], d["_msg"]
    assert int(d["status_warnings"]) >= 1 and int(d["temperature_glitches"]) >= 1, d
    assert r["late_seen"] and int(d["feedback_late"]) >= 1 and d["fault"] == "", d
    assert r["node_rc"] == 0 and "Traceback" not in r["node_out"], r["node_out"]
    tail = r["emu_tail"]
    names = [e[0] for e in tail]
    i_off = len(names) - 1 - names[::-1].index("system_off")
    assert tail[i_off - 1] == ["torque", True], tail            # zero torque right before System OFF
    assert ["period", [0, 0, 0]] in tail[i_off + 1:], tail       # then period 0


def _core_fault(tmp_path, port, victim):
    r = run_check("core_fault_check.py", tmp_path, port, victim)
    assert r["core_pid"] != r["node_pid"], r      # the shipped default: the core in its own process
    return r


def _stop_sequence_follows(events):
    """Zero torque on every finger, then System OFF, then period 0, and no torque after it."""
    names = [e[1] for e in events]
    assert "system_off" in names, events
    i_off = names.index("system_off")
    assert events[i_off - 1][1:] == ["torque", True], events
    assert ["period", [0, 0, 0]] in [e[1:] for e in events[i_off + 1:]], events
    assert not any(e[1] == "torque" and not e[2] for e in events[i_off:]), events


@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_a_killed_driver_core_is_stopped_from_the_node(tmp_path):
    """SIGKILL of the driver core process while the hand tracks a target: allegro_node sends zero
    torque -> System OFF -> period 0 itself within 0.5 s, /diagnostics turns ERROR naming the lost
    core, no joint state is published after it, and the node still exits 0 on SIGTERM."""
    r = _core_fault(tmp_path, 43121, "core")
    ev = r["after_kill"]
    _stop_sequence_follows(ev)
    assert [e for e in ev if e[1] == "system_off"][0][0] < 0.5, ev
    assert r["states_after_kill"] == 0, r
    errors = [m for level, m in r["diag_after"] if level == 2]
    assert errors and "driver core process" in errors[-1] and "exited" in errors[-1] \
        and "System OFF" in errors[-1], r["diag_after"]
    assert r["node_rc"] == 0, r["node_log_tail"]


@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_a_killed_node_leaves_its_driver_core_to_stop_the_hand_and_exit(tmp_path):
    """SIGKILL of allegro_node: its driver core sees the call pipe close, sends zero torque ->
    System OFF -> period 0 and exits within 2 s; nothing is left running."""
    r = _core_fault(tmp_path, 43122, "node")
    _stop_sequence_follows(r["after_kill"])
    assert not r["core_alive"] and r["core_alive_after_s"] < 2.0, r

"""The Allegro driver logic against the wire-level emulator on a python-can virtual bus
(in-process): lifecycle, the PD, and each safety bound (the test measures the bound).

The watchdog, status-bit and temperature tests run with the shipped defaults (``rig(shipped=True)``:
``AllegroConfig()`` exactly). The others are not about the feedback watchdog and set its dead
bound to the largest allowed value, 0.2 s: in one process with the emulator, at nice 19 beside
load average 10+, the test process is sometimes starved past 100 ms (seen in 2 of 4 runs), and
that dead-bus fault would fail a test about something else."""
import itertools
import sys
import time

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.hw import allegro_can as P
from tactile_iht.hw.allegro_emulator import AllegroEmulator
from tactile_iht.hw.allegro_hand import AllegroConfig, AllegroHand, CommandError, ConfigureError
from tactile_iht.hw.can_transport import PythonCanTransport, ReplayTransport, TransmitError
from tactile_iht.pd import pwm_to_torque

_chan = itertools.count()
TICK = 1 / 300.0


class FlakyTransport(PythonCanTransport):
    fail = False

    def send(self, frame):
        if self.fail:
            raise TransmitError("injected ENOBUFS")
        super().send(frame)


@pytest.fixture
def rig():
    # as allegro_node does: hand the GIL over every 0.5 ms, not 5 ms, so the PD thread is not
    # kept waiting behind the in-process emulator's threads
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    made = []

    def make(emulate=True, shipped=False, **kw):
        ch = f"hand{next(_chan)}"
        emu = AllegroEmulator(PythonCanTransport("virtual", ch)).start() if emulate else None
        cfg = AllegroConfig(can_interface="virtual", can_channel=ch, **({} if shipped else {"feedback_timeout_s": 0.2}), **kw)
        states = []
        box = {}

        def factory():
            box["t"] = FlakyTransport("virtual", ch)
            return box["t"]
        hand = AllegroHand(cfg, factory, on_state=states.append)
        made.append((hand, emu))
        return hand, emu, states, box
    yield make
    for hand, emu in made:
        hand.close()
        if emu:
            emu.stop()
    sys.setswitchinterval(old_interval)


def events(emu, since=0.0):
    return [(t, n, p) for t, n, p in emu.events if t >= since]


def wait(cond, timeout):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return time.monotonic() - t0
        time.sleep(0.001)
    raise AssertionError(f"not within {timeout} s")


def test_configure_sequence_and_no_torque_before_activate(rig):
    hand, emu, states, _ = rig()
    hand.configure()
    assert hand.state == "inactive" and hand.hand_info.hardware_version == 0x0402 and hand.serial == "EMU00001"
    names = [(n, p) for _, n, p in emu.events]
    assert names[:3] == [("system_off", None), ("period", (0, 0, 0)), ("period", (3, 0, 1000))]
    time.sleep(0.3)
    assert emu.torque_frames == 0 and not emu.system_on
    # servo off: the emulated fingers sag under gravity, and the published state follows them
    assert len(states) > 10 and np.allclose(states[-1].position, emu.q(), atol=0.03)


def test_configure_without_hand_fails_and_never_torques():
    rt = ReplayTransport()
    hand = AllegroHand(AllegroConfig(can_interface="virtual", configure_timeout_s=0.2), lambda: rt)
    t0 = time.monotonic()
    with pytest.raises(ConfigureError, match="no hand info and no a full position set|no hand info"):
        hand.configure()
    assert time.monotonic() - t0 < 0.4
    sent = [f for _, f in rt.sent]
    torques = [f for f in sent if P.MSG_TORQUE <= P.split_id(f.can_id)[0] < P.MSG_TORQUE + 4]
    assert all(P.decode_int16x4(f.data).tolist() == [0, 0, 0, 0] for f in torques)
    assert P.system_on() not in sent
    hand.close()


def test_configure_fails_without_hand_info(rig):
    hand, emu, _, _ = rig(configure_timeout_s=0.3)
    emu.inject("no_info")
    with pytest.raises(ConfigureError, match="hand info"):
        hand.configure()
    assert emu.torque_frames == 0 or all(e[2] == [0] * 16 for e in emu.events if e[1] == "torque")


def test_pd_tracks_target_and_effort_is_the_sent_pwm(rig):
    hand, emu, states, _ = rig()
    hand.configure(); hand.activate()
    wait(lambda: emu.system_on, 0.1)
    target = C.HOME_POSE.copy(); target[1] += 0.3; target[13] += 0.2
    for _ in range(30):
        hand.set_command(target); time.sleep(0.05)
    assert hand.state == "active", hand.fault_reason
    err = np.abs(emu.q() - target)
    assert err.max() < 0.05, err
    # the published effort is the torque the hand was sent: the emulator's last received set of
    # torque frames equals the effort of one of the recently published states
    sent = pwm_to_torque(np.array([e[2] for e in emu.events if e[1] == "torque"][-1]))
    assert min(np.abs(st.effort - sent).max() for st in states[-30:]) < 1e-9
    assert np.abs(sent).max() > 0


def test_activation_holds_the_measured_pose(rig):
    hand, emu, states, _ = rig()
    hand.configure()
    q0 = hand.q.copy()
    hand.activate()
    time.sleep(0.5)
    # Held against gravity (kp 3 N*m/rad: a small sag, larger when the machine starves the emulator
    # thread); a limp hand drops its medial/distal joints (at ~0.7 rad) to their limits, > 0.8 rad.
    assert np.abs(emu.q() - q0).max() < 0.2
    np.testing.assert_allclose(states[-1].target, q0)


def test_malformed_commands_rejected_and_limits_clamped(rig):
    hand, emu, states, _ = rig(max_target_rate=100.0)
    hand.configure(); hand.activate()
    with pytest.raises(CommandError, match="non-finite"):
        hand.set_command(np.full(16, np.nan))
    with pytest.raises(CommandError, match="16 positions"):
        hand.set_command(np.zeros(15))
    assert hand.counters["rejected_commands"] == 2
    q = C.HOME_POSE.copy(); q[1] = 5.0; q[12] = -3.0
    hand.set_command(q)
    time.sleep(0.1)
    assert states[-1].target[1] == pytest.approx(C.JOINT_UPPER[1])
    assert states[-1].target[12] == pytest.approx(C.JOINT_LOWER[12])
    assert hand.counters["clamped_commands"] == 1


def test_target_jumps_are_rate_limited(rig):
    hand, emu, states, _ = rig(max_target_rate=2.0)
    hand.configure(); hand.activate()
    time.sleep(0.05)
    q0 = states[-1].target.copy()
    goal = q0.copy(); goal[2] += 1.0
    t0 = time.monotonic(); n0 = len(states)
    hand.set_command(goal)
    time.sleep(0.2)
    moved = np.array([s.target[2] - q0[2] for s in states[n0:]])
    steps = np.diff(np.concatenate([[0.0], moved]))
    assert steps.max() <= 2.0 * TICK + 1e-9                      # per-tick bound
    assert moved[-1] <= 2.0 * (time.monotonic() - t0) + 2.0 * TICK


@pytest.mark.parametrize("action", ["hold", "limp"])
def test_command_staleness(rig, action):
    hand, emu, states, _ = rig(command_timeout_s=0.15, command_timeout_action=action)
    hand.configure(); hand.activate()
    goal = hand.q.copy(); goal[1] += 0.2
    for _ in range(10):
        hand.set_command(goal); time.sleep(0.02)
    t_last = hand._cmd_time
    assert hand.state == "active", hand.fault_reason
    wait(lambda: hand.command_stale or hand.state != "active", 1.0)
    assert hand.state == "active", hand.fault_reason
    t_stale = time.monotonic()
    assert t_stale - t_last <= 0.15 + 2 * TICK + 0.05
    print(f"\n[measured] no command: stale after {1e3 * (t_stale - t_last):.1f} ms ({action})")
    time.sleep(0.05)
    pwm = [e for e in emu.events if e[1] == "torque" and e[0] > t_stale + 2 * TICK]
    if action == "hold":
        np.testing.assert_allclose(states[-1].target, goal)
        assert any(np.any(np.asarray(p) != 0) for _, _, p in pwm)
    else:
        assert pwm and all(p == [0] * 16 for _, _, p in pwm)
        assert emu.system_on                               # limp: servo stays on, zero torque
    hand.set_command(goal)                                 # a fresh command clears it
    time.sleep(0.02)
    assert not hand.command_stale


def _assert_safe_stop(emu, since, bound):
    try:
        wait(lambda: any(n == "system_off" for _, n, _ in events(emu, since)), 1.0)
    except AssertionError:
        pass
    ev = events(emu, since)
    off = [t for t, n, _ in ev if n == "system_off"]
    assert off, "no System OFF"
    zero = [t for t, n, p in ev if n == "torque" and p == [0] * 16 and t <= off[0]]
    assert zero, f"no zero torque before System OFF: {[(round(t - since, 4), n, p) for t, n, p in ev[-6:]]}"
    assert off[0] - since <= bound, off[0] - since
    assert not any(n == "torque" and p != [0] * 16 for t, n, p in ev if t > off[0])
    return off[0] - since


def _torques(emu, t_from, t_to):
    return [np.asarray(p) for t, n, p in emu.events if n == "torque" and t_from <= t <= t_to]


def test_late_feedback_is_degraded_and_held_not_a_fault(rig):
    # Shipped defaults: feedback_warn_s 10 ms, feedback_timeout_s 100 ms. A 33 ms gap (what a
    # loaded machine produced) latched a fault with the old single 10 ms bound.
    hand, emu, states, _ = rig(shipped=True)
    assert hand.cfg == AllegroConfig(can_interface="virtual", can_channel=hand.cfg.can_channel)
    hand.configure(); hand.activate()
    time.sleep(0.2)
    assert hand.state == "active", hand.fault_reason
    goal = hand.q.copy(); goal[1] += 0.5      # a ramp in progress (3 rad/s): the target moves every tick
    hand.set_command(goal)
    time.sleep(0.03)
    wall = time.time() - time.monotonic()
    t0 = time.monotonic()
    emu.inject("stall", 0.033)
    # from 10 ms + a tick (getattr: this test also runs against the previous driver, which had none)
    wait(lambda: getattr(hand, "degraded", False) or hand.state != "active", 0.1)
    t_deg = time.monotonic()
    assert hand.state == "active", hand.fault_reason            # not latched ...
    level, msg = hand.health()
    assert level == "warn" and "feedback late now" in msg, msg  # ... but DEGRADED
    wait(lambda: hand.counters["feedback_late"] >= 1 or hand.state != "active", 0.2)
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    # held while degraded: the target waited and the same torque went out every tick. Every torque
    # frame the emulator got after DEGRADED was seen and before the stall's end is the held one (or
    # the last tick's before it, which is the same torque). No joint state with old positions.
    held = [np.asarray(p) for t, n, p in emu.events if n == "torque" and t_deg <= t < t0 + 0.033]
    lo, hi = t_deg, t0 + 0.032
    assert len(held) >= 2 and np.any(held[0] != 0), held
    assert all(np.array_equal(h, held[0]) for h in held), held
    before = [s for s in states if s.stamp < t0 + wall]
    assert not [s for s in states if lo + wall <= s.stamp <= hi + wall]
    gap = max(b.stamp - a.stamp for a, b in zip(states, states[1:]) if a.stamp >= t0 - 0.01 + wall)
    # recovered: the ramp went on; the late set was counted with its gap and WARN names it
    assert states[-1].target[1] > before[-1].target[1] + 0.1
    level, msg = hand.health()
    assert level == "warn" and "feedback late" in msg and hand.counters["feedback_late"] >= 1, msg
    longest = hand.stats()["feedback_gap_longest_ms"]
    assert 25.0 < longest < 1e3 * hand.cfg.feedback_timeout_s == 100.0
    assert not any(n == "system_off" for _, n, _ in events(emu, t0))
    print(f"\n[measured] 33 ms stall: no fault; longest feedback gap {longest:.1f} ms, {len(held)} held "
          f"torque sets, joint_states gap {1e3 * gap:.1f} ms")


def test_dead_feedback_zero_torque_and_off_within_bound(rig):
    # The safe-state guarantee with the shipped defaults: no full set for feedback_timeout_s
    # (100 ms) -> zero torque, System OFF; DEGRADED (WARN) before, from feedback_warn_s (10 ms).
    hand, emu, _, _ = rig(shipped=True)
    hand.configure(); hand.activate()
    time.sleep(0.2)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject("stall", 0.5)
    wait(lambda: getattr(hand, "degraded", False) or hand.state != "active", 0.1)
    assert hand.state == "active" and hand.health()[0] == "warn", hand.fault_reason
    # bound: feedback_timeout_s + the last position period + one PD tick (+ in-process slack);
    # not before feedback_timeout_s less one position period (the last set came before t0)
    t_off = _assert_safe_stop(emu, t0, 0.1 + 0.003 + TICK + 0.03)
    assert t_off >= 0.1 - 0.003 - 0.001, t_off
    assert hand.state == "fault" and "feedback dead" in hand.fault_reason
    assert hand.health() == ("error", f"fault: {hand.fault_reason}")
    print(f"\n[measured] dead feedback (0.5 s stall): System OFF after {1e3 * t_off:.1f} ms")


def test_missing_finger_is_dead_feedback(rig):
    hand, emu, _, _ = rig(shipped=True)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject("drop_finger", 2)       # for 1 s: the three others keep coming, no full set
    t_off = _assert_safe_stop(emu, t0, 0.1 + 0.003 + TICK + 0.03)
    assert t_off >= 0.1 - 0.003 - 0.001, t_off
    assert "feedback dead" in hand.fault_reason
    print(f"\n[measured] missing finger: System OFF after {1e3 * t_off:.1f} ms")


@pytest.mark.parametrize("kind,arg,cfg,match", [
    ("foreign", 0, {}, "another transmitter"),
    ("error_frames", 20, {}, "error frames"),
    ("status", 0x02, {}, "status fault bits 0x02"),
    ("status", 0x06, {}, "status fault bits 0x02"),        # a warning bit beside a fault bit: still a fault
    ("overtemp", 80.0, {"temperature_period_ms": 20}, "over-temperature"),
])
def test_bus_and_hand_faults(rig, kind, arg, cfg, match):
    hand, emu, _, _ = rig(shipped=kind == "status", **cfg)     # status fault bits: shipped defaults
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject(kind, arg)
    # foreign/error frames: one frame latency; status: one poll; temperature: two reports
    bound = {"foreign": 0.03, "error_frames": 0.04, "status": 1.0 + 0.05, "overtemp": 2 * 0.02 + 0.03}[kind]
    t_off = _assert_safe_stop(emu, t0, bound)
    assert hand.state == "fault" and match in hand.fault_reason
    print(f"\n[measured] {kind} {arg:g}: System OFF after {1e3 * t_off:.1f} ms")


def test_one_hot_joint_faults_within_two_of_its_reports(rig):
    """One joint over temperature_limit_c (finger 1 only; the other fingers' frames stay cool in
    between): confirmed by that finger's next report. The counter used to be shared, so each cool
    finger's frame cleared it and a single hot joint never faulted."""
    hand, emu, _, _ = rig(temperature_period_ms=20)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.joint_temps[5] = 80.0
    t_off = _assert_safe_stop(emu, t0, 2 * 0.02 + 0.03)
    assert "over-temperature: finger 1 joints at 80 deg C" in hand.fault_reason, hand.fault_reason
    print(f"\n[measured] one hot joint: System OFF after {1e3 * t_off:.1f} ms")


def test_two_hot_fingers_in_one_report_are_one_reading_each():
    """The shipped rule is two readings of the same source: two hot fingers in the same report
    are not yet a fault (they used to be: one shared counter); the next report of one of them is."""
    hand = AllegroHand(AllegroConfig(can_interface="virtual"), lambda: ReplayTransport())
    hot = np.full(4, 75.0)
    hand._on_temperatures(0, hot)
    hand._on_temperatures(1, hot)
    assert not hand.fault_reason, hand.fault_reason
    hand._on_temperatures(2, np.full(4, 40.0))     # a cool finger clears only its own count
    hand._on_temperatures(0, hot)
    assert "over-temperature: finger 0 joints at 75 deg C" in hand.fault_reason


def test_implausible_temperature_warns_with_count_and_value(rig):
    # shipped defaults: temperatures every 1 s, plausible up to 150 deg C, hand info every 1 s
    hand, emu, _, _ = rig(shipped=True)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert "temperature" not in hand.health()[1]    # (a late set under load may warn already)
    t0 = time.monotonic()
    emu.inject("overtemp", 246.0)      # the captured glitch; sent at once, then every report
    dt = wait(lambda: hand.counters["temperature_glitches"] >= 16 or hand.state != "active", 0.3)
    assert hand.state == "active", hand.fault_reason
    level, msg = hand.health()
    assert level == "warn" and "implausible temperature" in msg and "246 deg C" in msg, msg
    assert f"{hand.counters['temperature_glitches']} readings" in msg
    assert hand.stats()["temperature_glitch_last_c"] == 246.0
    # the next report and a hand-info poll (board 246 deg C too): counted, still no fault
    wait(lambda: hand.counters["temperature_glitches"] >= 33 or hand.state != "active", 1.0 + 0.5)
    assert hand.state == "active", hand.fault_reason
    assert not any(n == "system_off" for _, n, _ in events(emu, t0))
    print(f"\n[measured] 246 deg C: WARN after {1e3 * dt:.1f} ms (the report sent at once), no fault")


def test_status_warning_bit_warns_names_the_bit_not_a_fault(rig):
    # shipped defaults: status_warn_mask 0x04, status_fault_mask 0x1A, hand info every 1 s
    hand, emu, _, _ = rig(shipped=True)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert "status" not in hand.health()[1] and hand.counters["status_warnings"] == 0
    t0 = time.monotonic()
    emu.inject("status", 0x04)
    dt = wait(lambda: hand.counters["status_warnings"] >= 1 or hand.state != "active", 1.0 + 0.5)  # one poll
    assert hand.state == "active", hand.fault_reason
    level, msg = hand.health()
    assert level == "warn" and "status warning bits 0x04" in msg and "bit 2" in msg, msg
    assert "temperature throttle" in msg and "status 0x05" in msg, msg      # servo on + bit 2
    wait(lambda: hand.counters["status_warnings"] >= 2 or hand.state != "active", 1.0 + 0.5)  # the next poll
    assert hand.state == "active", hand.fault_reason
    assert not any(n == "system_off" for _, n, _ in events(emu, t0))
    print(f"\n[measured] status bit 2: WARN after {1e3 * dt:.0f} ms (next poll), no fault")


def test_transmit_failures_fault(rig):
    hand, emu, _, box = rig()
    hand.configure(); hand.activate()
    box["t"].fail = True
    dt = wait(lambda: hand.state == "fault", 0.1)
    print(f"\n[measured] transmit failures: fault after {1e3 * dt:.1f} ms")
    assert "transmit failures" in hand.fault_reason and hand.counters["send_errors"] >= 3
    box["t"].fail = False


def test_exception_in_pd_thread_ends_safe(rig):
    hand, emu, _, _ = rig()
    hand.configure(); hand.activate()
    time.sleep(0.1)

    def boom(state):
        raise RuntimeError("bug in a state callback")
    t0 = time.monotonic()
    hand._on_state = boom
    t_off = _assert_safe_stop(emu, t0, 0.05)
    print(f"\n[measured] exception in the PD thread: System OFF after {1e3 * t_off:.1f} ms")
    assert "bug in a state callback" in hand.fault_reason


def test_close_sends_zero_torque_then_off_then_period_zero(rig):
    hand, emu, _, _ = rig()
    hand.configure(); hand.activate()
    time.sleep(0.1)
    t0 = time.monotonic()
    hand.close()
    time.sleep(0.05)
    tail = [(n, p) for _, n, p in events(emu, t0)]
    i_off = tail.index(("system_off", None))
    assert tail[i_off - 1] == ("torque", [0] * 16)
    assert ("period", (0, 0, 0)) in tail[i_off + 1:]


def test_deactivate_and_reactivate(rig):
    hand, emu, _, _ = rig()
    hand.configure(); hand.activate()
    t0 = time.monotonic()
    hand.deactivate()
    _assert_safe_stop(emu, t0, 0.05)
    hand.activate()
    wait(lambda: emu.system_on, 0.1)
    assert hand.state == "active"


def test_cleanup_after_fault_allows_reconfigure(rig):
    hand, emu, _, _ = rig()
    hand.configure(); hand.activate()
    emu.inject("foreign")
    wait(lambda: hand.state == "fault", 0.2)
    hand.cleanup()
    hand.configure(); hand.activate()
    assert hand.state == "active" and hand.fault_reason == ""


@pytest.mark.parametrize("kw,name", [
    ({"gains": {"kp": [100.0] * 16}}, "gains.kp"), ({"command_timeout_action": "drop"}, "command_timeout_action"),
    ({"unit_torque_limit": 1.5}, "unit_torque_limit"), ({"feedback_timeout_s": 0.002}, "feedback_timeout_s"),
    ({"feedback_timeout_s": 0.5}, "feedback_timeout_s"), ({"feedback_warn_s": 0.002}, "feedback_warn_s"),
    ({"can_interface": "foo"}, "can_interface"), ({"pwm_limit": [2000.0] * 16}, "pwm_limit"),
    ({"command_timeout_s": float("nan")}, "command_timeout_s")])
def test_bad_config_names_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        AllegroConfig(**kw)

"""The Allegro driver logic against the wire-level emulator on a python-can virtual bus
(in-process): lifecycle, the PD, and each safety bound (the test measures the bound)."""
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

    def make(emulate=True, **kw):
        ch = f"hand{next(_chan)}"
        emu = AllegroEmulator(PythonCanTransport("virtual", ch)).start() if emulate else None
        # In-process the emulator competes for the GIL (and the machine is shared): the feedback
        # bound is relaxed unless a test is about it; the benchmark measures real gaps.
        cfg = AllegroConfig(can_interface="virtual", can_channel=ch, **{"feedback_timeout_s": 0.2, **kw})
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


def test_feedback_stall_zero_torque_and_off_within_bound(rig):
    hand, emu, _, _ = rig(feedback_timeout_s=0.05)
    hand.configure(); hand.activate()
    time.sleep(0.2)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject("stall", 0.3)
    # bound: feedback_timeout_s + the last position period + one PD tick (+ in-process slack)
    _assert_safe_stop(emu, t0, 0.05 + 0.003 + TICK + 0.03)
    assert hand.state == "fault" and "feedback stale" in hand.fault_reason


def test_missing_finger_is_stale_feedback(rig):
    hand, emu, _, _ = rig(feedback_timeout_s=0.05)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject("drop_finger", 2)
    _assert_safe_stop(emu, t0, 0.05 + 0.003 + TICK + 0.03)


@pytest.mark.parametrize("kind,arg,cfg,match", [
    ("foreign", 0, {}, "another transmitter"),
    ("error_frames", 20, {}, "error frames"),
    ("status", 0x02, {"hand_info_period_s": 0.05}, "status fault bits"),
    ("overtemp", 80.0, {"temperature_period_ms": 20}, "over-temperature"),
])
def test_bus_and_hand_faults(rig, kind, arg, cfg, match):
    hand, emu, _, _ = rig(**cfg)
    hand.configure(); hand.activate()
    time.sleep(0.1)
    assert hand.state == "active", hand.fault_reason
    t0 = time.monotonic()
    emu.inject(kind, arg)
    # foreign/error frames: one frame latency; status: one poll; temperature: two reports
    bound = {"foreign": 0.03, "error_frames": 0.04, "status": 0.05 + 0.03, "overtemp": 2 * 0.02 + 0.03}[kind]
    _assert_safe_stop(emu, t0, bound)
    assert hand.state == "fault" and match in hand.fault_reason


def test_implausible_temperature_is_a_glitch_not_a_fault(rig):
    hand, emu, _, _ = rig(temperature_period_ms=20)
    hand.configure(); hand.activate()
    emu.inject("overtemp", 246.0)
    time.sleep(0.2)
    assert hand.state == "active" and hand.counters["temperature_glitches"] > 0


def test_transmit_failures_fault(rig):
    hand, emu, _, box = rig()
    hand.configure(); hand.activate()
    box["t"].fail = True
    wait(lambda: hand.state == "fault", 0.1)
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
    _assert_safe_stop(emu, t0, 0.05)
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
    ({"can_interface": "foo"}, "can_interface"), ({"pwm_limit": [2000.0] * 16}, "pwm_limit"),
    ({"command_timeout_s": float("nan")}, "command_timeout_s")])
def test_bad_config_names_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        AllegroConfig(**kw)

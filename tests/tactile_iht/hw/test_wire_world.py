"""The wire-level world (hw.wire_world): sim_node's World in torque mode behind the Allegro CAN
emulator and the ReSkin pty emulator. In-process: the driver core (AllegroHand) on a python-can
virtual bus and the serial reader (StreamParser on the pty), no ROS."""
import os
import sys
import time

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.hw.allegro_hand import AllegroConfig, AllegroHand, ConfigureError
from tactile_iht.hw.can_transport import PythonCanTransport
from tactile_iht.hw.reskin_serial import StreamParser
from tactile_iht.hw.wire_world import WireWorld, parse_faults
from tactile_iht.sim.sensor_effects import MocapNoise
from tactile_iht.pd import PDGains, pd_torque
from tactile_iht.sim.world import World, WorldConfig


def test_torque_mode_with_the_pd_law_outside_is_the_position_mode_world():
    """One source of truth: the PD evaluated outside the step (as the driver does) on a torque-mode
    World reproduces the position-mode World (PD inside the step), object included."""
    a, b = World(WorldConfig(actuation="position")), World(WorldConfig(actuation="torque"))
    assert np.array_equal(a.data.qpos, b.data.qpos)          # the same grasp
    target = a.grasp.target.copy()
    target[[1, 5, 13]] += 0.2
    a.set_target(target)
    gains = PDGains()
    for _ in range(600):
        ja = a.step().joints
        b.set_torque(pd_torque(target, b.data.qpos[b.idx.qpos_hand], b.data.qvel[b.idx.dof_hand], gains))
        jb = b.step().joints
    assert np.abs(ja.q - jb.q).max() < 1e-5
    assert np.abs(a.data.xpos[a.idx.obj_body] - b.data.xpos[b.idx.obj_body]).max() < 1e-5
    with pytest.raises(RuntimeError, match="actuation='torque'"):
        a.set_torque(np.zeros(16))
    with pytest.raises(RuntimeError, match="actuation='position'"):
        b.set_target(target)


def test_a_world_config_for_an_unknown_object_is_refused():
    with pytest.raises(ValueError, match="banana"):
        WorldConfig(object="banana", actuation="torque")
    with pytest.raises(ValueError, match="actuation"):
        WorldConfig(actuation="velocity")


def test_fault_specs_name_the_bad_item():
    assert parse_faults(["can:stall@5:0.2", "reskin:unplug@8:1"]) == {"can": [(5.0, "stall", 0.2)],
                                                                     "reskin": [(8.0, "unplug", 1.0)]}
    for bad, word in (("usb:stall@1:1", "DEVICE"), ("can:melt@1:1", "melt"), ("reskin:unplug", "unplug")):
        with pytest.raises(ValueError, match=word):
            parse_faults([bad])


def test_mocap_noise_has_its_stated_spread():
    from tactile_iht.sim.world import PoseSample
    rng = np.random.default_rng(0)
    noise = MocapNoise(pos_std_m=1e-4, rot_std_rad=2e-3)
    p0 = PoseSample(0.0, np.array([0.0, 0.1, 0.05]), np.array([1.0, 0.0, 0.0, 0.0]))
    out = [noise.apply(p0, rng) for _ in range(4000)]
    pos = np.array([o.pos for o in out]) - p0.pos
    assert np.allclose(pos.std(axis=0), 1e-4, rtol=0.1) and np.abs(pos.mean(axis=0)).max() < 1e-5
    ang = np.array([2 * np.arccos(min(1.0, abs(o.quat[0]))) for o in out])   # |rotation vector|
    assert abs(np.sqrt(np.mean(ang ** 2)) - 2e-3 * np.sqrt(3)) < 2e-4


@pytest.fixture
def wired(tmp_path):
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    poses = []
    ch = f"wire{os.getpid()}"
    ww = WireWorld(WorldConfig(), PythonCanTransport("virtual", ch), str(tmp_path / "reskin0"),
                   on_pose=lambda p, now: poses.append((now, p)))
    ww.open()
    hand = AllegroHand(AllegroConfig(can_interface="virtual", can_channel=ch, configure_timeout_s=0.3),
                       lambda: PythonCanTransport("virtual", ch))
    yield ww, hand, poses, str(tmp_path / "reskin0")
    hand.close()
    ww.stop()
    sys.setswitchinterval(old)


def read_frames(link: str, seconds: float) -> list:
    fd = os.open(link, os.O_RDONLY | os.O_NONBLOCK)
    parser, out = StreamParser(16, "binary"), []
    t_end = time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            try:
                out += [s for s, _dup in parser.feed(os.read(fd, 4096))]
            except BlockingIOError:
                time.sleep(0.002)
    finally:
        os.close(fd)
    return out


def test_held_world_then_the_driver_holds_the_grasp_over_can(wired):
    ww, hand, poses, link = wired
    # Held: the board writes frames of the world's field (baseline included) at 78 Hz, the hand
    # is powered off (the driver cannot configure), time stands still.
    frames = read_frames(link, 0.5)
    assert 30 <= len(frames) <= 45, len(frames)
    world_field = ww.plant.tactile.field          # tesla, with the chips' baseline
    got = np.array([s.field_t for s in frames[-5:]])
    assert np.abs(got.mean(axis=0) - world_field).max() < 2e-6   # field-model noise is ~0.2 uT
    assert np.abs(world_field).max() > 20e-6   # the baseline is there (reskin_node subtracts it)
    with pytest.raises((ConfigureError, OSError)):
        hand.configure()
    hand.cleanup()
    assert ww.world.time == 0.0 and ww.emu.steps == 0 and not poses
    grasp_q = ww.plant.q()
    # Powered on: the driver configures and activates; physics starts at its first torque frame.
    ww.start()
    hand.configure()
    hand.activate()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        time.sleep(0.05)
    rtf = ww.realtime_factor()
    assert rtf is not None and 0.9 < rtf < 1.05, rtf
    assert hand.state == "active" and not hand.stats().get("fault"), hand.stats()
    assert np.abs(ww.plant.q() - grasp_q).max() < 0.1       # the driver's PD holds the grasp
    obj = ww.world.data.xpos[ww.world.idx.obj_body]
    pts = np.array([p.pos for _, p in poses])
    assert np.linalg.norm(obj - pts[0]) < 0.01               # the object stays in the hand
    # motion capture at 240 Hz of world time (1.6 per physics step on average)
    assert abs(len(poses) / (ww.emu.steps * ww.plant.dt) - C.MOCAP_HZ) < 5
    # the hold was released by the driver's torque, after System ON
    names = [n for _, n, _ in ww.emu.events if n != "torque"]
    assert names.index("system_on") < names.index("hold_released")


def test_the_emulators_own_lateness_is_logged_and_a_wire_stall_is_not():
    """A freeze (the emulator not running: physics and reports) is one late position report with
    the freeze's length; a CAN stall (reports due and dropped on the wire) is none: the first is
    the simulator's lateness, the second a fault of the wire it emulates."""
    from tactile_iht.hw.allegro_emulator import AllegroEmulator
    emu = AllegroEmulator(PythonCanTransport("virtual", f"late{os.getpid()}"))
    emu.period_ms = (3, 0, 0)        # as the driver commands: positions every 3 ms
    emu.start()
    try:
        time.sleep(0.3)
        t_freeze = time.monotonic()
        emu.inject("freeze", 0.08)
        time.sleep(0.4)
        t_stall = time.monotonic()
        emu.inject("stall", 0.08)
        time.sleep(0.4)
    finally:
        emu.stop()
    long = [(t, g) for t, g in emu.late_reports if g >= 0.05]   # (shorter ones: this machine's load)
    assert len(long) == 1, emu.late_reports
    t, gap = long[0]
    assert 0.08 <= gap < 0.12 and t_freeze + 0.08 <= t < t_freeze + 0.12 and t < t_stall, (t - t_freeze, gap)
    # the stall: reports kept their period (each gap below 50 ms) and the freeze's one is the longest
    i = [k for k, g in enumerate(emu.position_send_gaps) if g >= 0.05]
    assert len(i) == 1 and emu.position_send_gaps[i[0]] == pytest.approx(gap)

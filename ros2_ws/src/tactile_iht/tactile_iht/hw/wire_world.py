"""The simulated world at the wire level: one `sim.world.World` (the scene, object, grasp, skin
and field model of sim_node) behind both device emulators, so the robot's drivers run unchanged.

- CAN: `AllegroEmulator` (the V4 protocol, positions and temperatures at the commanded periods)
  steps the world in real time with the PWM torques it receives: the world runs in torque mode
  (`WorldConfig.actuation = "torque"`) and the PD is the driver's, over the wire.
- Serial: `ReskinEmulator` writes the world's magnetic field (field model with the chips'
  baseline, `WorldConfig.field_baseline`) in the firmware's frames into a pty, one frame per
  78 Hz sample of the world (clocked by the physics, not by a timer of its own).
- Motion capture: the object pose on the world's 240 Hz grid with white noise
  (`MocapNoise`), handed to a callback (wire_world_node publishes /object/pose).

Start-up: the world is held (time stands still) and the hand is powered off (nothing answers on
the bus) until `start()`; the skin board writes frames of the held world from construction on,
so reskin_node and binarizer_node are ready. After `start()` the hand answers; physics begins
with the first torque frame after System ON (the driver holding the hand), so the grasp does not
fall open while the driver configures. Plain Python, no ROS.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np

from ..sim.sensor_effects import MocapNoise
from ..sim.world import PoseSample, TactileSample, Tick, World, WorldConfig
from .allegro_emulator import FAULTS as CAN_FAULTS, AllegroEmulator
from .can_transport import CanTransport
from .faults import parse_fault
from .reskin_emulator import FAULTS as RESKIN_FAULTS, ReskinEmulator

DEVICES = ("can", "reskin")
WORLD_STATUS = "wire_world_node: world"
"""wire_world_node's /diagnostics status name."""
KEY_REPORT_PAUSE = "report_pause_ms_max"
"""Its key: the longest pause of the hand's position reports since the last diagnostics, ms
(0 when every report was on time): the world not keeping real time, not an injected fault."""


def parse_faults(specs: list[str]) -> dict[str, list[tuple[float, str, float]]]:
    """['can:stall@5:0.2', 'reskin:unplug@8:1', ...] -> {'can': [(5.0, 'stall', 0.2)], ...}; t in s
    after the world's physics starts. ValueError naming the bad item."""
    out: dict[str, list] = {d: [] for d in DEVICES}
    for s in specs:
        dev, sep, rest = s.partition(":")
        if not sep or dev not in DEVICES:
            raise ValueError(f"fault {s!r}: must look like DEVICE:KIND@T:ARG with DEVICE one of {DEVICES}")
        out[dev].append(parse_fault(rest, CAN_FAULTS if dev == "can" else RESKIN_FAULTS,
                                    "stall@5:0.2" if dev == "can" else "unplug@5:1"))
    return out


class WirePlant:
    """The emulator's plant: one torque-mode World step per call; samples that fall due go to the
    skin board (tactile) and to `on_pose` (motion capture, noise added)."""

    def __init__(self, world: World, reskin: ReskinEmulator | None, on_pose: Callable[[PoseSample, float], None] | None,
                 on_tactile: Callable[[TactileSample, float], None] | None, mocap: MocapNoise, seed: int) -> None:
        self.world, self.reskin, self.on_pose, self.on_tactile = world, reskin, on_pose, on_tactile
        self.dt = world.dt
        self.mocap = mocap
        self.rng = np.random.default_rng([seed, 7])
        self.tactile: TactileSample | None = None   # the newest one (what the board reports)
        self.step_s: list[float] = []                # wall s per step (world + devices + callbacks)

    def q(self) -> np.ndarray:
        return self.world.data.qpos[self.world.idx.qpos_hand].copy()

    def step(self, tau: np.ndarray) -> Tick:
        t0 = time.perf_counter()
        self.world.set_torque(tau)
        tick = self.world.step()
        now = time.monotonic()
        if tick.tactile is not None:
            self.tactile = tick.tactile
            if self.reskin is not None:
                self.reskin.emit(now)
            if self.on_tactile is not None:
                self.on_tactile(tick.tactile, now)
        if tick.pose is not None and self.on_pose is not None:
            self.on_pose(self.mocap.apply(tick.pose, self.rng), now)
        if len(self.step_s) < 200_000:
            self.step_s.append(time.perf_counter() - t0)
        return tick


class WireWorld:
    """World + Allegro CAN emulator + ReSkin pty emulator (see the module docstring).

    transport: the emulator's CAN bus (python-can udp_multicast across processes);
    reskin_link: the symlink reskin_node opens (its `port`)."""

    def __init__(self, cfg: WorldConfig, transport: CanTransport, reskin_link: str, reskin_format: str = "binary",
                 mocap: MocapNoise | None = None, faults: list[str] | None = None,
                 on_pose: Callable[[PoseSample, float], None] | None = None,
                 on_tactile: Callable[[TactileSample, float], None] | None = None) -> None:
        import dataclasses
        self.faults = parse_faults(list(faults or []))
        self.cfg = dataclasses.replace(cfg, tactile_mode="raw", actuation="torque", field_baseline=True)
        self.world = World(self.cfg)
        self.reskin = ReskinEmulator(16, reskin_format, 78.0, source=self._field, link=reskin_link, seed=self.cfg.seed)
        self.plant = WirePlant(self.world, self.reskin, on_pose, on_tactile, mocap or MocapNoise(), self.cfg.seed)
        self.emu = AllegroEmulator(transport, plant=self.plant)
        self.emu.hold.set()
        self.emu.release_hold_on_torque = True
        self.t_physics: float | None = None       # monotonic time of the first physics step
        self._held_stop = threading.Event()
        self._held_thread: threading.Thread | None = None
        self.started = False

    def _field(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.plant.tactile
        if s is None:   # before the first sample (the held world): sense it now
            s = self.plant.tactile = self.world.sense(self.world.time)
        return s.field, s.temperature

    def open(self) -> "WireWorld":
        """Plug the skin board in and write frames of the held world at 78 Hz (its own timer until
        the physics starts and clocks it). The hand stays powered off."""
        self.reskin.start(clocked=False)
        self._held_thread = threading.Thread(target=self._held_frames, name="reskin_held", daemon=True)
        self._held_thread.start()
        return self

    def _held_frames(self) -> None:
        period = 1.0 / self.reskin.rate_hz
        nxt = time.monotonic()
        while not self._held_stop.is_set() and self.emu.hold.is_set():
            self.reskin.emit(time.monotonic())
            nxt += period
            self._held_stop.wait(max(0.0, nxt - time.monotonic()))

    def start(self) -> None:
        """Power the hand on: it answers the driver; physics starts at the first torque frame after
        System ON. Faults are scheduled from that moment."""
        if self.started:
            return
        self.started = True
        self.emu.schedule = list(self.faults["can"])
        self.emu.on_release = self._on_physics_start
        self.emu.start()

    def _on_physics_start(self) -> None:
        now = time.monotonic()
        self.t_physics = now
        self.emu.t0 = now                         # CAN faults count from the physics start
        self.reskin.t0 = now                      # so do the skin's (emit pops them)
        self.reskin._sched = sorted(self.faults["reskin"])

    def realtime_factor(self, now: float | None = None) -> float | None:
        """Sim seconds per wall second since the physics started."""
        if self.t_physics is None:
            return None
        wall = (now or time.monotonic()) - self.t_physics
        return self.emu.steps * self.plant.dt / wall if wall > 0 else None

    def stop(self) -> None:
        self._held_stop.set()
        if self._held_thread is not None:
            self._held_thread.join(timeout=2.0)
        if self.started:
            self.emu.stop()
        else:
            self.emu.bus.shutdown()
        self.reskin.stop()

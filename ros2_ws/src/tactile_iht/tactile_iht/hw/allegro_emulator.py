"""An Allegro Hand V4 emulator at the CAN wire level: answers the V4 protocol (System ON/OFF,
hand info, serial, RTR requests, periodic positions and temperatures at the commanded periods)
and applies the PWM torques it receives to a simulated hand from the shared MuJoCo scene, stepped
in real time. Plain Python, no ROS.

The scene's 16 position actuators are turned into motors (gain 1, no bias, control = torque in
N*m = pwm_to_torque(PWM)), so the driver's PD is the only controller. System OFF = zero torque.
The plant is pluggable: `BareHand` (hand only, the default) or the full world with object, skin
and motion capture (`hw.wire_world.WirePlant`, the same `sim.world.World` as sim_node's).

    python -m tactile_iht.hw.allegro_emulator --interface udp_multicast --channel 239.74.163.2 \
        --port 43114 --fault stall@3:0.05 --log /tmp/emu.json

Faults (``kind@t:arg``): stall (sends nothing for arg s: frozen reporting), unplug (neither sends
nor receives for arg s), drop_finger (finger
int(arg) sends no positions for 1 s), error_frames (arg error frames), foreign (a second host
sends a torque frame), overtemp (joint temperatures arg deg C from then on), status (hand-info
status |= int(arg)), garbage (arg frames with unknown ids), no_info (stop answering hand info).
"""
from __future__ import annotations

import argparse
import gc
import json
import threading
import time

import mujoco
import numpy as np

from .. import constants as C
from ..pd import pwm_to_torque
from ..sim.scene import SceneConfig, SceneIndex, build_model, reset_data
from . import allegro_can as P
from .can_transport import CanTransport, PythonCanTransport
from .faults import parse_fault

LATE_REPORT_S = 0.02
"""A position report this long after the previous one (six periods) is the emulator's own lateness."""
FAULTS = ("stall", "unplug", "drop_finger", "error_frames", "foreign", "overtemp", "status", "garbage", "no_info",
          "freeze")


class BareHand:
    """The emulator's default plant: the hand of `sim.scene.build_model` without object or skin,
    its 16 position actuators turned into motors (gain 1, no bias, control = torque in N*m), so
    the driver's PD is the only controller. hw.wire_world plugs in the full world instead."""

    def __init__(self, scene: SceneConfig | None = None, hand_q: np.ndarray | None = None) -> None:
        self.model = build_model(scene or SceneConfig(object="none", timestep=0.002))
        self.data = mujoco.MjData(self.model)
        self.idx = SceneIndex.of(self.model)
        self.dt = float(self.model.opt.timestep)
        reset_data(self.model, self.data, hand_q)
        a = self.idx.act_hand
        self.model.actuator_gainprm[a, 0] = 1.0
        self.model.actuator_biasprm[a, :3] = 0.0
        self.model.actuator_ctrllimited[a] = 0
        self.model.actuator_forcerange[a] = np.column_stack([-np.full(16, 5.0), np.full(16, 5.0)])
        self.data.ctrl[a] = 0.0

    def q(self) -> np.ndarray:
        """Joint positions (16,) rad, CAN order."""
        return self.data.qpos[self.idx.qpos_hand].copy()

    def step(self, tau: np.ndarray) -> None:
        """One physics step of `dt` with joint torques tau (16,) N*m."""
        self.data.ctrl[self.idx.act_hand] = tau
        mujoco.mj_step(self.model, self.data)


class AllegroEmulator:
    """The V4 protocol on `transport` in front of a plant (anything with dt, q() and step(tau):
    BareHand by default). The plant is stepped in real time by the emulator's sim thread, called
    with the lock held; while `hold` is set it is not stepped (time stands still, the hand still
    answers and reports its frozen positions)."""

    def __init__(self, transport: CanTransport, scene: SceneConfig | None = None, device_id: int = 0,
                 serial: str = "EMU00001", hardware_version: int = 0x0402, firmware_version: int = 0x0406,
                 temperature_c: float = 35.0, hand_q: np.ndarray | None = None, plant=None) -> None:
        self.bus = transport
        self.dev = device_id
        self.plant = plant if plant is not None else BareHand(scene, hand_q)
        self.hold = threading.Event()
        """Set: the plant is not stepped (the wire world's start-up hold)."""
        self.release_hold_on_torque = False
        """True: the first torque frame received while System ON clears `hold` (and calls on_release)."""
        self.on_release = None
        self.steps = 0
        """Physics steps taken (real-time factor = steps * dt / wall time)."""
        self.info = P.HandInfo(hardware_version, firmware_version, 0, int(temperature_c), 0x00)
        self.serial = serial
        self.joint_temps = np.full(16, temperature_c)
        self.system_on = False
        self.pwm = np.zeros(16)
        self.period_ms = (0, 0, 0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stall_until = 0.0
        self._unplug_until = 0.0
        self._freeze_until = 0.0
        self._drop_finger: tuple[int, float] | None = None
        self._no_info = False
        self.t0 = 0.0
        self.schedule: list[tuple[float, str, float]] = []
        # Logs for tests/benchmarks: (time.monotonic(), name, payload)
        self.events: list[tuple[float, str, object]] = []
        self.torque_frames = 0
        self.position_send_gaps: list[float] = []     # s between periodic position reports
        # (time.monotonic() of the report, gap s) for every report later than late_report_s after
        # the one before: the emulator itself did not run on time (an injected CAN stall is not one:
        # its reports are due and dropped on the wire)
        self.late_reports: list[tuple[float, float]] = []
        self.late_report_s = LATE_REPORT_S
        self._last_pos_send = 0.0

    # ---------------------------------------------------------------------------------------
    def start(self) -> "AllegroEmulator":
        self.t0 = time.monotonic()
        for fn, name in ((self._rx_loop, "emu_rx"), (self._sim_loop, "emu_sim")):
            t = threading.Thread(target=fn, name=name, daemon=True)
            self._threads.append(t)
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.bus.shutdown()

    def q(self) -> np.ndarray:
        with self._lock:
            return self.plant.q()

    def inject(self, kind: str, arg: float = 0.0) -> None:
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; known: {FAULTS}")
        now = time.monotonic()
        self.events.append((now, f"fault:{kind}", arg))
        if kind == "stall":
            self._stall_until = now + arg
        elif kind == "unplug":
            self._stall_until = self._unplug_until = now + arg
        elif kind == "drop_finger":
            self._drop_finger = (int(arg), now + 1.0)
        elif kind == "error_frames":
            for _ in range(int(arg)):
                self.bus.send_error_frame()
        elif kind == "foreign":
            self.bus.send(P.torque(0, np.array([100, 0, 0, 0]), self.dev))
        elif kind == "overtemp":
            self.joint_temps[:] = arg
            self.info = P.HandInfo(self.info.hardware_version, self.info.firmware_version, 0, int(arg), self.info.status)
            self._send_temps()
        elif kind == "status":
            i = self.info
            self.info = P.HandInfo(i.hardware_version, i.firmware_version, i.hand_type, i.temperature_c, i.status | int(arg))
        elif kind == "garbage":
            for k in range(int(arg)):
                self.bus.send(P.Frame(0x7F0 + (k % 4), bytes(8)))
        elif kind == "no_info":
            self._no_info = True
        elif kind == "freeze":      # the emulator itself stops running (physics and reports), as
            self._freeze_until = now + arg   # on an overloaded machine: its own lateness, not the wire's

    # ---------------------------------------------------------------------------------------
    def _out(self, frame: P.Frame) -> None:
        if time.monotonic() < self._stall_until:
            return
        try:
            self.bus.send(frame)
        except OSError:
            pass

    def _send_positions(self) -> None:
        now = time.monotonic()
        if self._last_pos_send:
            gap = now - self._last_pos_send
            self.position_send_gaps.append(gap)
            if gap > self.late_report_s:
                self.late_reports.append((now, gap))
        self._last_pos_send = now
        q = self.q()
        drop = self._drop_finger
        for f in range(4):
            if drop and f == drop[0] and time.monotonic() < drop[1]:
                continue
            self._out(P.position(f, q[4 * f:4 * f + 4], self.dev))

    def _send_temps(self) -> None:
        for f in range(4):
            self._out(P.temperature(f, self.joint_temps[4 * f:4 * f + 4], self.dev))

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            rx = self.bus.recv(0.01)
            if rx is None or rx.is_error_frame:
                continue
            fr = rx.frame
            msg, dev = P.split_id(fr.can_id)
            if dev != self.dev or time.monotonic() < self._unplug_until:
                continue
            now = time.monotonic()
            if fr.rtr:
                if msg == P.MSG_HAND_INFO and not self._no_info:
                    i = self.info
                    status = (i.status & ~P.STATUS_SERVO_ON) | (P.STATUS_SERVO_ON if self.system_on else 0)
                    self._out(P.HandInfo(i.hardware_version, i.firmware_version, i.hand_type, i.temperature_c,
                                         status).encode(self.dev))
                elif msg == P.MSG_SERIAL:
                    self._out(P.serial_number(self.serial, self.dev))
                elif P.MSG_POSITION <= msg < P.MSG_POSITION + 4:
                    f = msg - P.MSG_POSITION
                    self._out(P.position(f, self.q()[4 * f:4 * f + 4], self.dev))
                elif P.MSG_TEMPERATURE <= msg < P.MSG_TEMPERATURE + 4:
                    f = msg - P.MSG_TEMPERATURE
                    self._out(P.temperature(f, self.joint_temps[4 * f:4 * f + 4], self.dev))
                continue
            if msg == P.MSG_SYSTEM_ON:
                self.system_on = True
                self.events.append((now, "system_on", None))
            elif msg == P.MSG_SYSTEM_OFF:
                self.system_on = False
                with self._lock:
                    self.pwm[:] = 0
                self.events.append((now, "system_off", None))
            elif msg == P.MSG_PERIOD:
                self.period_ms = P.decode_period(fr.data)
                self.events.append((now, "period", self.period_ms))
            elif P.MSG_TORQUE <= msg < P.MSG_TORQUE + 4:
                f = msg - P.MSG_TORQUE
                pwm = P.decode_int16x4(fr.data)
                with self._lock:
                    self.pwm[4 * f:4 * f + 4] = pwm
                self.torque_frames += 1
                if self.release_hold_on_torque and self.system_on and self.hold.is_set():
                    self.hold.clear()
                    self.events.append((now, "hold_released", None))
                    if self.on_release is not None:
                        self.on_release()
                if f == 3:
                    self.events.append((now, "torque", self.pwm.tolist()))

    def _sim_loop(self) -> None:
        dt = float(self.plant.dt)
        t_sim = time.monotonic()
        next_pos = next_temp = t_sim
        sched = sorted(self.schedule)
        next_freeze = t_sim
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_freeze:
                # The event log grows by ~300 lists/s; moving it out of the collector's view keeps a
                # full collection from pausing the "firmware" for ~20 ms (it did, ~20 s into a run).
                gc.freeze()
                next_freeze = now + 1.0
            while sched and not self.hold.is_set() and now - self.t0 >= sched[0][0]:
                _, kind, arg = sched.pop(0)
                self.inject(kind, arg)
            if now < self._freeze_until:
                time.sleep(self._freeze_until - now)
                continue
            n = 0
            while t_sim <= now and n < 5:      # physics catches up with the wall clock ...
                if not self.hold.is_set():
                    with self._lock:
                        tau = pwm_to_torque(self.pwm) if self.system_on else np.zeros(16)
                        self.plant.step(tau)
                        self.steps += 1
                t_sim += dt
                n += 1
            if now - t_sim > 0.05:              # ... but a starved emulator runs slow rather than
                t_sim = now                     # hogging the CPU (and the GIL) to catch up
            pos_ms, _, temp_ms = self.period_ms
            if pos_ms and now >= next_pos:
                self._send_positions()
                next_pos = max(next_pos + pos_ms * 1e-3, now - pos_ms * 1e-3)
            if temp_ms and now >= next_temp:
                self._send_temps()
                next_temp = now + temp_ms * 1e-3
            wake = min(t_sim, next_pos if pos_ms else t_sim)
            delay = wake - time.monotonic()
            if delay > 0:
                time.sleep(delay)


def main(argv: list[str] | None = None) -> int:
    import faulthandler
    import signal
    faulthandler.register(signal.SIGUSR1, all_threads=True)   # stacks on request (a stuck stop)
    from ..signals import stop_on_sigint
    stop_on_sigint()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--interface", default="udp_multicast", choices=("udp_multicast", "socketcan", "virtual"))
    ap.add_argument("--channel", default="239.74.163.2")
    ap.add_argument("--port", type=int, default=43113, help="udp_multicast port")
    ap.add_argument("--object", default="none", help="scene object (tactile_iht.sim.objects) or none")
    ap.add_argument("--timestep", type=float, default=0.002, help="physics step, s")
    ap.add_argument("--fault", action="append", default=[], metavar="KIND@T:ARG")
    ap.add_argument("--duration", type=float, default=0.0, help="s; 0 = until SIGINT/SIGTERM")
    ap.add_argument("--log", default="", help="write the event log (JSON) here at exit")
    a = ap.parse_args(argv)
    kw = {"port": a.port} if a.interface == "udp_multicast" else {}
    emu = AllegroEmulator(PythonCanTransport(a.interface, a.channel, **kw),
                          SceneConfig(object=a.object, timestep=a.timestep))
    emu.schedule = [parse_fault(s, FAULTS, "stall@3:0.05") for s in a.fault]
    signal.signal(signal.SIGTERM, lambda *_: emu._stop.set())
    emu.start()
    print(f"allegro emulator on {a.interface}:{a.channel}", flush=True)
    try:
        t_end = time.monotonic() + a.duration if a.duration > 0 else float("inf")
        while time.monotonic() < t_end and not emu._stop.is_set():
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if a.log:
            with open(a.log, "w") as f:
                gaps = np.asarray(emu.position_send_gaps[-3000:]) * 1e3
                json.dump({"t0": emu.t0, "events": emu.events, "final_q": emu.q().tolist(),
                           "torque_frames": emu.torque_frames,
                           "position_send_gap_ms": {"p99": float(np.percentile(gaps, 99)) if gaps.size else None,
                                                    "max": float(gaps.max()) if gaps.size else None}}, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

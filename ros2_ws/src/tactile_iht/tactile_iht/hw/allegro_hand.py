"""The Allegro Hand V4 driver logic (no ROS): lifecycle, the 300 Hz PD thread, and every safety
bound, behind a :class:`~tactile_iht.hw.can_transport.CanTransport`.

Lifecycle (ros2_control's meaning): ``configure`` = bus up, System OFF, hand info + serial
requested, periodic positions set, and a hand-info reply plus a full position set (all 4
fingers) received within ``configure_timeout_s``; ``activate`` = zero torque, System ON, torque
allowed, target = the measured pose; ``deactivate`` = zero torque, System OFF. The control thread
runs from configure to cleanup; torques are only sent while active. Every exit path
(:meth:`AllegroHand.close`, a fault, an exception in the thread, interpreter exit) sends
zero torque -> System OFF -> period 0, in that order.

PD: ``tactile_iht.pd.pd_torque`` in N*m (the same law and gains the simulation runs), then
``torque_to_pwm`` with its two clamps (normalised ``unit_torque_limit``, then the per-joint PWM
table). Effort published = the commanded torque after the clamps, N*m (V4 has no torque sensing).

Feedback watchdog, two bounds: a full position set later than ``feedback_warn_s`` (10 ms, 3
periods) is *late*: the hand is DEGRADED (warned, counted), the PD holds the torque it sent when the
set became late (inputs frozen: last positions and velocity, the target not advanced) and resumes
with the next full set; none for ``feedback_timeout_s`` (100 ms) is a *dead* bus: fault.

Faults latch (zero torque + System OFF) until cleanup + configure: dead feedback, over-temperature,
hand status fault bits, a foreign transmitter, bursts of error frames, repeated transmit failures
(bus-off / ENOBUFS). Warnings (:meth:`AllegroHand.health`) do not latch: late feedback, hand status
warning bits, implausible temperature readings, a stale command.
"""
from __future__ import annotations

import atexit
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import constants as C
from ..pd import PDGains, pd_torque, pwm_to_torque, torque_to_pwm
from . import allegro_can as P
from .can_transport import CanTransport, RxFrame, TransmitError


@dataclass
class AllegroConfig:
    """allegro_node parameters (and the driver's). Times in s, angles in rad, torques in N*m."""

    can_interface: str = "socketcan"
    """python-can interface: socketcan (robot), virtual or udp_multicast (tests)."""
    can_channel: str = "can0"
    """Interface channel (can0; a virtual channel name; a multicast group for udp_multicast)."""
    can_bitrate: int = 1000000
    """Bit rate for interfaces that take one (socketcan: set it with `ip link`)."""
    can_udp_port: int = 43113
    """udp_multicast only: UDP port (tests use distinct ports)."""
    device_id: int = 0
    """Allegro device id (2 low bits of every CAN id)."""
    pd_hz: float = C.PD_HZ
    """PD loop rate."""
    gains: PDGains = field(default_factory=PDGains)
    """Joint PD gains (N*m/rad, N*m*s/rad, N*m), CAN order: the simulation's."""
    unit_torque_limit: float = 0.5
    """First clamp: |normalised torque| (1.0 = 1200 PWM on V4); the paper's driver uses 0.5."""
    nm_per_unit_torque: float = C.NM_PER_UNIT_TORQUE
    """N*m that normalised torque 1.0 stands for (an assumption; V4 has no torque sensing)."""
    pwm_limit: list[float] = field(default_factory=lambda: C.PWM_LIMIT.tolist())
    """Second clamp: per-joint |PWM|, CAN order (the vendor table)."""
    position_period_ms: int = 3
    """Periodic position report period requested from the hand."""
    temperature_period_ms: int = 1000
    """Periodic temperature report period (0 = off)."""
    hand_info_period_s: float = 1.0
    """Hand info (status bits, board temperature) is polled this often."""
    configure_timeout_s: float = 1.0
    """Hand info and a full position set must arrive within this at configure."""
    command_timeout_s: float = 0.15
    """No joint command for this long -> command stale (3 missed 20 Hz periods)."""
    command_timeout_action: str = "hold"
    """On a stale command: "hold" the last valid target, or "limp" (zero torque, servo stays on)."""
    feedback_warn_s: float = 0.01
    """A full position set later than this (3 periods) -> DEGRADED: warned, counted, torque held."""
    feedback_timeout_s: float = 0.1
    """No full position set for this long while configured (dead bus) -> fault: zero torque, System
    OFF. At most 0.2 s (UR's cap on its receive timeout)."""
    max_target_rate: float = 3.0
    """Rate limit of the applied target, rad/s (the policy moves at most 0.83 rad/s)."""
    velocity_alpha: float = 0.7
    """EMA weight of the newest finite-difference velocity."""
    temperature_limit_c: float = 70.0
    """Any joint or board temperature above this (confirmed twice) -> fault."""
    temperature_plausible_c: float = 150.0
    """Readings above this are sensor glitches (the captured 246 deg C): counted, ignored."""
    status_fault_mask: int = P.STATUS_FAULT_MASK_DEFAULT
    """Hand-info status bits that are faults (see allegro_can: the bit meanings conflict)."""
    status_warn_mask: int = P.STATUS_WARN_MASK_DEFAULT
    """Hand-info status bits that are warnings."""
    error_frame_limit: int = 10
    """More error frames than this within 1 s -> fault."""
    send_error_limit: int = 3
    """This many consecutive transmit failures -> fault (bus-off, ENOBUFS)."""
    spin_margin_s: float = 0.0003
    """The loop sleeps until this long before its deadline, then spins (period jitter vs CPU)."""
    realtime_priority: int = 0
    """SCHED_FIFO priority (1-99) of the whole node (see apply_realtime); 0 = normal scheduling."""
    cpu: int = -1
    """Pin the node's threads to this CPU; -1 = no pinning."""
    auto_configure: bool = True
    """allegro_node: configure at start (and retry every retry_s) without a lifecycle manager."""
    auto_activate: bool = True
    """allegro_node: activate right after a successful configure."""
    retry_s: float = 2.0
    """allegro_node: seconds between configure attempts while the bus/hand is missing."""
    diagnostics_period_s: float = 1.0
    """allegro_node: /diagnostics period, s; a warning that has ended is still reported for two."""
    gil_switch_interval_s: float = 0.0005
    """allegro_node: Python thread switch interval, so the PD thread gets the GIL back quickly."""
    driver_process: bool = True
    """allegro_node: the driver core (CAN, PD, watchdogs) in a process of its own
    (tactile_iht.hw.allegro_core), so the node's executor never holds the GIL the PD thread needs;
    false = threads of the node's process."""

    def __post_init__(self) -> None:
        from .can_transport import check_interface
        check_interface(self.can_interface)
        if not 0 <= int(self.device_id) <= 3:
            raise ValueError(f"device_id must be 0..3, got {self.device_id}")
        if not 50.0 <= float(self.pd_hz) <= 1000.0:
            raise ValueError(f"pd_hz must be in [50, 1000], got {self.pd_hz}")
        if not isinstance(self.gains, PDGains):
            self.gains = PDGains(**self.gains) if isinstance(self.gains, dict) else self.gains
        kp, kd, tmax = self.gains.arrays()
        if np.any(kp > 50.0) or np.any(kd > 5.0) or np.any(tmax > 5.0):
            raise ValueError(f"gains out of range (gains.kp <= 50 N*m/rad, gains.kd <= 5 N*m*s/rad, "
                             f"gains.tau_max <= 5 N*m): kp={kp.tolist()} kd={kd.tolist()} tau_max={tmax.tolist()}")
        if not 0.0 < float(self.unit_torque_limit) <= 1.0:
            raise ValueError(f"unit_torque_limit must be in (0, 1], got {self.unit_torque_limit}")
        if not float(self.nm_per_unit_torque) > 0:
            raise ValueError(f"nm_per_unit_torque must be > 0, got {self.nm_per_unit_torque}")
        pl = np.asarray(self.pwm_limit, dtype=np.float64)
        if pl.shape != (16,) or np.any(pl <= 0) or np.any(pl > 1200):
            raise ValueError(f"pwm_limit must be 16 values in (0, 1200], got {self.pwm_limit}")
        if not 1 <= int(self.position_period_ms) <= 100:
            raise ValueError(f"position_period_ms must be 1..100, got {self.position_period_ms}")
        if self.command_timeout_action not in ("hold", "limp"):
            raise ValueError(f"command_timeout_action must be 'hold' or 'limp', got {self.command_timeout_action!r}")
        for name in ("hand_info_period_s", "configure_timeout_s", "command_timeout_s", "feedback_warn_s",
                     "feedback_timeout_s",
                     "max_target_rate", "retry_s", "diagnostics_period_s", "gil_switch_interval_s"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")
        if self.feedback_warn_s < 1.5 * self.position_period_ms * 1e-3:
            raise ValueError(f"feedback_warn_s ({self.feedback_warn_s}) must exceed 1.5 x position_period_ms")
        if not self.feedback_warn_s < self.feedback_timeout_s <= 0.2:
            raise ValueError(f"feedback_timeout_s ({self.feedback_timeout_s}) must exceed feedback_warn_s "
                             f"({self.feedback_warn_s}) and be at most 0.2 s")
        if not 0.0 < float(self.velocity_alpha) <= 1.0:
            raise ValueError(f"velocity_alpha must be in (0, 1], got {self.velocity_alpha}")
        if not 0 <= int(self.realtime_priority) <= 99:
            raise ValueError(f"realtime_priority must be 0..99, got {self.realtime_priority}")
        if int(self.cpu) >= (os.cpu_count() or 1) or int(self.cpu) < -1:
            raise ValueError(f"cpu must be -1 or a CPU index below {os.cpu_count()}, got {self.cpu}")
        if not 0 < self.temperature_limit_c < self.temperature_plausible_c:
            raise ValueError("temperature_limit_c must be > 0 and below temperature_plausible_c")


def apply_realtime(priority: int, cpu: int) -> str:
    """CPU pinning and SCHED_FIFO for the calling thread (Linux: pid 0 = this thread); threads it
    creates afterwards inherit both. The node calls it from its main thread before any thread
    starts, so the executor, the CAN receive thread and the PD thread share the policy: raising the
    PD thread alone is not enough in Python, because a normal-priority thread holding the GIL and
    preempted by other load stalls it (priority inversion through the GIL). Returns "" or why not."""
    try:
        if cpu >= 0:
            os.sched_setaffinity(0, {int(cpu)})
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as e:
        return f"realtime_priority={priority}/cpu={cpu} not applied ({e}); running with normal scheduling"
    return ""


def stop_frames(device_id: int, period_off: bool = True) -> list[P.Frame]:
    """The safe stop on the wire: zero torque on every finger, System OFF, then (period_off)
    periodic reports off. Every exit path sends it."""
    dev = int(device_id)
    return P.torque_frames(np.zeros(16), dev) + [P.system_off(dev)] + ([P.period(0, 0, 0, dev)] if period_off else [])


class ConfigureError(RuntimeError):
    pass


class CommandError(ValueError):
    pass


@dataclass
class HandState:
    """One control-tick snapshot: CAN order arrays (16,), rad, rad/s, N*m; stamp = time.time()."""

    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    target: np.ndarray


class AllegroHand:
    UNCONFIGURED, INACTIVE, ACTIVE, FAULT, CLOSED = "unconfigured", "inactive", "active", "fault", "closed"

    def __init__(self, cfg: AllegroConfig, transport_factory: Callable[[], CanTransport],
                 on_state: Callable[[HandState], None] | None = None,
                 log: Callable[[str, str], None] | None = None) -> None:
        self.cfg = cfg
        self._factory = transport_factory
        self._on_state = on_state or (lambda s: None)
        self._log = log or (lambda level, msg: None)
        self.state = self.UNCONFIGURED
        self.fault_reason = ""
        self.fault_after_s = 0.0
        self.configured_at = time.monotonic()
        self.bus: CanTransport | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._dev = int(cfg.device_id)
        self._reset_feedback()
        self.counters: dict[str, int] = {k: 0 for k in (
            "rx", "positions", "full_sets", "error_frames", "send_errors", "foreign_frames", "rejected_commands",
            "clamped_commands", "temperature_glitches", "overruns", "ticks", "torque_frames",
            "feedback_late", "status_warnings")}
        self.periods: deque[float] = deque(maxlen=3000)
        self.feedback_gaps: deque[float] = deque(maxlen=3000)
        self._error_times: deque[float] = deque(maxlen=1000)
        self._send_fail_run = 0
        # Warm-up: numpy's first percentile call takes ~30 ms (lazy initialisation) while holding
        # the GIL; made from the diagnostics timer it starved the receive thread past the 10 ms
        # feedback watchdog about 1 s after every start.
        np.percentile(np.arange(20.0), [50, 99])
        atexit.register(self.close)

    def _reset_feedback(self) -> None:
        self.hand_info: P.HandInfo | None = None
        self.serial = ""
        self.q = np.zeros(16)
        self.qd = np.zeros(16)
        self._fresh = np.zeros(4, dtype=bool)
        self._full_q_prev: np.ndarray | None = None
        self._full_t_prev = 0.0
        self.last_full_set = 0.0
        self.temperatures = np.zeros(16)
        self._temp_over: dict[str, int] = {}   # consecutive hot readings per source (board, each finger)
        self.degraded = False           # the newest full set is older than feedback_warn_s
        self._pwm_held: np.ndarray | None = None   # the last PWM computed from fresh feedback
        self.feedback_gap_longest = (0.0, 0.0, "")   # (gap s, s after configure it ended, state)
        self._late = (0.0, 0.0)         # (gap s, time.monotonic() it ended) of the last late set
        self._glitch = (0.0, 0.0)       # (deg C, time.monotonic()) of the last implausible reading
        self._cmd: np.ndarray | None = None
        self._cmd_time = 0.0
        self._target: np.ndarray | None = None
        self.effort = np.zeros(16)
        self.command_stale = False

    # ---------------------------------------------------------------------------------------
    # Lifecycle.
    def configure(self) -> None:
        """Bus up, hand info and a full position set received; raises ConfigureError/OSError."""
        with self._lock:
            if self.state not in (self.UNCONFIGURED,):
                raise ConfigureError(f"configure from state {self.state}")
            self._reset_feedback()
            self.fault_reason = ""
            self.bus = self._factory()
            self._stop.clear()
            self._spawn(self._rx_loop, "allegro_rx")
        try:
            self._send(P.system_off(self._dev))
            self._send(P.period(0, 0, 0, self._dev))
            self._send(P.request(P.MSG_HAND_INFO, self._dev))
            self._send(P.request(P.MSG_SERIAL, self._dev))
            self._send(P.period(self.cfg.position_period_ms, 0, self.cfg.temperature_period_ms, self._dev))
            deadline = time.monotonic() + self.cfg.configure_timeout_s
            next_req = time.monotonic() + 0.1
            while time.monotonic() < deadline and not (self.hand_info is not None and self.last_full_set > 0):
                time.sleep(0.002)
                if self.hand_info is None and time.monotonic() > next_req:   # a lost reply is re-requested
                    next_req += 0.1
                    self._send(P.request(P.MSG_HAND_INFO, self._dev))
            missing = [n for n, ok in (("hand info", self.hand_info is not None),
                                       ("a full position set", self.last_full_set > 0)) if not ok]
            if missing:
                raise ConfigureError(f"no {' and no '.join(missing)} from the hand within "
                                     f"configure_timeout_s={self.cfg.configure_timeout_s} s on "
                                     f"{self.cfg.can_interface}:{self.cfg.can_channel}")
            if self.fault_reason:
                raise ConfigureError(f"fault during configure: {self.fault_reason}")
        except BaseException:
            self._teardown()
            raise
        with self._lock:
            self.state = self.INACTIVE
            self.configured_at = time.monotonic()
        self._spawn(self._control_loop, "allegro_pd")
        self._log("info", f"configured: hand info {self.hand_info}, serial {self.serial!r}")

    def activate(self) -> None:
        with self._lock:
            if self.state != self.INACTIVE:
                raise ConfigureError(f"activate from state {self.state}")
            self._target = self.q.copy()      # no jump: hold the measured pose
            self._cmd, self._cmd_time = None, 0.0
            self._pwm_held = None
            self._send_zero()
            self._send(P.system_on(self._dev))
            self.state = self.ACTIVE
        self._log("info", "activated: torque allowed")

    def deactivate(self) -> None:
        with self._lock:
            if self.state == self.ACTIVE:
                self.state = self.INACTIVE
            self._safe_stop(period_off=False)

    def cleanup(self) -> None:
        self._teardown()
        with self._lock:
            self.state = self.UNCONFIGURED

    def close(self) -> None:
        """Every exit path: zero torque -> System OFF -> period 0, then the bus is closed. Idempotent."""
        if self.state == self.CLOSED:
            return
        self._teardown()
        self.state = self.CLOSED

    def _teardown(self) -> None:
        with self._lock:
            if self.state == self.ACTIVE:
                self.state = self.INACTIVE
        self._stop.set()
        me = threading.current_thread()
        for t in self._threads:
            if t is not me:
                t.join(timeout=1.0)
        self._threads = []
        if self.bus is not None:
            self._safe_stop(period_off=True)
            self.bus.shutdown()
            self.bus = None

    def _safe_stop(self, period_off: bool) -> None:
        for fr in stop_frames(self._dev, period_off):
            try:
                self.bus.send(fr)
            except (TransmitError, AttributeError):
                self.counters["send_errors"] += 1

    def fault(self, reason: str) -> None:
        """Latch a fault: zero torque and System OFF now."""
        with self._lock:
            if self.state in (self.FAULT, self.CLOSED, self.UNCONFIGURED) and self.fault_reason:
                return
            self.fault_reason = reason
            self.fault_after_s = time.monotonic() - self.configured_at
            if self.state in (self.INACTIVE, self.ACTIVE):
                self.state = self.FAULT
            if self.bus is not None:
                self._safe_stop(period_off=False)
        self._log("error", f"FAULT: {reason} -> zero torque, System OFF")

    # ---------------------------------------------------------------------------------------
    def set_command(self, q_target: np.ndarray) -> None:
        """A new joint target, (16,) rad CAN order. Rejects malformed input with CommandError;
        clamps to the joint limits (counted)."""
        q = np.asarray(q_target, dtype=np.float64)
        if q.shape != (16,):
            self.counters["rejected_commands"] += 1
            raise CommandError(f"joint command must have 16 positions, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            self.counters["rejected_commands"] += 1
            raise CommandError(f"joint command has non-finite values {q.tolist()}")
        clipped = np.clip(q, C.JOINT_LOWER, C.JOINT_UPPER)
        if np.any(clipped != q):
            self.counters["clamped_commands"] += 1
        with self._lock:
            self._cmd, self._cmd_time = clipped, time.monotonic()

    # ---------------------------------------------------------------------------------------
    def _spawn(self, fn, name: str) -> None:
        t = threading.Thread(target=self._guard(fn), name=name, daemon=True)
        self._threads.append(t)
        t.start()

    def _realtime(self) -> None:
        err = apply_realtime(self.cfg.realtime_priority, self.cfg.cpu)
        if err:
            self._log("warn", err)

    def _guard(self, fn):
        def run():
            try:
                self._realtime()
                fn()
            except Exception as e:  # any bug in a thread must still end in the safe state
                self.fault(f"exception in {threading.current_thread().name}: {e!r}")
        return run

    def _send(self, frame: P.Frame) -> bool:
        try:
            self.bus.send(frame)
        except TransmitError as e:
            self.counters["send_errors"] += 1
            self._send_fail_run += 1
            if self._send_fail_run >= self.cfg.send_error_limit:
                self.fault(f"{self._send_fail_run} consecutive transmit failures (bus-off / ENOBUFS?): {e}")
            return False
        self._send_fail_run = 0
        return True

    def _send_zero(self) -> None:
        for fr in P.torque_frames(np.zeros(16), self._dev):
            self._send(fr)

    # ---------------------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        next_info = time.monotonic() + self.cfg.hand_info_period_s
        while not self._stop.is_set():
            try:
                rx = self.bus.recv(0.01)
            except TransmitError as e:
                self.fault(f"CAN receive failed: {e}")
                self._stop.wait(0.05)
                continue
            if rx is not None:
                self._handle(rx)
            now = time.monotonic()
            if now >= next_info and self.state in (self.INACTIVE, self.ACTIVE):
                next_info = now + self.cfg.hand_info_period_s
                self._send(P.request(P.MSG_HAND_INFO, self._dev))

    def _handle(self, rx: RxFrame) -> None:
        self.counters["rx"] += 1
        if rx.is_error_frame:
            self.counters["error_frames"] += 1
            self._error_times.append(rx.timestamp)
            recent = sum(1 for t in self._error_times if rx.timestamp - t <= 1.0)
            if recent > self.cfg.error_frame_limit:
                self.fault(f"{recent} CAN error frames within 1 s (error_frame_limit={self.cfg.error_frame_limit})")
            return
        fr = rx.frame
        msg, dev = P.split_id(fr.can_id)
        if dev != self._dev:
            return
        if P.is_host_command(msg):
            self.counters["foreign_frames"] += 1
            self.fault(f"another transmitter on the bus (host command id 0x{fr.can_id:03X})")
            return
        if fr.rtr:
            return     # a request (someone's or an echo), not data
        try:
            if P.MSG_POSITION <= msg < P.MSG_POSITION + 4:
                self._on_position(msg - P.MSG_POSITION, P.decode_int16x4(fr.data), rx.timestamp)
            elif msg == P.MSG_HAND_INFO:
                self._on_hand_info(P.decode_hand_info(fr.data))
            elif msg == P.MSG_SERIAL:
                self.serial = P.decode_serial(fr.data)
            elif P.MSG_TEMPERATURE <= msg < P.MSG_TEMPERATURE + 4:
                f = msg - P.MSG_TEMPERATURE
                self._on_temperatures(f, P.decode_temperature(fr.data))
        except ValueError as e:
            self._log("warn", f"malformed frame 0x{fr.can_id:03X} {fr.data.hex()}: {e}")

    def _on_position(self, finger: int, ticks: np.ndarray, t: float) -> None:
        with self._lock:
            self.counters["positions"] += 1
            self.q[4 * finger:4 * finger + 4] = P.ticks_to_rad(ticks)
            self._fresh[finger] = True
            if not self._fresh.all():
                return
            self._fresh[:] = False
            self.counters["full_sets"] += 1
            q = self.q.copy()
            if self._full_q_prev is not None:
                # The hand samples on its own fixed period; receipt times jitter and frames can
                # arrive in bursts, so dt is the nominal period times the number of periods that
                # elapsed (a burst would otherwise divide by ~0 and kick the D term).
                period = self.cfg.position_period_ms * 1e-3
                dt = max(1, round((t - self._full_t_prev) / period)) * period
                v = (q - self._full_q_prev) / dt
                a = self.cfg.velocity_alpha
                self.qd = a * v + (1 - a) * self.qd
            if self.last_full_set:
                gap = t - self.last_full_set
                self.feedback_gaps.append(gap)
                if gap > self.feedback_gap_longest[0]:
                    self.feedback_gap_longest = (gap, t - self.configured_at, self.state)
                if gap > self.cfg.feedback_warn_s and self.state in (self.INACTIVE, self.ACTIVE):
                    self.counters["feedback_late"] += 1
                    self._late = (gap, t)
                    self._log("warn", f"feedback late: full position set after {1e3 * gap:.1f} ms "
                                      f"(feedback_warn_s={self.cfg.feedback_warn_s}); torque was held")
            self.degraded = False
            self._full_q_prev, self._full_t_prev = q, t
            self.last_full_set = t

    def _on_hand_info(self, info: P.HandInfo) -> None:
        self.hand_info = info
        bad = info.status & self.cfg.status_fault_mask
        if bad and self.state in (self.INACTIVE, self.ACTIVE, self.UNCONFIGURED):
            self.fault(f"hand status fault bits 0x{bad:02X} (status 0x{info.status:02X}: {P.status_bit_names(bad)})")
        if info.status & self.cfg.status_warn_mask & ~self.cfg.status_fault_mask:
            self.counters["status_warnings"] += 1
        self._check_temperature(np.array([info.temperature_c], float), "board")

    def _on_temperatures(self, finger: int, temps: np.ndarray) -> None:
        self.temperatures[4 * finger:4 * finger + 4] = np.where(
            temps > self.cfg.temperature_plausible_c, self.temperatures[4 * finger:4 * finger + 4], temps)
        self._check_temperature(temps, f"finger {finger} joints")

    def _check_temperature(self, temps: np.ndarray, where: str) -> None:
        glitch = temps > self.cfg.temperature_plausible_c
        if glitch.any():
            self.counters["temperature_glitches"] += int(glitch.sum())
            self._glitch = (float(temps[glitch].max()), time.monotonic())
        hot = (temps > self.cfg.temperature_limit_c) & ~glitch
        # Confirmed by the same source's next reading (one report = the board's hand info and one
        # frame per finger): two hot fingers in one report are one reading each, not two; a cool
        # reading of one finger does not clear another's.
        if hot.any():
            n = self._temp_over[where] = self._temp_over.get(where, 0) + 1
            if n >= 2:
                self.fault(f"over-temperature: {where} at {temps[hot].max():.0f} deg C "
                           f"(temperature_limit_c={self.cfg.temperature_limit_c})")
        elif not glitch.any():
            self._temp_over[where] = 0

    # ---------------------------------------------------------------------------------------
    def _control_loop(self) -> None:
        cfg = self.cfg
        dt = 1.0 / cfg.pd_hz
        nxt = time.monotonic()
        last = None
        while not self._stop.is_set():
            nxt += dt
            rem = nxt - time.monotonic()
            if rem > cfg.spin_margin_s:
                time.sleep(rem - cfg.spin_margin_s)
            while time.monotonic() < nxt:
                pass
            now = time.monotonic()
            if now - nxt > dt:          # missed a whole period: count it and resynchronise
                self.counters["overruns"] += 1
                nxt = now
            if last is not None:
                self.periods.append(now - last)
            last = now
            self._tick(now, dt)

    def _tick(self, now: float, dt: float) -> None:
        cfg = self.cfg
        self.counters["ticks"] += 1
        with self._lock:
            state = self.state
            age = now - self.last_full_set
            if state in (self.INACTIVE, self.ACTIVE) and age > cfg.feedback_timeout_s:
                self.fault(f"feedback dead: no full position set for {1e3 * age:.1f} ms "
                           f"(feedback_timeout_s={cfg.feedback_timeout_s})")
                state = self.state
            self.degraded = state in (self.INACTIVE, self.ACTIVE) and age > cfg.feedback_warn_s
            q, qd = self.q.copy(), self.qd.copy()
            pwm = np.zeros(16)
            if state == self.ACTIVE:
                cmd = self._cmd
                self.command_stale = cmd is not None and now - self._cmd_time > cfg.command_timeout_s
                goal = self._target if cmd is None else cmd
                if not self.degraded:      # late feedback: the target waits where it was
                    step = cfg.max_target_rate * dt
                    self._target = self._target + np.clip(goal - self._target, -step, step)
                if self.command_stale and cfg.command_timeout_action == "limp":
                    self._pwm_held = pwm
                elif self.degraded and self._pwm_held is not None:
                    # late feedback: no new information, no new action. The torque computed from
                    # the last full set is held (the hand would apply it anyway), never extrapolated.
                    pwm = self._pwm_held.copy()
                else:
                    tau = pd_torque(self._target, q, qd, cfg.gains)
                    scale = self.hand_info.pwm_per_unit_torque
                    pwm = torque_to_pwm(tau, cfg.unit_torque_limit, cfg.nm_per_unit_torque, scale,
                                        np.asarray(cfg.pwm_limit)).astype(np.float64)
                    self._pwm_held = pwm
                for fr in P.torque_frames(pwm, self._dev):
                    self._send(fr)
                self.counters["torque_frames"] += 4
                self.effort = pwm_to_torque(pwm, cfg.nm_per_unit_torque, self.hand_info.pwm_per_unit_torque)
            else:
                self.effort = np.zeros(16)
            target = self._target.copy() if self._target is not None else q.copy()
            effort = self.effort.copy()
        # Published only with fresh positions: a late or dead set is a gap in /allegro/joint_states
        # (and WARN/ERROR in diagnostics), never old positions under a new stamp.
        if state in (self.INACTIVE, self.ACTIVE, self.FAULT) and age <= cfg.feedback_warn_s:
            self._on_state(HandState(time.time(), q, qd, effort, target))

    # ---------------------------------------------------------------------------------------
    def health(self) -> tuple[str, str]:
        """("ok" | "warn" | "error", message) for diagnostics. Faults and a missing configuration are
        errors; late feedback, hand status warning bits, implausible temperatures and a stale command
        are warnings, reported while they last and for two diagnostics periods after (a 33 ms late
        set must reach a 1 Hz diagnostics message). Each warning names its count and value."""
        if self.state == self.FAULT:
            return "error", f"fault: {self.fault_reason}"
        if self.state in (self.UNCONFIGURED, self.CLOSED):
            return "error", self.state
        now, hold = time.monotonic(), 2.0 * self.cfg.diagnostics_period_s
        warn = []
        if self.degraded:
            warn.append(f"feedback late now: no full position set for {1e3 * (now - self.last_full_set):.0f} ms "
                        f"(> feedback_warn_s {1e3 * self.cfg.feedback_warn_s:.0f} ms; fault at "
                        f"{1e3 * self.cfg.feedback_timeout_s:.0f} ms), torque held")
        elif self.counters["feedback_late"] and now - self._late[1] <= hold:
            warn.append(f"feedback late: {self.counters['feedback_late']} late full position sets, the last "
                        f"after {1e3 * self._late[0]:.1f} ms (feedback_warn_s {1e3 * self.cfg.feedback_warn_s:.0f} ms)")
        h = self.hand_info
        wbits = (h.status & self.cfg.status_warn_mask & ~self.cfg.status_fault_mask) if h is not None else 0
        if wbits:
            warn.append(f"hand status warning bits 0x{wbits:02X} ({P.status_bit_names(wbits)}; status "
                        f"0x{h.status:02X}), {self.counters['status_warnings']} replies")
        if self.counters["temperature_glitches"] and now - self._glitch[1] <= hold:
            warn.append(f"implausible temperature: {self.counters['temperature_glitches']} readings above "
                        f"temperature_plausible_c {self.cfg.temperature_plausible_c:g} deg C, the last "
                        f"{self._glitch[0]:.0f} deg C (ignored)")
        if self.command_stale:
            warn.append(f"command stale ({self.cfg.command_timeout_action})")
        return ("warn", "; ".join(warn)) if warn else ("ok", self.state)

    def stats(self) -> dict:
        """Diagnostics: loop rate and period error p50/p99/max (ms) over the last ~10 s, counters,
        temperatures, hand info."""
        per = np.asarray(self.periods)
        dt = 1.0 / self.cfg.pd_hz
        out = {"state": self.state, "fault": self.fault_reason, "fault_after_configure_s": self.fault_after_s,
               "command_stale": self.command_stale, "degraded": self.degraded,
               **self.counters,
               "feedback_late_last_ms": 1e3 * self._late[0], "feedback_gap_longest_ms": 1e3 * self.feedback_gap_longest[0],
               "feedback_gap_longest_at_s": self.feedback_gap_longest[1], "feedback_gap_longest_in": self.feedback_gap_longest[2],
               "temperature_glitch_last_c": self._glitch[0]}
        if per.size > 10:
            err = np.abs(per - dt) * 1e3
            out.update(rate_hz=1.0 / per.mean(), period_err_p50_ms=float(np.percentile(err, 50)),
                       period_err_p99_ms=float(np.percentile(err, 99)), period_err_max_ms=float(err.max()))
        gaps = np.asarray(self.feedback_gaps)
        if gaps.size > 10:
            out.update(feedback_gap_p99_ms=float(1e3 * np.percentile(gaps, 99)), feedback_gap_max_ms=float(1e3 * gaps.max()))
        if self.hand_info is not None:
            h = self.hand_info
            out.update(hw_version=f"0x{h.hardware_version:04X}", fw_version=f"0x{h.firmware_version:04X}",
                       board_temperature_c=h.temperature_c, status=f"0x{h.status:02X}", serial=self.serial)
        out["max_joint_temperature_c"] = float(self.temperatures.max())
        out["feedback_age_ms"] = 1e3 * (time.monotonic() - self.last_full_set) if self.last_full_set else float("inf")
        return out

"""The ReSkin board driver logic (no ROS): port handling, framing, validation, baseline,
staleness and reconnection, in one reader thread. The node only turns samples into messages.

Transport behind a small protocol (:class:`ByteSource`): the real board and the pty emulator both
go through :class:`SerialSource` (pyserial, exclusive open); :class:`ReplaySource` replays
recorded bytes. Behaviour:

- no valid frame for ``stale_timeout_s`` -> ``stale`` is set (nothing is republished), the port is
  closed and reopened with exponential back-off (``reconnect_min_s`` .. ``reconnect_max_s``);
  a read error (unplug) does the same at once. The back-off starts again at ``reconnect_min_s``
  after a connection that delivered valid frames, and while the port's path is missing (unplugged)
  it is polled every ``reconnect_min_s``, so a replug is picked up at once.
- any open failure (missing port, a value pyserial refuses, anything else) is reported in the
  status (``last_error``, ``open_failures``) and retried; the reader thread never dies of it.
- baseline: the mean of the first ``baseline_samples`` (K) valid samples is subtracted from every
  later sample; no sample is delivered before the first baseline exists. :meth:`ReskinDevice.rezero`
  (the node's ~/rezero) takes a new one from the next K samples. After a reconnect samples are
  delivered at once against the previous baseline, and the first K of them decide: if the skin is
  at rest (every chip and axis: their mean within ``rest_tolerance_ut`` of the previous baseline
  and their std within ``rest_std_ut``) the baseline is re-taken from them, else (a contact, or an
  offset that changed) the previous one is kept. ``ReskinStatus.baseline`` says which happened.
- a plausible frame hotter than ``temp_max_c`` is over-temperature: reported (``over_temperature``,
  diagnostics ERROR), counted, not delivered, and not a stale port (nothing is reopened).
- duplicates (a frame equal to the previous one: the firmware re-read its registers) are
  counted and, by default, not delivered.
- no valid frame at all but a stream that parses with another chip count -> ``config_error``
  names ``num_chips`` and the detected count.
"""
from __future__ import annotations

import threading
import time
from collections import deque
import os
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from .reskin_serial import FORMATS, FrameLimits, Sample, StreamParser, check_num_chips, detect_num_chips

# pyserial's SerialBase.BAUDRATES: the rates every platform backend accepts.
BAUDRATES = (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600, 19200, 38400, 57600,
             115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1152000, 1500000, 2000000, 2500000,
             3000000, 3500000, 4000000)


@dataclass
class ReskinConfig:
    """reskin_node parameters (and the device driver's)."""

    port: str = "/dev/ttyACM0"
    """Serial device path; a udev /dev/serial/by-id/... name works (reopened by path)."""
    baudrate: int = 115200
    """Nominal baud, one of pyserial's standard rates 50 .. 4000000 (native USB CDC ignores it)."""
    format: str = "binary"
    """Firmware stream: "binary" (burst float32 frames) or "text"."""
    num_chips: int = 16
    """Magnetometers per frame: 16 on the palm, 5 on the stock 5X board."""
    read_timeout_s: float = 0.005
    """Blocking read timeout of one serial read, s."""
    stale_timeout_s: float = 0.1
    """No valid frame for this long -> stale, close and reopen the port, s."""
    reconnect_min_s: float = 0.05
    """First reopen back-off, s (doubles per failed attempt)."""
    reconnect_max_s: float = 2.0
    """Largest reopen back-off, s."""
    baseline_samples: int = 20
    """K: valid samples averaged into the baseline at start and on re-zero, and compared with it after a reconnect."""
    rest_tolerance_ut: float = 0.5
    """At rest after a reconnect: the first K samples' mean is within this of the previous baseline on every axis, uT."""
    rest_std_ut: float = 1.0
    """At rest after a reconnect: the first K samples' std is within this on every axis, uT."""
    drop_duplicates: bool = True
    """Do not deliver a frame identical to the previous one."""
    xy_range_ut: float = 6600.0
    """Frame validation: largest |Bx|, |By|, uT."""
    z_range_ut: float = 10700.0
    """Frame validation: largest |Bz|, uT."""
    temp_min_c: float = -20.0
    """Frame validation: lowest plausible temperature, deg C."""
    temp_max_c: float = 85.0
    """Over-temperature limit, deg C: hotter frames are reported and not delivered."""
    temp_plausible_c: float = 150.0
    """Frame validation: highest plausible temperature, deg C (above: garbage frame)."""
    diagnostics_period_s: float = 1.0
    """Diagnostics publication period, s."""
    realtime_priority: int = 0
    """reskin_node: SCHED_FIFO priority (1-99) of every thread of the node (DDS's included); 0 = normal scheduling."""
    nice: int = 0
    """Added to the niceness of every thread of reskin_node, DDS's included, when realtime_priority is 0.
    Negative values need CAP_SYS_NICE (else one warning); docs/sim_graph.md "Stale inputs"."""

    def __post_init__(self) -> None:
        if not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be in [-20, 19], got {self.nice}")
        if not self.port:
            raise ValueError("port must be a device path, got an empty string")
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {self.format!r}")
        if isinstance(self.baudrate, bool) or self.baudrate not in BAUDRATES:
            raise ValueError(f"baudrate must be one of pyserial's standard rates "
                             f"{', '.join(map(str, BAUDRATES))} (native USB CDC ignores it), got {self.baudrate!r}")
        check_num_chips(self.num_chips)
        for name in ("read_timeout_s", "stale_timeout_s", "reconnect_min_s", "reconnect_max_s", "diagnostics_period_s",
                     "rest_tolerance_ut", "rest_std_ut"):
            v = float(getattr(self, name))
            if not (v > 0 and np.isfinite(v)):
                unit = "uT" if name.endswith("_ut") else "s"
                raise ValueError(f"{name} must be a finite number > 0 {unit}, got {getattr(self, name)!r}")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must be >= reconnect_min_s ({self.reconnect_min_s})")
        if self.read_timeout_s >= self.stale_timeout_s:
            raise ValueError(f"read_timeout_s ({self.read_timeout_s}) must be below stale_timeout_s ({self.stale_timeout_s})")
        if int(self.baseline_samples) < 1:
            raise ValueError(f"baseline_samples must be >= 1, got {self.baseline_samples}")
        if not self.temp_min_c < self.temp_max_c <= self.temp_plausible_c:
            raise ValueError(f"need temp_min_c < temp_max_c <= temp_plausible_c, got {self.temp_min_c}, "
                             f"{self.temp_max_c}, {self.temp_plausible_c} deg C")
        self.limits = FrameLimits(self.xy_range_ut, self.z_range_ut, self.temp_min_c, self.temp_plausible_c)


class ByteSource(Protocol):
    """What the driver needs from a port."""

    def open(self) -> None: ...
    def read(self, timeout_s: float) -> bytes: ...   # b"" on timeout; raises OSError on loss
    def close(self) -> None: ...


class SerialSource:
    """pyserial port opened exclusively (a second reader gets a clear error, not shared bytes)."""

    def __init__(self, port: str, baudrate: int = 115200) -> None:
        self.port, self.baudrate = port, baudrate
        self._ser = None

    def open(self) -> None:
        import serial
        try:
            self._ser = serial.Serial(self.port, self.baudrate, timeout=0, exclusive=True)
        except serial.SerialException as e:
            raise OSError(f"cannot open serial port {self.port!r} (parameter port): {e}") from None
        except (ValueError, TypeError) as e:   # a setting pyserial refuses (e.g. baudrate -1)
            raise OSError(f"cannot open serial port {self.port!r} with baudrate={self.baudrate!r}: {e}") from None
        try:
            self._ser.reset_input_buffer()   # start from fresh bytes, not a stale buffer
        except (serial.SerialException, OSError) as e:
            self.close()
            raise OSError(f"serial port {self.port!r} lost while opening: {e}") from None

    def read(self, timeout_s: float) -> bytes:
        import serial
        ser = self._ser
        if ser is None:
            raise OSError("port not open")
        try:
            ser.timeout = timeout_s
            first = ser.read(1)
            if not first:
                return b""
            n = ser.in_waiting
            return first + (ser.read(n) if n else b"")
        except (serial.SerialException, OSError, TypeError) as e:
            raise OSError(f"serial port {self.port!r} lost: {e}") from None

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # closing a vanished device may fail; it is gone either way
                pass
            self._ser = None


class ReplaySource:
    """Recorded bytes played back in chunks at a fixed byte rate (tests, offline analysis)."""

    def __init__(self, data: bytes, chunk: int = 64, bytes_per_s: float = 1e9) -> None:
        self.data, self.chunk, self.rate = data, chunk, bytes_per_s
        self._pos = 0
        self._t0 = 0.0

    def open(self) -> None:
        self._t0 = time.monotonic()

    def read(self, timeout_s: float) -> bytes:
        allowed = int((time.monotonic() - self._t0) * self.rate)
        if self._pos >= len(self.data) or allowed <= self._pos:
            time.sleep(timeout_s)
            return b""
        end = min(self._pos + self.chunk, allowed, len(self.data))
        out = self.data[self._pos:end]
        self._pos = end
        return out

    def close(self) -> None:
        pass


@dataclass
class ReskinReading:
    """One delivered sample. field_t: (N, 3) tesla, baseline removed, magnetometer axes;
    temperature_c: (N,); stamp: time.time() when its last byte was read; seq: delivery count."""

    stamp: float
    field_t: np.ndarray
    temperature_c: np.ndarray
    seq: int


@dataclass
class ReskinStatus:
    connected: bool = False
    stale: bool = True
    delivered: int = 0
    duplicates: int = 0
    bad_frames: int = 0
    garbage_bytes: int = 0
    reconnects: int = 0
    stale_events: int = 0
    open_failures: int = 0
    """Opens that failed (missing port, a refused setting, ...); each is retried."""
    rate_hz: float = 0.0
    last_sample_age_s: float = float("inf")
    baseline_ready: bool = False
    baseline: str = ""
    """How the baseline in use was taken (start, ~/rezero, re-zeroed at rest or kept at a reconnect)."""
    rezeroed_at_reconnect: int = 0
    """Reconnects after which the skin was at rest and the baseline was re-taken."""
    baseline_kept: int = 0
    """Reconnects after which the skin was not at rest and the previous baseline was kept."""
    over_temperature: bool = False
    """The last plausible frame had a chip above temp_max_c."""
    overtemp_frames: int = 0
    overtemp_message: str = ""
    temperature_c: list = field(default_factory=list)
    last_error: str = ""
    config_error: str = ""
    reader_alive: bool = False


def status_summary(s: ReskinStatus) -> tuple[str, str]:
    """(level "OK" / "WARN" / "ERROR", one-line message) for diagnostics, most severe first."""
    if s.config_error:
        return "ERROR", s.config_error
    if not s.reader_alive:
        return "ERROR", f"reader thread not running: {s.last_error or 'stopped'}"
    if not s.connected:
        return "ERROR", f"not connected: {s.last_error}"
    if s.over_temperature:
        return "ERROR", s.overtemp_message
    if s.stale:
        return "WARN", "stale: no valid frame"
    if not s.baseline_ready:
        return "WARN", "taking baseline"
    return "OK", f"streaming at {s.rate_hz:.1f} Hz; baseline: {s.baseline}"


class ReskinDevice:
    """Reader thread around a ByteSource. ``on_reading`` is called from that thread."""

    def __init__(self, cfg: ReskinConfig, on_reading: Callable[[ReskinReading], None],
                 source_factory: Callable[[], ByteSource] | None = None,
                 log: Callable[[str, str], None] | None = None) -> None:
        self.cfg = cfg
        self._on_reading = on_reading
        self._factory = source_factory or (lambda: SerialSource(cfg.port, cfg.baudrate))
        self._log = log or (lambda level, msg: None)
        self.parser = StreamParser(cfg.num_chips, cfg.format, cfg.limits)
        self._lock = threading.Lock()
        self._status = ReskinStatus()
        self._baseline_acc: list[np.ndarray] = []      # samples for a new baseline (delivery paused)
        self._baseline_why = "start"
        self._baseline: np.ndarray | None = None       # (N, 3) tesla
        self._check: list[np.ndarray] | None = None    # first K samples after a reconnect (delivered)
        self._times: deque[float] = deque(maxlen=200)
        self._last_valid = 0.0
        self._probe = bytearray()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="reskin_reader", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def rezero(self, why: str = "~/rezero") -> None:
        """Take a new baseline from the next K valid samples (delivery pauses meanwhile)."""
        with self._lock:
            self._baseline = None
            self._baseline_acc = []
            self._baseline_why = why
            self._check = None
            self._status.baseline_ready = False

    def status(self) -> ReskinStatus:
        with self._lock:
            s = ReskinStatus(**self._status.__dict__)
            now = time.monotonic()
            s.last_sample_age_s = now - self._last_valid if self._last_valid else float("inf")
            ts = [t for t in self._times if now - t < 2.0]
            s.rate_hz = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 and ts[-1] > ts[0] else 0.0
            st = self.parser.stats
            s.duplicates, s.bad_frames, s.garbage_bytes = st.duplicates, st.bad_frames, st.garbage_bytes
            s.temperature_c = list(s.temperature_c)
            s.reader_alive = self._thread is not None and self._thread.is_alive()
            return s

    # ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._serve()
            except Exception as e:   # a bug outside the guarded calls: report it and start over
                msg = f"reader error {type(e).__name__}: {e}"
                self._set(connected=False, stale=True, last_error=msg)
                self._log("error", f"{self.cfg.port}: {msg}; restarting the reader loop")
                self._stop.wait(self.cfg.reconnect_min_s)
        self._set(connected=False, stale=True)

    def _serve(self) -> None:
        cfg = self.cfg
        backoff = cfg.reconnect_min_s
        while not self._stop.is_set():
            try:
                src = self._factory()
                src.open()
            except Exception as e:   # any open failure is reported and retried, never fatal to the reader
                msg = str(e) if isinstance(e, OSError) else f"cannot open {cfg.port!r}: {type(e).__name__}: {e}"
                with self._lock:
                    self._status.connected, self._status.stale, self._status.last_error = False, True, msg
                    self._status.open_failures += 1
                self._log("warn", f"{msg}; retrying in {backoff:.2f} s")
                self._wait_retry(backoff)
                backoff = min(2 * backoff, cfg.reconnect_max_s)
                continue
            self._log("info", f"opened {cfg.port}")
            self._on_open()
            try:
                reason, got_valid = self._read_until_lost(src)
            except Exception as e:   # a bug or an unexpected error below: report it, reopen
                reason, got_valid = f"reader error {type(e).__name__}: {e}", False
                self._log("error", f"{cfg.port}: {reason}")
            try:
                src.close()
            except Exception:
                pass
            if self._stop.is_set():
                break
            with self._lock:
                self._status.connected = False
                self._status.stale = True
                self._status.reconnects += 1
                self._status.last_error = reason
                if reason.startswith("no valid frame"):
                    self._status.stale_events += 1
            self._log("warn", f"{cfg.port}: {reason}; closing and reopening")
            if got_valid:    # a good connection: the next trouble starts from the shortest back-off
                backoff = cfg.reconnect_min_s
            self._wait_retry(backoff)
            backoff = min(2 * backoff, cfg.reconnect_max_s)

    def _wait_retry(self, backoff: float) -> None:
        """Wait `backoff` s before the next open, but retry at once when the port's path was
        missing (unplugged) and appears (replugged); checked every reconnect_min_s."""
        end = time.monotonic() + backoff
        missing = not os.path.exists(self.cfg.port)
        while not self._stop.is_set():
            rem = end - time.monotonic()
            if rem <= 0 or (missing and os.path.exists(self.cfg.port)):
                return
            self._stop.wait(min(rem, self.cfg.reconnect_min_s))

    def _on_open(self) -> None:
        with self._lock:
            self._status.connected, self._status.last_error = True, ""
            self.parser.reset()
            self._probe.clear()
            if self._baseline is not None:
                self._check = []          # decide from the first K samples: re-zero at rest, else keep
            else:
                self._baseline_acc = []   # no baseline yet (start, or ~/rezero pending): take it

    def _read_until_lost(self, src: ByteSource) -> tuple[str, bool]:
        """Read until the port is lost, stale or stopped: (reason, whether any valid frame came)."""
        cfg = self.cfg
        opened = time.monotonic()
        last_valid = opened
        got_valid = False
        while not self._stop.is_set():
            try:
                data = src.read(cfg.read_timeout_s)
            except OSError as e:
                return f"read error ({e})", got_valid
            now = time.monotonic()
            if data:
                stamp = time.time()
                items = self.parser.feed(data)
                if items:
                    last_valid = now
                    got_valid = True
                    self._probe.clear()
                    for sample, dup in items:
                        self._accept(sample, dup, stamp, now)
                else:
                    self._check_chip_count(data)
            if now - last_valid > cfg.stale_timeout_s:
                return (f"no valid frame for {now - last_valid:.3f} s (stale_timeout_s={cfg.stale_timeout_s})",
                        got_valid)
        return "stopped", got_valid

    def _check_chip_count(self, data: bytes) -> None:
        # Only a stream with no valid frame at all gets probed for a different chip count.
        if self._status.delivered or self.parser.stats.frames or self._status.config_error:
            return
        self._probe += data
        if len(self._probe) >= 4096:
            n = detect_num_chips(bytes(self._probe), self.cfg.format, self.cfg.limits)
            if n is not None and n != self.cfg.num_chips:
                msg = (f"parameter num_chips={self.cfg.num_chips} does not match the stream on {self.cfg.port}: "
                       f"its frames carry {n} chips ({self.cfg.format} format)")
                self._set(config_error=msg)
                self._log("error", msg)
            self._probe.clear()

    def _accept(self, sample: Sample, dup: bool, stamp: float, now: float) -> None:
        cfg = self.cfg
        log = None
        with self._lock:
            st = self._status
            self._last_valid = now
            st.stale = False
            st.temperature_c = sample.temperature_c.tolist()
            hot = sample.temperature_c > cfg.temp_max_c
            if hot.any():
                k = int(np.argmax(sample.temperature_c))
                st.overtemp_frames += 1
                st.overtemp_message = (f"over-temperature: {int(hot.sum())} chip(s) above temp_max_c={cfg.temp_max_c} deg C, "
                                       f"hottest chip {k} at {sample.temperature_c[k]:.1f} deg C; frames not delivered")
                if not st.over_temperature:
                    log = ("error", st.overtemp_message)
                st.over_temperature = True
            else:
                if st.over_temperature:
                    log = ("info", f"temperature back below temp_max_c={cfg.temp_max_c} deg C")
                st.over_temperature = False
            if hot.any() or (dup and cfg.drop_duplicates):
                reading = None
            elif self._baseline is None:
                reading = None
                self._baseline_acc.append(sample.field_t)
                if len(self._baseline_acc) >= cfg.baseline_samples:
                    self._baseline = np.mean(self._baseline_acc, axis=0)
                    st.baseline_ready = True
                    st.baseline = f"{self._baseline_why}: mean of the first {cfg.baseline_samples} samples"
            else:
                if self._check is not None:
                    self._check.append(sample.field_t)
                    if len(self._check) >= cfg.baseline_samples:
                        log = self._decide_reconnect_baseline()
                st.delivered += 1
                self._times.append(now)
                reading = ReskinReading(stamp, sample.field_t - self._baseline, sample.temperature_c, st.delivered)
        if log:
            self._log(*log)
        if reading is None:
            return
        try:
            self._on_reading(reading)
        except Exception as e:  # a failing consumer must not kill the reader (it owns reconnects)
            self._log("error", f"on_reading callback failed: {e!r}")

    def _decide_reconnect_baseline(self) -> tuple[str, str]:
        """First K samples after a reconnect (lock held): re-take the baseline from them if the
        skin is at rest, else keep the previous one. Returns the log line."""
        cfg = self.cfg
        arr = np.asarray(self._check)                       # (K, N, 3) tesla
        self._check = None
        mean = arr.mean(axis=0)
        shift = np.abs(mean - self._baseline) * 1e6         # (N, 3) uT
        spread = arr.std(axis=0) * 1e6
        ks, ka = np.unravel_index(int(np.argmax(shift)), shift.shape)
        where = f"chip {ks} {'xyz'[ka]}"
        st = self._status
        if shift.max() <= cfg.rest_tolerance_ut and spread.max() <= cfg.rest_std_ut:
            self._baseline = mean
            st.rezeroed_at_reconnect += 1
            st.baseline = (f"re-zeroed at reconnect {st.reconnects}: at rest (largest shift {shift.max():.2f} uT at "
                           f"{where} <= rest_tolerance_ut, largest std {spread.max():.2f} uT <= rest_std_ut)")
        else:
            st.baseline_kept += 1
            st.baseline = (f"kept at reconnect {st.reconnects}: not at rest (largest shift {shift.max():.2f} uT at "
                           f"{where}, rest_tolerance_ut={cfg.rest_tolerance_ut}; largest std {spread.max():.2f} uT, "
                           f"rest_std_ut={cfg.rest_std_ut}); ~/rezero takes a new one")
        return "info", f"{self.cfg.port}: baseline {st.baseline}"

    def _set(self, **kw) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self._status, k, v)

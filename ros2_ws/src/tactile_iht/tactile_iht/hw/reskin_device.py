"""The ReSkin board driver logic (no ROS): port handling, framing, validation, baseline,
staleness and reconnection, in one reader thread. The node only turns samples into messages.

Transport behind a small protocol (:class:`ByteSource`): the real board and the pty emulator both
go through :class:`SerialSource` (pyserial, exclusive open); :class:`ReplaySource` replays
recorded bytes. Behaviour:

- no valid frame for ``stale_timeout_s`` -> ``stale`` is set (nothing is republished), the port is
  closed and reopened with exponential back-off (``reconnect_min_s`` .. ``reconnect_max_s``);
  a read error (unplug) does the same at once. After a reconnect the baseline is re-taken.
- baseline: the mean of the first ``baseline_samples`` valid samples is subtracted from every
  later sample; :meth:`ReskinDevice.rezero` takes a new one. No sample is delivered before the
  baseline exists.
- duplicates (a frame equal to the previous one: the firmware re-read its registers) are
  counted and, by default, not delivered.
- no valid frame at all but a stream that parses with another chip count -> ``config_error``
  names ``num_chips`` and the detected count.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from .reskin_serial import FORMATS, FrameLimits, Sample, StreamParser, check_num_chips, detect_num_chips


@dataclass
class ReskinConfig:
    """reskin_node parameters (and the device driver's)."""

    port: str = "/dev/ttyACM0"
    """Serial device path; a udev /dev/serial/by-id/... name works (reopened by path)."""
    baudrate: int = 115200
    """Nominal baud (native USB CDC ignores it)."""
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
    """K: valid samples averaged into the baseline at start, after a reconnect and on re-zero."""
    drop_duplicates: bool = True
    """Do not deliver a frame identical to the previous one."""
    xy_range_ut: float = 6600.0
    """Frame validation: largest |Bx|, |By|, uT."""
    z_range_ut: float = 10700.0
    """Frame validation: largest |Bz|, uT."""
    temp_min_c: float = -20.0
    """Frame validation: lowest plausible temperature, deg C."""
    temp_max_c: float = 85.0
    """Frame validation: highest plausible temperature, deg C."""
    diagnostics_period_s: float = 1.0
    """Diagnostics publication period, s."""
    realtime_priority: int = 0
    """reskin_node: SCHED_FIFO priority (1-99) of the whole node; 0 = normal scheduling."""

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port must be a device path, got an empty string")
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {self.format!r}")
        check_num_chips(self.num_chips)
        for name in ("read_timeout_s", "stale_timeout_s", "reconnect_min_s", "reconnect_max_s", "diagnostics_period_s"):
            v = float(getattr(self, name))
            if not (v > 0 and np.isfinite(v)):
                raise ValueError(f"{name} must be a finite number > 0 s, got {getattr(self, name)!r}")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must be >= reconnect_min_s ({self.reconnect_min_s})")
        if self.read_timeout_s >= self.stale_timeout_s:
            raise ValueError(f"read_timeout_s ({self.read_timeout_s}) must be below stale_timeout_s ({self.stale_timeout_s})")
        if int(self.baseline_samples) < 1:
            raise ValueError(f"baseline_samples must be >= 1, got {self.baseline_samples}")
        self.limits = FrameLimits(self.xy_range_ut, self.z_range_ut, self.temp_min_c, self.temp_max_c)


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
        self._ser.reset_input_buffer()   # start from fresh bytes, not a stale buffer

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
    rate_hz: float = 0.0
    last_sample_age_s: float = float("inf")
    baseline_ready: bool = False
    temperature_c: list = field(default_factory=list)
    last_error: str = ""
    config_error: str = ""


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
        self._baseline_acc: list[np.ndarray] = []
        self._baseline: np.ndarray | None = None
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

    def rezero(self) -> None:
        """Take a new baseline from the next K valid samples (delivery pauses meanwhile)."""
        with self._lock:
            self._baseline = None
            self._baseline_acc = []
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
            return s

    # ---------------------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.cfg.reconnect_min_s
        while not self._stop.is_set():
            src = self._factory()
            try:
                src.open()
            except OSError as e:
                self._set(connected=False, stale=True, last_error=str(e))
                self._log("warn", f"{e}; retrying in {backoff:.2f} s")
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.cfg.reconnect_max_s)
                continue
            self._log("info", f"opened {self.cfg.port}")
            self._set(connected=True, last_error="")
            self.parser.reset()
            self.rezero()
            self._probe.clear()
            reason = self._read_until_lost(src)
            src.close()
            with self._lock:
                self._status.connected = False
                self._status.stale = True
                self._status.reconnects += 1
            self._log("warn", f"{self.cfg.port}: {reason}; closing and reopening")
            if reason.startswith("no valid frame"):
                with self._lock:
                    self._status.stale_events += 1
            else:
                backoff = self.cfg.reconnect_min_s
            self._stop.wait(backoff)
            backoff = min(2 * backoff, self.cfg.reconnect_max_s)
        self._set(connected=False, stale=True)

    def _read_until_lost(self, src: ByteSource) -> str:
        cfg = self.cfg
        opened = time.monotonic()
        last_valid = opened
        while not self._stop.is_set():
            try:
                data = src.read(cfg.read_timeout_s)
            except OSError as e:
                return f"read error ({e})"
            now = time.monotonic()
            if data:
                stamp = time.time()
                items = self.parser.feed(data)
                if items:
                    last_valid = now
                    self._probe.clear()
                    for sample, dup in items:
                        self._accept(sample, dup, stamp, now)
                else:
                    self._check_chip_count(data)
            if now - last_valid > cfg.stale_timeout_s:
                return f"no valid frame for {now - last_valid:.3f} s (stale_timeout_s={cfg.stale_timeout_s})"
        return "stopped"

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
        with self._lock:
            self._last_valid = now
            self._status.stale = False
            self._status.temperature_c = sample.temperature_c.tolist()
            if dup and self.cfg.drop_duplicates:
                return
            if self._baseline is None:
                self._baseline_acc.append(sample.field_t)
                if len(self._baseline_acc) >= self.cfg.baseline_samples:
                    self._baseline = np.mean(self._baseline_acc, axis=0)
                    self._status.baseline_ready = True
                return
            self._status.delivered += 1
            seq = self._status.delivered
            self._times.append(now)
            reading = ReskinReading(stamp, sample.field_t - self._baseline, sample.temperature_c, seq)
        try:
            self._on_reading(reading)
        except Exception as e:  # a failing consumer must not kill the reader (it owns reconnects)
            self._log("error", f"on_reading callback failed: {e!r}")

    def _set(self, **kw) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self._status, k, v)

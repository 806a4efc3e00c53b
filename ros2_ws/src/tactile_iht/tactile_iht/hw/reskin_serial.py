"""ReSkin serial codecs: the firmware's binary burst frames and text lines, and a streaming parser
that resynchronizes after garbage and validates every frame. Pure functions over bytes; no I/O.

Wire formats (facts: hardware_protocols.md 1.2):

- binary: per chip 4 little-endian float32 in the order (t, x, y, z), then b"\\r\\n";
  a frame is 16*N + 2 bytes (258 B for the 16-chip palm, 82 B for the 5X board). There is no
  header, counter or checksum, and CRLF may occur inside the float bytes, so a window that ends in
  CRLF is only accepted as a frame if its values also validate.
- text: per chip x, y, z, t (a different order!) tab-separated with a trailing tab, CRLF-terminated.

The firmware reports B in microtesla and T in deg C; :class:`Sample` carries tesla (the contract
unit of /reskin/raw) and deg C.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CRLF = b"\r\n"
FORMATS = ("binary", "text")
UT_TO_T = 1e-6


@dataclass(frozen=True)
class FrameLimits:
    """Validation bounds for one frame (defaults: MLX90393 at GAIN_SEL=6, RES=0, facts 1.1)."""

    xy_range_ut: float = 6600.0
    """|Bx|, |By| above this (uT) is outside the chip's range: the frame is rejected."""
    z_range_ut: float = 10700.0
    """|Bz| above this (uT) is outside the chip's range."""
    temp_min_c: float = -20.0
    """Lowest plausible chip temperature, deg C."""
    temp_max_c: float = 150.0
    """Highest plausible chip temperature, deg C (above it the frame is garbage, e.g. an
    uninitialised I2C read; a hot but plausible chip is the driver's over-temperature check)."""

    def __post_init__(self) -> None:
        if not (self.xy_range_ut > 0 and self.z_range_ut > 0):
            raise ValueError(f"field ranges must be > 0 uT, got xy={self.xy_range_ut} z={self.z_range_ut}")
        if not self.temp_min_c < self.temp_max_c:
            raise ValueError(f"temp_min_c ({self.temp_min_c}) must be below temp_max_c ({self.temp_max_c})")


class FrameError(ValueError):
    """A frame that fails validation; the message names the check."""


@dataclass
class Sample:
    """One validated frame. field_t: (N, 3) float64 tesla in magnetometer axes (x, y, z);
    temperature_c: (N,) float64 deg C."""

    field_t: np.ndarray
    temperature_c: np.ndarray


def frame_length(num_chips: int) -> int:
    """Bytes in one binary frame: 16 per chip + CRLF."""
    return 16 * int(num_chips) + 2


def check_num_chips(num_chips: int) -> int:
    if not isinstance(num_chips, (int, np.integer)) or not (1 <= int(num_chips) <= 64):
        raise ValueError(f"num_chips must be an integer in [1, 64], got {num_chips!r}")
    return int(num_chips)


# --------------------------------------------------------------------------------------------
# Encoding (used by the emulator and by tests).
def encode_binary(field_ut: np.ndarray, temperature_c: np.ndarray) -> bytes:
    """(N, 3) uT and (N,) deg C -> one binary frame: per chip <f t, x, y, z>, then CRLF."""
    f = np.asarray(field_ut, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(temperature_c, dtype=np.float64).reshape(-1)
    if t.shape[0] != f.shape[0]:
        raise ValueError(f"field has {f.shape[0]} chips but temperature {t.shape[0]}")
    txyz = np.column_stack([t, f]).astype("<f4")
    return txyz.tobytes() + CRLF


def encode_text(field_ut: np.ndarray, temperature_c: np.ndarray, decimals: int = 2) -> bytes:
    """(N, 3) uT and (N,) deg C -> one text line: per chip x<TAB>y<TAB>z<TAB>t<TAB>, then CRLF
    (Arduino prints floats with 2 decimals)."""
    f = np.asarray(field_ut, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(temperature_c, dtype=np.float64).reshape(-1)
    parts = []
    for k in range(f.shape[0]):
        for v in (f[k, 0], f[k, 1], f[k, 2], t[k]):
            parts.append(f"{v:.{decimals}f}\t")
    return "".join(parts).encode("ascii") + CRLF


# --------------------------------------------------------------------------------------------
# Decoding and validation of one frame.
def validate(field_ut: np.ndarray, temperature_c: np.ndarray, limits: FrameLimits) -> None:
    """Raise FrameError naming the first failed check (finite, field range, temperature)."""
    if not (np.all(np.isfinite(field_ut)) and np.all(np.isfinite(temperature_c))):
        raise FrameError("non-finite value in frame")
    if np.any(np.abs(field_ut[:, :2]) > limits.xy_range_ut):
        raise FrameError(f"|Bx| or |By| above {limits.xy_range_ut} uT")
    if np.any(np.abs(field_ut[:, 2]) > limits.z_range_ut):
        raise FrameError(f"|Bz| above {limits.z_range_ut} uT")
    if np.any(temperature_c < limits.temp_min_c) or np.any(temperature_c > limits.temp_max_c):
        raise FrameError(f"temperature outside [{limits.temp_min_c}, {limits.temp_max_c}] deg C")


def decode_binary(frame: bytes, num_chips: int, limits: FrameLimits = FrameLimits()) -> Sample:
    """One binary frame (exactly 16*N+2 bytes ending in CRLF) -> validated Sample."""
    n = frame_length(num_chips)
    if len(frame) != n:
        raise FrameError(f"binary frame is {len(frame)} bytes, expected {n} for num_chips={num_chips}")
    if frame[-2:] != CRLF:
        raise FrameError("binary frame does not end in CRLF")
    with np.errstate(invalid="ignore", over="ignore"):     # garbage windows may hold NaN/Inf bit patterns
        txyz = np.frombuffer(frame, dtype="<f4", count=4 * num_chips).astype(np.float64).reshape(num_chips, 4)
    field_ut, temp = txyz[:, 1:4], txyz[:, 0]
    validate(field_ut, temp, limits)
    return Sample(field_t=field_ut * UT_TO_T, temperature_c=temp.copy())


def decode_text(line: bytes, num_chips: int, limits: FrameLimits = FrameLimits()) -> Sample:
    """One text line (with or without the CRLF) -> validated Sample."""
    try:
        tokens = line.decode("ascii").strip("\r\n").split("\t")
    except UnicodeDecodeError as e:
        raise FrameError(f"non-ASCII byte in text frame at {e.start}") from None
    if tokens and tokens[-1] == "":
        tokens = tokens[:-1]       # the firmware's trailing tab
    if len(tokens) != 4 * num_chips:
        raise FrameError(f"text frame has {len(tokens)} values, expected {4 * num_chips} for num_chips={num_chips}")
    try:
        vals = np.array([float(tok) for tok in tokens], dtype=np.float64).reshape(num_chips, 4)
    except ValueError:
        raise FrameError("unparsable number in text frame") from None
    field_ut, temp = vals[:, 0:3], vals[:, 3]
    validate(field_ut, temp, limits)
    return Sample(field_t=field_ut * UT_TO_T, temperature_c=temp.copy())


# --------------------------------------------------------------------------------------------
@dataclass
class ParserStats:
    """Counters since the parser was created (or reset)."""

    frames: int = 0
    """Valid frames returned (duplicates included)."""
    bad_frames: int = 0
    """Windows/lines that ended in CRLF but failed validation."""
    garbage_bytes: int = 0
    """Bytes discarded while resynchronizing."""
    duplicates: int = 0
    """Valid frames whose values equal the previous frame's exactly (firmware re-read)."""
    last_error: str = ""


@dataclass
class StreamParser:
    """Incremental parser: feed() any chunk of bytes, get back the complete valid frames.

    Binary resync: a frame is accepted at offset s when buf[s:s+L] ends in CRLF *and* validates;
    otherwise the parser tries the next offset whose window ends on a CRLF, discarding the bytes
    before it (so one dropped byte costs one frame, not the rest of the stream). Text: lines are
    split at CRLF; a bad line is dropped. Each returned item is (Sample, is_duplicate).

    Start of a stream: a port opened while the board is sending starts anywhere in a line, and the
    tail of a line cut inside its first number still has the right number of values (a truncated
    first value, e.g. "0.00" from "150.00"). So in text format everything up to and including the
    first line end after creation or :meth:`reset` is dropped (counted as garbage bytes). The
    binary format needs no such rule: a window is only accepted at the full frame length, ending in
    CRLF and validating, and a frame's tail is shorter than that.
    """

    num_chips: int
    fmt: str = "binary"
    limits: FrameLimits = field(default_factory=FrameLimits)
    max_buffer: int = 8192
    stats: ParserStats = field(default_factory=ParserStats)

    def __post_init__(self) -> None:
        check_num_chips(self.num_chips)
        if self.fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {self.fmt!r}")
        self._buf = bytearray()
        self._prev: bytes | None = None
        self._synced = False      # text: the first line end since creation/reset has been seen

    def reset(self) -> None:
        """Forget buffered bytes and the duplicate reference (after a reconnect); in text format
        the bytes before the next line end are dropped again."""
        self._buf.clear()
        self._prev = None
        self._synced = False

    def feed(self, data: bytes) -> list[tuple[Sample, bool]]:
        self._buf += data
        out = self._parse_binary() if self.fmt == "binary" else self._parse_text()
        if len(self._buf) > self.max_buffer:   # never grow without bound on a garbage stream
            drop = len(self._buf) - self.max_buffer
            del self._buf[:drop]
            self.stats.garbage_bytes += drop
        return out

    def _emit(self, sample: Sample, key: bytes, out: list) -> None:
        dup = key == self._prev
        self._prev = key
        self.stats.frames += 1
        self.stats.duplicates += int(dup)
        out.append((sample, dup))

    def _parse_binary(self) -> list[tuple[Sample, bool]]:
        out: list[tuple[Sample, bool]] = []
        n = frame_length(self.num_chips)
        buf = self._buf
        start = 0
        while len(buf) - start >= n:
            end = start + n
            if buf[end - 2:end] == CRLF:
                try:
                    sample = decode_binary(bytes(buf[start:end]), self.num_chips, self.limits)
                except FrameError as e:
                    self.stats.bad_frames += 1
                    self.stats.last_error = str(e)
                else:
                    self._emit(sample, bytes(buf[start:end - 2]), out)
                    start = end
                    continue
            # Misaligned or invalid: the next candidate is the next window ending on a CRLF.
            p = buf.find(CRLF, end - 1)
            nxt = (p + 2 - n) if p >= 0 else len(buf) - n + 1
            nxt = max(nxt, start + 1)
            self.stats.garbage_bytes += nxt - start
            start = nxt
        del buf[:start]
        return out

    def _parse_text(self) -> list[tuple[Sample, bool]]:
        out: list[tuple[Sample, bool]] = []
        buf = self._buf
        if not self._synced:
            p = buf.find(b"\n")
            cut = len(buf) if p < 0 else p + 1
            self.stats.garbage_bytes += cut
            del buf[:cut]
            self._synced = p >= 0
        while True:
            p = buf.find(b"\n")
            if p < 0:
                break
            line = bytes(buf[:p + 1])
            del buf[:p + 1]
            try:
                sample = decode_text(line, self.num_chips, self.limits)
            except FrameError as e:
                self.stats.bad_frames += 1
                self.stats.garbage_bytes += len(line)
                self.stats.last_error = str(e)
                continue
            self._emit(sample, line, out)
        return out


def detect_num_chips(data: bytes, fmt: str, limits: FrameLimits = FrameLimits(), max_chips: int = 32) -> int | None:
    """Guess the chip count of a stream sample (>= 3 frames of it): the N whose valid frames cover
    the most bytes (a smaller N also validates on the tail of each true frame, so counting frames
    alone would prefer it), or None if no N parses at least 2 frames. Used to name the problem
    when the configured num_chips never produces a valid frame."""
    best, best_cover = None, 0
    for n in range(1, max_chips + 1):
        p = StreamParser(num_chips=n, fmt=fmt, limits=limits, max_buffer=max(8192, 2 * len(data)))
        count = len(p.feed(data))
        cover = count * (frame_length(n) if fmt == "binary" else n)
        if count >= 2 and cover > best_cover:
            best, best_cover = n, cover
    return best


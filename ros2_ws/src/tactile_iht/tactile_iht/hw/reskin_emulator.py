"""A ReSkin board emulator: writes the firmware's binary or text frames into a pty, from a scripted
signal or from a callback that supplies field samples (e.g. the simulated skin through
tactile.field_model), with fault injection. Plain Python, no ROS.

The driver opens ``link`` (a symlink to the pty slave, like a udev /dev/serial/by-id name), so an
unplug (pty closed, link removed) and a replug (new pty, link re-pointed) look to it exactly like a
USB board going away and coming back.

    python -m tactile_iht.hw.reskin_emulator --link /tmp/reskin0 --format binary --chips 16 \
        --rate 78 --fault stall@3:0.5 --fault unplug@5:1 --fault garbage@2:100

Faults (``kind@t:arg``, t in s after start): garbage (arg bytes of noise), drop (cut arg bytes
from one frame), duplicate (repeat one frame arg times), stall (no bytes for arg s), unplug
(gone for arg s), overtemp (chip temperature arg deg C for 1 s), nan (one frame with NaN).

``--open-midline N`` models a board that keeps sending while the host has the port closed: each
time the host opens the port (seen as its input flush, TIOCPKT_FLUSHREAD on the pty master), the
first bytes it gets are a frame without its first N bytes, i.e. a text line cut inside its first
number when N is shorter than that number.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import select
import signal
import struct
import termios
import threading
import time
import tty
from typing import Callable

import numpy as np

from ..signals import stop_on_sigint
from .faults import parse_fault
from .reskin_serial import FORMATS, encode_binary, encode_text

# field (N, 3) tesla, temperature (N,) deg C for wall time t (s since start)
FieldSource = Callable[[float], tuple[np.ndarray, np.ndarray]]
FAULTS = ("garbage", "drop", "duplicate", "stall", "unplug", "overtemp", "nan")


def scripted_source(num_chips: int, seed: int = 0, noise_t: float = 0.2e-6,
                    steps: list[tuple[float, float]] | None = None) -> FieldSource:
    """A baseline field plus white noise; `steps` = [(t, dBx tesla)] adds shear steps on every chip."""
    rng = np.random.default_rng(seed)
    base = np.column_stack([rng.normal(0, 50e-6, num_chips), rng.normal(0, 50e-6, num_chips),
                            rng.normal(-400e-6, 50e-6, num_chips)])
    temp = 30.0 + rng.normal(0, 1.0, num_chips)

    def source(t: float) -> tuple[np.ndarray, np.ndarray]:
        f = base + noise_t * rng.standard_normal(base.shape)
        for ts, db in steps or []:
            if t >= ts:
                f[:, 0] += db
        return f, temp
    return source


def field_model_source(model, signals: Callable[[float], np.ndarray]) -> FieldSource:
    """Drive the board from the simulated skin: `signals(t)` gives the skin model's continuous S
    (16, 3) and `model` (tactile.field_model.FieldModel) turns it into what the chips would report
    (baseline included, tesla)."""
    def source(t: float) -> tuple[np.ndarray, np.ndarray]:
        return model.sample(signals(t), with_baseline=True)
    return source


class ReskinEmulator:
    def __init__(self, num_chips: int = 16, fmt: str = "binary", rate_hz: float = 78.0,
                 source: FieldSource | None = None, link: str | None = None, seed: int = 0,
                 open_midline: int = 0) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
        self.num_chips, self.fmt, self.rate_hz = num_chips, fmt, float(rate_hz)
        self.source = source or scripted_source(num_chips, seed)
        self.link = link
        self.open_midline = int(open_midline)
        """Bytes cut from the front of the first frame after each host open (0 = whole frames)."""
        self.host_opens = 0       # input flushes seen (with open_midline > 0)
        self.rng = np.random.default_rng(seed + 1)
        self._lock = threading.Lock()
        self._master = self._slave = -1
        self.slave_name = ""
        self._pending: list[tuple[str, float]] = []
        self._stall_until = 0.0
        self._overtemp: tuple[float, float] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0 = 0.0
        self.frames_written = 0
        self.frames_dropped = 0
        self.write_log: list[tuple[int, float]] = []   # (frame index, time.time() after write)
        self.log_writes = False
        self.schedule: list[tuple[float, str, float]] = []
        self._sched: list[tuple[float, str, float]] = []

    @property
    def port(self) -> str:
        """Path the driver should open (the link if given, else the pty slave)."""
        return self.link or self.slave_name

    # ---------------------------------------------------------------------------------------
    def plug(self) -> None:
        with self._lock:
            master, slave = os.openpty()
            tty.setraw(slave)           # binary-clean: no CR/LF translation, no echo
            os.set_blocking(master, False)
            if self.open_midline > 0:   # packet mode: the host's tcflush shows up on the master
                fcntl.ioctl(master, termios.TIOCPKT, struct.pack("i", 1))
            self._master, self._slave = master, slave
            self.slave_name = os.ttyname(slave)
            if self.link:
                tmp = f"{self.link}.tmp{os.getpid()}"
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(self.slave_name, tmp)
                os.replace(tmp, self.link)

    def unplug(self) -> None:
        with self._lock:
            if self.link and os.path.lexists(self.link):
                os.unlink(self.link)
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1

    def inject(self, kind: str, arg: float = 0.0) -> None:
        """Apply a fault now (see module docstring)."""
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; known: {FAULTS}")
        now = time.monotonic()
        if kind == "stall":
            self._stall_until = now + arg
        elif kind == "unplug":
            self.unplug()
            if arg > 0:
                threading.Timer(arg, self.plug).start()
        elif kind == "overtemp":
            self._overtemp = (float(arg), now + 1.0)
        else:
            with self._lock:
                self._pending.append((kind, arg))

    def start(self, clocked: bool = True) -> "ReskinEmulator":
        """Plug in and start writing. clocked=True: the emulator's own thread writes a frame every
        1/rate_hz s; False: the caller writes each frame with `emit` (hw.wire_world does, on the
        world's 78 Hz sample grid, so every frame is one sample of the simulated skin)."""
        self.plug()
        self.t0 = time.monotonic()
        self._sched = sorted(self.schedule)
        if clocked:
            self._thread = threading.Thread(target=self._run, name="reskin_emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.unplug()

    # ---------------------------------------------------------------------------------------
    def _frame(self, t: float) -> bytes:
        field_t, temp = self.source(t)
        field_ut = np.asarray(field_t, dtype=np.float64) * 1e6
        temp = np.array(temp, dtype=np.float64)
        if self._overtemp and time.monotonic() < self._overtemp[1]:
            temp[:] = self._overtemp[0]
        enc = encode_binary if self.fmt == "binary" else encode_text
        return enc(field_ut, temp)

    def _write(self, data: bytes) -> None:
        with self._lock:
            fd = self._master
            if fd < 0:
                return
            try:
                os.write(fd, data)
            except (BlockingIOError, OSError):
                self.frames_dropped += 1   # like a USB CDC device whose host does not read

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        k = 0
        while not self._stop.is_set():
            deadline = self.t0 + k * period
            delay = deadline - time.monotonic()
            if delay > 0:
                self._wait(delay)
            k += 1
            self.emit(time.monotonic())

    def emit(self, now: float) -> None:
        """Write the frame due at monotonic time `now` (faults of the schedule applied first)."""
        sched = self._sched
        while sched and now - self.t0 >= sched[0][0]:
            _, kind, arg = sched.pop(0)
            self.inject(kind, arg)
        if now < self._stall_until or self._master < 0:
            return
        frame = self._frame(now - self.t0)
        with self._lock:
            pending, self._pending = self._pending, []
        repeat = 1
        for kind, arg in pending:
            if kind == "garbage":
                self._write(self.rng.integers(0, 256, int(arg), dtype=np.uint8).tobytes())
            elif kind == "drop":
                cut = max(1, min(int(arg), len(frame) - 1))
                frame = frame[:len(frame) // 2] + frame[len(frame) // 2 + cut:]
            elif kind == "duplicate":
                repeat += max(1, int(arg))
            elif kind == "nan":
                frame = self._nan_frame(now - self.t0)
        for _ in range(repeat):
            self._write(frame)
            self.frames_written += 1
            if self.log_writes:
                self.write_log.append((self.frames_written, time.time()))

    def _wait(self, delay: float) -> None:
        """Sleep `delay` s; with open_midline, answer each host open (its input flush) at once
        with a frame cut at the front."""
        if self.open_midline <= 0:
            self._stop.wait(delay)
            return
        end = time.monotonic() + delay
        while not self._stop.is_set():
            rem = end - time.monotonic()
            if rem <= 0:
                return
            fd = self._master
            try:
                ready = select.select([fd], [], [], min(rem, 0.005))[0] if fd >= 0 else time.sleep(min(rem, 0.005))
                if not ready:
                    continue
                with self._lock:
                    pkt = os.read(fd, 4096) if fd == self._master else b""
            except (OSError, ValueError):      # unplugged meanwhile
                continue
            if pkt and pkt[0] & termios.TIOCPKT_FLUSHREAD:
                # pyserial's open flushes, and the driver may flush again right after: write the
                # one cut frame once the flushes have settled (20 ms without another), else two
                # cut frames would follow each other.
                try:
                    while select.select([fd], [], [], 0.02)[0]:
                        with self._lock:
                            if fd == self._master:
                                os.read(fd, 4096)
                except (OSError, ValueError):
                    continue
                self.host_opens += 1
                frame = self._frame(time.monotonic() - self.t0)
                self._write(frame[min(self.open_midline, len(frame) - 1):])

    def _nan_frame(self, t: float) -> bytes:
        field_t, temp = self.source(t)
        f = np.asarray(field_t, dtype=np.float64) * 1e6
        f[0, 0] = np.nan
        return (encode_binary if self.fmt == "binary" else encode_text)(f, temp)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--link", required=True, help="symlink path the driver opens (parameter port)")
    ap.add_argument("--format", default="binary", choices=FORMATS)
    ap.add_argument("--chips", type=int, default=16)
    ap.add_argument("--rate", type=float, default=78.0, help="frames per second")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--step", action="append", default=[], metavar="T:DBX_UT",
                    help="add a Bx step of DBX_UT microtesla on every chip at T s")
    ap.add_argument("--fault", action="append", default=[], metavar="KIND@T:ARG")
    ap.add_argument("--open-midline", type=int, default=0, metavar="N",
                    help="after each host open, start with a frame missing its first N bytes")
    ap.add_argument("--duration", type=float, default=0.0, help="s; 0 = until interrupted")
    a = ap.parse_args(argv)
    steps = [(float(s.split(":")[0]), float(s.split(":")[1]) * 1e-6) for s in a.step]
    emu = ReskinEmulator(a.chips, a.format, a.rate, scripted_source(a.chips, a.seed, steps=steps), a.link, a.seed,
                         a.open_midline)
    emu.schedule = [parse_fault(s, FAULTS, "stall@3:0.5") for s in a.fault]
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))   # clean up the link
    stop_on_sigint()
    emu.start()
    print(f"reskin emulator: {a.format} {a.chips} chips at {a.rate} Hz on {emu.link} -> {emu.slave_name}", flush=True)
    try:
        t_end = time.monotonic() + a.duration if a.duration > 0 else float("inf")
        while time.monotonic() < t_end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

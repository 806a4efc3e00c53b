"""CAN transports behind one small protocol (real / emulated / replayed), so the Allegro driver
logic never touches python-can directly and runs in tests without hardware.

- :class:`PythonCanTransport`: any python-can interface (``socketcan`` on the robot, ``virtual``
  in-process, ``udp_multicast`` across processes inside a private network namespace). On
  udp_multicast a bus receives its own frames (facts 4.1); they are recognised and dropped here,
  so the driver can treat any other host-command frame as a foreign transmitter.
- :class:`ReplayTransport`: plays recorded frames, records what is sent.
"""
from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import NamedTuple, Protocol

from .allegro_can import Frame

# How long a sent frame is remembered as ours on udp_multicast, where every bus receives its own
# frames: far longer than any receive stall the driver survives (feedback_timeout_s is 0.1 s).
OWN_ECHO_WINDOW_S = 2.0

KNOWN_INTERFACES = ("socketcan", "virtual", "udp_multicast", "pcan", "slcan", "gs_usb", "kvaser", "serial")


class TransmitError(OSError):
    """A frame could not be sent (bus-off, transmit buffer full / ENOBUFS, interface down)."""


class RxFrame(NamedTuple):
    frame: Frame
    timestamp: float          # time.monotonic() at receipt
    is_error_frame: bool = False


class CanTransport(Protocol):
    def send(self, frame: Frame) -> None: ...
    def recv(self, timeout_s: float) -> RxFrame | None: ...
    def shutdown(self) -> None: ...


def check_interface(interface: str) -> str:
    import can
    valid = set(getattr(can, "VALID_INTERFACES", ())) | set(KNOWN_INTERFACES)
    if interface not in valid:
        raise ValueError(f"can_interface {interface!r} is not a python-can interface; use one of "
                         f"{', '.join(sorted(KNOWN_INTERFACES))}")
    return interface


class PythonCanTransport:
    def __init__(self, interface: str, channel: str, bitrate: int | None = None, **kwargs) -> None:
        import can
        check_interface(interface)
        args = dict(interface=interface, channel=channel, **kwargs)
        if bitrate and interface not in ("socketcan", "virtual", "udp_multicast"):
            args["bitrate"] = bitrate    # socketcan bitrate is set with `ip link`
        try:
            self.bus = can.Bus(**args)
        except (can.CanError, OSError, ImportError, ValueError) as e:
            raise OSError(f"cannot open CAN bus {interface}:{channel} (parameters can_interface/can_channel): {e}") from None
        self._can = can
        self._echo = interface == "udp_multicast"
        # Frames sent and not yet seen back, oldest first, with their send time. Kept for
        # OWN_ECHO_WINDOW_S, not by count: the driver sends ~1,200 frames/s, and a receive thread
        # starved for 0.2 s (an overloaded 2-core machine) used to find its own echoes evicted
        # from a 256-frame record and fault on them as "another transmitter".
        self._sent: deque[tuple[float, tuple[int, bytes, bool]]] = deque()
        self._lock = threading.Lock()

    def send(self, frame: Frame) -> None:
        msg = self._can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=False,
                                is_remote_frame=frame.rtr, dlc=0 if frame.rtr else len(frame.data))
        if self._echo:
            with self._lock:
                now = time.monotonic()
                self._forget_expired(now)
                self._sent.append((now, (frame.can_id, bytes(frame.data), frame.rtr)))
        try:
            self.bus.send(msg, timeout=0.002)
        except (self._can.CanError, OSError) as e:
            raise TransmitError(f"CAN send of id 0x{frame.can_id:03X} failed: {e}") from None

    def send_error_frame(self) -> None:
        """Emit an error frame (emulators' fault injection; real controllers generate these)."""
        self.bus.send(self._can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False, dlc=0))

    def recv(self, timeout_s: float) -> RxFrame | None:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                msg = self.bus.recv(timeout=max(left, 0.0))
            except (self._can.CanError, OSError) as e:
                raise TransmitError(f"CAN receive failed: {e}") from None
            if msg is None:
                return None
            now = time.monotonic()
            if msg.is_error_frame:
                return RxFrame(Frame(msg.arbitration_id, bytes(msg.data), False), now, True)
            fr = Frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_remote_frame))
            if self._echo and self._is_own(fr):
                if left <= 0:
                    return None
                continue
            return RxFrame(fr, now, False)

    def _is_own(self, fr: Frame) -> bool:
        key = (fr.can_id, fr.data, fr.rtr)
        with self._lock:
            self._forget_expired(time.monotonic())
            for i, (_, sent) in enumerate(self._sent):
                if sent == key:
                    del self._sent[i]
                    return True
            return False

    def _forget_expired(self, now: float) -> None:
        while self._sent and self._sent[0][0] < now - OWN_ECHO_WINDOW_S:   # sends whose echo never came
            self._sent.popleft()

    def shutdown(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:  # a vanished interface cannot be shut down twice; nothing left to do
            pass


class ReplayTransport:
    """Feeds recorded frames (RxFrame or Frame) to the driver and keeps what it sends."""

    def __init__(self, frames=()) -> None:
        self.rx: queue.Queue = queue.Queue()
        for f in frames:
            self.push(f)
        self.sent: list[tuple[float, Frame]] = []
        self.fail_sends = False

    def push(self, f) -> None:
        self.rx.put(f if isinstance(f, RxFrame) else RxFrame(f, time.monotonic()))

    def send(self, frame: Frame) -> None:
        if self.fail_sends:
            raise TransmitError("replay transport: send failure injected")
        self.sent.append((time.monotonic(), frame))

    def send_error_frame(self) -> None:
        self.sent.append((time.monotonic(), Frame(0, b"", False)))

    def recv(self, timeout_s: float) -> RxFrame | None:
        try:
            r = self.rx.get(timeout=timeout_s)
        except queue.Empty:
            return None
        return RxFrame(r.frame, time.monotonic(), r.is_error_frame)

    def shutdown(self) -> None:
        pass

"""Allegro Hand V4 CAN protocol: ids and payload encodings as pure functions over bytes
(facts: hardware_protocols.md 2.1-2.3). No bus access here; :class:`Frame` is converted to and
from ``can.Message`` by the transport (``allegro_hand.PythonCanTransport``).

CAN 2.0, 11-bit ids, 1 Mbit/s, little-endian fields. Arbitration id = (message id << 2) | device id.
Remote (RTR, DLC 0) frames request data; the hand answers on the same id.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import constants as C

# Message ids (before the << 2 | device shift).
MSG_SYSTEM_ON = 0x40
MSG_SYSTEM_OFF = 0x41
MSG_TORQUE = 0x60          # + finger 0..3
MSG_PERIOD = 0x81
MSG_HAND_INFO = 0x80
MSG_SERIAL = 0x88
MSG_POSITION = 0x20        # + finger 0..3
MSG_IMU = 0x30
MSG_TEMPERATURE = 0x38     # + finger 0..3

NUM_FINGERS = 4
TORQUE_PWM_MAX = 32767

# Hand-info status bits. bit0 = servo on in every source; the meaning of bits 1-4 is a
# [conflict] between Wonik (bit1 high-temperature fault, bit2 internal communication fault) and
# Meta (bit1 joint temperature fault, bit2 temperature throttle, bit3 joint communication fault,
# bit4 palm temperature fault). The captured reply of a working hand at 60 deg C has status 0x05
# (bit2 set), which fits Meta's "throttle" better than Wonik's "fault", so the driver treats
# bits 1, 3, 4 as faults and bit 2 as a warning by default; both masks are parameters.
STATUS_SERVO_ON = 0x01
STATUS_FAULT_MASK_DEFAULT = 0x1A
STATUS_WARN_MASK_DEFAULT = 0x04
STATUS_BIT_NAMES = {
    0: "servo on",
    1: "bit 1: high temperature (Wonik) / joint temperature fault (Meta)",
    2: "bit 2: internal communication fault (Wonik) / temperature throttle (Meta)",
    3: "bit 3: joint communication fault (Meta)",
    4: "bit 4: palm temperature fault (Meta)",
}


def status_bit_names(bits: int) -> str:
    """The set bits of a hand-info status byte, each with both sources' meanings."""
    return ", ".join(STATUS_BIT_NAMES.get(b, f"bit {b}: undocumented") for b in range(8) if bits >> b & 1)


class Frame(NamedTuple):
    """A CAN frame as the codec sees it: 11-bit id, payload bytes, remote-request flag."""

    can_id: int
    data: bytes = b""
    rtr: bool = False


def can_id(msg_id: int, device: int = 0) -> int:
    if not 0 <= device <= 3:
        raise ValueError(f"device_id must be in 0..3, got {device}")
    return ((msg_id << 2) | device) & 0x7FF


def split_id(arbitration_id: int) -> tuple[int, int]:
    """CAN id -> (message id, device id)."""
    return arbitration_id >> 2, arbitration_id & 0x3


# --------------------------------------------------------------------------------------------
# Host -> hand.
def system_on(device: int = 0) -> Frame:
    return Frame(can_id(MSG_SYSTEM_ON, device))


def system_off(device: int = 0) -> Frame:
    return Frame(can_id(MSG_SYSTEM_OFF, device))


def request(msg_id: int, device: int = 0) -> Frame:
    """RTR request for hand info, serial, position finger f (MSG_POSITION + f), temperature, IMU."""
    return Frame(can_id(msg_id, device), b"", True)


def period(position_ms: int, imu_ms: int = 0, temperature_ms: int = 0, device: int = 0) -> Frame:
    """Periodic report periods (uint16 ms each, 0 = off): position, IMU, temperature."""
    vals = [int(position_ms), int(imu_ms), int(temperature_ms)]
    if any(not 0 <= v <= 0xFFFF for v in vals):
        raise ValueError(f"report periods must be 0..65535 ms, got {vals}")
    return Frame(can_id(MSG_PERIOD, device), np.array(vals, dtype="<u2").tobytes())


def decode_period(data: bytes) -> tuple[int, int, int]:
    """Payload of a period frame -> (position_ms, imu_ms, temperature_ms); missing fields 0."""
    padded = bytes(data[:6]).ljust(6, b"\0")
    p, i, t = np.frombuffer(padded, dtype="<u2").tolist()
    return p, i, t


def torque(finger: int, pwm: np.ndarray, device: int = 0) -> Frame:
    """4 int16 PWM values (joints 0..3 of one finger) -> torque frame for that finger."""
    pwm = np.asarray(pwm)
    if pwm.shape != (4,):
        raise ValueError(f"torque frame takes 4 PWM values, got shape {pwm.shape}")
    if not 0 <= finger < NUM_FINGERS:
        raise ValueError(f"finger must be 0..3, got {finger}")
    p = np.clip(np.rint(pwm), -TORQUE_PWM_MAX, TORQUE_PWM_MAX).astype("<i2")
    return Frame(can_id(MSG_TORQUE + finger, device), p.tobytes())


def torque_frames(pwm16: np.ndarray, device: int = 0) -> list[Frame]:
    """(16,) PWM in CAN joint order -> the 4 torque frames."""
    pwm16 = np.asarray(pwm16).reshape(NUM_FINGERS, 4)
    return [torque(f, pwm16[f], device) for f in range(NUM_FINGERS)]


def decode_int16x4(data: bytes) -> np.ndarray:
    if len(data) != 8:
        raise ValueError(f"expected 8 payload bytes (4 x int16), got {len(data)}")
    return np.frombuffer(bytes(data), dtype="<i2").astype(np.int64)


# --------------------------------------------------------------------------------------------
# Hand -> host.
def ticks_to_rad(ticks: np.ndarray) -> np.ndarray:
    return np.asarray(ticks, dtype=np.float64) * C.RAD_PER_TICK


def rad_to_ticks(q: np.ndarray) -> np.ndarray:
    t = np.rint(np.asarray(q, dtype=np.float64) / C.RAD_PER_TICK)
    return np.clip(t, -32768, 32767).astype(np.int64)


def position(finger: int, q_rad: np.ndarray, device: int = 0) -> Frame:
    """Position report of one finger (4 joint angles, rad) -> frame (4 int16 ticks)."""
    return Frame(can_id(MSG_POSITION + finger, device), rad_to_ticks(q_rad).astype("<i2").tobytes())


def temperature(finger: int, temps_c: np.ndarray, device: int = 0) -> Frame:
    t = np.clip(np.rint(np.asarray(temps_c)), 0, 255).astype(np.uint8)
    return Frame(can_id(MSG_TEMPERATURE + finger, device), t.tobytes())


def decode_temperature(data: bytes) -> np.ndarray:
    if len(data) != 4:
        raise ValueError(f"temperature payload must be 4 bytes (uint8 per joint), got {len(data)}")
    return np.frombuffer(bytes(data), dtype=np.uint8).astype(np.float64)


@dataclass(frozen=True)
class HandInfo:
    """Decoded hand-info reply (7 bytes)."""

    hardware_version: int
    firmware_version: int
    hand_type: int          # 0 right, 1 left
    temperature_c: int
    status: int

    @property
    def is_v4(self) -> bool:
        return (self.hardware_version >> 8) == 4

    @property
    def pwm_per_unit_torque(self) -> float:
        """1200 on the 12 V V4 (hardware byte1 == 4), 800 on older 8 V hands."""
        return C.PWM_PER_UNIT_TORQUE_V4 if self.is_v4 else 800.0

    @property
    def servo_on(self) -> bool:
        return bool(self.status & STATUS_SERVO_ON)

    def encode(self, device: int = 0) -> Frame:
        data = (int(self.hardware_version).to_bytes(2, "little") + int(self.firmware_version).to_bytes(2, "little")
                + bytes([self.hand_type & 0xFF, self.temperature_c & 0xFF, self.status & 0xFF]))
        return Frame(can_id(MSG_HAND_INFO, device), data)


def decode_hand_info(data: bytes) -> HandInfo:
    if len(data) < 7:
        raise ValueError(f"hand-info reply must have 7 bytes, got {len(data)}")
    d = bytes(data)
    return HandInfo(int.from_bytes(d[0:2], "little"), int.from_bytes(d[2:4], "little"), d[4], d[5], d[6])


def serial_number(text: str, device: int = 0) -> Frame:
    return Frame(can_id(MSG_SERIAL, device), text.encode("ascii")[:8].ljust(8, b" "))


def decode_serial(data: bytes) -> str:
    """8 ASCII bytes; the vendor prints them after "SAH040"."""
    return bytes(data).decode("ascii", errors="replace").strip(" \0")


# --------------------------------------------------------------------------------------------
HOST_TO_HAND = frozenset({MSG_SYSTEM_ON, MSG_SYSTEM_OFF, MSG_PERIOD} | {MSG_TORQUE + f for f in range(4)})


def is_host_command(msg_id: int) -> bool:
    """True for messages only a host sends (a second sender of these is a foreign transmitter)."""
    return msg_id in HOST_TO_HAND

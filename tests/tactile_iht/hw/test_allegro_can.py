"""Allegro V4 CAN codec against the captured frames in the facts, and round trips."""
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.hw import allegro_can as P
from tactile_iht.pd import torque_to_pwm


def test_ids():
    assert P.system_on().can_id == 0x100 and P.system_off().can_id == 0x104
    assert [P.torque(f, np.zeros(4)).can_id for f in range(4)] == [0x180, 0x184, 0x188, 0x18C]
    assert P.period(3).can_id == 0x204
    assert P.request(P.MSG_HAND_INFO) == P.Frame(0x200, b"", True)
    assert P.request(P.MSG_SERIAL).can_id == 0x220
    assert [P.can_id(P.MSG_POSITION + f) for f in range(4)] == [0x080, 0x084, 0x088, 0x08C]
    assert [P.can_id(P.MSG_TEMPERATURE + f) for f in range(4)] == [0x0E0, 0x0E4, 0x0E8, 0x0EC]
    assert P.can_id(P.MSG_SYSTEM_ON, device=2) == 0x102 and P.split_id(0x18E) == (0x63, 2)


def test_captured_torque_frame_is_600_pwm_half_torque():
    data = bytes.fromhex("5802050000000000")
    pwm = P.decode_int16x4(data)
    assert pwm.tolist() == [600, 5, 0, 0]
    assert pwm[0] / C.PWM_PER_UNIT_TORQUE_V4 == 0.5
    # and the driver's encoder writes the same bytes for 600 PWM
    assert P.torque(0, np.array([600, 5, 0, 0])).data == data


def test_half_normalised_torque_encodes_to_58_02_before_the_joint_clamp():
    tau = np.zeros(16); tau[5] = 0.5 * C.NM_PER_UNIT_TORQUE    # middle proximal: PWM limit 675
    pwm = torque_to_pwm(tau, unit_torque_limit=1.0)
    assert pwm[5] == 600
    assert P.torque_frames(pwm)[1].data[2:4] == bytes.fromhex("5802")


def test_captured_position_bytes():
    ticks = P.decode_int16x4(bytes.fromhex("CAFD000000000000"))
    assert ticks[0] == -566
    assert P.ticks_to_rad(ticks)[0] == pytest.approx(-0.0502, abs=1e-4)
    assert C.RAD_PER_TICK == pytest.approx(8.8765e-5, rel=1e-4)


def test_position_round_trip():
    q = np.array([0.1, -0.2, 1.5, -1.0])
    f = P.position(2, q)
    assert f.can_id == 0x088
    np.testing.assert_allclose(P.ticks_to_rad(P.decode_int16x4(f.data)), q, atol=C.RAD_PER_TICK / 2 + 1e-12)


def test_captured_hand_info():
    info = P.decode_hand_info(bytes.fromhex("02040604003C05"))
    assert (info.hardware_version, info.firmware_version, info.hand_type, info.temperature_c, info.status) == \
        (0x0402, 0x0406, 0, 60, 0x05)
    assert info.is_v4 and info.pwm_per_unit_torque == 1200.0 and info.servo_on
    assert info.encode().data == bytes.fromhex("02040604003C05")
    assert not (info.status & P.STATUS_FAULT_MASK_DEFAULT)     # the captured working hand is not faulted


def test_period_serial_temperature():
    assert P.period(3, 0, 500).data == bytes.fromhex("03000000F401")
    assert P.decode_period(bytes.fromhex("03000000F401")) == (3, 0, 500)
    assert P.decode_period(bytes.fromhex("0300")) == (3, 0, 0)
    assert P.decode_serial(P.serial_number("12345678").data) == "12345678"
    assert P.decode_temperature(bytes([35, 36, 0xF6, 40])).tolist() == [35, 36, 246, 40]


def test_bad_payloads():
    with pytest.raises(ValueError, match="8 payload"):
        P.decode_int16x4(b"\x00\x01")
    with pytest.raises(ValueError, match="4 PWM"):
        P.torque(0, np.zeros(3))
    with pytest.raises(ValueError, match="device_id"):
        P.can_id(0x40, 4)
    assert P.is_host_command(0x60) and not P.is_host_command(0x20)

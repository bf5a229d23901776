"""DualShock 4 and DualSense: report parsing and rumble encoding, on byte-exact reports
written from the documented layouts.

Byte positions count the report ID as byte 0. Sources: Linux hid-playstation.c, SDL
SDL_hidapi_ps5.c. CRCs: zlib CRC-32 over a seed byte (0xA1 input, 0xA2 output) followed
by the report without its last 4 bytes, stored little endian.
"""

from __future__ import annotations

import zlib

import pytest

from pliant.client.input.gamepad_reports import report_transport
from pliant.client.input.gamepad_sony import (
    dualsense_rumble,
    dualshock4_rumble,
    parse_dualsense,
    parse_dualshock4,
)
from pliant.client.input.gamepad_state import Button, ControllerKind, ReportError, Transport


def crc_ok(report: bytes, seed: int) -> bool:
    return zlib.crc32(bytes([seed]) + report[:-4]) == int.from_bytes(report[-4:], "little")


# --------------------------------------------------------------------- DualShock 4

# USB 0x01: LX=00 LY=80 RX=FF RY=00 | buttons 22 (cross, hat E) 0A (R1, R2) 05 (PS, counter 1)
# | L2=00 R2=FF | then timestamp, IMU, touch: zeros.
DS4_USB = bytes([0x01, 0x00, 0x80, 0xFF, 0x00, 0x22, 0x0A, 0x05, 0x00, 0xFF]) + bytes(54)

# Bluetooth 0x11: ID, 2 reserved (C0 00), then the same common part: sticks centred, no
# buttons (hat 8 = released), L2=80 R2=40, zeros up to byte 73, CRC-32 in bytes 74..77.
DS4_BT = (
    bytes([0x11, 0xC0, 0x00, 0x80, 0x80, 0x80, 0x80, 0x08, 0x00, 0x00, 0x80, 0x40])
    + bytes(62)
    + bytes([0xA1, 0x00, 0xC7, 0x8E])
)


def test_dualshock4_usb() -> None:
    assert len(DS4_USB) == 64
    s = parse_dualshock4(DS4_USB)
    assert s.left_trigger == 0.0 and s.right_trigger == 1.0
    assert s.left_stick == (-1.0, 0.0)
    assert s.right_stick == (1.0, 1.0)  # RY = 0 is fully up
    assert s.buttons == {
        Button.SOUTH,
        Button.DPAD_RIGHT,
        Button.RIGHT_SHOULDER,
        Button.RIGHT_TRIGGER,
        Button.GUIDE,
    }
    assert report_transport(ControllerKind.DUALSHOCK4, DS4_USB) is Transport.USB


def test_dualshock4_bluetooth_with_crc() -> None:
    assert len(DS4_BT) == 78 and crc_ok(DS4_BT, 0xA1)
    s = parse_dualshock4(DS4_BT)
    assert s.left_trigger == pytest.approx(128 / 255) and s.right_trigger == pytest.approx(64 / 255)
    assert s.buttons == frozenset() and s.left_stick == (0.0, 0.0)
    assert report_transport(ControllerKind.DUALSHOCK4, DS4_BT) is Transport.BLUETOOTH


def test_dualshock4_bluetooth_bad_crc_is_rejected() -> None:
    broken = bytearray(DS4_BT)
    broken[10] ^= 0x01
    with pytest.raises(ReportError, match="CRC"):
        parse_dualshock4(bytes(broken))


def test_dualshock4_bluetooth_minimal_report() -> None:
    # 10 bytes before the host reads feature report 0x05: ID + first 9 common bytes.
    s = parse_dualshock4(bytes([0x01, 0x80, 0x80, 0x80, 0x80, 0x88, 0x00, 0x00, 0x00, 0x80]))
    assert s.buttons == {Button.NORTH}
    assert s.right_trigger == pytest.approx(128 / 255)
    short = bytes([0x01, 0x80, 0x80, 0x80, 0x80, 0x08, 0x00, 0x00, 0x00, 0x00])
    assert report_transport(ControllerKind.DUALSHOCK4, short) is Transport.BLUETOOTH


def test_dualshock4_rejects_short_and_foreign_reports() -> None:
    with pytest.raises(ReportError):
        parse_dualshock4(bytes([0x01, 0x80, 0x80]))
    with pytest.raises(ReportError):
        parse_dualshock4(bytes([0x11]) + bytes(20))
    with pytest.raises(ReportError):
        parse_dualshock4(bytes([0x05]) + bytes(63))
    with pytest.raises(ReportError):
        parse_dualshock4(b"")


# ----------------------------------------------------------------------- DualSense

# USB 0x01: sticks centred | L2=00 R2=FF | seq 2A | buttons 84 (triangle, hat S) 20 (options)
# 04 (mute) 00 | zeros.
DS_USB = bytes([0x01, 0x80, 0x80, 0x80, 0x80, 0x00, 0xFF, 0x2A, 0x84, 0x20, 0x04, 0x00]) + bytes(52)

# Bluetooth 0x31: ID, tag 01 | LX=FF LY=00 RX=80 RY=80 | L2=FF R2=00 | seq 01 | buttons 18
# (square, hat released) 01 (L1) 02 (touchpad) 00 | zeros | CRC-32.
DS_BT = (
    bytes([0x31, 0x01, 0xFF, 0x00, 0x80, 0x80, 0xFF, 0x00, 0x01, 0x18, 0x01, 0x02, 0x00])
    + bytes(61)
    + bytes([0x28, 0x06, 0xF0, 0xA9])
)


def test_dualsense_usb() -> None:
    assert len(DS_USB) == 64
    s = parse_dualsense(DS_USB)
    assert s.right_trigger == 1.0 and s.left_trigger == 0.0
    assert s.buttons == {Button.NORTH, Button.DPAD_DOWN, Button.START, Button.MUTE}
    assert report_transport(ControllerKind.DUALSENSE, DS_USB) is Transport.USB


def test_dualsense_bluetooth_with_crc() -> None:
    assert len(DS_BT) == 78 and crc_ok(DS_BT, 0xA1)
    s = parse_dualsense(DS_BT)
    assert s.left_trigger == 1.0 and s.right_trigger == 0.0
    assert s.left_stick == (1.0, 1.0)
    assert s.buttons == {Button.WEST, Button.LEFT_SHOULDER, Button.TOUCHPAD}
    broken = DS_BT[:-1] + bytes([DS_BT[-1] ^ 0xFF])
    with pytest.raises(ReportError, match="CRC"):
        parse_dualsense(broken)


def test_dualsense_bluetooth_simple_report() -> None:
    # SDL PS5SimpleStatePacket_t: sticks, 3 button bytes, L2, R2.
    s = parse_dualsense(bytes([0x01, 0x80, 0x80, 0x80, 0x80, 0x08, 0x00, 0x00, 0x00, 0xC0]))
    assert s.right_trigger == pytest.approx(192 / 255) and s.buttons == frozenset()


# -------------------------------------------------------------------------- rumble


def test_dualshock4_usb_rumble() -> None:
    # 05 | valid_flag0 01 (motor) | flag1 00 | reserved 00 | right (weak) 80 | left FF | zeros.
    assert dualshock4_rumble(1.0, 0.5, bluetooth=False) == (
        bytes([0x05, 0x01, 0x00, 0x00, 0x80, 0xFF]) + bytes(26)
    )


def test_dualshock4_bluetooth_rumble_has_crc() -> None:
    # 11 | hw_control C4 (HID, CRC, 4 ms) | audio 00 | flag0 01 | 00 | 00 | right 00 | left FF.
    expected = (
        bytes([0x11, 0xC4, 0x00, 0x01, 0x00, 0x00, 0x00, 0xFF])
        + bytes(66)
        + bytes([0x35, 0x4C, 0xB6, 0x7C])
    )
    report = dualshock4_rumble(1.0, 0.0, bluetooth=True)
    assert report == expected and crc_ok(report, 0xA2)


def test_dualshock4_rumble_with_lightbar() -> None:
    report = dualshock4_rumble(0.0, 0.0, bluetooth=False, lightbar=(0, 0, 64))
    assert report[:9] == bytes([0x05, 0x03, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40])


def test_dualsense_usb_rumble() -> None:
    # 02 | valid_flag0 03 (compatible vibration, haptics select) | flag1 00 | right 80 | left FF.
    assert dualsense_rumble(1.0, 0.5, bluetooth=False) == (
        bytes([0x02, 0x03, 0x00, 0x80, 0xFF]) + bytes(58)
    )
    v2 = dualsense_rumble(1.0, 0.5, bluetooth=False, vibration_v2=True)
    assert v2[:5] == bytes([0x02, 0x02, 0x00, 0x80, 0xFF]) and v2[39] == 0x04  # valid_flag2


def test_dualsense_bluetooth_rumble_has_crc() -> None:
    # 31 | seq_tag 30 (sequence 3) | tag 10 | flag0 03 | flag1 00 | right 80 | left FF | CRC.
    expected = (
        bytes([0x31, 0x30, 0x10, 0x03, 0x00, 0x80, 0xFF])
        + bytes(67)
        + bytes([0xCF, 0x9C, 0x0E, 0xCE])
    )
    report = dualsense_rumble(1.0, 0.5, bluetooth=True, seq=3)
    assert report == expected and crc_ok(report, 0xA2)

"""Report parsing and rumble encoding on byte-exact reports written from the documented layouts.

Byte positions count the report ID as byte 0. Sources: Linux hid-playstation.c,
hid-microsoft.c, hid-nintendo.c; SDL SDL_hidapi_xboxone.c, SDL_hidapi_ps5.c; dekuNukem's
Nintendo_Switch_Reverse_Engineering. CRCs: zlib CRC-32 over a seed byte (0xA1 input,
0xA2 output) followed by the report without its last 4 bytes, stored little endian.
"""

from __future__ import annotations

import zlib

import pytest

from pliant.client.input.gamepad_reports import (
    Button,
    ControllerKind,
    ReportError,
    Transport,
    dualsense_rumble,
    dualshock4_rumble,
    identify,
    parse_dualsense,
    parse_dualshock4,
    parse_report,
    parse_switch_pro,
    parse_xbox_bluetooth,
    report_transport,
    switch_pro_init_reports,
    switch_pro_rumble,
    switch_rumble_motor,
    xbox_bluetooth_rumble,
)


def zeros(n: int) -> bytes:
    return bytes(n)


def crc_ok(report: bytes, seed: int) -> bool:
    return zlib.crc32(bytes([seed]) + report[:-4]) == int.from_bytes(report[-4:], "little")


# --------------------------------------------------------------------- DualShock 4

# USB 0x01: LX=00 LY=80 RX=FF RY=00 | buttons 22 (cross, hat E) 0A (R1, R2) 05 (PS, counter 1)
# | L2=00 R2=FF | then timestamp, IMU, touch: zeros.
DS4_USB = bytes([0x01, 0x00, 0x80, 0xFF, 0x00, 0x22, 0x0A, 0x05, 0x00, 0xFF]) + zeros(54)

# Bluetooth 0x11: ID, 2 reserved (C0 00), then the same common part: sticks centred, no
# buttons (hat 8 = released), L2=80 R2=40, zeros up to byte 73, CRC-32 in bytes 74..77.
DS4_BT = (
    bytes([0x11, 0xC0, 0x00, 0x80, 0x80, 0x80, 0x80, 0x08, 0x00, 0x00, 0x80, 0x40])
    + zeros(62)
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
        parse_dualshock4(bytes([0x11]) + zeros(20))
    with pytest.raises(ReportError):
        parse_dualshock4(bytes([0x05]) + zeros(63))
    with pytest.raises(ReportError):
        parse_dualshock4(b"")


# ----------------------------------------------------------------------- DualSense

# USB 0x01: sticks centred | L2=00 R2=FF | seq 2A | buttons 84 (triangle, hat S) 20 (options)
# 04 (mute) 00 | zeros.
DS_USB = bytes([0x01, 0x80, 0x80, 0x80, 0x80, 0x00, 0xFF, 0x2A, 0x84, 0x20, 0x04, 0x00]) + zeros(52)

# Bluetooth 0x31: ID, tag 01 | LX=FF LY=00 RX=80 RY=80 | L2=FF R2=00 | seq 01 | buttons 18
# (square, hat released) 01 (L1) 02 (touchpad) 00 | zeros | CRC-32.
DS_BT = (
    bytes([0x31, 0x01, 0xFF, 0x00, 0x80, 0x80, 0xFF, 0x00, 0x01, 0x18, 0x01, 0x02, 0x00])
    + zeros(61)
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


# ------------------------------------------------------------------------------ Xbox

# Series controller, 17 bytes: LX=0000 LY=8000 RX=FFFF RY=0000 (LE) | LT=0000 RT=03FF |
# hat 03 (east) | 11 (A, Y) | 0C (view, menu) | 01 (share).
XBOX_17 = bytes(
    [0x01, 0x00, 0x00, 0x00, 0x80, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x00, 0xFF, 0x03]
) + bytes([0x03, 0x11, 0x0C, 0x01])


def test_xbox_bluetooth_series_report() -> None:
    s = parse_xbox_bluetooth(XBOX_17, has_share_button=True)
    assert s is not None
    assert s.left_trigger == 0.0 and s.right_trigger == 1.0
    assert s.left_stick == (-1.0, 0.0) and s.right_stick == (1.0, 1.0)
    assert s.buttons == {
        Button.SOUTH,
        Button.NORTH,
        Button.BACK,
        Button.START,
        Button.SHARE,
        Button.DPAD_RIGHT,
    }
    # Without a Share button (One S, Elite 2) byte 16 bit 0 is a second View bit.
    other = parse_xbox_bluetooth(XBOX_17)
    assert other is not None and Button.SHARE not in other.buttons and Button.BACK in other.buttons
    via_dispatch = parse_report(ControllerKind.XBOX_WIRELESS, XBOX_17, product_id=0x0B13)
    assert via_dispatch == s


def test_xbox_bluetooth_ten_bit_triggers() -> None:
    report = bytearray(XBOX_17)
    report[9:13] = bytes([0xFF, 0x01, 0x00, 0x02])  # LT = 0x1FF, RT = 0x200
    s = parse_xbox_bluetooth(bytes(report))
    assert s is not None
    assert s.left_trigger == pytest.approx(511 / 1023)
    assert s.right_trigger == pytest.approx(512 / 1023)


def test_xbox_bluetooth_old_16_byte_report() -> None:
    # Firmware 3.1: byte 14 = 41 (A, view), byte 15 = 02 (right stick); hat 00 = centred.
    report = bytes([0x01] + [0x00, 0x80] * 4 + [0x00, 0x00, 0x00, 0x00, 0x00, 0x41, 0x02])
    s = parse_xbox_bluetooth(report)
    assert s is not None and s.buttons == {Button.SOUTH, Button.BACK, Button.RIGHT_STICK}


def test_xbox_other_reports() -> None:
    assert parse_xbox_bluetooth(bytes([0x04, 0x8E])) is None  # battery
    assert parse_xbox_bluetooth(bytes([0x02, 0x01])) is None  # guide packet
    with pytest.raises(ReportError):
        parse_xbox_bluetooth(bytes([0x01, 0x00, 0x80]))


# ------------------------------------------------------------------------ Switch Pro

# 0x30: timer 5A, battery 8E | buttons 88 (A, ZR) 12 (plus, home) 42 (up, L) | left stick
# x=2000 y=3500: D0 C7 DA | right stick x=500 y=2000: F4 01 7D | vibrator 00 | IMU zeros.
SWITCH_30 = bytes(
    [0x30, 0x5A, 0x8E, 0x88, 0x12, 0x42, 0xD0, 0xC7, 0xDA, 0xF4, 0x01, 0x7D, 0x00]
) + zeros(36)


def test_switch_pro_full_report() -> None:
    s = parse_switch_pro(SWITCH_30)
    assert s is not None
    assert s.right_trigger == 1.0 and s.left_trigger == 0.0  # ZR down, ZL up: digital
    assert s.left_stick == (0.0, 1.0) and s.right_stick == (-1.0, 0.0)
    assert s.buttons == {
        Button.EAST,
        Button.RIGHT_TRIGGER,
        Button.START,
        Button.GUIDE,
        Button.DPAD_UP,
        Button.LEFT_SHOULDER,
    }
    assert parse_switch_pro(bytes([0x81, 0x02])) is None  # USB command reply
    with pytest.raises(ReportError):
        parse_switch_pro(SWITCH_30[:10])


# -------------------------------------------------------------------------- rumble


def test_dualshock4_usb_rumble() -> None:
    # 05 | valid_flag0 01 (motor) | flag1 00 | reserved 00 | right (weak) 80 | left FF | zeros.
    assert dualshock4_rumble(1.0, 0.5, bluetooth=False) == (
        bytes([0x05, 0x01, 0x00, 0x00, 0x80, 0xFF]) + zeros(26)
    )


def test_dualshock4_bluetooth_rumble_has_crc() -> None:
    # 11 | hw_control C4 (HID, CRC, 4 ms) | audio 00 | flag0 01 | 00 | 00 | right 00 | left FF.
    expected = (
        bytes([0x11, 0xC4, 0x00, 0x01, 0x00, 0x00, 0x00, 0xFF])
        + zeros(66)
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
        bytes([0x02, 0x03, 0x00, 0x80, 0xFF]) + zeros(58)
    )
    v2 = dualsense_rumble(1.0, 0.5, bluetooth=False, vibration_v2=True)
    assert v2[:5] == bytes([0x02, 0x02, 0x00, 0x80, 0xFF]) and v2[39] == 0x04  # valid_flag2


def test_dualsense_bluetooth_rumble_has_crc() -> None:
    # 31 | seq_tag 30 (sequence 3) | tag 10 | flag0 03 | flag1 00 | right 80 | left FF | CRC.
    expected = (
        bytes([0x31, 0x30, 0x10, 0x03, 0x00, 0x80, 0xFF])
        + zeros(67)
        + bytes([0xCF, 0x9C, 0x0E, 0xCE])
    )
    report = dualsense_rumble(1.0, 0.5, bluetooth=True, seq=3)
    assert report == expected and crc_ok(report, 0xA2)


def test_xbox_bluetooth_rumble() -> None:
    # 03 | enable 0F | LT 00 RT 00 | strong 64 (100 %) weak 32 (50 %) | 20 x 10 ms | 00 00.
    assert xbox_bluetooth_rumble(1.0, 0.5, 0.2) == bytes(
        [0x03, 0x0F, 0x00, 0x00, 0x64, 0x32, 0x14, 0x00, 0x00]
    )
    assert xbox_bluetooth_rumble(1.0, 1.0, 10.0)[6] == 0xFF  # one pulse is at most 2.55 s
    with pytest.raises(ValueError):
        xbox_bluetooth_rumble(1.0, 1.0, -1.0)


def test_switch_rumble_motor_matches_the_published_table() -> None:
    # Rows (high, low) of hid-nintendo's joycon_rumble_amplitudes / rumble_data_table.md at
    # 160 Hz low band (lf 0x40) and 320 Hz high band (hf 0x0100): bytes are
    # [hf & FF, hf >> 8 + high, lf + low >> 8, low & FF].
    assert switch_rumble_motor(0.0) == bytes([0x00, 0x01, 0x40, 0x40])  # {0x00, 0x0040}
    assert switch_rumble_motor(0.010) == bytes([0x00, 0x03, 0xC0, 0x40])  # {0x02, 0x8040}
    assert switch_rumble_motor(0.117) == bytes([0x00, 0x21, 0x40, 0x48])  # {0x20, 0x0048}
    assert switch_rumble_motor(0.235) == bytes([0x00, 0x43, 0xC0, 0x50])  # {0x42, 0x8050}
    assert switch_rumble_motor(0.501) == bytes([0x00, 0x89, 0x40, 0x62])  # {0x88, 0x0062}
    assert switch_rumble_motor(1.0) == bytes([0x00, 0xC9, 0x40, 0x72])  # {0xc8, 0x0072}
    # Frequency rows {0x0000, 0x01, 41 Hz} (low band) and {0xfc01, .., 1253 Hz} (high band).
    assert switch_rumble_motor(0.0, low_hz=41.0, high_hz=1253.0) == bytes([0xFC, 0x01, 0x01, 0x40])


def test_switch_pro_rumble_report() -> None:
    # 10 | counter 5 | left actuator (strong) | right actuator (weak)
    assert switch_pro_rumble(1.0, 0.0, 5) == bytes(
        [0x10, 0x05, 0x00, 0xC9, 0x40, 0x72, 0x00, 0x01, 0x40, 0x40]
    )


def test_switch_pro_init_reports() -> None:
    neutral = [0x00, 0x01, 0x40, 0x40] * 2
    mode = bytes([0x01, 0x00, *neutral, 0x03, 0x30])  # subcommand 03: report mode 0x30
    vibration = bytes([0x01, 0x01, *neutral, 0x48, 0x01])  # subcommand 48: vibration on
    usb = [bytes([0x80, 0x02]), bytes([0x80, 0x03]), bytes([0x80, 0x02]), bytes([0x80, 0x04])]
    assert switch_pro_init_reports(Transport.USB) == [*usb, mode, vibration]
    assert switch_pro_init_reports(Transport.BLUETOOTH) == [mode, vibration]


def test_identify_known_controllers() -> None:
    for vid, pid, kind in [
        (0x054C, 0x05C4, ControllerKind.DUALSHOCK4),
        (0x054C, 0x09CC, ControllerKind.DUALSHOCK4),
        (0x054C, 0x0CE6, ControllerKind.DUALSENSE),
        (0x054C, 0x0DF2, ControllerKind.DUALSENSE),
        (0x045E, 0x0B13, ControllerKind.XBOX_WIRELESS),
        (0x045E, 0x0B05, ControllerKind.XBOX_WIRELESS),
        (0x045E, 0x0B22, ControllerKind.XBOX_WIRELESS),
        (0x045E, 0x02E0, ControllerKind.XBOX_WIRELESS),
        (0x045E, 0x02FD, ControllerKind.XBOX_WIRELESS),
        (0x057E, 0x2009, ControllerKind.SWITCH_PRO),
    ]:
        model = identify(vid, pid)
        assert model is not None and model.kind is kind
    assert identify(0x046D, 0xC31C) is None

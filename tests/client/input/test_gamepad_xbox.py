"""Xbox Wireless Controller over Bluetooth: report parsing and rumble encoding, on
byte-exact reports written from the documented layouts.

Byte positions count the report ID as byte 0. Sources: Linux hid-microsoft.c, SDL
SDL_hidapi_xboxone.c.
"""

from __future__ import annotations

import pytest

from pliant.client.input.gamepad_reports import parse_report
from pliant.client.input.gamepad_state import Button, ControllerKind, ReportError
from pliant.client.input.gamepad_xbox import parse_xbox_bluetooth, xbox_bluetooth_rumble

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


def test_xbox_bluetooth_rumble() -> None:
    # 03 | enable 0F | LT 00 RT 00 | strong 64 (100 %) weak 32 (50 %) | 20 x 10 ms | 00 00.
    assert xbox_bluetooth_rumble(1.0, 0.5, 0.2) == bytes(
        [0x03, 0x0F, 0x00, 0x00, 0x64, 0x32, 0x14, 0x00, 0x00]
    )
    assert xbox_bluetooth_rumble(1.0, 1.0, 10.0)[6] == 0xFF  # one pulse is at most 2.55 s
    with pytest.raises(ValueError):
        xbox_bluetooth_rumble(1.0, 1.0, -1.0)

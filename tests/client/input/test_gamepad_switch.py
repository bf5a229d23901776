"""Switch Pro Controller: report parsing, HD rumble and start-up reports, on byte-exact
reports written from the documented layouts.

Byte positions count the report ID as byte 0. Sources: Linux hid-nintendo.c;
dekuNukem's Nintendo_Switch_Reverse_Engineering.
"""

from __future__ import annotations

import pytest

from pliant.client.input.gamepad_state import Button, ReportError, Transport
from pliant.client.input.gamepad_switch import (
    parse_switch_pro,
    switch_pro_init_reports,
    switch_pro_rumble,
    switch_rumble_motor,
)

# ------------------------------------------------------------------------ Switch Pro

# 0x30: timer 5A, battery 8E | buttons 88 (A, ZR) 12 (plus, home) 42 (up, L) | left stick
# x=2000 y=3500: D0 C7 DA | right stick x=500 y=2000: F4 01 7D | vibrator 00 | IMU zeros.
SWITCH_30 = bytes(
    [0x30, 0x5A, 0x8E, 0x88, 0x12, 0x42, 0xD0, 0xC7, 0xDA, 0xF4, 0x01, 0x7D, 0x00]
) + bytes(36)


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

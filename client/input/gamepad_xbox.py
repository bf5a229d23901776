"""Xbox Wireless Controller over Bluetooth: input parsing and rumble output, as pure functions.

Layouts: SDL ``src/joystick/hidapi/SDL_hidapi_xboxone.c``
(``HIDAPI_DriverXboxOneBluetooth_HandleStatePacket``, ``..._HandleButtons``,
``..._HandleButtons16``, the Bluetooth rumble packet) and Linux
``drivers/hid/hid-microsoft.c`` (``struct xb1s_ff_report``). Over USB these pads speak
GIP, not HID. Byte offsets count the report ID as byte 0.
"""

from __future__ import annotations

import math

from pliant.client.input.gamepad_state import (
    Button,
    GamepadState,
    ReportError,
    bits,
    clamp,
    hat,
    need,
    u16,
)

_XBOX_B14 = (
    (0x01, Button.SOUTH),
    (0x02, Button.EAST),
    (0x08, Button.WEST),
    (0x10, Button.NORTH),
    (0x40, Button.LEFT_SHOULDER),
    (0x80, Button.RIGHT_SHOULDER),
)
_XBOX_B15 = (
    (0x04, Button.BACK),
    (0x08, Button.START),
    (0x10, Button.GUIDE),
    (0x20, Button.LEFT_STICK),
    (0x40, Button.RIGHT_STICK),
)
# Firmware 3.1 (16-byte report, SDL HandleButtons16).
_XBOX16_B14 = (
    (0x01, Button.SOUTH),
    (0x02, Button.EAST),
    (0x04, Button.WEST),
    (0x08, Button.NORTH),
    (0x10, Button.LEFT_SHOULDER),
    (0x20, Button.RIGHT_SHOULDER),
    (0x40, Button.BACK),
    (0x80, Button.START),
)
_XBOX16_B15 = ((0x01, Button.LEFT_STICK), (0x02, Button.RIGHT_STICK))


def _axis16(v: int) -> float:
    """An unsigned 16-bit axis (32768 centre) to [-1, 1]."""
    return clamp((v - 32768) / 32767.0, -1.0, 1.0)


def parse_xbox_bluetooth(report: bytes, *, has_share_button: bool = False) -> GamepadState | None:
    """Xbox Wireless Controller, Bluetooth report 0x01 (16 to 20+ bytes).

    Bytes 1-8: LX, LY, RX, RY as unsigned 16-bit little endian (LY/RY grow downwards);
    9-10 and 11-12: LT and RT, 10 bits; 13: hat (1 = north, clockwise, 0 = centred);
    14-16: buttons. Reports 0x02 (guide button on old firmware) and 0x04 (battery)
    carry no state here and give None. has_share_button: byte 16 bit 0 is Share (Series
    controllers) rather than a second View bit.
    """
    if not report:
        raise ReportError("empty Xbox report")
    if report[0] in (0x02, 0x04):
        return None
    if report[0] != 0x01:
        raise ReportError(f"not an Xbox Bluetooth input report: ID 0x{report[0]:02x}")
    need(report, 16, "Xbox Bluetooth report 0x01")
    if len(report) == 16:
        pressed = bits(report[14], _XBOX16_B14) | bits(report[15], _XBOX16_B15)
    else:
        pressed = bits(report[14], _XBOX_B14) | bits(report[15], _XBOX_B15)
        if report[16] & 0x01:
            pressed.add(Button.SHARE if has_share_button else Button.BACK)
    h = report[13]
    return GamepadState(
        left_trigger=(u16(report, 9) & 0x3FF) / 1023.0,
        right_trigger=(u16(report, 11) & 0x3FF) / 1023.0,
        buttons=frozenset(pressed) | (hat(h - 1) if h else frozenset()),
        left_stick=(_axis16(u16(report, 1)), -_axis16(u16(report, 3))),
        right_stick=(_axis16(u16(report, 5)), -_axis16(u16(report, 7))),
    )


XBOX_RUMBLE_MAX_PULSE_S = 2.55  # one pulse lasts at most 255 x 10 ms


def xbox_bluetooth_rumble(strong: float, weak: float, duration_s: float) -> bytes:
    """Xbox Bluetooth output report 0x03 (9 B), struct xb1s_ff_report of hid-microsoft.c.

    Bytes: ID, enable (0x0F: all four actuators, as SDL), magnitude of left trigger,
    right trigger, strong (left) and weak (right) motor in 0..100, pulse length in 10 ms
    (at most 2.55 s), then two zero bytes (no delay, no repetition; hid-microsoft names
    them start_delay and loop_count, the controller's descriptor reportedly swaps them,
    zero means the same either way).
    """
    if not math.isfinite(duration_s) or duration_s < 0:
        raise ValueError(f"rumble duration must be >= 0 s, got {duration_s}")
    ticks = min(255, math.ceil(duration_s * 100 - 1e-9))
    return bytes(
        (0x03, 0x0F, 0, 0, round(clamp(strong, 0, 1) * 100), round(clamp(weak, 0, 1) * 100))
    ) + bytes((ticks, 0, 0))

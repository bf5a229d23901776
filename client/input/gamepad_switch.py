"""Nintendo Switch Pro Controller: input parsing, HD rumble and the start-up reports, as
pure functions.

Layouts: Linux ``drivers/hid/hid-nintendo.c`` (``struct joycon_input_report``,
``JC_BTN_*``, ``joycon_map_stick_val``, ``joycon_encode_rumble``, ``joycon_send_usb``,
``joycon_subcmd_request``) and dekuNukem, *Nintendo_Switch_Reverse_Engineering*
(``bluetooth_hid_notes.md``, ``rumble_data_table.md``). Byte offsets count the report
ID as byte 0.
"""

from __future__ import annotations

import math

from pliant.client.input.gamepad_state import (
    Button,
    GamepadState,
    ReportError,
    Transport,
    bits,
    clamp,
    need,
)

# hid-nintendo.c JC_BTN_*: bytes 3 (right), 4 (shared), 5 (left) of the standard report.
_NS_B3 = (
    (0x01, Button.WEST),  # Y
    (0x02, Button.NORTH),  # X
    (0x04, Button.SOUTH),  # B
    (0x08, Button.EAST),  # A
    (0x40, Button.RIGHT_SHOULDER),  # R
    (0x80, Button.RIGHT_TRIGGER),  # ZR
)
_NS_B4 = (
    (0x01, Button.BACK),  # Minus
    (0x02, Button.START),  # Plus
    (0x04, Button.RIGHT_STICK),
    (0x08, Button.LEFT_STICK),
    (0x10, Button.GUIDE),  # Home
    (0x20, Button.SHARE),  # Capture
)
_NS_B5 = (
    (0x01, Button.DPAD_DOWN),
    (0x02, Button.DPAD_UP),
    (0x04, Button.DPAD_RIGHT),
    (0x08, Button.DPAD_LEFT),
    (0x40, Button.LEFT_SHOULDER),  # L
    (0x80, Button.LEFT_TRIGGER),  # ZL
)
#: Stick calibration used when the factory values are not read from SPI flash
#: (hid-nintendo.c DFLT_STICK_CAL_CEN / _MAX / _MIN), raw 12-bit units.
SWITCH_STICK_CENTRE, SWITCH_STICK_MAX, SWITCH_STICK_MIN = 2000, 3500, 500


def _switch_axis(raw: int) -> float:
    c = SWITCH_STICK_CENTRE
    span = (SWITCH_STICK_MAX - c) if raw > c else (c - SWITCH_STICK_MIN)
    return clamp((raw - c) / span, -1.0, 1.0)


def _switch_stick(report: bytes, i: int) -> tuple[float, float]:
    """Two 12-bit values packed in 3 bytes: x = b0 | (b1 & 0xF) << 8, y = b1 >> 4 | b2 << 4."""
    x = report[i] | ((report[i + 1] & 0x0F) << 8)
    y = (report[i + 1] >> 4) | (report[i + 2] << 4)
    return (_switch_axis(x), _switch_axis(y))  # raw y grows upwards already


def parse_switch_pro(report: bytes) -> GamepadState | None:
    """Switch Pro Controller standard report 0x30 (also 0x31, 0x21: same first 13 bytes).

    Byte 1 timer, 2 battery/connection, 3-5 buttons, 6-8 and 9-11 left/right stick. ZL and
    ZR are digital and give triggers of 0 or 1. Other reports (0x81 USB replies, 0x3F
    simple mode) give None: the manager switches the controller to mode 0x30.
    """
    if not report:
        raise ReportError("empty Switch Pro report")
    if report[0] not in (0x30, 0x31, 0x21):
        return None
    need(report, 13, f"Switch Pro report 0x{report[0]:02x}")
    b3, b4, b5 = report[3], report[4], report[5]
    pressed = bits(b3, _NS_B3) | bits(b4, _NS_B4) | bits(b5, _NS_B5)
    return GamepadState(
        left_trigger=1.0 if b5 & 0x80 else 0.0,
        right_trigger=1.0 if b3 & 0x80 else 0.0,
        buttons=frozenset(pressed),
        left_stick=_switch_stick(report, 6),
        right_stick=_switch_stick(report, 9),
    )


SWITCH_RUMBLE_LOW_HZ, SWITCH_RUMBLE_HIGH_HZ = 160.0, 320.0  # hid-nintendo defaults
SWITCH_RUMBLE_NEUTRAL = bytes((0x00, 0x01, 0x40, 0x40))


def _switch_amp_index(amplitude: float) -> int:
    """Amplitude (0..1) to the 0..100 index of rumble_data_table.md.

    Above 0.12 the table follows the formulas given there (32 log2(8.7 a) above 0.23,
    16 log2(17 a) between); below, 4 log2(a) + 28 reproduces its rows (the same rows as
    hid-nintendo's joycon_rumble_amplitudes).
    """
    a = clamp(amplitude, 0.0, 1.0)
    if a <= 0.0:
        return 0
    if a > 0.23:
        i = round(32 * math.log2(8.7 * a))
    elif a > 0.12:
        i = round(16 * math.log2(17 * a))
    else:
        i = round(4 * math.log2(a) + 28)
    return int(clamp(i, 0, 100))


def switch_rumble_motor(
    amplitude: float, low_hz: float = SWITCH_RUMBLE_LOW_HZ, high_hz: float = SWITCH_RUMBLE_HIGH_HZ
) -> bytes:
    """4 bytes of HD rumble for one actuator (hid-nintendo joycon_encode_rumble).

    Frequencies encode as e = round(32 log2(f / 10 Hz)): high band hf = (e - 0x60) * 4
    (9 bits), low band lf = e - 0x40 (7 bits). With amplitude index i:
    [hf & 0xFF, hf >> 8 | 2 i, lf | 0x80 (i odd), 0x40 + i // 2].
    """
    hf = (round(32 * math.log2(high_hz / 10.0)) - 0x60) * 4
    lf = round(32 * math.log2(low_hz / 10.0)) - 0x40
    if not (0x04 <= hf <= 0x1FC and 0x01 <= lf <= 0x7F):
        raise ValueError(f"rumble frequencies {low_hz} / {high_hz} Hz are out of range")
    i = _switch_amp_index(amplitude)
    return bytes((hf & 0xFF, (hf >> 8) + 2 * i, lf + (0x80 if i & 1 else 0), 0x40 + (i >> 1)))


def switch_pro_rumble(strong: float, weak: float, counter: int) -> bytes:
    """Rumble-only output report 0x10 (10 B): ID, counter (0..15), left then right actuator.

    As hid-nintendo, strong goes to the left actuator and weak to the right one.
    """
    left, right = switch_rumble_motor(strong), switch_rumble_motor(weak)
    return bytes((0x10, counter & 0x0F)) + left + right


def switch_pro_subcommand(subcommand: int, args: bytes, counter: int) -> bytes:
    """Output report 0x01: ID, counter, 8 bytes of neutral rumble, subcommand ID, arguments."""
    return bytes((0x01, counter & 0x0F)) + SWITCH_RUMBLE_NEUTRAL * 2 + bytes((subcommand,)) + args


def switch_pro_init_reports(transport: Transport, first_counter: int = 0) -> list[bytes]:
    """Reports that put a Pro Controller in full report mode 0x30 with rumble enabled.

    Over USB (or an unknown link) first the USB commands of hid-nintendo's probe:
    handshake 0x80 0x02, 3 Mbit/s 0x80 0x03, handshake, no-timeout 0x80 0x04. Then
    subcommands 0x03 (report mode 0x30) and 0x48 (vibration on). Send them >= 25 ms apart.
    """
    out: list[bytes] = []
    if transport is not Transport.BLUETOOTH:
        out += [bytes((0x80, cmd)) for cmd in (0x02, 0x03, 0x02, 0x04)]
    out.append(switch_pro_subcommand(0x03, b"\x30", first_counter))
    out.append(switch_pro_subcommand(0x48, b"\x01", first_counter + 1))
    return out

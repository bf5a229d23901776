"""Sony DualShock 4 and DualSense: input parsing and rumble output, as pure functions.

Layouts: Linux ``drivers/hid/hid-playstation.c`` (structs
``dualshock4_input_report_{usb,bt}``, ``dualsense_input_report``,
``dualshock4_output_report_{usb,bt}``, ``dualsense_output_report_{usb,bt}``,
``ps_check_crc32``, ``DS4_OUTPUT_HWCTL_*``), and SDL
``src/joystick/hidapi/SDL_hidapi_ps5.c`` (``PS5SimpleStatePacket_t``: the short
Bluetooth report 0x01). Byte offsets count the report ID as byte 0.
"""

from __future__ import annotations

import zlib

from pliant.client.input.gamepad_state import (
    Button,
    GamepadState,
    ReportError,
    axis8,
    bits,
    clamp,
    hat,
    need,
)

PS_INPUT_CRC32_SEED = 0xA1
PS_OUTPUT_CRC32_SEED = 0xA2
DS4_USB_INPUT_SIZE, DS4_BT_INPUT_SIZE, PS_BT_MINIMAL_SIZE = 64, 78, 10
DS_USB_INPUT_SIZE, DS_BT_INPUT_SIZE = 64, 78
DS4_USB_OUTPUT_SIZE, DS4_BT_OUTPUT_SIZE = 32, 78
DS_USB_OUTPUT_SIZE, DS_BT_OUTPUT_SIZE = 63, 78

# hid-playstation.c DS_BUTTONS0_*, DS_BUTTONS1_*, DS_BUTTONS2_* (shared by the DS4).
_PS_BUTTONS0 = (
    (0x10, Button.WEST),
    (0x20, Button.SOUTH),
    (0x40, Button.EAST),
    (0x80, Button.NORTH),
)
_PS_BUTTONS1 = (
    (0x01, Button.LEFT_SHOULDER),
    (0x02, Button.RIGHT_SHOULDER),
    (0x04, Button.LEFT_TRIGGER),
    (0x08, Button.RIGHT_TRIGGER),
    (0x10, Button.BACK),
    (0x20, Button.START),
    (0x40, Button.LEFT_STICK),
    (0x80, Button.RIGHT_STICK),
)
_DS4_BUTTONS2 = ((0x01, Button.GUIDE), (0x02, Button.TOUCHPAD))  # bits 2-7: frame counter
_DS_BUTTONS2 = (*_DS4_BUTTONS2, (0x04, Button.MUTE))


def ps_crc32(seed: int, data: bytes) -> int:
    """CRC-32 (zlib's) of one seed byte followed by data, as hid-playstation's ps_check_crc32."""
    return zlib.crc32(bytes((seed,)) + data) & 0xFFFFFFFF


def _check_ps_crc(report: bytes, size: int) -> None:
    expected = int.from_bytes(report[size - 4 : size], "little")
    if ps_crc32(PS_INPUT_CRC32_SEED, report[: size - 4]) != expected:
        raise ReportError(f"report 0x{report[0]:02x}: CRC-32 mismatch")


def _ps_state(
    report: bytes,
    sticks: int,
    triggers: int,
    buttons: int,
    third: tuple[tuple[int, Button], ...] = _DS4_BUTTONS2,
) -> GamepadState:
    """Sony layout: LX LY RX RY at `sticks`, L2 R2 at `triggers`, 3 button bytes at `buttons`."""
    b0, b1, b2 = report[buttons], report[buttons + 1], report[buttons + 2]
    pressed = bits(b0, _PS_BUTTONS0) | bits(b1, _PS_BUTTONS1) | bits(b2, third)
    return GamepadState(
        left_trigger=report[triggers] / 255.0,
        right_trigger=report[triggers + 1] / 255.0,
        buttons=frozenset(pressed) | hat(b0 & 0x0F),
        left_stick=(axis8(report[sticks]), -axis8(report[sticks + 1])),
        right_stick=(axis8(report[sticks + 2]), -axis8(report[sticks + 3])),
    )


def parse_dualshock4(report: bytes) -> GamepadState:
    """DualShock 4: USB report 0x01 (64 B), Bluetooth 0x11 (78 B, CRC), Bluetooth 0x01 (10 B).

    The common part (struct dualshock4_input_report_common) starts after the report ID
    over USB and after report ID + 2 reserved bytes over Bluetooth: x, y, rx, ry,
    buttons[3], z (L2), rz (R2).
    """
    if not report:
        raise ReportError("empty DualShock 4 report")
    if report[0] == 0x11:
        need(report, DS4_BT_INPUT_SIZE, "DualShock 4 Bluetooth report 0x11")
        _check_ps_crc(report, DS4_BT_INPUT_SIZE)
        return _ps_state(report, sticks=3, triggers=10, buttons=7)
    if report[0] == 0x01:
        need(report, PS_BT_MINIMAL_SIZE, "DualShock 4 report 0x01")
        return _ps_state(report, sticks=1, triggers=8, buttons=5)
    raise ReportError(f"not a DualShock 4 input report: ID 0x{report[0]:02x}")


def parse_dualsense(report: bytes) -> GamepadState:
    """DualSense: USB report 0x01 (64 B), Bluetooth 0x31 (78 B, CRC), Bluetooth 0x01 (10 B).

    struct dualsense_input_report (x, y, rx, ry, z, rz, seq, buttons[4], ...) starts at
    byte 1 over USB and byte 2 over Bluetooth. Until the host reads feature report 0x05,
    Bluetooth sends the short 0x01 report, laid out like the DualShock 4's.
    """
    if not report:
        raise ReportError("empty DualSense report")
    if report[0] == 0x31:
        need(report, DS_BT_INPUT_SIZE, "DualSense Bluetooth report 0x31")
        _check_ps_crc(report, DS_BT_INPUT_SIZE)
        return _ps_state(report, sticks=2, triggers=6, buttons=9, third=_DS_BUTTONS2)
    if report[0] == 0x01 and len(report) >= DS_USB_INPUT_SIZE:
        return _ps_state(report, sticks=1, triggers=5, buttons=8, third=_DS_BUTTONS2)
    if report[0] == 0x01:
        need(report, PS_BT_MINIMAL_SIZE, "DualSense report 0x01")
        return _ps_state(report, sticks=1, triggers=8, buttons=5)
    raise ReportError(f"not a DualSense input report: ID 0x{report[0]:02x}")


def _motor(x: float) -> int:
    """A motor strength in [0, 1] to 0..255."""
    return round(clamp(x, 0.0, 1.0) * 255)


def _sign_ps_bt(buf: bytearray) -> bytes:
    crc = ps_crc32(PS_OUTPUT_CRC32_SEED, bytes(buf[:-4]))
    buf[-4:] = crc.to_bytes(4, "little")
    return bytes(buf)


def dualshock4_rumble(
    strong: float,
    weak: float,
    *,
    bluetooth: bool,
    lightbar: tuple[int, int, int] | None = None,
) -> bytes:
    """DualShock 4 output report: USB 0x05 (32 B) or Bluetooth 0x11 (78 B, CRC-32).

    strong drives the left (heavy) motor, weak the right one, each in [0, 1]. The
    Bluetooth report sets hw_control = HID | CRC32 | 4 ms poll interval (0xC4, as SDL and
    hid-playstation's default poll interval do). lightbar (r, g, b), if given, is sent too.
    """
    buf = bytearray(DS4_BT_OUTPUT_SIZE if bluetooth else DS4_USB_OUTPUT_SIZE)
    if bluetooth:
        buf[0], buf[1] = 0x11, 0x80 | 0x40 | 0x04
    else:
        buf[0] = 0x05
    c = 3 if bluetooth else 1  # start of dualshock4_output_report_common
    buf[c] = 0x01 | (0x02 if lightbar is not None else 0)  # valid_flag0: MOTOR, LED
    buf[c + 3], buf[c + 4] = _motor(weak), _motor(strong)  # motor_right, motor_left
    if lightbar is not None:
        buf[c + 5 : c + 8] = bytes(max(0, min(255, v)) for v in lightbar)
    return _sign_ps_bt(buf) if bluetooth else bytes(buf)


def dualsense_rumble(
    strong: float,
    weak: float,
    *,
    bluetooth: bool,
    seq: int = 0,
    vibration_v2: bool = False,
) -> bytes:
    """DualSense output report: USB 0x02 (63 B) or Bluetooth 0x31 (78 B, CRC-32).

    Classic (DualShock-4 compatible) rumble: valid_flag0 = HAPTICS_SELECT plus
    COMPATIBLE_VIBRATION, or valid_flag2 = COMPATIBLE_VIBRATION2 on firmware with the
    newer rumble emulation (vibration_v2, as hid-playstation selects for update >= 2.21
    and for the Edge). seq (0..15) is the Bluetooth sequence number, increase it per report.
    """
    buf = bytearray(DS_BT_OUTPUT_SIZE if bluetooth else DS_USB_OUTPUT_SIZE)
    if bluetooth:
        buf[0], buf[1], buf[2] = 0x31, (seq & 0x0F) << 4, 0x10  # report ID, seq_tag, tag
    else:
        buf[0] = 0x02
    c = 3 if bluetooth else 1  # start of dualsense_output_report_common
    buf[c] = 0x02 if vibration_v2 else 0x03  # valid_flag0
    if vibration_v2:
        buf[c + 38] = 0x04  # valid_flag2
    buf[c + 2], buf[c + 3] = _motor(weak), _motor(strong)  # motor_right, motor_left
    return _sign_ps_bt(buf) if bluetooth else bytes(buf)

"""HID reports of common gamepads: input parsing and rumble output, as pure functions.

Layouts come from public drivers (byte offsets below count the report ID as byte 0):

- Sony DualShock 4 and DualSense: Linux ``drivers/hid/hid-playstation.c`` (structs
  ``dualshock4_input_report_{usb,bt}``, ``dualsense_input_report``,
  ``dualshock4_output_report_{usb,bt}``, ``dualsense_output_report_{usb,bt}``,
  ``ps_check_crc32``, ``DS4_OUTPUT_HWCTL_*``), and SDL
  ``src/joystick/hidapi/SDL_hidapi_ps5.c`` (``PS5SimpleStatePacket_t``: the short
  Bluetooth report 0x01).
- Xbox Wireless Controller over Bluetooth: SDL ``src/joystick/hidapi/SDL_hidapi_xboxone.c``
  (``HIDAPI_DriverXboxOneBluetooth_HandleStatePacket``, ``..._HandleButtons``,
  ``..._HandleButtons16``, the Bluetooth rumble packet) and Linux
  ``drivers/hid/hid-microsoft.c`` (``struct xb1s_ff_report``).
- Nintendo Switch Pro Controller: Linux ``drivers/hid/hid-nintendo.c`` (``struct
  joycon_input_report``, ``JC_BTN_*``, ``joycon_map_stick_val``, ``joycon_encode_rumble``,
  ``joycon_send_usb``, ``joycon_subcmd_request``) and dekuNukem,
  *Nintendo_Switch_Reverse_Engineering* (``bluetooth_hid_notes.md``,
  ``rumble_data_table.md``).

Conventions of `GamepadState`: sticks in [-1, 1] with +x to the right and +y up (stick
pushed away from the player); triggers in [0, 1] (0 released); buttons named by position
(south/east/west/north, as SDL and Linux input do), so Cross, Xbox A and Switch B are all
"south".
"""

from __future__ import annotations

import enum
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass

from pliant.shared.errors import PliantError


class ReportError(PliantError, ValueError):
    """An input report is too short, has a bad CRC, or is not a report of that controller."""


class ControllerKind(enum.Enum):
    DUALSHOCK4 = "dualshock4"
    DUALSENSE = "dualsense"
    XBOX_WIRELESS = "xbox_wireless"
    SWITCH_PRO = "switch_pro"


class Transport(enum.Enum):
    USB = "USB"
    BLUETOOTH = "Bluetooth"
    UNKNOWN = "unknown link"


class Button(enum.StrEnum):
    """Button names used in `GamepadState.buttons`."""

    SOUTH = "south"
    EAST = "east"
    WEST = "west"
    NORTH = "north"
    LEFT_SHOULDER = "left_shoulder"
    RIGHT_SHOULDER = "right_shoulder"
    LEFT_TRIGGER = "left_trigger"  # digital bit of L2 / ZL (analog value is separate)
    RIGHT_TRIGGER = "right_trigger"
    BACK = "back"  # Share / Create / View / Minus
    START = "start"  # Options / Menu / Plus
    GUIDE = "guide"  # PS / Xbox / Home
    LEFT_STICK = "left_stick"
    RIGHT_STICK = "right_stick"
    DPAD_UP = "dpad_up"
    DPAD_DOWN = "dpad_down"
    DPAD_LEFT = "dpad_left"
    DPAD_RIGHT = "dpad_right"
    TOUCHPAD = "touchpad"
    MUTE = "mute"
    SHARE = "share"  # Xbox Series Share, Switch Capture


@dataclass(frozen=True)
class GamepadState:
    """One sample of a gamepad: triggers in [0, 1], sticks (x right, y up) in [-1, 1]."""

    left_trigger: float = 0.0
    right_trigger: float = 0.0
    buttons: frozenset[str] = frozenset()
    left_stick: tuple[float, float] = (0.0, 0.0)
    right_stick: tuple[float, float] = (0.0, 0.0)


NEUTRAL = GamepadState()


@dataclass(frozen=True)
class ControllerModel:
    kind: ControllerKind
    name: str


SONY, MICROSOFT, NINTENDO = 0x054C, 0x045E, 0x057E
XBOX_SERIES_BLE = 0x0B13  # the only one with a Share button in byte 16 (SDL)

#: (vendor id, product id) -> model. Xbox ids are the Bluetooth ones from SDL's
#: SDL_IsJoystickBluetoothXboxOne; over USB those pads speak GIP, not HID.
KNOWN_CONTROLLERS: Mapping[tuple[int, int], ControllerModel] = {
    (SONY, 0x05C4): ControllerModel(ControllerKind.DUALSHOCK4, "Sony DualShock 4"),
    (SONY, 0x09CC): ControllerModel(ControllerKind.DUALSHOCK4, "Sony DualShock 4 (2nd gen)"),
    (SONY, 0x0CE6): ControllerModel(ControllerKind.DUALSENSE, "Sony DualSense"),
    (SONY, 0x0DF2): ControllerModel(ControllerKind.DUALSENSE, "Sony DualSense Edge"),
    (MICROSOFT, 0x02E0): ControllerModel(ControllerKind.XBOX_WIRELESS, "Xbox One S Controller"),
    (MICROSOFT, 0x02FD): ControllerModel(ControllerKind.XBOX_WIRELESS, "Xbox One S Controller"),
    (MICROSOFT, 0x0B20): ControllerModel(ControllerKind.XBOX_WIRELESS, "Xbox One S Controller"),
    (MICROSOFT, 0x0B05): ControllerModel(ControllerKind.XBOX_WIRELESS, "Xbox Elite Series 2"),
    (MICROSOFT, 0x0B22): ControllerModel(ControllerKind.XBOX_WIRELESS, "Xbox Elite Series 2"),
    (MICROSOFT, XBOX_SERIES_BLE): ControllerModel(
        ControllerKind.XBOX_WIRELESS, "Xbox Wireless Controller"
    ),
    (NINTENDO, 0x2009): ControllerModel(
        ControllerKind.SWITCH_PRO, "Nintendo Switch Pro Controller"
    ),
}


def identify(vendor_id: int, product_id: int) -> ControllerModel | None:
    """The known controller with these USB/Bluetooth ids, or None."""
    return KNOWN_CONTROLLERS.get((vendor_id, product_id))


# --------------------------------------------------------------------------- helpers


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _u16(report: bytes, i: int) -> int:
    return report[i] | (report[i + 1] << 8)


def _bits(byte: int, table: tuple[tuple[int, Button], ...]) -> set[str]:
    return {name for mask, name in table if byte & mask}


def _axis8(v: int) -> float:
    """A centred 8-bit axis (0..255, 128 centre) to [-1, 1]."""
    return _clamp((v - 128) / 127.0, -1.0, 1.0)


#: Hat switch values 0..7 clockwise from north (Sony: 0 = N; Xbox: 1 = N, see callers).
_HAT: tuple[frozenset[str], ...] = (
    frozenset({Button.DPAD_UP}),
    frozenset({Button.DPAD_UP, Button.DPAD_RIGHT}),
    frozenset({Button.DPAD_RIGHT}),
    frozenset({Button.DPAD_DOWN, Button.DPAD_RIGHT}),
    frozenset({Button.DPAD_DOWN}),
    frozenset({Button.DPAD_DOWN, Button.DPAD_LEFT}),
    frozenset({Button.DPAD_LEFT}),
    frozenset({Button.DPAD_UP, Button.DPAD_LEFT}),
)


def _hat(value: int) -> frozenset[str]:
    return _HAT[value] if 0 <= value < 8 else frozenset()


# ------------------------------------------------------------- Sony (DS4 / DualSense)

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
    pressed = _bits(b0, _PS_BUTTONS0) | _bits(b1, _PS_BUTTONS1) | _bits(b2, third)
    return GamepadState(
        left_trigger=report[triggers] / 255.0,
        right_trigger=report[triggers + 1] / 255.0,
        buttons=frozenset(pressed) | _hat(b0 & 0x0F),
        left_stick=(_axis8(report[sticks]), -_axis8(report[sticks + 1])),
        right_stick=(_axis8(report[sticks + 2]), -_axis8(report[sticks + 3])),
    )


def _need(report: bytes, size: int, what: str) -> None:
    if len(report) < size:
        raise ReportError(f"{what}: {len(report)} bytes, expected {size}")


def parse_dualshock4(report: bytes) -> GamepadState:
    """DualShock 4: USB report 0x01 (64 B), Bluetooth 0x11 (78 B, CRC), Bluetooth 0x01 (10 B).

    The common part (struct dualshock4_input_report_common) starts after the report ID
    over USB and after report ID + 2 reserved bytes over Bluetooth: x, y, rx, ry,
    buttons[3], z (L2), rz (R2).
    """
    if not report:
        raise ReportError("empty DualShock 4 report")
    if report[0] == 0x11:
        _need(report, DS4_BT_INPUT_SIZE, "DualShock 4 Bluetooth report 0x11")
        _check_ps_crc(report, DS4_BT_INPUT_SIZE)
        return _ps_state(report, sticks=3, triggers=10, buttons=7)
    if report[0] == 0x01:
        _need(report, PS_BT_MINIMAL_SIZE, "DualShock 4 report 0x01")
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
        _need(report, DS_BT_INPUT_SIZE, "DualSense Bluetooth report 0x31")
        _check_ps_crc(report, DS_BT_INPUT_SIZE)
        return _ps_state(report, sticks=2, triggers=6, buttons=9, third=_DS_BUTTONS2)
    if report[0] == 0x01 and len(report) >= DS_USB_INPUT_SIZE:
        return _ps_state(report, sticks=1, triggers=5, buttons=8, third=_DS_BUTTONS2)
    if report[0] == 0x01:
        _need(report, PS_BT_MINIMAL_SIZE, "DualSense report 0x01")
        return _ps_state(report, sticks=1, triggers=8, buttons=5)
    raise ReportError(f"not a DualSense input report: ID 0x{report[0]:02x}")


def _motor(x: float) -> int:
    """A motor strength in [0, 1] to 0..255."""
    return round(_clamp(x, 0.0, 1.0) * 255)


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


# --------------------------------------------------------------- Xbox over Bluetooth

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
    return _clamp((v - 32768) / 32767.0, -1.0, 1.0)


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
    _need(report, 16, "Xbox Bluetooth report 0x01")
    if len(report) == 16:
        pressed = _bits(report[14], _XBOX16_B14) | _bits(report[15], _XBOX16_B15)
    else:
        pressed = _bits(report[14], _XBOX_B14) | _bits(report[15], _XBOX_B15)
        if report[16] & 0x01:
            pressed.add(Button.SHARE if has_share_button else Button.BACK)
    hat = report[13]
    return GamepadState(
        left_trigger=(_u16(report, 9) & 0x3FF) / 1023.0,
        right_trigger=(_u16(report, 11) & 0x3FF) / 1023.0,
        buttons=frozenset(pressed) | (_hat(hat - 1) if hat else frozenset()),
        left_stick=(_axis16(_u16(report, 1)), -_axis16(_u16(report, 3))),
        right_stick=(_axis16(_u16(report, 5)), -_axis16(_u16(report, 7))),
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
        (0x03, 0x0F, 0, 0, round(_clamp(strong, 0, 1) * 100), round(_clamp(weak, 0, 1) * 100))
    ) + bytes((ticks, 0, 0))


# ---------------------------------------------------------------- Switch Pro Controller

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
    return _clamp((raw - c) / span, -1.0, 1.0)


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
    _need(report, 13, f"Switch Pro report 0x{report[0]:02x}")
    b3, b4, b5 = report[3], report[4], report[5]
    pressed = _bits(b3, _NS_B3) | _bits(b4, _NS_B4) | _bits(b5, _NS_B5)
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
    a = _clamp(amplitude, 0.0, 1.0)
    if a <= 0.0:
        return 0
    if a > 0.23:
        i = round(32 * math.log2(8.7 * a))
    elif a > 0.12:
        i = round(16 * math.log2(17 * a))
    else:
        i = round(4 * math.log2(a) + 28)
    return int(_clamp(i, 0, 100))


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


# ------------------------------------------------------------------------- dispatch


def parse_report(kind: ControllerKind, report: bytes, product_id: int = 0) -> GamepadState | None:
    """The state in an input report of a controller of this kind (None: no state in it).

    Raises ReportError for a malformed report.
    """
    if kind is ControllerKind.DUALSHOCK4:
        return parse_dualshock4(report)
    if kind is ControllerKind.DUALSENSE:
        return parse_dualsense(report)
    if kind is ControllerKind.XBOX_WIRELESS:
        return parse_xbox_bluetooth(report, has_share_button=product_id == XBOX_SERIES_BLE)
    return parse_switch_pro(report)


def report_transport(kind: ControllerKind, report: bytes) -> Transport:
    """The link an input report reveals: Sony reports differ between USB and Bluetooth."""
    if not report:
        return Transport.UNKNOWN
    if kind is ControllerKind.XBOX_WIRELESS:
        return Transport.BLUETOOTH
    if kind in (ControllerKind.DUALSHOCK4, ControllerKind.DUALSENSE):
        if report[0] in (0x11, 0x31):
            return Transport.BLUETOOTH
        if report[0] == 0x01:
            return Transport.USB if len(report) >= 64 else Transport.BLUETOOTH
    return Transport.UNKNOWN


RUMBLE_REFRESH_S: Mapping[ControllerKind, float] = {
    ControllerKind.XBOX_WIRELESS: 2.5,  # re-send before a 2.55 s pulse ends
}


def rumble_report(
    kind: ControllerKind, transport: Transport, strength: float, duration_s: float, seq: int
) -> bytes:
    """The output report that runs both motors of this controller at strength (0..1).

    duration_s only matters to the Xbox, whose pulse ends by itself; the other
    controllers rumble until a report with strength 0 arrives. seq is the 4-bit counter
    of the DualSense over Bluetooth and of the Switch Pro.
    """
    bt = transport is Transport.BLUETOOTH
    if kind is ControllerKind.DUALSHOCK4:
        return dualshock4_rumble(strength, strength, bluetooth=bt)
    if kind is ControllerKind.DUALSENSE:
        return dualsense_rumble(strength, strength, bluetooth=bt, seq=seq)
    if kind is ControllerKind.XBOX_WIRELESS:
        return xbox_bluetooth_rumble(strength, strength, duration_s)
    return switch_pro_rumble(strength, strength, seq)

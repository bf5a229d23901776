"""What a gamepad's input report parses into, which controllers are known, and the byte
helpers every layout's parser shares.

Conventions of `GamepadState`: sticks in [-1, 1] with +x to the right and +y up (stick
pushed away from the player); triggers in [0, 1] (0 released); buttons named by position
(south/east/west/north, as SDL and Linux input do), so Cross, Xbox A and Switch B are all
"south". Byte offsets in the layouts count the report ID as byte 0.
"""

from __future__ import annotations

import enum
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


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def u16(report: bytes, i: int) -> int:
    return report[i] | (report[i + 1] << 8)


def bits(byte: int, table: tuple[tuple[int, Button], ...]) -> set[str]:
    """The buttons of `table` ((mask, button) pairs) whose mask bits are set in byte."""
    return {name for mask, name in table if byte & mask}


def axis8(v: int) -> float:
    """A centred 8-bit axis (0..255, 128 centre) to [-1, 1]."""
    return clamp((v - 128) / 127.0, -1.0, 1.0)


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


def hat(value: int) -> frozenset[str]:
    """The d-pad buttons of a hat switch value 0..7 clockwise from north (else none)."""
    return _HAT[value] if 0 <= value < 8 else frozenset()


def need(report: bytes, size: int, what: str) -> None:
    """ReportError unless the report has at least `size` bytes."""
    if len(report) < size:
        raise ReportError(f"{what}: {len(report)} bytes, expected {size}")

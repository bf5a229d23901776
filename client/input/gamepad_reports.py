"""HID reports of common gamepads, by controller kind: which parser reads an input report,
which link it reveals, and which report rumbles the controller.

The layouts, each in a module of its own with its sources: Sony DualShock 4 and
DualSense (`gamepad_sony`), the Xbox Wireless Controller over Bluetooth (`gamepad_xbox`),
the Nintendo Switch Pro Controller (`gamepad_switch`). What they parse into and which
controllers are known: `gamepad_state`.
"""

from __future__ import annotations

from collections.abc import Mapping

from pliant.client.input.gamepad_sony import (
    dualsense_rumble,
    dualshock4_rumble,
    parse_dualsense,
    parse_dualshock4,
)
from pliant.client.input.gamepad_state import (
    XBOX_SERIES_BLE,
    ControllerKind,
    GamepadState,
    Transport,
)
from pliant.client.input.gamepad_switch import parse_switch_pro, switch_pro_rumble
from pliant.client.input.gamepad_xbox import parse_xbox_bluetooth, xbox_bluetooth_rumble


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

"""The controllers this client knows by their USB/Bluetooth ids."""

from __future__ import annotations

from pliant.client.input.gamepad_state import ControllerKind, identify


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

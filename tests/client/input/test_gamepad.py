"""GamepadManager over a thin fake of hidapi (the only fake: there is no HID device here).

The fake mimics cython-hidapi: `enumerate()` returns dicts with hidapi's keys, `device()`
returns an object with open_path / read(size, timeout_ms) -> list[int] / write -> int /
close; `read` raises OSError("read error") once the device is unplugged, like hid_read
returning -1.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import pytest

from pliant.client.input.gamepad import ConnectionState, GamepadManager
from pliant.client.input.gamepad_hid import GamepadUnavailable, load_hid
from pliant.client.input.gamepad_state import Transport
from pliant.client.input.stiffness import (
    FixedStiffness,
    KeyboardStiffness,
    StiffnessSource,
)

# --------------------------------------------------------------------------- fake hidapi


@dataclass
class FakeUnit:
    info: dict[str, Any]
    reports: deque[bytes] = field(default_factory=deque)
    written: list[bytes] = field(default_factory=list)
    plugged: bool = True
    openable: bool = True


class FakeDevice:
    def __init__(self, hid: FakeHid) -> None:
        self._hid = hid
        self._unit: FakeUnit | None = None

    def open_path(self, path: bytes) -> None:
        unit = self._hid.units.get(path)
        if unit is None or not unit.openable:
            raise OSError("open failed")
        self._unit = unit

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if self._unit is None:
            raise ValueError("not open")
        if not self._unit.plugged:
            raise OSError("read error")
        return list(self._unit.reports.popleft()[:max_length]) if self._unit.reports else []

    def write(self, buff: bytes) -> int:
        if self._unit is None or not self._unit.plugged:
            return -1
        self._unit.written.append(bytes(buff))
        return len(buff)

    def close(self) -> None:
        self._unit = None


class FakeHid:
    def __init__(self) -> None:
        self.units: dict[bytes, FakeUnit] = {}

    def plug(
        self, vid: int, pid: int, path: bytes, product: str = "", interface: int = 0
    ) -> FakeUnit:
        unit = FakeUnit(
            {
                "path": path,
                "vendor_id": vid,
                "product_id": pid,
                "serial_number": "",
                "release_number": 0x100,
                "manufacturer_string": "",
                "product_string": product,
                "usage_page": 1,
                "usage": 5,
                "interface_number": interface,
            }
        )
        self.units[path] = unit
        return unit

    def unplug(self, path: bytes) -> None:
        self.units.pop(path).plugged = False

    def enumerate(self, vendor_id: int = 0, product_id: int = 0) -> list[dict[str, Any]]:
        return [u.info for u in self.units.values()]

    def device(self) -> FakeDevice:
        return FakeDevice(self)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def dualsense_usb(l2: int = 0, r2: int = 0) -> bytes:
    """DualSense USB report 0x01 (64 B): sticks centred, no buttons, the given triggers."""
    return bytes([0x01, 0x80, 0x80, 0x80, 0x80, l2, r2, 0x00, 0x08, 0x00, 0x00, 0x00]) + bytes(52)


def xbox_bt(rt: int) -> bytes:
    """Xbox Bluetooth report 0x01 (17 B), sticks centred, RT = rt (10 bits)."""
    return bytes([0x01, 0, 0x80, 0, 0x80, 0, 0x80, 0, 0x80, 0, 0, rt & 0xFF, rt >> 8, 0, 0, 0, 0])


DUALSENSE = (0x054C, 0x0CE6)
XBOX = (0x045E, 0x0B13)
SWITCH = (0x057E, 0x2009)
DS4 = (0x054C, 0x05C4)


def manager(hid: FakeHid, clock: Clock, **kw: Any) -> GamepadManager:
    return GamepadManager(hid, clock=clock, retry_interval_s=2.0, **kw)


def link(m: GamepadManager) -> ConnectionState:
    return m.connection  # a call, so that type checkers do not narrow across polls


# --------------------------------------------------------------------------------- tests


def test_no_device_found_says_so() -> None:
    hid, clock = FakeHid(), Clock()
    hid.plug(0x046D, 0xC31C, b"/dev/hidraw0", product="USB Keyboard")
    m = manager(hid, clock)
    m.poll()
    assert m.connection is ConnectionState.NO_DEVICE
    assert "no gamepad found" in m.status and "DualSense" in m.status
    assert "every 2 s" in m.status and "1-9" in m.status
    assert m.k_stiff() == 1.0
    result = m.rumble(1.0, 0.5)
    assert not result.sent and "no gamepad found" in result.reason


def test_list_devices_names_known_controllers() -> None:
    hid = FakeHid()
    hid.plug(*DUALSENSE, b"/dev/hidraw1", product="Wireless Controller")
    hid.plug(0x046D, 0xC31C, b"/dev/hidraw0", product="USB Keyboard")
    hid.plug(0x1234, 0x5678, b"/dev/hidraw2")
    devices = {d.path: d for d in manager(hid, Clock()).list_devices()}
    pad, keyboard = devices[b"/dev/hidraw1"], devices[b"/dev/hidraw0"]
    assert pad.name == "Sony DualSense" and pad.supported and pad.transport is Transport.USB
    assert keyboard.name == "USB Keyboard" and not keyboard.supported
    assert devices[b"/dev/hidraw2"].name == "HID device 1234:5678"


def test_trigger_maps_linearly_onto_k_stiff() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DUALSENSE, b"/dev/hidraw1")
    m = manager(hid, clock)
    for r2, expected in [(0, 1.0), (255, 9.0), (128, 1.0 + 8.0 * 128 / 255)]:
        unit.reports.append(dualsense_usb(r2=r2))
        m.poll()
        assert m.k_stiff() == pytest.approx(expected)
    assert m.status == "connected: Sony DualSense (USB)"

    left = manager(hid, clock, trigger="left")
    unit.reports.append(dualsense_usb(l2=255, r2=0))
    left.poll()
    assert left.k_stiff() == 9.0


def test_poll_drains_pending_reports_and_keeps_the_latest() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DUALSENSE, b"/dev/hidraw1")
    unit.reports.extend([dualsense_usb(r2=10), dualsense_usb(r2=20), dualsense_usb(r2=255)])
    m = manager(hid, clock)
    assert m.poll().right_trigger == 1.0
    assert not unit.reports
    assert m.poll().right_trigger == 1.0  # nothing new: the state holds, poll does not block


def test_hot_plug_vanish_and_reappear() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DUALSENSE, b"/dev/hidraw1")
    unit.reports.append(dualsense_usb(r2=255))
    m = manager(hid, clock)
    m.poll()
    assert link(m) is ConnectionState.CONNECTED and m.k_stiff() == 9.0

    clock.t = 1.0
    hid.unplug(b"/dev/hidraw1")  # read now fails with OSError, as hidapi's does
    m.poll()
    assert link(m) is ConnectionState.DISCONNECTED
    assert "disconnected" in m.status and "read error" in m.status
    assert m.k_stiff() == 1.0 and m.device is None

    unit = hid.plug(*DUALSENSE, b"/dev/hidraw3")
    unit.reports.append(dualsense_usb(r2=128))
    clock.t = 2.5  # the next look is due 2 s after the loss
    m.poll()
    assert link(m) is ConnectionState.DISCONNECTED and len(unit.reports) == 1
    clock.t = 3.0
    m.poll()
    assert link(m) is ConnectionState.CONNECTED and m.device is not None
    assert m.device.path == b"/dev/hidraw3"
    assert m.k_stiff() == pytest.approx(1.0 + 8.0 * 128 / 255)


def test_a_newly_plugged_controller_is_picked_up() -> None:
    hid, clock = FakeHid(), Clock()
    m = manager(hid, clock)
    m.poll()
    assert link(m) is ConnectionState.NO_DEVICE
    unit = hid.plug(*XBOX, b"/dev/hidraw7", interface=-1)
    unit.reports.append(xbox_bt(1023))
    clock.t = 1.9
    m.poll()
    assert m.connection is ConnectionState.NO_DEVICE  # not looked again yet
    clock.t = 2.0
    m.poll()
    assert m.status == "connected: Xbox Wireless Controller (Bluetooth)"
    assert m.k_stiff() == 9.0


def test_a_device_that_cannot_be_opened_is_explained() -> None:
    hid, clock = FakeHid(), Clock()
    hid.plug(*DUALSENSE, b"/dev/hidraw1").openable = False
    m = manager(hid, clock)
    m.poll()
    assert m.connection is ConnectionState.NO_DEVICE
    assert "could not open Sony DualSense" in m.status and "/dev/hidraw" in m.status


def test_malformed_reports_are_counted_not_fatal() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DS4, b"/dev/hidraw1", interface=-1)
    bad_bt = bytes([0x11, 0xC0, 0x00]) + bytes(75)  # right size, CRC all zeros: wrong
    unit.reports.extend([bad_bt, bytes([0x01, 0x80])])
    m = manager(hid, clock)
    m.poll()
    assert m.bad_reports == 2 and m.connection is ConnectionState.CONNECTED


def test_rumble_dualsense_usb_writes_start_and_stop_reports() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DUALSENSE, b"/dev/hidraw1")
    m = manager(hid, clock)
    m.poll()
    result = m.rumble(0.5, 0.25)
    assert result.sent
    # 02 | valid_flag0 03 | 00 | right 80 | left 80 | zeros (63 bytes in all)
    assert unit.written == [bytes([0x02, 0x03, 0x00, 0x80, 0x80]) + bytes(58)]
    clock.t = 0.2
    m.poll()
    assert len(unit.written) == 1
    clock.t = 0.25
    m.poll()
    assert unit.written[-1] == bytes([0x02, 0x03]) + bytes(61)
    clock.t = 1.0
    m.poll()
    assert len(unit.written) == 2  # stopped once


def test_rumble_dualshock4_bluetooth_carries_a_crc() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*DS4, b"/dev/hidraw1", interface=-1)  # hidapi: -1 on Bluetooth
    m = manager(hid, clock)
    m.poll()
    assert m.transport is Transport.BLUETOOTH
    m.rumble(0.5, 1.0)
    # 11 | C4 | 00 | flag0 01 | 00 | 00 | right 80 | left 80 | zeros | CRC-32 (seed A2)
    assert unit.written == [
        bytes([0x11, 0xC4, 0x00, 0x01, 0x00, 0x00, 0x80, 0x80])
        + bytes(66)
        + bytes([0xB4, 0x2E, 0x12, 0x06])
    ]


def test_rumble_xbox_is_refreshed_past_one_pulse() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*XBOX, b"/dev/hidraw7", interface=-1)
    m = manager(hid, clock)
    m.poll()
    m.rumble(1.0, 4.0)
    # 03 | 0F | 00 00 | strong 64 weak 64 | FF (2.55 s, the longest pulse) | 00 00
    assert unit.written == [bytes([0x03, 0x0F, 0x00, 0x00, 0x64, 0x64, 0xFF, 0x00, 0x00])]
    clock.t = 2.5
    m.poll()
    assert unit.written[-1] == bytes([0x03, 0x0F, 0x00, 0x00, 0x64, 0x64, 0x96, 0x00, 0x00])
    clock.t = 4.0
    m.poll()
    assert unit.written[-1] == bytes([0x03, 0x0F, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00])


def test_switch_pro_is_initialised_then_rumbles_with_spacing() -> None:
    hid, clock = FakeHid(), Clock()
    unit = hid.plug(*SWITCH, b"/dev/hidraw4", interface=0)
    m = manager(hid, clock)
    m.poll()
    assert unit.written == [bytes([0x80, 0x02])]  # USB handshake first, the rest spaced
    for i in range(1, 6):
        clock.t = 0.05 * i
        m.poll()
    neutral = [0x00, 0x01, 0x40, 0x40] * 2
    assert unit.written[1:] == [
        bytes([0x80, 0x03]),
        bytes([0x80, 0x02]),
        bytes([0x80, 0x04]),
        bytes([0x01, 0x00, *neutral, 0x03, 0x30]),
        bytes([0x01, 0x01, *neutral, 0x48, 0x01]),
    ]
    clock.t = 1.0
    assert m.rumble(1.0, 0.1).sent
    # 10 | counter 2 | left actuator at full amplitude | right likewise (160 / 320 Hz)
    assert unit.written[-1] == bytes([0x10, 0x02, 0x00, 0xC9, 0x40, 0x72, 0x00, 0xC9, 0x40, 0x72])


def test_rumble_rejects_nonsense() -> None:
    hid, clock = FakeHid(), Clock()
    hid.plug(*DUALSENSE, b"/dev/hidraw1")
    m = manager(hid, clock)
    m.poll()
    with pytest.raises(ValueError):
        m.rumble(float("nan"), 1.0)
    with pytest.raises(ValueError):
        m.rumble(0.5, -1.0)


def test_missing_hidapi_gives_a_message_not_a_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "hid", None)  # makes `import hid` raise ImportError
    with pytest.raises(GamepadUnavailable, match="pip install hidapi"):
        load_hid()
    m = GamepadManager(clock=Clock())
    m.poll()
    assert m.connection is ConnectionState.UNAVAILABLE
    assert "hidapi" in m.status and m.k_stiff() == 1.0 and m.list_devices() == []


def test_the_manager_is_a_stiffness_source_like_the_fallbacks() -> None:
    sources: list[StiffnessSource] = [
        KeyboardStiffness(7.0),
        FixedStiffness(4.5),
        manager(FakeHid(), Clock()),  # no controller: k_stiff 1
    ]
    assert [s.k_stiff() for s in sources] == [7.0, 4.5, 1.0]

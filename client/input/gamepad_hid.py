"""The HID layer under `GamepadManager`: the part of hidapi it uses, loading hidapi, and
one listed device with a human name where the model is known.

The layer is injected: by default the `hid` module of the hidapi package, imported only
when first needed, so that a machine without libhidapi gets a message, not a traceback.
Anything with hidapi's `enumerate()` and `device()` (open_path, read(size, timeout_ms),
write, close) will do.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, cast

from pliant.client.input.gamepad_state import (
    KNOWN_CONTROLLERS,
    ControllerKind,
    ControllerModel,
    Transport,
    identify,
)
from pliant.shared.errors import PliantError


class HidDevice(Protocol):
    """The part of hidapi's `hid.device` used here."""

    def open_path(self, path: bytes) -> None: ...

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...

    def write(self, buff: bytes) -> int: ...

    def close(self) -> None: ...


class HidModule(Protocol):
    """The part of hidapi's `hid` module used here."""

    def enumerate(self, vendor_id: int = 0, product_id: int = 0) -> list[dict[str, Any]]: ...

    def device(self) -> HidDevice: ...


class GamepadUnavailable(PliantError, RuntimeError):
    """The HID library cannot be loaded; the message says what to install."""


def load_hid() -> HidModule:
    """hidapi's `hid` module, or GamepadUnavailable with an installation hint."""
    try:
        import hid
    except (ImportError, OSError) as e:
        raise GamepadUnavailable(
            f"gamepad support is off: the hidapi library could not be loaded ({e}). "
            "Install it with `pip install hidapi` (the wheel bundles libhidapi; otherwise "
            "install libhidapi-hidraw0 or your system's hidapi package). Meanwhile set "
            "k_stiff with the keys 1-9 or --k-stiff."
        ) from None
    return cast(HidModule, hid)


def supported_names() -> str:
    """The names of the controllers this client reads, for messages."""
    return ", ".join(sorted({m.name for m in KNOWN_CONTROLLERS.values()}))


@dataclass(frozen=True)
class DeviceInfo:
    """One HID device as hidapi lists it, with a human name where the model is known.

    transport: from hidapi's bus_type where present, else guessed (hidapi reports
    interface -1 for Bluetooth devices; Sony's USB pads are composite, interface >= 0).
    """

    path: bytes
    vendor_id: int
    product_id: int
    name: str
    product_string: str
    serial_number: str
    interface_number: int
    usage_page: int
    usage: int
    transport: Transport
    model: ControllerModel | None

    @property
    def supported(self) -> bool:
        return self.model is not None

    @classmethod
    def from_hid(cls, d: Mapping[str, Any]) -> DeviceInfo:
        vid, pid = int(d.get("vendor_id", 0)), int(d.get("product_id", 0))
        model = identify(vid, pid)
        product = str(d.get("product_string") or "").strip()
        interface = int(d.get("interface_number", -1))
        bus = d.get("bus_type")
        if bus == 1:
            transport = Transport.USB
        elif bus == 2 or (model is not None and model.kind is ControllerKind.XBOX_WIRELESS):
            transport = Transport.BLUETOOTH
        elif interface >= 0:
            transport = Transport.USB
        elif model is not None and model.kind is not ControllerKind.SWITCH_PRO:
            transport = Transport.BLUETOOTH
        else:
            transport = Transport.UNKNOWN
        return cls(
            path=bytes(d.get("path", b"")),
            vendor_id=vid,
            product_id=pid,
            name=model.name if model else product or f"HID device {vid:04x}:{pid:04x}",
            product_string=product,
            serial_number=str(d.get("serial_number") or ""),
            interface_number=interface,
            usage_page=int(d.get("usage_page", 0)),
            usage=int(d.get("usage", 0)),
            transport=transport,
            model=model,
        )

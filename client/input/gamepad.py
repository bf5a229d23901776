"""The performer's gamepad: the first supported HID controller, polled without blocking.

`GamepadManager` reads k_stiff's trigger from a HID controller (`gamepad_reports` knows
the layouts, `gamepad_hid` the HID layer) without blocking, survives the controller
being unplugged and plugged back, says in `status` what it sees, and rumbles the
controller on request. It is a `StiffnessSource` (`stiffness`), as are the keyboard and
fixed fallbacks.
"""

from __future__ import annotations

import contextlib
import enum
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pliant.client.input.gamepad_hid import (
    DeviceInfo,
    GamepadUnavailable,
    HidDevice,
    HidModule,
    load_hid,
    supported_names,
)
from pliant.client.input.gamepad_reports import (
    RUMBLE_REFRESH_S,
    parse_report,
    report_transport,
    rumble_report,
)
from pliant.client.input.gamepad_state import (
    NEUTRAL,
    ControllerKind,
    GamepadState,
    ReportError,
    Transport,
)
from pliant.client.input.gamepad_switch import switch_pro_init_reports
from pliant.client.input.stiffness import k_stiff_from_trigger
from pliant.shared.config import UNIT_K_STIFF, KStiff
from pliant.shared.errors import ConfigError

#: Sony feature report 0x05 (calibration, 41 B): reading it switches a DualShock 4 or
#: DualSense on Bluetooth from the short 0x01 report to the full one (hid-playstation.c).
_SONY_CALIBRATION_REPORT = (0x05, 41)
#: hid-nintendo.c joycon_enforce_subcmd_rate: >= 25 ms between output reports.
_SWITCH_WRITE_SPACING_S = 0.03


class ConnectionState(enum.Enum):
    NO_DEVICE = "no device"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    UNAVAILABLE = "unavailable"


@dataclass(frozen=True)
class RumbleResult:
    """Whether a rumble report went out (or was queued), and if not, why."""

    sent: bool
    reason: str


class GamepadManager:
    """The first supported HID gamepad, polled without blocking, reconnected when it returns.

    Call `poll()` once per frame; it reads every pending report, keeps the latest
    state, sends queued output and stops rumble when due. While no controller is open it
    looks again every retry_interval_s [s] of `clock` (seconds, monotonic).

    trigger: which analog trigger sets k_stiff.
    """

    def __init__(
        self,
        hid_module: HidModule | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        retry_interval_s: float = 2.0,
        trigger: Literal["left", "right"] = "right",
        read_size: int = 128,
        max_reads_per_poll: int = 64,
    ) -> None:
        if not (math.isfinite(retry_interval_s) and retry_interval_s > 0):
            raise ConfigError(f"retry interval must be > 0 s, got {retry_interval_s}")
        if trigger not in ("left", "right"):
            raise ConfigError(f"trigger must be 'left' or 'right', got {trigger!r}")
        self._hid = hid_module
        self._clock = clock
        self._retry = retry_interval_s
        self._trigger = trigger
        self._read_size = read_size
        self._max_reads = max_reads_per_poll
        self._dev: HidDevice | None = None
        self._info: DeviceInfo | None = None
        self._transport = Transport.UNKNOWN
        self._connection = ConnectionState.NO_DEVICE
        self._detail = "not looked for a gamepad yet"
        self._state = NEUTRAL
        self._next_scan = -math.inf
        self._bad_reports = 0
        self._seq = 0
        self._out: deque[bytes] = deque()
        self._next_write = -math.inf
        self._rumble_until: float | None = None
        self._rumble_level = 0.0
        self._rumble_sent_at = 0.0

    # ----------------------------------------------------------------- inspection

    @property
    def connection(self) -> ConnectionState:
        return self._connection

    @property
    def device(self) -> DeviceInfo | None:
        """The open controller, if any."""
        return self._info if self._dev is not None else None

    @property
    def transport(self) -> Transport:
        return self._transport

    @property
    def state(self) -> GamepadState:
        """The latest sample; neutral while no controller is open."""
        return self._state

    @property
    def bad_reports(self) -> int:
        """Input reports dropped as malformed (short, bad CRC) since construction."""
        return self._bad_reports

    @property
    def status(self) -> str:
        """One line for the performer: what is connected, or why nothing is."""
        if self._connection is ConnectionState.CONNECTED and self._info is not None:
            return f"connected: {self._info.name} ({self._transport.value})"
        return self._detail

    def k_stiff(self) -> KStiff:
        """k_stiff in [1, 9] from the chosen trigger; 1 while no controller is open."""
        if self._connection is not ConnectionState.CONNECTED:
            return UNIT_K_STIFF
        s = self._state
        return k_stiff_from_trigger(s.right_trigger if self._trigger == "right" else s.left_trigger)

    def _module(self) -> HidModule | None:
        if self._hid is None and self._connection is not ConnectionState.UNAVAILABLE:
            try:
                self._hid = load_hid()
            except GamepadUnavailable as e:
                self._connection, self._detail = ConnectionState.UNAVAILABLE, str(e)
        return self._hid

    def list_devices(self) -> list[DeviceInfo]:
        """Every HID device hidapi sees (one entry per path), known gamepads named."""
        hid = self._module()
        if hid is None:
            return []
        try:
            listed = hid.enumerate()
        except (OSError, ValueError) as e:
            self._detail = f"could not list HID devices: {e}"
            return []
        seen: set[bytes] = set()
        out: list[DeviceInfo] = []
        for d in listed:
            info = DeviceInfo.from_hid(d)
            if info.path not in seen:
                seen.add(info.path)
                out.append(info)
        return out

    # ---------------------------------------------------------------------- polling

    def poll(self) -> GamepadState:
        """Read what the controller sent (never blocks); connect or reconnect when due."""
        now = self._clock()
        if self._dev is None and now >= self._next_scan:
            self._scan(now)
        if self._dev is not None:
            self._read(now)
        if self._dev is not None:
            self._service_output(now)
        return self._state

    def _scan(self, now: float) -> None:
        self._next_scan = now + self._retry
        devices = self.list_devices()
        if self._connection is ConnectionState.UNAVAILABLE:
            return
        candidates = sorted(
            (d for d in devices if d.supported),
            key=lambda d: not (d.usage_page in (0, 1) and d.usage in (0, 4, 5)),
        )
        again = f"looking again every {self._retry:g} s"
        if not candidates:
            if self._connection is ConnectionState.DISCONNECTED:
                lost = self._info.name if self._info else "gamepad"
                self._detail = f"disconnected: {lost} is gone; {again}"
            else:
                self._detail = (
                    f"no gamepad found (supported: {supported_names()}); {again}; "
                    "meanwhile set k_stiff with the keys 1-9 or --k-stiff"
                )
            return
        errors: list[str] = []
        for info in candidates:
            assert self._hid is not None
            dev = self._hid.device()
            try:
                dev.open_path(info.path)
            except (OSError, ValueError) as e:
                errors.append(f"{info.name}: {e}")
                continue
            self._attach(dev, info, now)
            return
        self._detail = (
            f"found but could not open {'; '.join(errors)} (on Linux the user needs read "
            f"and write access to /dev/hidraw*, e.g. through a udev rule); {again}"
        )

    def _attach(self, dev: HidDevice, info: DeviceInfo, now: float) -> None:
        nonblocking = getattr(dev, "set_nonblocking", None)
        if callable(nonblocking):
            with contextlib.suppress(OSError, ValueError):
                nonblocking(1)
        self._dev, self._info, self._transport = dev, info, info.transport
        self._connection, self._state = ConnectionState.CONNECTED, NEUTRAL
        self._out.clear()
        self._next_write, self._seq, self._rumble_until = -math.inf, 0, None
        assert info.model is not None
        kind = info.model.kind
        if kind in (ControllerKind.DUALSHOCK4, ControllerKind.DUALSENSE):
            if info.transport is not Transport.USB:
                get_feature = getattr(dev, "get_feature_report", None)
                if callable(get_feature):
                    with contextlib.suppress(OSError, ValueError):
                        get_feature(*_SONY_CALIBRATION_REPORT)
        elif kind is ControllerKind.SWITCH_PRO:
            for report in switch_pro_init_reports(info.transport, first_counter=0):
                self._send(report, now)
            self._seq = 2

    def _read(self, now: float) -> None:
        assert self._dev is not None and self._info is not None and self._info.model is not None
        kind, pid = self._info.model.kind, self._info.product_id
        for _ in range(self._max_reads):
            try:
                data = self._dev.read(self._read_size, 0)
            except (OSError, ValueError) as e:
                self._lost(now, e)
                return
            if not data:
                return
            report = bytes(data)
            try:
                state = parse_report(kind, report, pid)
            except ReportError:
                self._bad_reports += 1
                continue
            seen = report_transport(kind, report)
            if seen is not Transport.UNKNOWN:
                self._transport = seen
            if state is not None:
                self._state = state

    def _lost(self, now: float, error: BaseException) -> None:
        name = self._info.name if self._info else "gamepad"
        if self._dev is not None:
            with contextlib.suppress(OSError, ValueError):
                self._dev.close()
        self._dev, self._state = None, NEUTRAL
        self._out.clear()
        self._rumble_until = None
        self._connection = ConnectionState.DISCONNECTED
        self._next_scan = now + self._retry
        self._detail = (
            f"disconnected: {name} ({str(error) or 'read failed'}); "
            f"looking again every {self._retry:g} s"
        )

    # ----------------------------------------------------------------------- output

    def _spacing(self) -> float:
        model = self._info.model if self._info else None
        if model is not None and model.kind is ControllerKind.SWITCH_PRO:
            return _SWITCH_WRITE_SPACING_S
        return 0.0

    def _write(self, report: bytes) -> bool:
        if self._dev is None:
            return False
        try:
            return self._dev.write(report) >= 0
        except (OSError, ValueError):
            return False

    def _send(self, report: bytes, now: float) -> bool:
        """Write now, or queue behind earlier reports where the controller needs spacing."""
        spacing = self._spacing()
        if not self._out and now >= self._next_write:
            self._next_write = now + spacing
            return self._write(report)
        self._out.append(report)
        return True

    def _flush(self, now: float) -> None:
        while self._out and now >= self._next_write:
            self._next_write = now + self._spacing()
            self._write(self._out.popleft())

    def _next_seq(self) -> int:
        seq, self._seq = self._seq, (self._seq + 1) & 0x0F
        return seq

    def _rumble_report(self, strength: float, duration_s: float) -> bytes:
        assert self._info is not None and self._info.model is not None
        kind = self._info.model.kind
        return rumble_report(kind, self._transport, strength, duration_s, self._next_seq())

    def _service_output(self, now: float) -> None:
        self._flush(now)
        if self._rumble_until is None or self._info is None or self._info.model is None:
            return
        if now >= self._rumble_until:
            self._rumble_until = None
            self._send(self._rumble_report(0.0, 0.0), now)
            return
        refresh = RUMBLE_REFRESH_S.get(self._info.model.kind)
        if refresh is not None and now - self._rumble_sent_at >= refresh:
            self._rumble_sent_at = now
            self._send(self._rumble_report(self._rumble_level, self._rumble_until - now), now)

    def rumble(self, strength: float, duration_s: float) -> RumbleResult:
        """Run both motors at strength (0..1, clamped) for duration_s [s]; 0 stops them.

        The stop report goes out from the first `poll()` after the duration. Without an
        open controller this does nothing and says why.
        """
        if not (math.isfinite(strength) and math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(
                f"rumble needs finite strength and duration >= 0, got {strength}, {duration_s}"
            )
        if self._dev is None or self._info is None or self._info.model is None:
            return RumbleResult(False, f"no rumble: {self.status}")
        level = min(max(strength, 0.0), 1.0)
        now = self._clock()
        if level == 0.0 or duration_s == 0.0:
            level, self._rumble_until = 0.0, None
        else:
            self._rumble_until = now + duration_s
        self._rumble_level, self._rumble_sent_at = level, now
        if not self._send(self._rumble_report(level, duration_s), now):
            return RumbleResult(False, f"writing the rumble report to {self._info.name} failed")
        return RumbleResult(True, f"rumble {level:.2f} for {duration_s:g} s on {self._info.name}")

    def close(self) -> None:
        """Stop any rumble and release the controller (a later poll() opens it again)."""
        if self._dev is not None:
            if self._rumble_until is not None:
                self._write(self._rumble_report(0.0, 0.0))
            with contextlib.suppress(OSError, ValueError):
                self._dev.close()
        self._dev, self._state, self._rumble_until = None, NEUTRAL, None
        self._out.clear()
        if self._connection is ConnectionState.CONNECTED:
            self._connection, self._detail = ConnectionState.NO_DEVICE, "gamepad closed"

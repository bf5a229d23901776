"""Where the performer's k_stiff comes from: a gamepad trigger, the keyboard, or a fixed value.

The paper's k_stiff multiplies the avatar's PD gains by a value from 1 to 9, set with the
performer's analog trigger (`GamepadManager`, through `k_stiff_from_trigger`).
`KeyboardStiffness` (keys 1..9) and `FixedStiffness` (a command-line value) are the
fallbacks; all three are a `StiffnessSource`.
"""

from __future__ import annotations

import math
from typing import Protocol

from pliant.shared.config import K_STIFF_MAX, K_STIFF_MIN, KStiff, check_k_stiff
from pliant.shared.errors import ConfigError


class StiffnessSource(Protocol):
    """Anything that gives the current k_stiff (checked) and says where it comes from."""

    def k_stiff(self) -> KStiff: ...

    @property
    def status(self) -> str: ...


def k_stiff_from_trigger(value: float) -> KStiff:
    """A trigger position in [0, 1] (clamped) mapped linearly onto k_stiff's range."""
    t = 0.0 if not math.isfinite(value) else min(max(value, 0.0), 1.0)
    return KStiff(K_STIFF_MIN + (K_STIFF_MAX - K_STIFF_MIN) * t)  # in range by construction


def parse_k_stiff(text: str) -> KStiff:
    """A k_stiff given on the command line: a number in k_stiff's range."""
    try:
        return check_k_stiff(float(text))
    except (ValueError, ConfigError):
        raise ConfigError(
            f"k_stiff must be a number from {K_STIFF_MIN:g} to {K_STIFF_MAX:g}, got {text!r}"
        ) from None


class KeyboardStiffness:
    """k_stiff from the number keys: pressing 1..9 sets it to that value."""

    def __init__(self, initial: float = K_STIFF_MIN) -> None:
        self._value = parse_k_stiff(str(initial))

    def feed(self, key: str) -> bool:
        """Take one typed character; True when it was a digit 1..9 and set k_stiff."""
        if len(key) == 1 and "1" <= key <= "9":
            self._value = check_k_stiff(float(key))
            return True
        return False

    def k_stiff(self) -> KStiff:
        return self._value

    @property
    def status(self) -> str:
        return f"keyboard: k_stiff {self._value:g} (keys 1-9)"


class FixedStiffness:
    """A constant k_stiff, e.g. from --k-stiff."""

    def __init__(self, value: float) -> None:
        self._value = parse_k_stiff(str(value))

    @classmethod
    def from_text(cls, text: str) -> FixedStiffness:
        return cls(parse_k_stiff(text))

    def k_stiff(self) -> KStiff:
        return self._value

    @property
    def status(self) -> str:
        return f"fixed k_stiff {self._value:g} (command line)"

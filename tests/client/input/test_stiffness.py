"""k_stiff from the trigger's position, the number keys and the command line."""

from __future__ import annotations

import pytest

from pliant.client.input.stiffness import (
    FixedStiffness,
    KeyboardStiffness,
    k_stiff_from_trigger,
    parse_k_stiff,
)
from pliant.shared.errors import ConfigError


def test_a_trigger_position_maps_linearly_and_is_clamped() -> None:
    assert k_stiff_from_trigger(0.0) == 1.0 and k_stiff_from_trigger(1.0) == 9.0
    assert k_stiff_from_trigger(0.5) == pytest.approx(5.0)
    assert k_stiff_from_trigger(-0.5) == 1.0 and k_stiff_from_trigger(2.0) == 9.0
    assert k_stiff_from_trigger(float("nan")) == 1.0


def test_keyboard_and_fixed_fallbacks() -> None:
    keys = KeyboardStiffness()
    assert keys.k_stiff() == 1.0
    assert keys.feed("7") and keys.k_stiff() == 7.0
    assert not keys.feed("0") and not keys.feed("x") and not keys.feed("12")
    assert keys.k_stiff() == 7.0 and "keys 1-9" in keys.status

    fixed = FixedStiffness.from_text("4.5")
    assert fixed.k_stiff() == 4.5 and "command line" in fixed.status
    for bad in ["0.5", "10", "nan", "soft"]:
        with pytest.raises(ConfigError, match="1 to 9"):
            parse_k_stiff(bad)

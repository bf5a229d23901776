"""`pliant bench contact`'s deflection: what the contact did, not the method's own lag."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.bench.contact import free_bodies, run_situation
from pliant.client.situations import SITUATIONS
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method


@pytest.mark.slow
def test_deflection_is_measured_from_the_method_running_alone(avatar: AvatarModel) -> None:
    sit = SITUATIONS["hit"](avatar)
    run = run_situation(avatar, sit, Method.PD_STRONG)
    m = run.metrics
    assert m["contact_s"] is not None and m["contact_s"] > 0  # the hit lands
    assert m["max_penetration_mm"] is not None and m["max_penetration_mm"] < 3.0
    # PD-STRONG lags its input in free space; that lag is no deflection
    free = free_bodies(avatar, sit, Method.PD_STRONG)
    assert free.shape[1:] == (len(avatar.bodies), 3)
    again = free_bodies(avatar, sit, Method.PD_STRONG)
    np.testing.assert_array_equal(free, again)  # a reference, deterministic
    d, x = m["deflection_mm"], m["input_distance_mm"]
    assert d is not None and x is not None
    assert d > 0.0  # the contact moved the hand
    # ONEWAY follows its input exactly: alone, its bodies are where the input puts them
    oneway = run_situation(avatar, sit, Method.ONEWAY).metrics
    assert oneway["deflection_mm"] == pytest.approx(0.0, abs=1e-6)

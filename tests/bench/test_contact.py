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


@pytest.mark.slow
def test_the_slap_goes_into_the_back_as_the_hit_into_the_face_and_moves_the_other(
    avatar: AvatarModel,
) -> None:
    sit = SITUATIONS["slap"](avatar)
    # ONEWAY follows its input through the other: the input's hand ends 8 cm in the back
    oneway = run_situation(avatar, sit, Method.ONEWAY).metrics
    depth = oneway["max_penetration_mm"]
    assert depth is not None and 60.0 < depth < 100.0
    # and stays there while the input holds the strike (it used to swing on through: 0.35 s)
    assert oneway["contact_s"] is not None and oneway["contact_s"] > 0.5
    assert oneway["other_deflection_mm"] == pytest.approx(0.0, abs=1e-6)  # nobody pushed
    # PLIANT's hand stays out of the back, gives way, and the slap moves the other avatar
    # (measured from it standing alone, its own input, nobody touching it)
    pliant = run_situation(avatar, sit, Method.PLIANT).metrics
    assert pliant["max_penetration_mm"] is not None and pliant["max_penetration_mm"] < 3.0
    assert pliant["contact_s"] is not None and pliant["contact_s"] > 0.0
    moved = pliant["other_deflection_mm"]
    assert moved is not None and moved > 5.0
    free = free_bodies(avatar, sit, Method.PLIANT, touched_avatar=True)
    assert free.shape[1:] == (len(avatar.bodies), 3)

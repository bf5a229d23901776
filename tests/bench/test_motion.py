"""`pliant bench motion`'s measurements on real physics: a stance, a clip with the floor."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pliant.bench.motion import run_clip, run_source
from pliant.client.motion.scripted import Keyframe, KeyframeMotion
from pliant.client.situations import STANCE
from pliant.server.simulation import MainSimulation
from pliant.shared.avatar import AvatarModel
from pliant.shared.config import Method


@pytest.mark.slow
def test_a_stance_holds_10_s_on_the_floor_without_slip(avatar: AvatarModel) -> None:
    stance = KeyframeMotion((Keyframe(0.0, STANCE),), avatar.description.skeleton)
    metrics, trace, _ = run_source(avatar, stance, Method.PLIANT, 10.0)
    assert metrics["planted_fraction"] > 0.99  # both feet stand, as the input says
    assert metrics["resets"] == 0 and metrics["ff_clamped_steps"] == 0
    assert metrics["fidelity_rad_rms"] < 1e-3
    assert metrics["slip_mm_s"] < 1.0  # [mm/s] mean speed of a planted foot
    feet = np.array(trace.main_feet)  # (n, 2, 3)
    drift = np.linalg.norm(feet[-1, :, :2] - feet[0, :, :2], axis=1)
    assert drift.max() < 0.002  # [m] after 10 s
    assert metrics["main_sole_min_mm"] * 1e-3 > -0.002 and metrics["main_sole_max_mm"] < 5.0


@pytest.fixture(scope="module")
def walk(avatar: AvatarModel) -> tuple[dict[str, Any], MainSimulation]:
    metrics, _, sim = run_clip(avatar, "clip:walk", Method.PLIANT)
    return metrics, sim


@pytest.mark.slow
def test_pliant_follows_its_tracking_simulation_with_the_floor_over_a_bundled_clip(
    avatar: AvatarModel, walk: tuple[dict[str, Any], MainSimulation]
) -> None:
    metrics, sim = walk
    assert sim.model.ngeom > avatar.compile()[0].ngeom  # the room's floor is there
    assert metrics["planted_fraction"] > 0.3  # the feet meet the floor
    assert metrics["resets"] == 0 and metrics["ff_clamped_steps"] == 0
    assert metrics["fidelity_rad_rms"] < 1e-3
    assert metrics["rms_deg"] < 2.0 and metrics["max_deg"] < 15.0
    assert metrics["sole_min_mm"] >= -1.0  # a planted target sole is never in the floor
    assert metrics["sole_max_mm"] <= 5.0
    # the target's feet are the input's, not the wire's rounding of them (see bench/motion)
    assert metrics["wire_target_slip_mm_s"] > 2 * metrics["target_slip_mm_s"]


@pytest.mark.slow
def test_a_planted_foot_slips_no_more_than_its_input_over_a_bundled_clip(
    walk: tuple[dict[str, Any], MainSimulation],
) -> None:
    """The walk's planted main foot slid 65 mm/s against its input's 31 while the legs'
    planting changes went through a spline that passes through every frame (a landing
    foot rang about its target, `client/motion/plant.py`); smoothed, 41 against 30."""
    metrics, _ = walk
    assert metrics["slip_mm_s"] <= metrics["target_slip_mm_s"] + 20.0

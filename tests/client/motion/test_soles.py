"""Targets on the floor: the root rests the lower foot, the leg the higher one."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.client.motion.soles import SNAP, FloorFit, rest_height
from pliant.shared.avatar import AvatarModel


def _knee_bent(avatar: AvatarModel, side: str, a: float) -> np.ndarray:
    """Rest pose with one leg's hip, knee and ankle bent by a [rad]: its foot flat, raised."""
    q = avatar.rest_qpos()
    names = avatar.joint_names
    q[names.index(f"{side}UpperLeg_ry")] = -a
    q[names.index(f"{side}LowerLeg_ry")] = 2 * a
    q[names.index(f"{side}Foot_ry")] = -a
    return q


def _foot(fit: FloorFit, q: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and rotation (9,) of a foot's body at q."""
    fit.soles(q)  # runs the kinematics at q
    b = fit.model.body(f"{side}Foot").id
    return fit.data.xpos[b].copy(), fit.data.xmat[b].copy()


@pytest.fixture(scope="module")
def fit(avatar: AvatarModel) -> FloorFit:
    return FloorFit(avatar)


def test_the_second_planted_foot_is_put_on_the_floor_by_its_leg(
    avatar: AvatarModel, fit: FloorFit
) -> None:
    q = _knee_bent(avatar, "left", 0.12)  # (within LEG_REACH of the leg's correction)
    before = fit.soles(q)
    assert 0.005 < before[0] < SNAP and abs(before[1]) < 1e-6  # hovering, within the snap
    pos0, rot0 = _foot(fit, q, "left")
    out = fit.fit(q)
    after = fit.soles(out)
    assert np.all(np.abs(after) < 1e-3), after  # both soles on the floor
    pos1, rot1 = _foot(fit, out, "left")
    assert np.abs(pos1[:2] - pos0[:2]).max() < 1e-3  # straight down: no slip
    np.testing.assert_allclose(rot1, rot0, atol=2e-3)  # and not turned
    right = [i for i, d in enumerate(avatar.dofs) if d.bone.startswith("right")]
    np.testing.assert_array_equal(out[right], q[right])  # the planted side untouched
    assert out[2] == pytest.approx(q[2], abs=1e-12)  # and the root too


def test_a_lifted_foot_stays_in_the_air(avatar: AvatarModel, fit: FloorFit) -> None:
    q = _knee_bent(avatar, "right", 0.4)
    assert fit.soles(q)[1] > 2 * SNAP
    np.testing.assert_allclose(fit.fit(q), q, rtol=0, atol=1e-12)


def test_no_collider_ends_below_the_floor(avatar: AvatarModel, fit: FloorFit) -> None:
    q = _knee_bent(avatar, "left", 0.12)
    q[2] -= 0.05  # the whole body 5 cm into the floor
    sole, every = fit.lowest(fit.fit(q))
    assert every > -1e-9 and abs(sole) < 1e-3


def test_the_rest_height_is_continuous_and_only_ever_lowers() -> None:
    s = np.linspace(-0.01, 0.1, 2201)
    r = rest_height(s)
    assert np.all(r <= np.maximum(s, 0.0) + 1e-12)
    assert np.all(np.diff(r) >= 0) and np.abs(np.diff(r)).max() < 3 * (s[1] - s[0])
    assert np.all(r[s <= SNAP] == 0.0) and np.all(r[s > 0.05] == s[s > 0.05])

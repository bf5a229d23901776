"""Gain laws against values computed by hand, and on a small model."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pliant.shared.avatar import moved_inertia
from pliant.shared.config import GainConfig, Method, check_k_stiff, gains_for_method
from pliant.shared.errors import ConfigError
from pliant.shared.gains import (
    avatar_gains,
    joint_gains,
    joint_inertia,
    root_gains,
    stiffened,
    tracking_gains,
)

# Two rods on hinges about y: rod A (1 kg, 0.4 m) carries rod B (0.5 kg, 0.2 m) at its end.
TWO_LINK = """
<mujoco><option gravity="0 0 0"/><compiler angle="radian"/>
<worldbody><body name="a">
  <joint name="ja" type="hinge" axis="0 1 0"/>
  <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.001" mass="1"/>
  <body name="b" pos="0.4 0 0">
    <joint name="jb" type="hinge" axis="0 1 0"/>
    <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.001" mass="0.5"/>
  </body>
</body></worldbody></mujoco>
"""


def test_moved_inertia_of_two_rods_matches_the_parallel_axis_theorem() -> None:
    model = mujoco.MjModel.from_xml_string(TWO_LINK)
    inertia = moved_inertia(model)
    rod = lambda m, length: m * length**2 / 12  # noqa: E731  (thin rod about its middle)
    i_b = rod(0.5, 0.2) + 0.5 * 0.1**2
    i_a = rod(1.0, 0.4) + 1.0 * 0.2**2 + rod(0.5, 0.2) + 0.5 * 0.5**2
    np.testing.assert_allclose(inertia, [i_a, i_b], rtol=5e-3)  # capsule caps add a little


def test_joint_gains_by_hand() -> None:
    kp, kv = joint_gains(np.array([0.5, 0.1]), p_ratio=30.0, p_min=10.0)
    # 30 * 0.5 = 15 stays; 30 * 0.1 = 3 is floored to 10
    np.testing.assert_allclose(kp, [15.0, 10.0])
    np.testing.assert_allclose(kv, [2 * math.sqrt(15 * 0.5), 2 * math.sqrt(10 * 0.1)])


def test_critical_damping_gives_no_overshoot_on_one_hinge() -> None:
    i, p_ratio = 0.2, 30.0
    kp, kv = joint_gains(np.array([i]), p_ratio, 0.0)
    zeta = kv[0] / (2 * math.sqrt(kp[0] * i))
    assert zeta == pytest.approx(1.0)


def test_ball_joint_hinges_share_the_swing_inertia() -> None:
    shared = joint_inertia(np.array([0.3, 0.002, 0.29, 0.05]), ["arm", "arm", "arm", "elbow"])
    np.testing.assert_allclose(shared, [0.3, 0.3, 0.3, 0.05])


def test_root_gains_are_the_papers() -> None:
    kp, kv = root_gains(GainConfig())
    np.testing.assert_allclose(kp, [5000] * 6)
    np.testing.assert_allclose(kv, [5000] * 3 + [500] * 3)


def test_avatar_gains_put_the_root_first() -> None:
    inertia = np.array([50.0] * 3 + [5.0] * 3 + [0.4, 0.01])
    kp, _kv = avatar_gains(inertia, GainConfig(), ["hips"] * 6 + ["a", "b"])
    np.testing.assert_allclose(kp, [5000] * 6 + [12.0, 10.0])


def test_tracking_gains_keep_the_damping_ratio() -> None:
    kp, kv = np.array([10.0]), np.array([2.0])
    tkp, tkv = tracking_gains(kp, kv, 1000.0)
    assert tkp[0] == 10000.0
    assert tkv[0] / math.sqrt(tkp[0]) == pytest.approx(kv[0] / math.sqrt(kp[0]))


def test_k_stiff_multiplies_both_gains_and_is_bounded() -> None:
    kp, kv = stiffened(np.array([10.0]), np.array([2.0]), 4.0)
    assert (kp[0], kv[0]) == (40.0, 8.0)
    for bad in (0.5, 9.5, float("nan")):
        with pytest.raises(ConfigError, match="k_stiff"):
            check_k_stiff(bad)


def test_pd_strong_raises_p_ratio_only() -> None:
    cfg = gains_for_method(Method.PD_STRONG, GainConfig())
    assert cfg.p_ratio == 2100 and cfg.p_min == 10


@pytest.mark.parametrize(
    "field,value",
    [("p_ratio", -1.0), ("p_min", float("inf")), ("tracking_scale", 0.5), ("total_mass", 0.0)],
)
def test_out_of_range_configuration_is_refused_by_name(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        GainConfig(**{field: value})


def test_unknown_setting_and_method_are_named() -> None:
    with pytest.raises(ConfigError, match="p_ration"):
        GainConfig().with_(p_ration=3.0)
    with pytest.raises(ConfigError, match="PD-MEDIUM"):
        Method.parse("PD-MEDIUM")
    assert Method.parse("pd_strong") is Method.PD_STRONG

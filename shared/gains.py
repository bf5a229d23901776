"""PD gain laws, as pure functions over arrays.

P_i = max(P_ratio * I_i, P_min) and D_i = 2 sqrt(P_i I_i) (critical
damping of a joint that moves inertia I_i), after section 4 of the paper.
I_i is the moment of inertia, at T pose, of everything joint i moves; for a
ball joint built from hinges, the largest over its axes (joint_inertia).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pliant.shared.config import GainConfig
from pliant.shared.joints import ROOT_DOFS

Array = npt.NDArray[np.float64]


def joint_gains(inertia: Array, p_ratio: float, p_min: float) -> tuple[Array, Array]:
    """P [N m/rad] and D [N m s/rad] gains of hinge joints.

    Args:
        inertia: (n,) moment of inertia [kg m^2] about each joint axis of
            everything the joint moves, at T pose.
    Returns:
        kp (n,), kv (n,).
    """
    inertia = np.asarray(inertia, dtype=np.float64)
    if np.any(~np.isfinite(inertia)) or np.any(inertia <= 0):
        raise ValueError("joint inertias must be finite and positive")
    kp = np.maximum(p_ratio * inertia, p_min)
    kv = 2.0 * np.sqrt(kp * inertia)
    return kp, kv


def root_gains(cfg: GainConfig) -> tuple[Array, Array]:
    """(6,) kp, kv of the root.

    Three slides [N/m, N s/m], then three hinges [N m/rad, N m s/rad].
    """
    kp = np.array([cfg.root_kp_pos] * 3 + [cfg.root_kp_rot] * 3)
    kv = np.array([cfg.root_kd_pos] * 3 + [cfg.root_kd_rot] * 3)
    return kp, kv


def joint_inertia(inertia: Array, groups: Sequence[str]) -> Array:
    """One moved inertia per anatomical joint, shared by all of its hinges.

    A ball joint is modelled as two or three hinges whose axes move with the
    pose: the hinge that twists the upper arm at T pose swings it once the
    arm points forward. Each hinge of a joint therefore gets the joint's
    largest moved inertia (its swing inertia), so that whichever hinge ends up
    swinging the limb has the gain and damping for that load.

    Args:
        inertia: (n,) moved inertia about each hinge axis at T pose [kg m^2].
        groups: (n,) the joint (bone) each hinge belongs to.
    """
    inertia = np.asarray(inertia, dtype=np.float64)
    out = inertia.copy()
    for g in set(groups):
        idx = [i for i, x in enumerate(groups) if x == g]
        out[idx] = inertia[idx].max()
    return out


def avatar_gains(inertia: Array, cfg: GainConfig, groups: Sequence[str]) -> tuple[Array, Array]:
    """kp, kv for every DoF of an avatar, root first.

    Args:
        inertia: (nv,) moved inertia per DoF at T pose; the first ROOT_DOFS
            entries (the root) are ignored: the root has its own gains.
        groups: (nv,) the bone of each DoF (see joint_inertia).
    """
    rkp, rkv = root_gains(cfg)
    shared = joint_inertia(inertia[ROOT_DOFS:], list(groups)[ROOT_DOFS:])
    jkp, jkv = joint_gains(shared, cfg.p_ratio, cfg.p_min)
    return np.concatenate([rkp, jkp]), np.concatenate([rkv, jkv])


def tracking_gains(kp: Array, kv: Array, scale: float) -> tuple[Array, Array]:
    """The tracking simulation's gains: P times scale, D times sqrt(scale) (same damping ratio)."""
    return kp * scale, kv * np.sqrt(scale)


def stiffened(kp: Array, kv: Array, k_stiff: float) -> tuple[Array, Array]:
    """The main gains under the performer's stiffness multiplier k_stiff (both P and D)."""
    return kp * k_stiff, kv * k_stiff

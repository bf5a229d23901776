"""One avatar's command for the main simulation: checked once where it enters, clamped
to its avatar (targets within the joint limits, torques within their bounds)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from pliant.shared.avatar import AvatarModel
from pliant.shared.config import UNIT_K_STIFF, KStiff, check_k_stiff
from pliant.shared.errors import ConfigError
from pliant.shared.protocol.jitter import Record

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Command:
    """What an avatar does from the next step on, checked and clamped for its avatar.

    Attributes:
        target: (nv,) servo targets [rad | m], within the avatar's joint limits.
        torque: (nv,) feedforward torque [N m | N], within its torque bounds; None: none.
        k_stiff: the main gains' multiplier, checked.
        target_velocity: (nv,) [rad/s | m/s] (ONEWAY sets the velocity to it), or None.
    All arrays are finite float64. Made by `check` (any values: validated, then clamped)
    or `of_record` (a record the protocol layer checked on arrival: only clamped).
    """

    target: Array
    torque: Array | None
    k_stiff: KStiff
    target_velocity: Array | None

    @classmethod
    def check(
        cls,
        avatar: AvatarModel,
        target: Array,
        torque: Array | None = None,
        k_stiff: float = UNIT_K_STIFF,
        target_velocity: Array | None = None,
    ) -> Command:
        """A command from values nobody checked; ConfigError names what is wrong."""
        n = avatar.nv
        return cls.of_record(
            avatar,
            Record(
                _finite(target, n, "target"),
                check_k_stiff(k_stiff),
                None if torque is None else _finite(torque, n, "torque"),
                None if target_velocity is None else _finite(target_velocity, n, "target velocity"),
            ),
        )

    @classmethod
    def of_record(cls, avatar: AvatarModel, record: Record) -> Command:
        """A command from a checked record (its arrays finite float64 of the avatar's nv,
        as the room's records are: the protocol layer checked them, the room their widths);
        the target and torque are clamped here, once."""
        torque = record.torques
        if torque is not None:
            lo, hi = avatar.torque_bounds
            torque = np.minimum(np.maximum(torque, lo), hi)
        return cls(avatar.clamp(record.targets), torque, record.k_stiff, record.target_velocities)

    def with_torque(self, avatar: AvatarModel, torque: Array) -> Command:
        """This command with a feedforward torque (nv,) computed on this side (a thin
        client's, by the room's tracker): clamped; ConfigError if it is not finite."""
        if not np.isfinite(torque).all():
            raise ConfigError("the tracking torque is not finite")
        lo, hi = avatar.torque_bounds
        return replace(self, torque=np.minimum(np.maximum(torque, lo), hi))


def _finite(x: Array, n: int, what: str) -> Array:
    """x as an (n,) float64 array of finite numbers, or a ConfigError naming `what`."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ConfigError(f"{what} must be {n} finite numbers")
    return a

"""Controller configuration: the paper's values as defaults, validated once.

Every field is checked where the object is built; a value out of range
raises ConfigError naming the field, the value and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import StrEnum
from typing import NewType

from pliant.shared.errors import ConfigError


class Method(StrEnum):
    """How an avatar follows its performer (the paper's section 6)."""

    ONEWAY = "ONEWAY"  # kinematic: contact does not move the avatar
    PD_WEAK = "PD-WEAK"  # PD only, the main simulation's low gains
    PD_STRONG = "PD-STRONG"  # PD only, gains high enough to track quickly
    PLIANT = "PLIANT"  # low-gain PD plus the tracking simulation's torque

    @classmethod
    def parse(cls, value: str) -> Method:
        try:
            return cls(value.upper().replace("_", "-"))
        except ValueError:
            names = ", ".join(m.value for m in cls)
            raise ConfigError(f"unknown method {value!r}; choose one of {names}") from None


def check_range(name: str, value: float, lo: float, hi: float) -> None:
    """Raise ConfigError naming `name` unless value is a finite number in [lo, hi]."""
    if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"{name} = {value!r} is out of range [{lo}, {hi}]")


@dataclass(frozen=True)
class GainConfig:
    """PD gains of an avatar (section 4 of the paper).

    Attributes:
        p_ratio: P_i = p_ratio * I_i, with I_i [kg m^2] the moment of inertia
            about joint i of everything it moves, at T pose [1/s^2].
        p_min: floor on P_i [N m / rad].
        root_kp_pos, root_kd_pos: waist position gains [N/m], [N s/m].
        root_kp_rot, root_kd_rot: waist orientation gains [N m/rad], [N m s/rad].
        tracking_scale: factor from the main to the tracking simulation's P
            gains (the paper: 1000). D gains follow from critical damping at the
            scaled P, i.e. they scale by sqrt(tracking_scale), which keeps each
            joint's damping ratio.
        total_mass: the avatar's mass [kg].
    """

    p_ratio: float = 30.0
    p_min: float = 10.0
    root_kp_pos: float = 5000.0
    root_kd_pos: float = 5000.0
    root_kp_rot: float = 5000.0
    root_kd_rot: float = 500.0
    tracking_scale: float = 1000.0
    total_mass: float = 50.0

    def __post_init__(self) -> None:
        check_range("p_ratio", self.p_ratio, 1e-3, 1e6)
        check_range("p_min", self.p_min, 0.0, 1e5)
        for f in ("root_kp_pos", "root_kd_pos", "root_kp_rot", "root_kd_rot"):
            check_range(f, getattr(self, f), 0.0, 1e7)
        check_range("tracking_scale", self.tracking_scale, 1.0, 1e5)
        check_range("total_mass", self.total_mass, 1.0, 500.0)

    def with_(self, **changes: float) -> GainConfig:
        known = {f.name for f in fields(self)}
        for k in changes:
            if k not in known:
                raise ConfigError(f"unknown gain setting {k!r}; known: {sorted(known)}")
        return replace(self, **changes)


#: The paper's PD-STRONG baseline.
PD_STRONG_P_RATIO = 2100.0

#: The range of k_stiff, the performer's multiplier of the main gains (the paper maps an
#: analog trigger onto [1, 9]). The one definition: the protocol, the gamepad and the
#: control law all read it from here.
K_STIFF_MIN = 1.0
K_STIFF_MAX = 9.0

KStiff = NewType("KStiff", float)
"""A k_stiff known to lie in [K_STIFF_MIN, K_STIFF_MAX]: made by `check_k_stiff` where a
value enters (a command line, a trigger, the wire), then carried unchecked to the servo."""

#: k_stiff = 1: the main gains as they are.
UNIT_K_STIFF = KStiff(K_STIFF_MIN)


def check_k_stiff(k: float) -> KStiff:
    """k as a KStiff, or ConfigError naming k_stiff and the range."""
    check_range("k_stiff", k, K_STIFF_MIN, K_STIFF_MAX)
    return KStiff(float(k))


def gains_for_method(method: Method, base: GainConfig) -> GainConfig:
    """The main-simulation gains a method uses (PD-STRONG raises P_ratio)."""
    if method is Method.PD_STRONG:
        return base.with_(p_ratio=PD_STRONG_P_RATIO)
    return base

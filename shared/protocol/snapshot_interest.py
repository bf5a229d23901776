"""How coarsely a viewer is sent each avatar: by its distance (docs/protocol.md 4.3.1).

An error of e metres at d metres from the eye is an angle of e / d. Sending an avatar
2^c times coarser when it is 2^(c-1) NEAR_M or further away keeps that angle at or below
what the viewer sees of an avatar at NEAR_M / 2 with the full steps: 2^-position_bits /
NEAR_M rad (0.49 mrad at the default 10 bits, under one pixel of a Quest 3 at about 25
pixels a degree). A band changes only once the distance is HYSTERESIS past its edge, so
that an avatar walking along an edge does not cost a key frame at every step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from pliant.shared.protocol.snapshot_encoding import MAX_COARSE

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NEAR_M = 2.0
"""[m] avatars nearer than this come with the encoding's full steps."""
HYSTERESIS = 0.1
"""A band changes once the distance is this fraction past its edge."""
OTHERS = 1
"""The least coarseness the server sends any avatar but a player's own (a spectator:
every avatar): 2x the encoding's steps, 0.98 mm and 1.9 mrad at most at the default
bits. The others come at 30 Hz (`snapshot_rate`), and a receiver's interpolation between
their samples is millimetres off (docs/protocol.md 4.3.3), so their finer steps bought
nothing one could see."""


def band(distance: float, near: float = NEAR_M) -> int:
    """The coarseness for `distance` [m]: 0 nearer than `near`, then one more for every
    doubling, at most MAX_COARSE."""
    # 1 + floor(log2(distance / near)), as comparisons (exact at the edges; NaN: 0)
    return sum(distance >= near * (1 << k) for k in range(MAX_COARSE))


def _bands(distance: Array, near: float) -> IntArray:
    """`band` of every element."""
    out = np.zeros(distance.shape, dtype=np.int64)
    for k in range(MAX_COARSE):
        out += distance >= near * (1 << k)
    return out


def coarseness(distance: float, previous: int | None = None, near: float = NEAR_M) -> int:
    """The band for `distance`, keeping `previous` while it is within HYSTERESIS of it."""
    if previous is not None:
        lo = band(distance / (1.0 + HYSTERESIS), near)
        hi = band(distance * (1.0 + HYSTERESIS), near)
        if lo <= previous <= hi:
            return previous
    return band(distance, near)


def view(
    eye: Array | None,
    roots: Array,
    previous: Sequence[int | None] | None = None,
    near: float = NEAR_M,
    *,
    own: int | None = None,
    least: int = 0,
) -> tuple[int, ...]:
    """Per avatar, its coarseness for a viewer at `eye` (3,) [m]; roots (A, 3) [m] the
    avatars' root bodies; `previous` the last view of the same avatars (None for one not
    seen before, or for all). No eye (a spectator, whose place the server does not know):
    the bands' full steps for all. Every avatar but the `own`-th is at least `least`
    coarse (the server's OTHERS)."""
    if eye is None:
        bands = [0] * len(roots)
    else:
        d: list[float] = np.linalg.norm(roots - eye, axis=1).tolist()  # (A,)
        prev = previous if previous is not None and len(previous) == len(d) else None
        bands = [coarseness(x, None if prev is None else prev[i], near) for i, x in enumerate(d)]
    return tuple(c if i == own else max(c, least) for i, c in enumerate(bands))


FEW = 16
"""`views` of at most this many (viewer, avatar) pairs goes viewer by viewer."""


def views(
    owns: Sequence[int | None],
    roots: Array,
    previous: Sequence[Sequence[int | None]],
    near: float = NEAR_M,
    *,
    least: int = 0,
) -> list[tuple[int, ...]]:
    """`view` for several viewers at once, in a few array calls for all: viewer i sees
    from its own avatar's root, roots[owns[i]] (None: a spectator, no eye), and its last
    view was previous[i]. The same values as `view(roots[o], roots, previous[i],
    near, own=o, least=least)` viewer by viewer."""
    a = len(roots)
    if len(owns) * a <= FEW:  # the arrays' fixed cost is more than the loop's
        return [
            view(None if o is None else roots[o], roots, p, near, own=o, least=least)
            for o, p in zip(owns, previous, strict=True)
        ]
    bands = np.zeros((len(owns), a), dtype=np.int64)
    placed = [i for i, o in enumerate(owns) if o is not None]
    if placed and a:
        eyes = [o for o in owns if o is not None]
        d = np.linalg.norm(roots[None, :, :] - roots[eyes][:, None, :], axis=2)  # (P, A)
        was = np.array(
            [
                [-1 if c is None else c for c in p] if len(p) == a else [-1] * a
                for p in (previous[i] for i in placed)
            ],
            dtype=np.int64,
        ).reshape(len(placed), a)  # -1: not seen before
        lo = _bands(d / (1.0 + HYSTERESIS), near)
        hi = _bands(d * (1.0 + HYSTERESIS), near)
        keep = (was >= 0) & (lo <= was) & (was <= hi)
        bands[placed] = np.where(keep, was, _bands(d, near))
    out = np.maximum(bands, least)
    for i, o in zip(placed, (owns[i] for i in placed), strict=True):
        assert o is not None
        out[i, o] = bands[i, o]
    return [tuple(row) for row in out.tolist()]

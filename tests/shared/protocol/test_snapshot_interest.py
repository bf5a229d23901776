"""Coarseness by distance: the bands, their hysteresis, and what a viewer sees."""

from __future__ import annotations

import numpy as np
import pytest

from pliant.shared.protocol.snapshot_encoding import MAX_COARSE
from pliant.shared.protocol.snapshot_interest import (
    FEW,
    NEAR_M,
    band,
    coarseness,
    view,
    views,
)


@pytest.mark.parametrize(
    ("distance", "expected"),
    [
        (0.0, 0),
        (NEAR_M - 0.01, 0),
        (NEAR_M, 1),
        (2 * NEAR_M - 0.01, 1),
        (2 * NEAR_M, 2),
        (4 * NEAR_M, 3),
        (100.0, MAX_COARSE),
        (float("nan"), 0),
    ],
)
def test_bands_double_with_distance(distance: float, expected: int) -> None:
    assert band(distance) == expected


def test_the_error_seen_from_the_viewer_stays_within_the_near_bound() -> None:
    """Half a step of 2^-(10 - c) m at the band's nearest distance, as an angle, is never
    more than half a full step seen from NEAR_M / 2."""
    bound = 2.0**-11 / (NEAR_M / 2)
    for d in np.linspace(0.5 * NEAR_M, 40.0, 400):
        c = band(float(d))
        assert 2.0 ** (c - 11) / d <= bound + 1e-15


def test_a_band_holds_near_its_edge() -> None:
    edge = NEAR_M
    assert coarseness(edge * 1.05, previous=0) == 0  # within 10 %: stays fine
    assert coarseness(edge * 1.15, previous=0) == 1
    assert coarseness(edge * 0.95, previous=1) == 1
    assert coarseness(edge * 0.85, previous=1) == 0
    assert coarseness(edge * 8, previous=0) == 3  # far past the edge: no holding


def test_view_of_a_spectator_and_of_a_player() -> None:
    roots = np.array([[0.0, 0.0, 0.9], [1.0, 0.0, 0.9], [4.2, 0.0, 0.9], [30.0, 0.0, 0.9]])
    assert view(None, roots) == (0, 0, 0, 0)  # no place known: full steps
    assert view(roots[0], roots) == (0, 0, 2, 3)
    assert view(roots[0], roots, previous=(0, 0, 1, 3)) == (0, 0, 1, 3)  # within 10 % of 4 m
    assert view(roots[0], roots, previous=(0, 0)) == (0, 0, 2, 3)  # another room: afresh


@pytest.mark.parametrize("viewers", [1, 3, 12])
def test_views_of_many_viewers_at_once_are_each_viewers_view(viewers: int) -> None:
    """`views` (the server's, all viewers in a few array calls) gives every viewer what
    `view` gives it alone: players and spectators, avatars at band edges and within the
    hysteresis, some seen before and some not, a NaN root."""
    rng = np.random.default_rng(viewers)
    checked = 0
    for trial in range(300):
        a = int(rng.integers(0, 10))
        roots = rng.uniform(-10, 10, (a, 3))
        if a > 2:  # distances right at the edges and 5 % past them
            roots[1] = roots[0] + [NEAR_M * 2 ** int(rng.integers(0, 3)), 0.0, 0.0]
            roots[2] = roots[0] + [NEAR_M * 1.05, 0.0, 0.0]
        if a and trial % 9 == 0:
            roots[-1] = np.nan
        owns = [
            int(rng.integers(0, a)) if a and rng.random() < 0.7 else None for _ in range(viewers)
        ]
        previous = [
            [None if rng.random() < 0.3 else int(rng.integers(0, MAX_COARSE + 1)) for _ in range(a)]
            for _ in range(viewers)
        ]
        want = [
            view(None if o is None else roots[o], roots, p, own=o, least=1)
            for o, p in zip(owns, previous, strict=True)
        ]
        assert views(owns, roots, previous, least=1) == want
        checked += viewers * a > FEW  # the array path, not the loop
    assert viewers == 1 or checked > 100

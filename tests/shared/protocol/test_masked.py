"""Masked Rice blocks: what did not change costs a bit per unit, not per value."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import masked, rice
from pliant.shared.protocol.codes import ErrorCode


@settings(max_examples=200, deadline=None)
@given(
    rows=st.integers(1, 12),
    k=st.integers(1, 60),
    still=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_round_trip_and_never_longer_than_plain(rows: int, k: int, still: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = rng.geometric(0.3, (rows, k)) - 1
    values[:, rng.random(k) < still] = 0  # columns that did not move
    flat = values.ravel().astype(np.int64)
    sizes = [k, (rows - 1) * k]
    units = masked.columns(rows, k)
    block = masked.encode(flat, sizes, units, k)
    assert len(block) <= len(rice.encode(flat, sizes))
    np.testing.assert_array_equal(masked.decode(block, sizes, units, k, "x"), flat)


def test_a_still_array_takes_the_masked_form_and_a_few_bytes() -> None:
    values = np.zeros((10, 52), dtype=np.int64)
    values[:, 3] = 5  # one joint moves
    sizes = [520]
    units = masked.columns(10, 52)
    block = masked.encode(values.ravel(), sizes, units, 52)
    assert block[0] == masked.MARKER
    assert len(block) < len(rice.encode(values.ravel(), sizes)) / 4
    back = masked.decode(block, sizes, units, 52, "x")
    np.testing.assert_array_equal(back, values.ravel())


def test_a_busy_array_stays_plain() -> None:
    values = np.arange(1, 41, dtype=np.int64)
    units = masked.columns(4, 10)
    assert masked.encode(values, [40], units, 10) == rice.encode(values, [40])


@pytest.mark.parametrize(
    ("block", "message"),
    [
        (bytes([0xFF]), "truncated unit mask"),
        (bytes([0xFF, 0x01, 0x00]), "bad padding after the unit mask"),  # 7 units: bit 7 set
        (bytes([0xFF, 0x80]), "truncated Rice block"),  # unit 0 set, no Rice block follows
    ],
)
def test_malformed_masks_are_refused(block: bytes, message: str) -> None:
    with pytest.raises(ProtocolError, match=message) as err:
        masked.decode(block, [14], masked.columns(2, 7), 7, "x")
    assert err.value.code is ErrorCode.MALFORMED

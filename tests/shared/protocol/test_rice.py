"""The fast Rice and masked codecs against a slow reference of the layout
(docs/protocol.md 4.1, "Rice block"): the same bytes out, the same values or the same
error back, on random valid blocks and on blocks mutated at random."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pliant.shared.errors import ProtocolError
from pliant.shared.protocol import masked, rice
from pliant.shared.protocol import upstream_encoding as up
from pliant.shared.protocol.codes import ErrorCode

IntArray = npt.NDArray[np.int64]
MAX_PARAM, MAX_VALUE, MARKER = rice.MAX_PARAM, rice.MAX_VALUE, masked.MARKER


# --- the reference: the layout spelt out bit by bit, in plain Python -----------------


def ref_best_param(values: Sequence[int]) -> int:
    costs = [sum(v >> m for v in values) + len(values) * (1 + m) for m in range(MAX_PARAM + 1)]
    return costs.index(min(costs)) if values else 0


def _pack(bits: list[int]) -> bytes:
    bits = bits + [0] * (-len(bits) % 8)
    return bytes(int("".join(map(str, bits[i : i + 8])), 2) for i in range(0, len(bits), 8))


def ref_encode(values: Sequence[int], sizes: Sequence[int]) -> bytes:
    if any(not 0 <= v <= MAX_VALUE for v in values):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"residual outside 0..{MAX_VALUE}")
    params, m, start = [], [], 0
    for size in sizes:
        params.append(ref_best_param(values[start : start + size]))
        m += [params[-1]] * size
        start += size
    bits: list[int] = []
    for v, p in zip(values, m, strict=True):
        bits += [1] * (v >> p) + [0]
    for v, p in zip(values, m, strict=True):
        bits += [(v >> (p - 1 - j)) & 1 for j in range(p)]
    return bytes(params) + _pack(bits)


def _err(field: str, what: str, code: ErrorCode = ErrorCode.MALFORMED) -> ProtocolError:
    return ProtocolError(code, f"{field}: {what}")


def ref_decode(data: bytes, sizes: Sequence[int], field: str) -> list[int]:
    groups, n = len(sizes), sum(sizes)
    if len(data) < groups:
        raise _err(field, "truncated Rice block")
    params = list(data[:groups])
    if params and max(params) > MAX_PARAM:
        raise _err(field, f"Rice parameter above {MAX_PARAM}")
    if any(size == 0 and p for p, size in zip(params, sizes, strict=True)):
        raise _err(field, "parameter of an empty group is not 0")
    bits = [(b >> (7 - j)) & 1 for b in data[groups:] for j in range(8)]
    if n == 0:
        if bits:
            raise _err(field, "data after an empty Rice block")
        return []
    pos, q = 0, []
    for _ in range(n):
        count = 0
        while pos < len(bits) and bits[pos]:
            count, pos = count + 1, pos + 1
        if pos == len(bits):
            raise _err(field, "truncated Rice block")
        q.append(count)
        pos += 1
    m = [p for p, size in zip(params, sizes, strict=True) for _ in range(size)]
    if pos + sum(m) > len(bits):
        raise _err(field, "truncated Rice block")
    values = []
    for qi, p in zip(q, m, strict=True):
        r = 0
        for _ in range(p):
            r, pos = 2 * r + bits[pos], pos + 1
        values.append((qi << p) | r)
    if len(bits) - pos >= 8 or any(bits[pos:]):
        raise _err(field, "bad padding after the Rice block")
    if max(values) > MAX_VALUE:
        raise _err(field, f"residual above {MAX_VALUE}", ErrorCode.OUT_OF_RANGE)
    return values


def _kept(keep: list[bool], sizes: Sequence[int]) -> list[int]:
    out, start = [], 0
    for size in sizes:
        out.append(sum(keep[start : start + size]))
        start += size
    return out


def ref_masked_encode(
    values: Sequence[int], sizes: Sequence[int], units: Sequence[int], n_units: int
) -> bytes:
    plain = ref_encode(values, sizes)
    used = [False] * n_units
    for v, u in zip(values, units, strict=True):
        used[u] = used[u] or v != 0
    if all(used):
        return plain
    keep = [used[u] for u in units]
    kept = [v for v, k in zip(values, keep, strict=True) if k]
    form = bytes([MARKER]) + _pack([int(b) for b in used]) + ref_encode(kept, _kept(keep, sizes))
    return form if len(form) < len(plain) else plain


def ref_masked_decode(
    data: bytes, sizes: Sequence[int], units: Sequence[int], n_units: int, field: str
) -> list[int]:
    if not data or data[0] != MARKER:
        return ref_decode(data, sizes, field)
    m = (n_units + 7) // 8
    if len(data) < 1 + m:
        raise _err(field, "truncated unit mask")
    bits = [(b >> (7 - j)) & 1 for b in data[1 : 1 + m] for j in range(8)]
    if any(bits[n_units:]):
        raise _err(field, "bad padding after the unit mask")
    keep = [bool(bits[u]) for u in units]
    kept = iter(ref_decode(data[1 + m :], _kept(keep, sizes), field))
    return [next(kept) if k else 0 for k in keep]


# --- strategies ------------------------------------------------------------------


@st.composite
def blocks(draw: st.DrawFn) -> tuple[list[int], list[int]]:
    """Values (geometric of a random scale, some large, some runs of zeros) and groups."""
    sizes = draw(st.lists(st.integers(0, 40), min_size=1, max_size=4))
    scale = draw(st.sampled_from([0, 1, 3, 40, 5000, 1 << 20]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    v = rng.geometric(1.0 / (1 + scale), sum(sizes)) - 1
    v[rng.random(v.size) < draw(st.floats(0, 1))] = 0
    if v.size and draw(st.booleans()):
        v[rng.integers(v.size)] = draw(st.integers(0, MAX_VALUE))
    return np.minimum(v, MAX_VALUE).tolist(), sizes


def _mutate(data: bytes, how: int, where: int, byte: int) -> bytes:
    if not data:
        return bytes([byte])
    i = where % len(data)
    if how == 0:  # flip a bit
        return data[:i] + bytes([data[i] ^ (1 << (byte % 8))]) + data[i + 1 :]
    if how == 1:  # cut short
        return data[:i]
    if how == 2:  # one byte too many
        return data + bytes([byte])
    return data[:i] + bytes([byte]) + data[i + 1 :]  # overwrite a byte


def _outcome(fn: object, *args: object) -> tuple[str, object]:
    try:
        out = fn(*args)  # type: ignore[operator]
    except ProtocolError as e:
        return "error", (e.code, str(e))
    return "values", [int(x) for x in out]


# --- the fast code equals the reference ------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(block=blocks())
def test_rice_writes_the_reference_bytes_and_reads_them_back(
    block: tuple[list[int], list[int]],
) -> None:
    values, sizes = block
    data = rice.encode(np.array(values, dtype=np.int64), sizes)
    assert data == ref_encode(values, sizes)
    assert rice.decode(data, sizes, "x").tolist() == values
    start = 0
    for size in sizes:
        group = values[start : start + size]
        assert rice.best_param(np.array(group, dtype=np.int64)) == ref_best_param(group)
        start += size


@settings(max_examples=400, deadline=None)
@given(
    block=blocks(),
    how=st.integers(0, 3),
    where=st.integers(0, 10_000),
    byte=st.integers(0, 255),
)
def test_rice_decodes_mutated_blocks_as_the_reference(
    block: tuple[list[int], list[int]], how: int, where: int, byte: int
) -> None:
    values, sizes = block
    data = _mutate(ref_encode(values, sizes), how, where, byte)
    assert _outcome(rice.decode, data, sizes, "x") == _outcome(ref_decode, data, sizes, "x")


@st.composite
def masked_blocks(draw: st.DrawFn) -> tuple[list[int], list[int], int, int]:
    rows, k = draw(st.integers(1, 12)), draw(st.integers(1, 30))
    head = draw(st.integers(0, min(rows, 2)))
    sizes = [k] * head + [(rows - head) * k]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    v = rng.geometric(draw(st.sampled_from([0.9, 0.3, 0.01])), (rows, k)) - 1
    v[:, rng.random(k) < draw(st.floats(0, 1))] = 0  # columns that did not move
    return v.ravel().tolist(), sizes, rows, k


@settings(max_examples=300, deadline=None)
@given(block=masked_blocks(), how=st.integers(0, 4), where=st.integers(0, 10_000))
def test_masked_equals_the_reference_on_valid_and_mutated_blocks(
    block: tuple[list[int], list[int], int, int], how: int, where: int
) -> None:
    values, sizes, rows, k = block
    units = masked.columns(rows, k)
    data = masked.encode(np.array(values, dtype=np.int64), sizes, units, k)
    assert data == ref_masked_encode(values, sizes, units.tolist(), k)
    if how < 4:
        data = _mutate(data, how, where, where % 256)
    fast = _outcome(masked.decode, data, sizes, units, k, "x")
    assert fast == _outcome(ref_masked_decode, data, sizes, units.tolist(), k, "x")
    if how == 4:
        assert fast == ("values", values)


@settings(max_examples=150, deadline=None)
@given(
    rows=st.integers(1, 12),
    widths=st.lists(st.integers(1, 20), min_size=1, max_size=4),
    history=st.sampled_from([0, 1, 2]),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_batch_of_arrays_codes_as_each_array_alone(
    rows: int, widths: list[int], history: int, seed: int
) -> None:
    """`pack_arrays` / `unpack_arrays` (one pass over a batch's arrays side by side) give
    each array's block and values as `pack` / `unpack` of it alone (itself checked
    against the golden vectors in test_codec.py), with each array's own prediction order
    and its steps one for the array or one per column (-8..20 bits, protocol v3)."""
    rng = np.random.default_rng(seed)
    xs = [np.cumsum(rng.normal(0, 0.01, (rows, k)), axis=0) for k in widths]
    bits: list[up.Bits] = [
        int(rng.integers(0, 12))
        if rng.random() < 0.5
        else tuple(int(b) for b in rng.integers(-8, 12, k))
        for k in widths
    ]
    orders = [int(o) for o in rng.integers(0, 3, len(widths))]
    prevs = [
        rng.integers(-1000, 1000, (history, k)).astype(np.int64) if history else None
        for k in widths
    ]
    fields = [f"a{i}" for i in range(len(widths))]
    together = up.pack_arrays(xs, bits, orders, fields, prevs)
    for x, b, o, f, p, (block, tail) in zip(xs, bits, orders, fields, prevs, together, strict=True):
        alone, alone_tail = up.pack_arrays([x], [b], [o], [f], [p])[0]
        assert block == alone
        np.testing.assert_array_equal(tail, alone_tail)
    back = up.unpack_arrays([b for b, _ in together], rows, widths, bits, orders, fields, prevs)
    for x, b, (values, tail), (_, sent_tail) in zip(xs, bits, back, together, strict=True):
        step = np.ldexp(1.0, -np.asarray(b))
        assert np.all(np.abs(values - x) <= 0.5 * step + 1e-12)
        np.testing.assert_array_equal(tail, sent_tail)


def test_a_value_out_of_the_fixed_point_range_names_its_array() -> None:
    xs = [np.zeros((3, 2)), np.array([[0.0], [1.0], [2.0]])]
    with pytest.raises(ProtocolError, match=r"\bb: \|value\|") as err:
        up.pack_arrays(xs, [4, 23], [2, 2], ["a", "b"], [None, None])
    assert err.value.code is ErrorCode.OUT_OF_RANGE


def test_cached_shapes_are_read_only() -> None:
    """The units that `columns` caches are shared by every caller: none may change them."""
    units = masked.columns(3, 4)
    assert units is masked.columns(3, 4)
    with pytest.raises(ValueError, match="read-only"):
        units[0] = 7


@settings(max_examples=300, deadline=None)
@given(
    batch=st.lists(masked_blocks(), min_size=1, max_size=4),
    how=st.integers(0, 4),
    which=st.integers(0, 3),
    where=st.integers(0, 10_000),
)
def test_blocks_decoded_together_equal_each_block_alone(
    batch: list[tuple[list[int], list[int], int, int]], how: int, which: int, where: int
) -> None:
    """`masked.decode_columns` (every Rice block of a batch in one pass) returns each
    block's values, or the error that decoding them one by one, in order, raises."""
    blocks = []
    for i, (values, sizes, rows, k) in enumerate(batch):
        data = masked.encode(np.array(values, dtype=np.int64), sizes, masked.columns(rows, k), k)
        if how < 4 and i == which % len(batch):
            data = _mutate(data, how, where, where % 256)
        blocks.append((data, sizes, rows, k, f"a{i}"))

    def alone() -> list[IntArray]:
        return [masked.decode(d, s, masked.columns(r, k), k, f) for d, s, r, k, f in blocks]

    together = _outcome(lambda: np.concatenate(masked.decode_columns(blocks)))
    assert together == _outcome(lambda: np.concatenate(alone()))
    if how == 4:
        assert together == ("values", [v for values, *_ in batch for v in values])

"""`encode_avatar` for all the avatars one snapshot needs coded, in one pass of array
calls instead of dozens of small ones each (docs/architecture.md, "What the codec
pays").

The server codes each avatar of a snapshot once per coarseness and history
(`snapshot_fanout`): for 16 players about 40 codings a snapshot, each a block of 154
values. numpy's per-call overhead, not the arithmetic, made their cost:
`encode_avatars` quantises, predicts, picks the modes, plans the Rice parameters and
writes the bits of all of them together, and gives the same bytes as `encode_avatar`
one by one (tests/shared/protocol/test_snapshot_batch.py checks it on every branch).

The plan: a Rice block's size f(m) = sum(v >> m) + n (1 + m) is convex in m (`rice._plan`),
so its smallest minimiser is the first argmin of f over m = 0..MAX_PARAM (in fact up to
the largest value's bit length, past which f only grows), computed for every group of
every avatar at once, for the plain and the masked form from the same sums.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from pliant.shared.protocol import masked, rice
from pliant.shared.protocol.snapshot_encoding import (
    _WILD,
    KEY,
    MAX_MODE,
    Frame,
    SnapshotEncoding,
    encode_avatar,
)
from pliant.shared.protocol.upstream_encoding import MAX_FIXED

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Coded = tuple[int, bytes, Frame]  # (mode, payload, frame), as encode_avatar returns
ALONE = 2
"""Up to this many avatars of one size are coded one by one: the batch's own fixed cost
(some forty array calls) is more than theirs."""


class AvatarJob(NamedTuple):
    """One avatar to code: its bodies (nb, 3) [m] and (nb, 4), the frames of the stream
    it is predicted from (`SnapshotHistory.previous`, oldest first) and its coarseness."""

    positions: Array
    quaternions: Array
    previous: list[Frame]
    coarse: int


def encode_avatars(jobs: Sequence[AvatarJob], encoding: SnapshotEncoding) -> list[Coded]:
    """[encode_avatar(positions, quaternions, encoding, previous, coarse) for each job],
    byte for byte. Raises what encode_avatar raises for the first job that cannot be
    coded."""
    out: list[Coded | None] = [None] * len(jobs)
    by_nb: dict[int, list[int]] = {}
    for i, job in enumerate(jobs):
        by_nb.setdefault(job.positions.shape[0], []).append(i)
    for nb, index in by_nb.items():
        batch = [jobs[i] for i in index]
        coded = _batch(batch, nb, encoding) if len(batch) > ALONE else None
        if coded is None:  # few, or out of range: one by one (for encode_avatar's own error)
            coded = [encode_avatar(j[0], j[1], encoding, j[2], j[3]) for j in batch]
        for i, c in zip(index, coded, strict=True):
            out[i] = c
    return [c for c in out if c is not None]


def _quantise(x: Array, bits: IntArray) -> IntArray | None:
    """`upstream_encoding.quantise` of (R, ...) rows, row r with bits[r]; None when a
    value is out of range (or not finite)."""
    scale = np.left_shift(1, bits).astype(np.float64).reshape((-1,) + (1,) * (x.ndim - 1))
    scaled = x * scale
    scaled += 0.5
    np.floor(scaled, out=scaled)
    if not np.isfinite(scaled).all() or float(np.abs(scaled).max(initial=0.0)) >= MAX_FIXED:
        return None
    q: IntArray = scaled.astype(np.int64)
    return q


@cache
def _layout(nb: int) -> tuple[IntArray, IntArray, tuple[int, ...]]:
    """For an avatar of nb bodies: each value's Rice group (7 nb,), its unit of the mask
    (7 nb,) and the groups' sizes (all read-only)."""
    sizes = (3, 3 * (nb - 1), 4 * nb)
    group = np.repeat(np.arange(3, dtype=np.int64), sizes)
    body = np.arange(nb, dtype=np.int64)
    units = np.concatenate([np.repeat(body, 3), nb + np.repeat(body, 4)])
    for a in (group, units):
        a.flags.writeable = False
    return group, units, sizes


_SHIFTS = np.arange(rice.MAX_PARAM + 1, dtype=np.int64)  # every Rice parameter


def _batch(jobs: list[AvatarJob], nb: int, encoding: SnapshotEncoding) -> list[Coded] | None:
    """The codings of R avatars of nb bodies each; None if one is out of range."""
    r = len(jobs)
    coarse = np.array([j.coarse for j in jobs], dtype=np.int64)
    p = _quantise(np.stack([j.positions for j in jobs]), encoding.position_bits - coarse)
    if p is None:
        return None
    quat = np.array(np.stack([j.quaternions for j in jobs]), dtype=np.float64)  # (R, nb, 4)
    # the sign nearer the stream's last frame (a key frame: w >= 0)
    depth = np.array([min(len(j.previous), MAX_MODE) for j in jobs], dtype=np.int64)
    history = np.zeros((r, MAX_MODE, 7 * nb), dtype=np.int64)  # newest first, zeros past
    for i, j in enumerate(jobs):  # the history (their weights are 0)
        for k, frame in enumerate(j.previous[::-1][:MAX_MODE]):
            history[i, k] = frame.values
    last_q = history[:, 0, 3 * nb :].reshape(r, nb, 4)  # the last frame's quaternions
    flip = np.where((depth > 0)[:, None], (quat * last_q).sum(axis=2) < 0, quat[:, :, 0] < 0)
    quat[flip] *= -1.0
    q = _quantise(quat, encoding.quaternion_bits - coarse)
    if q is None:
        return None
    values = np.concatenate([p.reshape(r, 3 * nb), q.reshape(r, 4 * nb)], axis=1)  # (R, 7 nb)
    # every delta mode the history allows, at once: (R, 3, 7 nb) residuals
    f1, f2, f3 = history[:, 0], history[:, 1], history[:, 2]  # _WEIGHTS' rows, spelt out
    candidates = values[:, None, :] - np.stack([f1, 2 * f1 - f2, 3 * (f1 - f2) + f3], axis=1)
    size = np.abs(candidates)
    allowed = (size.max(axis=2) < _WILD) & (np.arange(MAX_MODE) < depth[:, None])  # (R, 3)
    cost = np.where(allowed, size.sum(axis=2), np.iinfo(np.int64).max)
    best = np.argmin(cost, axis=1)  # the cheapest, the lowest mode on a tie
    delta = allowed.any(axis=1)
    mode = np.where(delta, best + 1, KEY)
    key = values.copy()  # key frames: the other positions against the root's
    key[:, 3 : 3 * nb] -= np.tile(p[:, 0], (1, nb - 1))
    residual = np.where(delta[:, None], candidates[np.arange(r), best], key)
    z = rice.zigzag(residual)  # (R, 7 nb)
    if int(z.max(initial=0)) > rice.MAX_VALUE or int(z.min(initial=0)) < 0:
        return None
    payloads = _payloads(z, nb)
    keys = values.tobytes()  # each row's Frame.key is its coarseness, then these bytes
    row = values.itemsize * 7 * nb
    return [
        (m, payload, Frame.of_values(values[i], nb, c, keys[i * row : (i + 1) * row]))
        for i, (m, payload, c) in enumerate(
            zip(mode.tolist(), payloads, coarse.tolist(), strict=True)
        )
    ]


def _payloads(z: IntArray, nb: int) -> list[bytes]:
    """`masked.encode(z[i], groups, units, 2 nb)` for every row of z (R, 7 nb)."""
    r = z.shape[0]
    group, units, sizes = _layout(nb)
    onehot = (group[:, None] == np.arange(3)).astype(np.int64)  # (7 nb, 3)
    nonzero = z != 0
    used = np.concatenate(
        [
            nonzero[:, : 3 * nb].reshape(r, nb, 3).any(2),
            nonzero[:, 3 * nb :].reshape(r, nb, 4).any(2),
        ],
        axis=1,
    )  # (R, 2 nb): the units with a non-zero value
    keep = used[:, units]  # (R, 7 nb)
    # sum(v >> m) per group for every m up to the largest value's bit length (past it
    # f(m) only grows); the same sums serve the masked form: what it leaves out is zeros
    top = min(rice.MAX_PARAM, int(z.max(initial=0)).bit_length())
    shifted = z[:, None, :] >> _SHIFTS[: top + 1, None]  # (R, M, 7 nb)
    sums = np.add.reduceat(shifted, [0, 3, 3 * nb], axis=2)  # (R, M, 3)
    if nb == 1:  # the second group is empty (reduceat gave the next value)
        sums[:, :, 1] = 0
    plain_params, plain_bits = _plan(sums, np.asarray(sizes, dtype=np.int64)[None, :])
    kept_params, kept_bits = _plan(sums, keep.astype(np.int64) @ onehot)
    plain_len = 3 + (plain_bits + 7) // 8
    kept_len = 3 + (kept_bits + 7) // 8
    mask_bytes = 1 + (2 * nb + 7) // 8
    dropped = 7 * nb - keep.sum(axis=1)
    # masked.encode's choice: the masked form when something is left out and it is
    # shorter (the plain one on a tie), or surely shorter (8 (mask + 2) values left out)
    is_masked = ~used.all(axis=1) & (
        (dropped >= 8 * (mask_bytes + 1)) | (mask_bytes + kept_len < plain_len)
    )
    params = np.where(is_masked[:, None], kept_params, plain_params)  # (R, 3)
    chosen = np.where(is_masked[:, None], keep, True)  # (R, 7 nb)
    bodies = _write(z, chosen, params[:, group])
    masks = np.packbits(used, axis=1)
    out = []
    for i, body in enumerate(bodies):
        head = bytes(params[i].tolist())
        if is_masked[i]:
            head = bytes([masked.MARKER]) + masks[i].tobytes() + head
        out.append(head + body)
    return out


def _plan(sums: IntArray, counts: IntArray) -> tuple[IntArray, IntArray]:
    """Per row and group (R, 3): the smallest m minimising the Rice size of the values
    coded (sums (R, M, 3): the sum of the group's values >> m; counts (R, 3) or (1, 3):
    how many it codes), and the bits of all three groups at their m (R,)."""
    f = sums + counts[:, None, :] * (1 + _SHIFTS[: sums.shape[1], None])  # (R, M, 3)
    m = np.argmin(f, axis=1)  # the first: the smallest minimiser (f is convex)
    bits = np.take_along_axis(f, m[:, None, :], axis=1)[:, 0, :].sum(axis=1)
    return m, bits


def _write(z: IntArray, chosen: npt.NDArray[np.bool_], m_all: IntArray) -> list[bytes]:
    """`rice.write`'s bits (the unary quotients, then the remainders, zero-padded to a
    byte) of the chosen values of each row, with each value's parameter m_all (R, 7 nb);
    all rows in one bit buffer, each starting on a byte."""
    r = z.shape[0]
    row, _ = np.nonzero(chosen)
    v, m = z[chosen], m_all[chosen]  # (n,) the values coded, row by row, in order
    q = v >> m
    unary = np.bincount(row, weights=q + 1, minlength=r).astype(np.int64)  # (R,) bits
    rem = np.bincount(row, weights=m, minlength=r).astype(np.int64)
    nbytes = (unary + rem + 7) // 8
    offset = 8 * (np.cumsum(nbytes) - nbytes)  # (R,) each row's first bit
    total = int(8 * nbytes.sum())
    # unary: q ones then a zero per value, from the row's start
    run_end = np.cumsum(q + 1)
    before = np.cumsum(unary) - unary  # unary bits of the rows before, in run_end's count
    start = offset[row] + run_end - (q + 1) - before[row]
    edges = np.zeros(total + 1, dtype=np.int8)
    edges[start] = 1  # the runs' starts and ends are distinct
    edges[start + q] -= 1
    bits = np.cumsum(edges[:-1], dtype=np.int8).view(np.uint8)
    # remainders: m bits per value, most significant first, after the row's unary part
    if rem.any():
        m_end = np.cumsum(m)
        m_before = np.cumsum(rem) - rem
        first = offset[row] + unary[row] + m_end - m - m_before[row]  # (n,)
        which = np.repeat(np.arange(v.size), m)
        j = np.arange(which.size) - np.repeat(m_end - m, m)  # bit j of its value
        bits[first[which] + j] = (v[which] >> (m[which] - 1 - j)) & 1
    packed = np.packbits(bits).tobytes()
    ends = np.cumsum(nbytes).tolist()
    return [packed[a - n : a] for a, n in zip(ends, nbytes.tolist(), strict=True)]

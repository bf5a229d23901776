"""The bandwidth budgets, on realistic smooth motion: Upstream <= 30 kB/s per client at
500 Hz, snapshots <= 8 kB/s per avatar at 60 Hz, with bounded reconstruction error."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from pliant.shared.protocol.bandwidth import (
    lively_dancers,
    measure_array,
    measure_snapshots,
    measure_upstream,
)
from pliant.shared.protocol.upstream_encoding import UpstreamEncoding

Array = npt.NDArray[np.float64]

STEP = 0.002  # [s] 500 Hz
UPSTREAM_BUDGET = 30_000  # [B/s] per client
SNAPSHOT_BUDGET = 8_000  # [B/s] per avatar


def sum_of_sines(
    rng: np.random.Generator, t: Array, k: int, amp: tuple[float, float], fmax: float
) -> Array:
    """(len(t), k): per column an offset and three sines up to `fmax` [Hz], the column's
    amplitude log-uniform in `amp`."""
    out = np.empty((t.size, k))
    for j in range(k):
        a = np.exp(rng.uniform(np.log(amp[0]), np.log(amp[1])))
        out[:, j] = rng.uniform(-0.5, 0.5) * a
        for _ in range(3):
            f = rng.uniform(0.2, fmax)
            out[:, j] += a / 3 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return out


def tracking_signal(seed: int = 0, seconds: float = 1.0) -> tuple[Array, Array, Array]:
    """52 targets [rad] (0.05-0.6 rad, noise 1e-4 rad), 52 torques [N m] (1-50 N m, noise
    0.02 N m), k_stiff in [2, 4]; at 500 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / STEP)) * STEP
    targets = sum_of_sines(rng, t, 52, (0.05, 0.6), 3.0) + rng.normal(0, 1e-4, (t.size, 52))
    torques = sum_of_sines(rng, t, 52, (1.0, 50.0), 3.0) + rng.normal(0, 0.02, (t.size, 52))
    k_stiff = 3.0 + np.sin(2 * np.pi * 0.5 * t)
    return targets, torques, k_stiff


def test_upstream_fits_the_budget() -> None:
    targets, torques, k_stiff = tracking_signal()
    report = measure_upstream(targets, k_stiff, torques, timestep=STEP, batch=10)
    assert report.frames == 50
    assert report.bytes_per_s <= UPSTREAM_BUDGET
    assert report.max_error["targets"] <= 1e-3
    assert report.max_error["targets"] <= 2**-12 + 1e-12  # half the 2^-11 step
    assert report.max_error["torques"] <= 2**-5 + 1e-12  # half the 2^-4 N m step


def test_upstream_fits_the_budget_even_without_stream_prediction() -> None:
    """Every batch key-coded (decodable alone) still fits: delta coding is the margin."""
    targets, torques, k_stiff = tracking_signal()
    keyed = measure_upstream(targets, k_stiff, torques, timestep=STEP, delta=False)
    streamed = measure_upstream(targets, k_stiff, torques, timestep=STEP, delta=True)
    assert keyed.bytes_per_s <= UPSTREAM_BUDGET
    assert streamed.bytes_per_s < 0.85 * keyed.bytes_per_s


def test_upstream_thin_mode_is_cheaper() -> None:
    targets, _, k_stiff = tracking_signal()
    report = measure_upstream(targets, k_stiff, None, timestep=STEP)
    assert report.bytes_per_s <= UPSTREAM_BUDGET / 2


def test_finer_steps_cost_bytes_and_buy_precision() -> None:
    targets, _, _ = tracking_signal()
    coarse = measure_array(targets, bits=9)
    fine = measure_array(targets, bits=14)
    assert coarse[0] < fine[0]
    assert coarse[1] > fine[1]
    for bits, (_, max_error, rms_error) in ((9, coarse), (14, fine)):
        assert max_error <= 2.0 ** -(bits + 1) + 1e-12
        assert rms_error <= max_error


def test_upstream_encoding_is_a_parameter() -> None:
    targets, torques, k_stiff = tracking_signal()
    encoding = UpstreamEncoding(target_bits=14, torque_bits=6)
    report = measure_upstream(targets, k_stiff, torques, timestep=STEP, encoding=encoding)
    assert report.max_error["targets"] <= 2**-15 + 1e-12
    assert report.max_error["torques"] <= 2**-7 + 1e-12


@pytest.mark.parametrize("avatars", [2, 4])
def test_snapshots_fit_the_budget(avatars: int) -> None:
    """Per avatar in a room of `avatars`: the frame's own fields (about 57 bytes, 3.4 kB/s
    at 60 Hz) are shared by all avatars; the first snapshot is a full one."""
    pos, quat = lively_dancers(avatars)
    report = measure_snapshots(pos, quat, rate=60.0)
    assert report.bytes_per_s / avatars <= SNAPSHOT_BUDGET
    assert report.max_error["positions"] <= 2e-3
    assert report.max_error["positions"] <= 2**-11 + 1e-12  # half the 2^-10 m step
    assert report.max_error["angle"] <= 2e-3  # [rad], about 0.1 degree


def test_each_added_avatar_costs_less_than_the_budget() -> None:
    one = measure_snapshots(*lively_dancers(1), rate=60.0)
    four = measure_snapshots(*lively_dancers(4), rate=60.0)
    assert (four.bytes_per_s - one.bytes_per_s) / 3 <= 0.75 * SNAPSHOT_BUDGET

"""Figures of merit for tracking and contact, as pure functions over sampled signals."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def lag_ms(inp: Array, out: Array, h: float, start: int, stop: int, max_ms: float = 500.0) -> float:
    """The delay tau in [0, max_ms] at step resolution minimising RMS(out[k] - inp[k - tau]).

    Evaluated over steps [start, stop) (the motion and the half second after it).
    """
    best, best_lag = np.inf, 0
    for lag in range(round(max_ms * 1e-3 / h) + 1):
        ks = np.arange(max(start, lag), stop)
        rms = float(np.sqrt(np.mean((out[ks] - inp[ks - lag]) ** 2)))
        if rms < best - 1e-15:
            best, best_lag = rms, lag
    return best_lag * h * 1e3


def overshoot_deg(inp: Array, out: Array, stop: int) -> float:
    """Largest excursion of out beyond the final target after the input stops [deg of rad input]."""
    final = inp[-1]
    sign = np.sign(final - inp[0]) or 1.0
    return float(max(0.0, np.degrees(np.max(sign * (out[stop:] - final)))))


def settle_s(inp: Array, out: Array, h: float, stop: int, tol_deg: float = 1.0) -> float | None:
    """Time after the stop until out stays within tol of the final target; None if it never does."""
    err = np.degrees(np.abs(out[stop:] - inp[-1]))
    outside = np.nonzero(err > tol_deg)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == err.size - 1:
        return None
    return (last + 1) * h


def rms_deg(inp: Array, out: Array) -> float:
    return float(np.degrees(np.sqrt(np.mean((out - inp) ** 2))))

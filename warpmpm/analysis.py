"""Post-processing of recorded signals: periods from zero crossings, centre-of-mass values."""

from __future__ import annotations

import numpy as np

__all__ = ["upward_zero_crossings", "mean_period"]


def upward_zero_crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where ``y`` crosses zero upwards, by linear interpolation between samples."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    i = np.nonzero((y[:-1] < 0) & (y[1:] >= 0))[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def mean_period(t: np.ndarray, y: np.ndarray) -> float:
    """Mean spacing of the upward zero crossings of ``y(t)``; NaN with fewer than two."""
    tc = upward_zero_crossings(t, y)
    return float(np.mean(np.diff(tc))) if len(tc) >= 2 else float("nan")

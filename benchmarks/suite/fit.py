"""Growth exponents of time against size: least squares on log-log axes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import linregress

#: "Should grow no faster than linearly": the largest exponent that passes.
LINEAR_EXPONENT = 1.0


@dataclass(frozen=True)
class PowerFit:
    """seconds ~ coefficient * size ** exponent, fitted on log-log axes.

    exponent: slope of log(seconds) over log(size); stderr: its standard error (nan for two
    points); coefficient: seconds at size 1.
    """

    exponent: float
    stderr: float
    coefficient: float

    @property
    def at_most_linear(self) -> bool:
        return bool(self.exponent <= LINEAR_EXPONENT)


class FitError(ValueError):
    """Too few or non-positive points for a log-log fit."""


def power_fit(sizes, seconds) -> PowerFit:
    """Fit seconds = c * size^k. sizes, seconds: (N,) positive, N >= 2, at least two sizes."""
    x = np.asarray(sizes, dtype=np.float64)
    y = np.asarray(seconds, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1 or len(x) < 2 or len(np.unique(x)) < 2:
        raise FitError(f"need >= 2 distinct sizes with one time each, got {x.shape}, {y.shape}")
    if np.any(x <= 0) or np.any(y <= 0):
        raise FitError("sizes and seconds must be positive for a log-log fit")
    r = linregress(np.log(x), np.log(y))
    stderr = float(r.stderr) if len(x) > 2 else float("nan")
    return PowerFit(float(r.slope), stderr, float(np.exp(r.intercept)))

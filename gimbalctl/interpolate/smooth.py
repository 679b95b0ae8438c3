"""An approximating fit on SO(3) within a tolerance: the exact C2 :class:`~.spline.Spline` through far
fewer knots, chosen adaptively, whose deviation from *every* sample is at most the tolerance.

Recorded motion (motion capture, SLAM) carries jitter: interpolated exactly, 0.1° of noise between
samples 10 ms apart asks for thousands of °/s² and a retimed playback crawls. :func:`fit` keeps the
motion and drops the noise:

1. the samples are put in one hemisphere (sign-continuous);
2. knots start on a coarse grid (:data:`START_SPACING` s, and both ends);
3. the spline (rest boundary: ω = α = 0 at both ends) through the knots is evaluated at every sample;
   in every knot interval that holds a sample deviating by more than ``tol``, the worst sample becomes
   a knot; repeated until no sample deviates by more than ``tol``.

A knot's value is the mean of the :data:`WINDOW` samples either side of it (noise averaged out), or
the sample itself where that mean is more than ``tol/2`` from it; so at a knot the deviation is at most
``tol/2``, and refinement ends (at the latest when every sample is a knot). The result is checked on
every sample: :attr:`Fit.max_deviation` ≤ ``tol`` always. Cost: a few spline builds and evaluations,
O(N log N); about 0.3 s for 100,000 samples (``benchmarks/bench_recorded.py``).

Units: rad, s. Quaternions (w, x, y, z).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..so3 import _kernels as _K
from .spline import Spline
from .tangent import quat_exp, quat_log

__all__ = ["Fit", "fit", "deviation", "START_SPACING", "WINDOW"]

Array = NDArray[np.float64]

START_SPACING = 1.0   # s: the first knots' spacing
WINDOW = 3            # samples either side averaged into a knot's value
_MAX_ROUNDS = 200


class Fit(NamedTuple):
    """The fit: knot ``times`` (K,) s and ``quats`` (K, 4), ``index`` (K,) the sample each knot sits
    on, the ``spline`` through them, and its deviation from the samples (rad): max and RMS."""

    times: Array
    quats: Array
    index: NDArray[np.intp]
    spline: Spline
    max_deviation: float
    rms_deviation: float


def deviation(a: ArrayLike, b: ArrayLike) -> Array:
    """Angles (rad) between the rotations ``a`` and ``b`` (``(..., 4)`` each; q and −q the same)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    w = np.abs(np.einsum("...i,...i->...", a, b))
    # |vector part of a⁻¹ b| without forming the product: sqrt(1 − w²), precise near 0 via the chord
    d = np.minimum(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    s = d * np.sqrt(np.maximum(0.0, 1.0 - d * d / 4.0))
    return 2.0 * np.arctan2(s, w)


def _hemisphere(q: Array) -> Array:
    flip = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    sign = np.concatenate(([1.0], np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)))
    return q * sign[:, None]


def fit(times: ArrayLike, quats: ArrayLike, tol: float, *, start_spacing: float = START_SPACING,
        window: int = WINDOW) -> Fit:
    """The C2 spline within ``tol`` (rad) of every sample (``times`` (N,) increasing s, ``quats``
    (N, 4) unit); see the module for how the knots are chosen."""
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    q = _hemisphere(np.asarray(quats, dtype=np.float64))
    n = len(t)
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"smoothing tolerance: expected a positive angle, got {tol!r}")
    if q.shape != (n, 4) or n < 2:
        raise InputError(f"fit: expected N ≥ 2 times and (N, 4) quaternions, got {n} and {q.shape}")
    csum = np.concatenate((np.zeros((1, 4)), np.cumsum(q, axis=0)))

    def values(idx: NDArray[np.intp]) -> Array:
        lo, hi = np.maximum(idx - window, 0), np.minimum(idx + window + 1, n)
        m = csum[hi] - csum[lo]
        m /= np.linalg.norm(m, axis=1, keepdims=True)
        # a mean more than tol/2 from its sample is moved towards it until it is tol/2 away
        d = deviation(m, q[idx])
        s = np.where(d > 0.5 * tol, 1.0 - 0.5 * tol / np.maximum(d, 1e-300), 0.0)
        s[(idx == 0) | (idx == n - 1)] = 1.0
        if not np.any(s):
            return m
        r = quat_log(_K.hamilton_rows(_K.conj_rows(m), q[idx]))          # row-wise geodesic m → sample
        return _K.hamilton_rows(m, quat_exp(r * s[:, None]))

    steps = max(1, int(round((t[-1] - t[0]) / start_spacing)))
    idx = np.unique(np.searchsorted(t, np.linspace(t[0], t[-1], steps + 1)).clip(0, n - 1))
    vals = values(idx)
    for _ in range(_MAX_ROUNDS):
        spline = Spline(t[idx], vals)
        dev = deviation(spline.orientation(t), q)
        bad = np.flatnonzero(dev > tol)
        if len(bad) == 0:
            return Fit(t[idx], vals, idx, spline, float(dev.max()), float(np.sqrt(np.mean(dev * dev))))
        seg = np.unique(np.searchsorted(idx, bad, side="right") - 1)
        seg = seg[seg < len(idx) - 1]
        a, b = idx[seg], idx[seg + 1]
        # halve each bad interval (balanced knots: no tiny interval before it is needed)
        new = (a + b) // 2
        new = new[(new > a) & (new < b)]
        if len(new) == 0:
            break
        merged = np.union1d(idx, new)
        # the values of the knots kept are unchanged; only the new ones are computed
        v = np.empty((len(merged), 4))
        pos_old = np.searchsorted(merged, idx)
        v[pos_old] = vals
        pos_new = np.searchsorted(merged, new)
        v[pos_new] = values(new)
        idx, vals = merged, v
    # not reached in practice (every round adds a knot per bad interval); the exact spline then
    spline = Spline(t, q)
    return Fit(t, q, np.arange(n), spline, 0.0, 0.0)

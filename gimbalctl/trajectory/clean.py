"""Recorded keyframes made into a trajectory, by a policy the user picks: time unit, duplicate or
non-increasing timestamps, gaps, non-unit quaternions.

Every reader hands its raw keyframes (times in the file's unit, quaternions ``(w, x, y, z)``, the
1-based file line of each) to :func:`keyframes` with the :class:`Cleaning` asked for. It returns the
:class:`~.model.Trajectory` in seconds as in the file (reports and recordings count from its first
sample) with ``traj.notes`` (one line per thing done: "2 duplicate timestamps
dropped …") and ``traj.warnings`` (e.g. times that look like epoch nanoseconds read as seconds).

Policies:

* ``time_unit`` ``s | ms | us | ns``: the unit of the file's time column where the file does not say
  it (a header that says it, e.g. ``#timestamp [ns]`` or ``t_s``, must agree); default: the format's
  (seconds; EuRoC and ``rostopic`` CSV: nanoseconds).
* ``duplicates``: a timestamp that does not increase — ``refuse`` (default: the count and the first
  line, and a hint naming ``--duplicates``), ``drop`` (keep the first sample of each time), ``last``
  (keep the last), ``mean`` (the normalised mean of the samples sharing a time). With every policy but
  ``refuse``, a sample earlier than the one before (out of order) is dropped.
* ``max_gap`` (s) with ``gaps``: an interval longer than ``max_gap`` is ``refuse``-d (default), or
  ``bridge``-d by the geodesic at constant speed (meeting the recorded angular velocity at both
  ends over :data:`BLEND_S`, so the junction is no velocity step), or ``hold``-s the pose before it for the gap's first
  half and then turns along the geodesic (at rest at both ends: minimum jerk) to the pose after it.
  Bridges are keyframes :data:`BRIDGE_STEP` apart. Without ``max_gap`` a gap of more than
  :data:`GAP_FACTOR` median intervals (and over :data:`GAP_MIN_S`) is named in a note.
* ``norm_tol``: quaternion norms within this of 1 are normalised (said in a note when beyond the
  default :data:`~.model.NORM_TOL`), others refused naming the line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, TrajectoryError
from .. import so3
from ..interpolate import quat_exp, relative_rotvec, slerp
from .model import NORM_TOL, Trajectory

__all__ = ["Cleaning", "keyframes", "TIME_UNITS", "DUPLICATES", "GAPS", "unit_warning", "BRIDGE_STEP"]

Array = NDArray[np.float64]

#: seconds per unit of a time column
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_DIVISOR = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}
DUPLICATES = ("refuse", "drop", "last", "mean")
GAPS = ("refuse", "bridge", "hold")
BRIDGE_STEP = 0.1     # s: keyframe spacing across a bridged or held gap
GAP_FACTOR = 20.0     # an interval this many medians long (and > GAP_MIN_S) is noted as a gap
GAP_MIN_S = 0.5
BLEND_S = 0.5         # s: a bridge meets the recorded angular velocity over this long at each end
BLEND_WINDOW = 0.1    # s: the recorded angular velocity at a gap's end, measured over this
_PLAUSIBLE_S = (1e-3, 1e6)     # s: the duration of a recording read in the right unit
_EPOCH_S = (3e8, 4.1e9)        # s: 1979 to 2100 as epoch seconds


@dataclass(frozen=True)
class Cleaning:
    """How raw keyframes become a trajectory (see the module): ``time_unit`` (None: the format's),
    ``duplicates``, ``max_gap`` (s, None: gaps only noted) with ``gaps``, ``norm_tol``; ``topic``: the
    stream to read from a file that has several (a ROS 2 bag's topic)."""

    time_unit: str | None = None
    duplicates: str = "refuse"
    max_gap: float | None = None
    gaps: str = "refuse"
    norm_tol: float = NORM_TOL
    topic: str | None = None

    def __post_init__(self) -> None:
        if self.time_unit is not None and self.time_unit not in TIME_UNITS:
            raise InputError(f"--time-unit: expected one of {', '.join(TIME_UNITS)}, got {self.time_unit!r}")
        if self.duplicates not in DUPLICATES:
            raise InputError(f"--duplicates: expected one of {', '.join(DUPLICATES)}, got {self.duplicates!r}")
        if self.gaps not in GAPS:
            raise InputError(f"--gaps: expected one of {', '.join(GAPS)}, got {self.gaps!r}")
        if self.max_gap is not None and not (math.isfinite(self.max_gap) and self.max_gap > 0):
            raise InputError(f"--max-gap: expected a positive number of seconds, got {self.max_gap!r}")
        if not (math.isfinite(self.norm_tol) and 0 < self.norm_tol <= 0.5):
            raise InputError(f"--norm-tol: expected more than 0 and at most 0.5, got {self.norm_tol!r}")


_NAMES = {"s": "seconds", "ms": "milliseconds", "us": "microseconds", "ns": "nanoseconds"}
_SLOW_S = 2.0               # s: recorded motion (≥ _RECORDED samples) sampled this sparsely is implausible …
_RATE_S = (1e-4, 0.1)       # s: … when another unit makes its median interval a recording's (10 Hz to 10 kHz)
_RECORDED = 50


def unit_warning(first: float, duration: float, unit: str, n: int, median: float | None = None,
                 said: bool = False) -> str | None:
    """A warning when raw times (``first`` sample, ``duration``, ``median`` interval, in the file's
    numbers) read in ``unit`` give an implausible duration — or, for a recording of many samples, an
    implausibly sparse one (10 s between samples: milliseconds read as seconds) — and another unit a
    plausible one (naming it, and whether the times look like epoch time in it); ``said``: the unit is
    the file's own (a ``t_ns`` column, a ``[ns]`` header). None when the reading is plausible."""
    lo, hi = _PLAUSIBLE_S
    if n < 2:
        return None
    how = f"times read as {unit}" + (" (as the file's header says)" if said else "")

    def fix(u: str) -> str:
        return (f"the header's unit is wrong: correct it, or drop the unit from the header and pass --time-unit {u}"
                if said else f"pass --time-unit {u}")
    if not (lo <= duration * TIME_UNITS[unit] <= hi):
        fits = [u for u, s in TIME_UNITS.items() if u != unit and lo <= duration * s <= hi]
        if not fits:
            return None
        epoch = [u for u in fits if _EPOCH_S[0] <= first * TIME_UNITS[u] <= _EPOCH_S[1]]
        u = (epoch or fits)[0]
        what = f"epoch {_NAMES[u]}" if epoch else _NAMES[u]
        return (f"{how} make a duration of {duration * TIME_UNITS[unit]:.3g} s: they look like "
                f"{what} (first {first:.10g}); {fix(u)}")
    if median is None or n < _RECORDED or median * TIME_UNITS[unit] <= _SLOW_S:
        return None
    fits = [u for u, s in TIME_UNITS.items()
            if s < TIME_UNITS[unit] and _RATE_S[0] <= median * s <= _RATE_S[1] and lo <= duration * s]
    if not fits:
        return None
    u = fits[0]
    return (f"{how} put the {n} samples {median * TIME_UNITS[unit]:.3g} s apart ({duration * TIME_UNITS[unit]:.4g} s "
            f"in all): they look like {_NAMES[u]} ({median * TIME_UNITS[u]:.3g} s apart); {fix(u)}")


def _resolve_unit(clean: Cleaning, default: str, said: str | None, name: str, line: int | None) -> str:
    if said is not None:
        if clean.time_unit is not None and clean.time_unit != said:
            raise TrajectoryError(f"the time column says {said} but --time-unit {clean.time_unit} was given",
                                  file=name, line=line)
        return said
    return clean.time_unit or default


def _lines_text(lines: Sequence[int], idx: Sequence[int]) -> str:
    shown = ", ".join(str(lines[i]) for i in idx[:3])
    return f"line{'s' if len(idx) > 1 else ''} {shown}{', …' if len(idx) > 3 else ''}"


def _increasing(t: Array, q: Array, lines: list[int], policy: str, name: str,
                notes: list[str]) -> tuple[Array, Array, list[int]]:
    """Keyframes whose times increase strictly, by ``policy`` (the module's ``duplicates``)."""
    bad = np.flatnonzero(np.diff(t) <= 0) + 1
    if len(bad) == 0:
        return t, q, lines
    if policy == "refuse":
        i = int(bad[0])
        more = (f"; {len(bad)} timestamps in the file do not increase" if len(bad) > 1 else
                "; 1 timestamp in the file does not increase")
        raise TrajectoryError(f"time {float(t[i])!r} s does not increase strictly (line {lines[i - 1]} has "
                              f"{float(t[i - 1])!r} s){more} (--duplicates drop|last|mean to merge them)",
                              file=name, line=lines[i])
    # groups of equal times among the samples kept in order; out-of-order samples dropped
    keep: list[list[int]] = [[0]]
    late: list[int] = []
    for i in range(1, len(t)):
        last = t[keep[-1][0]]
        if t[i] > last:
            keep.append([i])
        elif t[i] == last:
            keep[-1].append(i)
        else:
            late.append(i)
    dup = [g for g in keep if len(g) > 1]
    extra = sum(len(g) - 1 for g in dup)
    if policy == "drop":
        idx = [g[0] for g in keep]
        qn = q[idx]
    elif policy == "last":
        idx = [g[-1] for g in keep]
        qn = q[idx]
    else:
        idx = [g[0] for g in keep]
        qn = q[idx].copy()
        for k, g in enumerate(keep):
            if len(g) > 1:
                qs = q[g] * np.sign(q[g] @ q[g[0]] + 1e-300)[:, None]     # one hemisphere
                m = qs.mean(axis=0)
                qn[k] = m / np.linalg.norm(m)
    if extra:
        what = {"drop": "dropped (first kept)", "last": "dropped (last kept)", "mean": "merged (mean)"}[policy]
        first = [g[1] for g in dup]
        notes.append(f"{extra} duplicate timestamp{'s' if extra > 1 else ''} {what}: {_lines_text(lines, first)}")
    if late:
        notes.append(f"{len(late)} out-of-order sample{'s' if len(late) > 1 else ''} dropped: "
                     f"{_lines_text(lines, late)}")
    return t[idx], qn, [lines[i] for i in idx]


def _speed_at(t: Array, q: Array, i: int, before: bool) -> Array:
    """The body angular velocity (rad/s, frame of sample ``i``) at sample ``i`` over
    :data:`BLEND_WINDOW` s of samples before (or after) it: jitter averaged out."""
    if before:
        j = int(np.searchsorted(t, t[i] - BLEND_WINDOW))
        j = min(j, i - 1)
        if j < 0:
            return np.zeros(3)
        return relative_rotvec(q[j], q[i]) / (t[i] - t[j])
    j = int(np.searchsorted(t, t[i] + BLEND_WINDOW, side="right")) - 1
    j = max(j, i + 1)
    if j >= len(t):
        return np.zeros(3)
    return relative_rotvec(q[i], q[j]) / (t[j] - t[i])


def _bridge(t: Array, q: Array, i: int, u: Array, s: Array) -> Array:
    """The bridge over the gap after sample ``i`` at fractions ``u``: the geodesic at constant speed,
    joined to the recorded motion at each end without a velocity step — the difference between the
    recorded angular velocity and the geodesic's fades out over :data:`BLEND_S` (φ(x) = x(1 − x/τ)²:
    φ(0) = 0, φ'(0) = 1, φ(τ) = φ'(τ) = 0), in the tangent space of the start."""
    a, b = float(t[i]), float(t[i + 1])
    h = b - a
    qa, qb = q[i], q[i + 1] * (1.0 if q[i] @ q[i + 1] >= 0 else -1.0)
    r = relative_rotvec(qa, qb)
    v_geo = r / h
    va = _speed_at(t, q, i, True)
    vb = so3.quat_to_matrix(so3.quat_multiply(so3.quat_conjugate(qa), qb)) @ _speed_at(t, q, i + 1, False)
    tau = min(BLEND_S, h / 4)

    def phi(x: Array) -> Array:
        x = np.clip(x, 0.0, tau)
        return x * (1.0 - x / tau) ** 2

    x = u * h
    p = s[:, None] * r + phi(x)[:, None] * (va - v_geo) - phi(h - x)[:, None] * (vb - v_geo)
    return so3.quat_multiply(qa, quat_exp(p))


def _gaps(t: Array, q: Array, lines: list[int], clean: Cleaning, name: str,
          notes: list[str]) -> tuple[Array, Array, list[int]]:
    """Gaps: refused, bridged or held (``clean.max_gap`` given), else only noted."""
    if len(t) < 3:
        return t, q, lines
    dt = np.diff(t)
    r = t - t[0]             # times in messages count from the first sample (t may be epoch seconds)
    if clean.max_gap is None:
        med = float(np.median(dt))
        big = np.flatnonzero((dt > GAP_FACTOR * med) & (dt > GAP_MIN_S))
        if len(big):
            i = int(big[np.argmax(dt[big])])
            notes.append(f"{len(big)} gap{'s' if len(big) > 1 else ''} in the samples (longest {dt[i]:.3g} s "
                         f"after {r[i]:.3f} s, before {_lines_text(lines, [i + 1])}; the median interval is "
                         f"{med:.3g} s); --max-gap S with --gaps bridge|hold decides how to cross "
                         f"{'them' if len(big) > 1 else 'it'}")
        return t, q, lines
    big = np.flatnonzero(dt > clean.max_gap)
    if len(big) == 0:
        return t, q, lines
    i = int(big[0])
    if clean.gaps == "refuse":
        more = f" ({len(big)} gaps longer than that)" if len(big) > 1 else ""
        raise TrajectoryError(f"gap of {dt[i]:.6g} s between t = {r[i]:.3f} s (line {lines[i]}) and "
                              f"{r[i + 1]:.3f} s (line {lines[i + 1]}), longer than --max-gap {clean.max_gap:g} s{more} "
                              "(--gaps bridge|hold to cross it)", file=name, line=lines[i + 1])
    ts, qs, ls = [t[:big[0] + 1]], [q[:big[0] + 1]], list(lines[:big[0] + 1])
    for n, i in enumerate(big.tolist()):
        a, b = float(t[i]), float(t[i + 1])
        m = max(2, int(math.ceil((b - a) / BRIDGE_STEP)))
        u = np.arange(1, m) / m
        if clean.gaps == "bridge":
            s = u
        else:
            v = np.clip(2.0 * u - 1.0, 0.0, 1.0)
            s = v ** 3 * (10.0 - 15.0 * v + 6.0 * v * v)
        qa, qb = q[i], q[i + 1] * (1.0 if q[i] @ q[i + 1] >= 0 else -1.0)
        ts.append(a + u * (b - a))
        qs.append(_bridge(t, q, i, u, s) if clean.gaps == "bridge" else slerp(qa, qb, s))
        ls.extend([lines[i]] * len(u))
        end = big[n + 1] + 1 if n + 1 < len(big) else len(t)
        ts.append(t[i + 1:end])
        qs.append(q[i + 1:end])
        ls.extend(lines[i + 1:end])
    total = float(dt[big].sum())
    how = "bridged by the geodesic" if clean.gaps == "bridge" else "held, then turned along the geodesic"
    notes.append(f"{len(big)} gap{'s' if len(big) > 1 else ''} over {clean.max_gap:g} s ({total:.3g} s in all, "
                 f"first after {r[big[0]]:.3f} s, before line {lines[big[0] + 1]}) {how}")
    return np.concatenate(ts), np.concatenate(qs), ls


def _decimal(stamp: int, div: int) -> str:
    """An integer stamp in units of 1/``div`` s as an exact decimal number of seconds."""
    if div == 1:
        return str(stamp)
    digits = len(str(div)) - 1
    sign = "-" if stamp < 0 else ""
    whole, frac = divmod(abs(stamp), div)
    return f"{sign}{whole}.{frac:0{digits}d}".rstrip("0").rstrip(".")


def keyframes(times: Sequence[float | int], quats: ArrayLike, name: str, lines: list[int], fmt: str,
              clean: Cleaning | None = None, *, unit: str = "s", said: str | None = None,
              unit_line: int | None = None) -> Trajectory:
    """The trajectory of a file's raw keyframes by ``clean`` (see the module). ``times`` in the file's
    numbers (ints: exact stamps, e.g. nanoseconds), ``unit`` the
    format's default time unit, ``said`` the unit the file's header states (at ``unit_line``)."""
    clean = clean or Cleaning()
    u = _resolve_unit(clean, unit, said, name, unit_line)
    div = _DIVISOR[u]
    first = times[0]
    exact = len(times) > 0 and all(isinstance(x, (int, np.integer)) for x in times)
    if exact:
        # exact integer stamps (ns): the first subtracted as an integer, then divided (a double holds
        # 1.4e9 s only to 2.4e-7 s); the times count from the first sample, the absolute start is kept
        # exactly in the provenance (writers put it back)
        t = np.array([float(int(x) - int(first)) / div for x in times], dtype=np.float64)
    else:
        t = np.array([float(x) / div for x in times], dtype=np.float64)
    warnings = []
    med = float(np.median(np.diff(np.array([float(int(x) - int(first)) if exact else float(x) - float(first)
                                             for x in times])))) if len(times) > 1 else None
    w = unit_warning(float(first), float(times[-1] - first), u, len(times), med, said is not None)
    if w:
        warnings.append(w)
    q = np.asarray(quats, dtype=np.float64)
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    off = np.abs(n - 1.0)
    bad = np.flatnonzero(off > clean.norm_tol)
    notes: list[str] = []
    if len(bad):
        i = int(bad[0])
        hint = " (zero quaternion)" if n[i] == 0 else ""
        more = f"; {len(bad)} such quaternions (--norm-tol to normalise them)" if len(bad) > 1 else ""
        raise TrajectoryError(f"quaternion norm {n[i]:.6g}{hint} is not within {clean.norm_tol:g} of 1{more}",
                              file=name, line=lines[i])
    beyond = int((off > NORM_TOL).sum())
    if beyond:
        notes.append(f"{beyond} quaternion{'s' if beyond > 1 else ''} normalised (norms {n.min():.4g} to "
                     f"{n.max():.4g}, within --norm-tol {clean.norm_tol:g})")
    q = q / np.where(n > 0, n, 1.0)[:, None]
    t, q, lines = _increasing(t, q, list(lines), clean.duplicates, name, notes)
    t, q, lines = _gaps(t, q, lines, clean, name, notes)
    traj = Trajectory(t, q, name, lines=lines, fmt=fmt)
    traj.notes = tuple(notes)
    traj.warnings = tuple(warnings)
    if exact:     # times count from the file's first stamp, kept exactly here
        traj.provenance = {"time_unit": u, "file_start_s": _decimal(int(first), int(div)),
                           "file_start_stamp": str(int(first))}
    else:
        r = repr(float(t[0]))
        traj.provenance = {"time_unit": u, "file_start_s": r[:-2] if r.endswith(".0") else r}
    if notes:
        traj.provenance["cleaning"] = "; ".join(notes)
    return traj

"""Feasibility of joint paths: peaks against the joint limits, keyhole passages near gimbal
lock, jumps forced by limits, and retiming.

A path passing at δ from the singular direction makes the outer joints turn at
(path angular speed)/sin δ. :func:`check_path` (times (N,), joints (N, 3) →
:class:`Report`) measures it (:class:`Keyhole`), every joint's velocity and
acceleration against its limits (:class:`JointPeak`, :class:`Violation`: where
and by how much) and discontinuities forced by limits (:class:`Jump`; with the
continuous path at hand :func:`find_jumps` bisects them). :func:`retime`
(orientation(τ), duration, rate → :class:`Retimed`) slows the time law down
locally until the sampled path respects every limit and reports the time added;
a jump cannot be retimed away and raises ``InfeasibleError``.

Units: rad, rad/s, rad/s², s inside; :meth:`Report.to_dict` and :meth:`Report.summary` speak
degrees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import so3
from ..errors import InfeasibleError, InputError
from .geometry import Gimbal

__all__ = ["Report", "JointPeak", "Violation", "Keyhole", "Jump", "check_path", "retime", "Retimed",
           "path_speed", "find_jumps", "KEYHOLE_DELTA", "JUMP", "REFINE_STEP"]

Array = NDArray[np.float64]

#: a keyhole passage is reported where the path comes within this angle (rad) of the lock
KEYHOLE_DELTA = math.radians(10.0)
JUMP = 0.5   # rad: a joint step that does not shrink under refinement is a jump
REFINE_STEP = math.radians(0.25)   # rad: largest joint step between retiming grid points
_LIMIT_RTOL = 1e-9


@dataclass(frozen=True)
class JointPeak:
    """Peak demand on one joint over a sampled path (rad, rad/s, rad/s², s)."""

    joint: str
    velocity: float
    velocity_time: float
    velocity_limit: float
    acceleration: float
    acceleration_time: float
    acceleration_limit: float
    min_angle: float
    max_angle: float
    angle_limits: tuple[float, float]

    @property
    def velocity_ratio(self) -> float:
        return self.velocity / self.velocity_limit

    @property
    def acceleration_ratio(self) -> float:
        return self.acceleration / self.acceleration_limit


@dataclass(frozen=True)
class Violation:
    """One interval where a joint exceeds a limit: ``kind`` is "velocity",
    "acceleration" or "position"; ``peak`` and ``limit`` in rad/s, rad/s² or rad;
    ``ratio`` = peak / limit (position: peak is the worst angle, ratio the excess in rad)."""

    joint: str
    kind: str
    t_start: float
    t_end: float
    time: float
    peak: float
    limit: float
    ratio: float


@dataclass(frozen=True)
class Keyhole:
    """A passage near gimbal lock: the continuous path's closest approach ``delta`` (rad) at
    ``time`` (s) (quadratic fit through the three samples around the nearest one), the path's
    angular speed there (rad/s), the first joint's speed the continuous path needs there,
    ``predicted_speed`` (rad/s: path speed / sin δ for a path passing by the lock, small for
    one heading straight through it), and the peak outer-joint speed between the samples of
    the passage, ``peak_speed`` (rad/s). ``feasible`` judges the sampled peak (what the
    servos are sent)."""

    time: float
    t_start: float
    t_end: float
    delta: float
    path_speed: float
    predicted_speed: float
    peak_speed: float
    joint: str          # "<first>/<third>": the outer joints that swing
    speed_limit: float

    @property
    def feasible(self) -> bool:
        return self.peak_speed <= self.speed_limit * (1 + _LIMIT_RTOL)


@dataclass(frozen=True)
class Jump:
    """A discontinuity of the joint path between two samples at ``t_from`` and ``t_to`` (s):
    ``joint`` moves ``step`` rad while the orientation moves only ``orientation_step`` rad
    (far more than the keyhole law allows): a limit forced another solution branch."""

    t_from: float
    t_to: float
    joint: str
    step: float
    orientation_step: float


@dataclass(frozen=True)
class Report:
    """Feasibility of a timed joint path (see :func:`check_path`). ``ok``: playable as is.
    ``extra``: what the producer adds; ``problems`` in it: messages that explain violations (e.g. a
    start that cannot be joined within the joint range), printed and in :meth:`to_dict`."""

    duration: float
    samples: int
    peaks: tuple[JointPeak, ...]
    violations: tuple[Violation, ...]
    keyholes: tuple[Keyhole, ...]
    unreachable: str | None = None
    unreachable_time: float | None = None
    unreachable_joint: str | None = None
    jumps: tuple[Jump, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.unreachable is None and not self.violations and not self.jumps

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; angles in degrees (``*_deg``), times in seconds."""
        d = math.degrees
        return {
            "verdict": "playable" if self.ok else ("unreachable" if self.unreachable else "infeasible"),
            "ok": self.ok,
            "duration_s": self.duration,
            "samples": self.samples,
            "unreachable": None if self.unreachable is None else {
                "message": self.unreachable, "time_s": self.unreachable_time,
                "joint": self.unreachable_joint},
            "joints": [{
                "joint": p.joint,
                "peak_velocity_deg_s": d(p.velocity), "at_s": p.velocity_time,
                "velocity_limit_deg_s": d(p.velocity_limit),
                "peak_acceleration_deg_s2": d(p.acceleration), "acceleration_at_s": p.acceleration_time,
                "acceleration_limit_deg_s2": d(p.acceleration_limit),
                "min_deg": d(p.min_angle), "max_deg": d(p.max_angle),
                "limits_deg": [d(p.angle_limits[0]), d(p.angle_limits[1])],
            } for p in self.peaks],
            "violations": [{
                "joint": v.joint, "kind": v.kind, "from_s": v.t_start, "to_s": v.t_end, "at_s": v.time,
                "peak": d(v.peak), "limit": d(v.limit), "ratio": v.ratio,
                "unit": {"velocity": "deg/s", "acceleration": "deg/s^2", "position": "deg"}[v.kind],
            } for v in self.violations],
            "problems": [str(m) for m in self.extra.get("problems", ())],
            "jumps": [{
                "from_s": j.t_from, "to_s": j.t_to, "joint": j.joint, "step_deg": d(j.step),
                "orientation_step_deg": d(j.orientation_step)} for j in self.jumps],
            "keyholes": [{
                "at_s": k.time, "from_s": k.t_start, "to_s": k.t_end, "delta_deg": d(k.delta),
                "path_speed_deg_s": d(k.path_speed), "predicted_joint_speed_deg_s": d(k.predicted_speed),
                "peak_joint_speed_deg_s": d(k.peak_speed), "joint": k.joint,
                "speed_limit_deg_s": d(k.speed_limit), "feasible": k.feasible,
            } for k in self.keyholes],
            **self.extra,
        }

    def summary(self) -> str:
        """Human-readable lines (degrees)."""
        d = math.degrees
        lines = []
        if self.unreachable:
            lines.append(f"unreachable: {self.unreachable}")
            if not self.peaks:
                lines.append("joint ranges: none — the first sample is already out of reach")
        for p in self.peaks:
            lines.append(
                f"{p.joint:>8}: {d(p.min_angle):8.2f} .. {d(p.max_angle):8.2f} deg "
                f"(limits {d(p.angle_limits[0]):.1f} .. {d(p.angle_limits[1]):.1f}); "
                f"peak velocity {d(p.velocity):9.2f} deg/s at {p.velocity_time:.3f} s "
                f"({100 * p.velocity_ratio:.0f} % of {d(p.velocity_limit):.0f}); "
                f"peak acceleration {d(p.acceleration):10.1f} deg/s² at {p.acceleration_time:.3f} s "
                f"({100 * p.acceleration_ratio:.0f} % of {d(p.acceleration_limit):.0f})")
        for k in self.keyholes:
            lines.append(
                f"keyhole at {k.time:.3f} s: δ = {d(k.delta):.3f} deg from lock, path speed "
                f"{d(k.path_speed):.1f} deg/s → {k.joint} turn at ≈ {d(k.predicted_speed):.0f} deg/s "
                f"(sampled peak {d(k.peak_speed):.0f}, limit {d(k.speed_limit):.0f})"
                + ("" if k.feasible else "  EXCEEDS THE LIMIT"))
        for j in self.jumps:
            lines.append(f"discontinuity between {j.t_from:.3f} and {j.t_to:.3f} s: {j.joint} jumps "
                         f"{d(j.step):.1f} deg for an orientation step of {d(j.orientation_step):.3f} deg "
                         "(a joint limit forces another solution branch; retiming cannot fix this)")
        for msg in self.extra.get("problems", ()):
            lines.append(f"infeasible: {msg}")
        for run in _violation_runs(self.violations):
            v = max(run, key=lambda x: x.ratio)
            unit = {"velocity": "deg/s", "acceleration": "deg/s²", "position": "deg"}[v.kind]
            if len(run) == 1:
                lines.append(f"infeasible: {v.joint} {v.kind} {d(v.peak):.1f} {unit} > limit "
                             f"{d(v.limit):.1f} from {v.t_start:.3f} to {v.t_end:.3f} s "
                             f"(worst at {v.time:.3f} s, {v.ratio:.2f}×)")
            else:       # recorded jitter: hundreds of short intervals are one line
                lines.append(f"infeasible: {v.joint} {v.kind} > limit {d(v.limit):.1f} {unit} in {len(run)} "
                             f"intervals from {run[0].t_start:.3f} to {run[-1].t_end:.3f} s (worst "
                             f"{d(v.peak):.1f} {unit} at {v.time:.3f} s, {v.ratio:.2f}×)")
        verdict = "playable as is" if self.ok else \
            ("NOT playable: unreachable" if self.unreachable else "NOT playable: exceeds joint limits")
        lines.append(f"verdict: {verdict}")
        return "\n".join(lines)


#: violations of one joint and kind closer than this (s) are one run, one line of the summary
CONDENSE_GAP = 1.0


def _violation_runs(violations: Sequence[Violation]) -> list[list[Violation]]:
    """Violations grouped into runs (same joint and kind, each within :data:`CONDENSE_GAP` of the
    one before), ordered by their start."""
    runs: list[list[Violation]] = []
    last: dict[tuple[str, str], list[Violation]] = {}
    for v in sorted(violations, key=lambda x: (x.t_start, x.joint)):
        key = (v.joint, v.kind)
        run = last.get(key)
        if run is not None and v.t_start - run[-1].t_end <= CONDENSE_GAP:
            run.append(v)
        else:
            run = last[key] = [v]
            runs.append(run)
    return runs


def true_runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate(([False], mask, [False]))
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _closest_approach(gimbal: Gimbal, t3: Array, J3: Array) -> tuple[float, float, float]:
    """Closest approach of the continuous path to the lock around three samples.

    The lock is the third joint axis u = R·e(a2) (fixed in the payload) lining up with the
    first, e(a0) (fixed in the base). The components p of u across e(a0) (|p| = sin δ) are
    fitted by a quadratic in t through the three samples; returns the time (s) and angle δ
    (rad) of the smallest |p| between the outer samples, and the first joint's speed there,
    |p × ṗ| / |p|² (rad/s: the azimuth rate of u about e(a0), which the first joint must
    follow; path speed / sin δ for a pass-by, finite for a path straight through).
    """
    a0, a2 = gimbal.axes[0], gimbal.axes[2]
    b, c = [n for n in range(3) if n != a0]
    U = gimbal.fk(J3)[:, :, a2]
    P = U[:, [b, c]]
    ta, tb, tc = (float(x) for x in t3)
    # Lagrange quadratic through (ta, tb, tc), evaluated densely between ta and tc
    ts = np.linspace(ta, tc, 2001)
    la = (ts - tb) * (ts - tc) / ((ta - tb) * (ta - tc))
    lb = (ts - ta) * (ts - tc) / ((tb - ta) * (tb - tc))
    lc = (ts - ta) * (ts - tb) / ((tc - ta) * (tc - tb))
    da = ((ts - tb) + (ts - tc)) / ((ta - tb) * (ta - tc))
    db = ((ts - ta) + (ts - tc)) / ((tb - ta) * (tb - tc))
    dc = ((ts - ta) + (ts - tb)) / ((tc - ta) * (tc - tb))
    p = la[:, None] * P[0] + lb[:, None] * P[1] + lc[:, None] * P[2]
    pd = da[:, None] * P[0] + db[:, None] * P[1] + dc[:, None] * P[2]
    r2 = np.einsum("ij,ij->i", p, p)
    i = int(np.argmin(r2))
    cross = np.abs(p[:, 0] * pd[:, 1] - p[:, 1] * pd[:, 0])
    ok = r2 > 1e-18
    if ok[i]:
        rate = float(cross[i] / r2[i])
    elif ok.any():   # straight through the lock: the limit beside it
        j = np.flatnonzero(ok)
        rate = float((cross[j] / r2[j])[np.argmin(np.abs(j - i))])
    else:
        rate = 0.0
    return float(ts[i]), float(math.asin(min(1.0, math.sqrt(float(r2[i]))))), rate


def path_speed(gimbal: Gimbal, times: ArrayLike, joints: ArrayLike) -> Array:
    """Angular speed (rad/s, (N−1,)) of the orientation between consecutive samples."""
    t = np.asarray(times, dtype=float)
    Q = gimbal.fk_quat(joints)
    return so3.quat_distance(Q[:-1], Q[1:]) / np.diff(t)


def check_path(gimbal: Gimbal, times: ArrayLike, joints: ArrayLike) -> Report:
    """Feasibility of a sampled joint path: times (N,) s, joints (N, 3) rad.

    Velocities are the finite differences between samples (at the midpoints),
    accelerations the differences of those (at the inner samples): the demand at
    the sampled rate, compared with each joint's ``max_velocity`` and
    ``max_acceleration``. Also reports angles against the position limits and
    the keyhole passages (closest approaches within ``KEYHOLE_DELTA`` of the lock). Times before 0
    (when the path also reaches past 0) are a run-up before the trajectory's first sample: a passage
    found there (a path that starts at the lock) is reported from 0 s.
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    J = np.asarray(joints, dtype=float)
    if J.ndim != 2 or J.shape != (len(t), 3):
        raise InputError(f"joints: expected shape ({len(t)}, 3) for {len(t)} times, got {J.shape}")
    if len(t) and not (np.isfinite(t).all() and np.isfinite(J).all()):
        raise InputError("times/joints: contain NaN or infinite values")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise InputError(f"times: must increase strictly; sample {i} at {t[i]!r} s follows {t[i - 1]!r} s")
    names = gimbal.names
    peaks, viol = [], []
    if len(t) >= 2:
        dt = np.diff(t)
        V = np.diff(J, axis=0) / dt[:, None]
        tv = 0.5 * (t[1:] + t[:-1])
    else:
        V, tv = np.zeros((0, 3)), np.zeros(0)
    if len(t) >= 3:
        Acc = np.diff(V, axis=0) / np.diff(tv)[:, None]
        ta = t[1:-1]
    else:
        Acc, ta = np.zeros((0, 3)), np.zeros(0)
    for n in range(3):
        vlim, alim = float(gimbal.max_velocity[n]), float(gimbal.max_acceleration[n])
        lo, hi = gimbal.lower[n], gimbal.upper[n]
        v = np.abs(V[:, n])
        a = np.abs(Acc[:, n])
        iv = int(np.argmax(v)) if len(v) else 0
        ia = int(np.argmax(a)) if len(a) else 0
        peaks.append(JointPeak(
            names[n], float(v[iv]) if len(v) else 0.0, float(tv[iv]) if len(v) else 0.0, vlim,
            float(a[ia]) if len(a) else 0.0, float(ta[ia]) if len(a) else 0.0, alim,
            float(J[:, n].min()) if len(t) else 0.0, float(J[:, n].max()) if len(t) else 0.0, (lo, hi)))
        for kind, x, tt, lim in (("velocity", v, tv, vlim), ("acceleration", a, ta, alim)):
            for s, e in true_runs(x > lim * (1 + _LIMIT_RTOL)):
                k = s + int(np.argmax(x[s:e]))
                viol.append(Violation(names[n], kind, float(tt[s]), float(tt[e - 1]), float(tt[k]),
                                      float(x[k]), lim, float(x[k] / lim)))
        out = (J[:, n] < lo - 1e-12) | (J[:, n] > hi + 1e-12)
        for s, e in true_runs(out):
            seg = J[s:e, n]
            k = s + int(np.argmax(np.maximum(lo - seg, seg - hi)))
            ex = max(lo - J[k, n], J[k, n] - hi)
            viol.append(Violation(names[n], "position", float(t[s]), float(t[e - 1]), float(t[k]),
                                  float(J[k, n]), hi if J[k, n] > hi else lo, float(ex)))
    keyholes = []
    delta = gimbal.singularity_distance(J) if len(t) else np.zeros(0)
    if len(t) >= 3:
        w = path_speed(gimbal, t, J)
        outer = np.maximum(np.abs(V[:, 0]), np.abs(V[:, 2]))
        # times before 0 are a run-up (the goals before the trajectory's first sample): a passage is
        # reported from 0 at the earliest, as every report time counts from the first sample
        t_min = 0.0 if t[0] < 0.0 <= t[-1] else float(t[0])
        for s, e in true_runs(delta < KEYHOLE_DELTA):
            # the first sample at the run's minimum (within rounding): a path that sits at the lock
            # (a plateau of δ ≈ 0) is there from its first, not from a sample picked by rounding noise
            dmin = float(delta[s:e].min())
            first = s + int(np.argmax(delta[s:e] <= dmin + 1e-9))
            k = min(max(first, 1), len(t) - 2)
            ws = 0.5 * float(w[k - 1] + w[k])
            tk, dk, need = _closest_approach(gimbal, t[k - 1:k + 2], J[k - 1:k + 2])
            tk = max(tk, t_min)
            vs, ve = max(s - 1, 0), min(e, len(V))
            pk = float(outer[vs:ve].max()) if ve > vs else 0.0
            keyholes.append(Keyhole(tk, max(float(t[s]), t_min), float(t[e - 1]), dk, ws, need, pk,
                                    f"{names[0]}/{names[2]}",
                                    float(min(gimbal.max_velocity[0], gimbal.max_velocity[2]))))
    viol.sort(key=lambda v: (v.t_start, v.joint))
    jumps = []
    if len(t) >= 2:
        # a keyhole swing obeys joint step ≲ orientation step / sin δ; a jump does not
        steps = np.abs(np.diff(J, axis=0))
        big = steps.max(axis=1) > JUMP
        if big.any():
            Qf = gimbal.fk_quat(J)
            sd = np.sin(np.maximum(np.maximum(delta[:-1], delta[1:]), 1e-300))
            for i in np.flatnonzero(big).tolist():
                ost = float(so3.quat_distance(Qf[i], Qf[i + 1]))
                n = int(np.argmax(steps[i]))
                if steps[i, n] > 4.0 * ost / sd[i] + 1e-9:
                    jumps.append(Jump(float(t[i]), float(t[i + 1]), names[n], float(J[i + 1, n] - J[i, n]),
                                      ost))
    return Report(float(t[-1] - t[0]) if len(t) else 0.0, len(t), tuple(peaks), tuple(viol),
                  tuple(keyholes), jumps=tuple(jumps))


# --------------------------------------------------------------------------- retiming

@dataclass(frozen=True)
class Retimed:
    """A retimed path: new sample ``times`` (s, from 0), the original path times ``tau``
    they map to, ``quats`` and ``joints`` (rad) at those samples, the ``time_added`` (s)
    and the feasibility ``report`` of the result."""

    times: Array
    tau: Array
    quats: Array
    joints: Array
    duration: float
    original_duration: float
    report: Report

    @property
    def time_added(self) -> float:
        return self.duration - self.original_duration


def find_jumps(gimbal: Gimbal, orientation: Callable[[Array], Array], times: ArrayLike,
               joints: ArrayLike) -> tuple[Jump, ...]:
    """Discontinuities of a solved path, found with the continuous path ``orientation(t)``
    (t array in s → quaternions (…, 4)) at the sample ``times`` (N,) of ``joints`` (N, 3).

    A keyhole swing shrinks when its interval is bisected; a jump (a limit forcing another
    solution branch) does not: each step larger than JUMP rad is bisected up to 40 times.
    """
    tau = np.asarray(times, dtype=float)
    J = np.asarray(joints, dtype=float)
    out = []

    def at(x: float) -> tuple[float, ...]:
        return tuple(orientation(np.array([x]))[0].tolist())

    steps = np.abs(np.diff(J, axis=0)).max(axis=1)
    for i in np.flatnonzero(steps > JUMP).tolist():
        a, b = float(tau[i]), float(tau[i + 1])
        qa = tuple(J[i].tolist())
        for _ in range(40):
            m = 0.5 * (a + b)
            qm = gimbal.solve_quat(at(m), qa)
            qb = gimbal.solve_quat(at(b), qm)
            if max(abs(x - y) for x, y in zip(qm, qa)) > max(abs(x - y) for x, y in zip(qb, qm)):
                b = m
            else:
                a, qa = m, qm
            qb = gimbal.solve_quat(at(b), qa)
            if max(abs(x - y) for x, y in zip(qb, qa)) <= JUMP:
                break
        else:
            n = int(np.argmax(np.abs(np.array(qb) - np.array(qa))))
            ost = float(so3.quat_distance(np.array(at(a)), np.array(at(b))))
            out.append(Jump(a, b, gimbal.names[n], float(qb[n] - qa[n]), ost))
    return tuple(out)


def _refuse_jumps(gimbal: Gimbal, orientation: Callable[[Array], Array], tau: Array, J: Array) -> None:
    """Raise InfeasibleError where the joint path is discontinuous (see :func:`find_jumps`)."""
    jumps = find_jumps(gimbal, orientation, tau, J)
    if jumps:
        j = jumps[0]
        raise InfeasibleError(
            f"the joint path jumps at t = {j.t_from:.6f} s: {j.joint} must turn "
            f"{math.degrees(j.step):.1f}° at once because a joint limit blocks the "
            "continuous solution; no time law can fix that"
            + (f" ({len(jumps) - 1} more jumps)" if len(jumps) > 1 else ""))


def _smooth_below(tau: Array, x: Array, w: float, bins: int = 8) -> Array:
    """A smooth version of the samples ``x`` at the increasing ``tau`` that nowhere exceeds them.

    On bins of width w/``bins``: the minimum of x over each bin (its samples and its edges), then
    the minimum over ±(bins + 1) bins, then the mean over ±bins/2 bins, interpolated back to
    ``tau``. Each mean only takes minima that cover the bins beside it, so the result is at most
    x everywhere; a minimum and a mean keep x's slope bound and the mean bounds its curvature
    (≈ slope / w). Cost O(len(tau) + duration/w · bins)."""
    T = float(tau[-1] - tau[0])
    if not (w > 0 and T > 0) or len(tau) < 3:
        return x
    d = w / bins
    nb = int(math.ceil(T / d)) + 1
    edges = tau[0] + d * np.arange(nb + 1)
    xe = np.interp(edges, tau, x)
    bmin = np.minimum(xe[:-1], xe[1:])
    np.minimum.at(bmin, np.minimum(((tau - tau[0]) / d).astype(np.int64), nb - 1), x)
    pad = bins + 1
    padded = np.concatenate((np.full(pad, np.inf), bmin, np.full(pad, np.inf)))
    e = np.lib.stride_tricks.sliding_window_view(padded, 2 * pad + 1).min(axis=1)
    c = np.concatenate(([0.0], np.cumsum(e)))
    r = bins // 2
    i = np.arange(nb)
    lo, hi = np.maximum(i - r, 0), np.minimum(i + r + 1, nb)
    m = (c[hi] - c[lo]) / (hi - lo)
    return np.minimum(np.interp(tau, edges[:-1] + 0.5 * d, m), x)


def _solve_played(gimbal: Gimbal, t: Array, Q: Array, q0: Sequence[float] | None) -> Array:
    """The joints of samples ``Q`` at times ``t`` as a playback decomposes them: from
    :meth:`Gimbal.start_state` (the departure's split at a start on gimbal lock)."""
    return gimbal.solve_path_quat(Q, gimbal.start_state(zip(t, Q), q0))


def retime(gimbal: Gimbal, orientation: Callable[[Array], Array], duration: float, rate_hz: float,
           q0: Sequence[float] | None = None, *, margin: float = 0.97, oversample: int = 8,
           max_iter: int = 12, judge: Callable[[Array, Array], Report] | None = None,
           smooth: float = 0.0, max_stretch: float = 10.0, max_added: float = 300.0) -> Retimed:
    """Slow the time law of a path down locally so every joint respects its limits.

    ``orientation(τ)`` maps original times τ ∈ [0, duration] (array, s) to unit
    quaternions (…, 4); the result is sampled at ``rate_hz`` in the new time.
    The path itself (the orientations, hence the joint path) is unchanged; only
    the speed along it, ṡ = dτ/dt ≤ 1, is lowered where a joint would exceed
    ``margin`` × its velocity limit (ṡ ≤ v_max/|q'|), its acceleration limit
    (q''ṡ² within half the budget, the slope of ṡ² bounded by the other half:
    |d(ṡ²)/dτ| ≤ a_max/|q'|). The result is checked at the sampled rate and, where
    it still exceeds a limit, slowed further (at most ``max_iter`` passes);
    ``InfeasibleError`` (with the last report) if that does not converge.

    ``judge(times, tau)`` (new sample times and the original times they map to → :class:`Report`,
    its times in the new time) decides instead of :func:`check_path` of the samples what is
    checked: e.g. the goals a controller will write from this time law (lead, start and settle
    included, :func:`gimbalctl.sources.judge_playback`). It gets twice the passes.

    A time law more than ``max_stretch`` times and ``max_added`` s longer than ``duration`` is
    refused (``InfeasibleError``).

    ``smooth`` (s of original time, 0 = off) rounds the time law off over that half-width
    (:func:`_smooth_below`: never faster than without): ṡ then has no kinks, so the joint
    acceleration has no steps — which a lead (goal = q + L·q̇, whose acceleration holds L·q⃛)
    would turn into acceleration peaks of the goal.
    """
    T = float(duration)
    rate = float(rate_hz)
    if not (math.isfinite(T) and T > 0):
        raise InputError(f"duration: expected a positive number of seconds, got {duration!r}")
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"rate_hz: expected a positive number, got {rate_hz!r}")
    # dense grid in original time for the derivatives along the path
    n = max(int(math.ceil(T * rate * oversample)), 16)
    tau = np.linspace(0.0, T, n + 1)
    Jd = _solve_played(gimbal, tau, orientation(tau), q0)
    _refuse_jumps(gimbal, orientation, tau, Jd)
    # refine where the joints move fast along the path (keyholes): ≤ REFINE_STEP per interval
    steps = np.abs(np.diff(Jd, axis=0)).max(axis=1)
    sub = np.minimum(np.ceil(steps / REFINE_STEP), 4096).astype(int)
    sub = np.maximum(sub, 1)
    if sub.max() > 1:
        starts = np.repeat(tau[:-1], sub)
        width = np.repeat(np.diff(tau) / sub, sub)
        first = np.repeat(np.cumsum(sub) - sub, sub)
        frac = np.arange(int(sub.sum())) - first
        tau = np.append(starts + frac * width, T)
        Jd = _solve_played(gimbal, tau, orientation(tau), q0)
    n = len(tau) - 1
    d1 = np.gradient(Jd, tau, axis=0)
    d2 = np.gradient(d1, tau, axis=0)
    vmax = gimbal.max_velocity * margin
    amax = gimbal.max_acceleration * margin
    with np.errstate(divide="ignore"):
        cap = np.minimum(1.0, np.min((vmax / np.abs(d1)) ** 2, axis=1))
        cap = np.minimum(cap, np.min(0.5 * amax / np.abs(d2), axis=1))
        slope = np.min(amax / np.abs(d1), axis=1)       # bound on |d(ṡ²)/dτ|
    slope = np.minimum(slope[1:], slope[:-1])
    dtau = np.diff(tau)
    scale = np.ones(n + 1)
    last: Report | None = None
    for _ in range(max_iter if judge is None else 2 * max_iter):
        x = (cap * scale).tolist()
        inc = (slope * dtau).tolist()
        for i in range(1, n + 1):               # forward: ṡ² may rise only at the allowed slope
            v = x[i - 1] + inc[i - 1]
            if v < x[i]:
                x[i] = v
        for i in range(n - 1, -1, -1):          # backward: and must be able to fall in time
            v = x[i + 1] + inc[i]
            if v < x[i]:
                x[i] = v
        xs = np.array(x)
        if smooth > 0:
            xs = _smooth_below(tau, xs, smooth)
        sd = np.sqrt(np.maximum(xs, 1e-300))
        # new time: t(τ) = ∫ dτ / ṡ (trapezoid)
        tn = np.concatenate(([0.0], np.cumsum(0.5 * dtau * (1.0 / sd[1:] + 1.0 / sd[:-1]))))
        Tn = float(tn[-1])
        if Tn > max(max_stretch * T, T + max_added) or Tn * rate > 5e7:
            # (a path that leaves or meets gimbal lock exactly while turning needs ṡ → 0 there: it
            # never converges, and each pass costs memory and time in proportion to Tn)
            raise InfeasibleError(f"retiming would stretch the path from {T:.3f} s to {Tn:.0f} s, more than "
                                  f"{max_stretch:g}× and {max_added:g} s longer: the joint limits are too tight "
                                  "for this path (does it start, end or pass (almost) exactly at gimbal lock "
                                  "while turning?)", report=last)
        m = int(math.floor(Tn * rate + 1e-9))
        ts = np.arange(m + 1) / rate
        if ts[-1] < Tn - 1e-9:
            ts = np.append(ts, Tn)
        taus = np.interp(ts, tn, tau)
        taus[-1] = T
        Q = orientation(taus)
        J = _solve_played(gimbal, ts, Q, q0)
        rep = check_path(gimbal, ts, J) if judge is None else judge(ts, taus)
        last = rep
        if rep.ok:
            return Retimed(ts, taus, Q, J, Tn, T, rep)
        # slow down further around each violation, by what it exceeds
        for v in rep.violations:
            # speed ∝ ṡ, acceleration ∝ ṡ²; a position excess (a run-up out of the joint range) shrinks
            # with the speed it joins at
            f = 1.0 / v.ratio ** 2 if v.kind == "velocity" else 1.0 / v.ratio if v.kind == "acceleration" else 0.5
            f *= 0.95
            a_, b_ = np.interp([v.t_start - 2.0 / rate, v.t_end + 2.0 / rate], tn, tau)
            sel = (tau >= a_) & (tau <= b_)
            scale[sel] *= f
    raise InfeasibleError(f"retiming did not converge in {max_iter} passes; "
                          f"{len(last.violations) if last else 0} violations remain", report=last)

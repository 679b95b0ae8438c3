"""Playback sources: what the controller follows, and how a trajectory or a move becomes one.

A source has a ``duration`` (s) and ``target(t) -> (w, x, y, z)`` for source time ``t``
(clamped to ``[0, duration]``; see :class:`gimbalctl.controller.Source`):

* :class:`SplineSource` — a trajectory's spline, source time 0 at the first keyframe;
* :class:`RetimedSource` — the same path under a slower time law (:func:`retimed_source`);
* :class:`MoveSource` — a point-to-point geodesic move (:func:`point_source`).

Each also has ``orientations(t)`` (the same, vectorised) and ``q0``, the joint state its
decomposition starts from (None: the rest state).

Also the one sampling step every consumer of a trajectory shares: :func:`check_rate` (how
dense a feasibility check samples), :func:`solve_samples` / :func:`sample_and_solve`
(sample → :meth:`Gimbal.solve_path_quat` → an :class:`UnreachableError` naming the file and
the sample's time), :func:`playback_goals` (every goal a playback writes, computed at once by
the rules of :mod:`gimbalctl.playback` the controller follows cycle by cycle) and
:func:`check_playback` / :func:`judge_playback` (the feasibility report of those goals: the
check judges what the playback will write, lead, start and settle included).
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .errors import InfeasibleError, InputError, UnreachableError
from .kinematics import Gimbal, Report, check_path, find_jumps, retime
from .playback import Limits, Playback, runup

if TYPE_CHECKING:
    from .kinematics import Retimed

__all__ = ["SplineSource", "RetimedSource", "MoveSource", "MIN_CHECK_HZ", "MAX_SAMPLES", "check_rate",
           "solve_samples", "sample_and_solve", "PlannedGoals", "playback_goals", "judge_playback",
           "check_playback", "retimed_source", "point_source"]

Quat = tuple[float, float, float, float]

#: feasibility is judged on samples at least this dense, whatever the output or control rate:
#: a coarse grid would hide the joint speed between its samples
MIN_CHECK_HZ = 200.0
#: at most this many samples per check (memory: about 1 kB each while solving and checking)
MAX_SAMPLES = 5_000_000


# --------------------------------------------------------------------------- sources

class SplineSource:
    """A trajectory's spline as a controller source; source time 0 = the first keyframe."""

    def __init__(self, spline: Any, t0: float, duration: float, q0: Sequence[float] | None = None):
        self._f = spline.orientation_scalar
        self._fv = spline.orientation
        self.t0 = t0
        self.duration = duration
        self.q0 = None if q0 is None else tuple(q0)

    def source_time(self, t: float) -> float:
        """The path's own time (s from its start) of source time ``t``: the same here."""
        return min(max(t, 0.0), self.duration)

    def target(self, t: float) -> Quat:
        """The orientation at source time ``t`` (clamped to the path)."""
        return self._f(self.t0 + min(max(t, 0.0), self.duration))

    def orientations(self, t: np.ndarray) -> np.ndarray:
        """:meth:`target` at the times ``t`` (N,): quaternions (N, 4)."""
        return self._fv(self.t0 + np.clip(t, 0.0, self.duration))


class RetimedSource(SplineSource):
    """The same path under a retimed time law: new time → original time by linear interpolation."""

    def __init__(self, spline: Any, t0: float, new_times: np.ndarray, tau: np.ndarray,
                 q0: Sequence[float] | None = None):
        super().__init__(spline, t0, float(new_times[-1]), q0)
        self._ts = new_times.tolist()
        self._tau = tau.tolist()
        self._tsa = np.asarray(new_times, dtype=float)
        self._taua = np.asarray(tau, dtype=float)

    def source_time(self, t: float) -> float:
        """The original time (s from the path's start) new time ``t`` maps to."""
        return float(np.interp(min(max(t, 0.0), self.duration), self._tsa, self._taua))

    def target(self, t: float) -> Quat:
        """The orientation at new time ``t``: the path at the original time it maps to."""
        ts, tau = self._ts, self._tau
        t = min(max(t, 0.0), ts[-1])
        i = min(max(bisect.bisect_right(ts, t) - 1, 0), len(ts) - 2)
        a = (t - ts[i]) / (ts[i + 1] - ts[i])
        return self._f(self.t0 + tau[i] + a * (tau[i + 1] - tau[i]))

    def orientations(self, t: np.ndarray) -> np.ndarray:
        """:meth:`target` at the new times ``t`` (N,): quaternions (N, 4)."""
        return self._fv(self.t0 + np.interp(np.clip(t, 0.0, self.duration), self._tsa, self._taua))


class MoveSource:
    """A point-to-point move (interpolate.PointToPoint) as a source."""

    def __init__(self, move: Any, q0: Sequence[float] | None = None):
        self._f = move.orientation_scalar
        self._fv = move.orientation
        self.duration = float(move.duration)
        self.q0 = None if q0 is None else tuple(q0)

    def target(self, t: float) -> Quat:
        """The orientation ``t`` s into the move."""
        return self._f(min(max(t, 0.0), self.duration))

    def orientations(self, t: np.ndarray) -> np.ndarray:
        """:meth:`target` at the times ``t`` (N,): quaternions (N, 4)."""
        return self._fv(np.clip(t, 0.0, self.duration))


# --------------------------------------------------------------------------- sampling and solving

def check_rate(traj: Any, rate: float, scale: float = 1.0) -> float:
    """The sample rate (Hz of trajectory time) to check ``traj`` at, played at ``rate`` Hz × ``scale``.

    Refuses (InputError) a trajectory too long to check, naming the limit."""
    r = max(rate, MIN_CHECK_HZ) * scale
    n = traj.duration * r
    if n > MAX_SAMPLES:
        raise InputError(f"{traj.source or 'trajectory'}: {traj.duration:g} s at {r:g} Hz is "
                         f"{n:.3g} samples, more than the {MAX_SAMPLES:,} one check handles; "
                         "split the trajectory into shorter files")
    return r


def solve_samples(gimbal: Gimbal, t: np.ndarray, quats: np.ndarray, name: str,
                  q0: Sequence[float] | None = None) -> np.ndarray:
    """Joint angles (N, 3) rad for the samples ``quats`` taken at times ``t`` of the file ``name``,
    decomposed in turn from ``q0`` (None: the rest state; at a start on gimbal lock, with the split of
    the path's departure: :meth:`Gimbal.start_state` on these samples, as the playback starts).

    An unreachable sample raises :class:`UnreachableError` with ``time`` set and a message
    ``"<name>: t = <time> s (sample <i>): …"``."""
    try:
        return gimbal.solve_path_quat(quats, gimbal.start_state(zip(t, quats), q0))
    except UnreachableError as e:
        i = e.index
        at = float(t[i]) if i is not None else None
        msg = str(e)
        if i is not None:
            msg = msg.replace(f"sample {i}: ", f"t = {at:.4f} s (sample {i}): ", 1)
        raise UnreachableError(f"{name}: {msg}", joint=e.joint, index=i, time=at) from None


def sample_and_solve(gimbal: Gimbal, traj: Any, rate: float, name: str | None = None,
                     winding: str = "short") -> tuple[np.ndarray, np.ndarray]:
    """Sample ``traj``'s spline at ``rate`` Hz and solve it: ``(t, joints)``; see :func:`solve_samples`."""
    t, quats = traj.sample(rate, winding=winding)
    # an unreachable sample's time counts from the first sample, as reports do
    return t, solve_samples(gimbal, t - t[0], quats, name or traj.source or "trajectory")


@dataclass(frozen=True)
class PlannedGoals:
    """Every goal a playback writes (:func:`playback_goals`), in the order it writes them.

    ``times`` (N,) s of playback time — source time / scale on the trajectory's grid, one control
    period apart, the run-up before and the settle after; ``goals`` (N, 3) rad; ``first``/``last``
    the indices of the trajectory's first goal and its end sample; ``samples`` (M,) the source times
    decomposed and ``joints`` (M, 3) their solutions; ``runup_problem`` None or why the start
    cannot be joined within the limits."""

    times: np.ndarray
    goals: np.ndarray
    first: int
    last: int
    samples: np.ndarray
    joints: np.ndarray
    runup_problem: str | None


def playback_goals(gimbal: Gimbal, source: Any, pb: Playback, name: str = "trajectory",
                   t_abs: float = 0.0) -> PlannedGoals:
    """The goals :class:`~gimbalctl.controller.Controller` writes playing ``source`` (which needs
    ``orientations``) as ``pb`` says, computed at once by the rules of :mod:`gimbalctl.playback`:
    the run-up, every trajectory cycle (grid, end sample, lead, clamp) and the settle.

    ``name`` and ``t_abs`` (the file time of source time 0) go into an unreachable sample's message."""
    D = float(source.duration)
    if not math.isfinite(D):
        raise InputError(f"{name}: an endless source has no goal sequence to check")
    K = pb.last_index(D)
    assert K is not None
    taus = pb.start_at + np.arange(K + 1) * pb.step
    taus[K] = D
    lead = pb.lead * pb.scale
    q0 = getattr(source, "q0", None)
    if lead > 0:
        tb = np.minimum(taus + 0.5 * pb.step, D)
        samples = np.concatenate(([pb.first_lookahead(D)], tb))
        J = solve_samples(gimbal, t_abs + samples, source.orientations(samples), name, q0)
        qa, qb, ta = J[:-1], J[1:], samples[:-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(tb > ta, (taus + lead - tb) / (tb - ta), 0.0)
        G = qb + c[:, None] * (qb - qa)
    else:
        samples = taus
        J = solve_samples(gimbal, t_abs + samples, source.orientations(samples), name, q0)
        G = J
    lim = Limits.of(gimbal)
    G = np.clip(G, lim.lo, lim.hi)
    end = np.clip(J[-1], lim.lo, lim.hi)
    nxt = G[1] if K >= 1 else (end if pb.settle else G[0])
    path, problem = runup(tuple(G[0].tolist()), tuple(nxt.tolist()), pb.dt, lim, pb.start_scale,
                          f"the start at {pb.start_at:g} s")
    parts = [np.array(path[:1]), np.array(path), G]        # at rest at the run-up's start, the run-up, …
    if pb.settle:
        parts.append(np.array([end, end]))                  # … the end held (two samples: the step and rest)
    seq = np.concatenate(parts)
    first = 1 + len(path)
    times = pb.start_at / pb.scale + (np.arange(len(seq)) - first) * pb.dt
    return PlannedGoals(times, seq, first, first + K, samples, J, problem)


def judge_playback(gimbal: Gimbal, source: Any, pb: Playback, name: str = "trajectory",
                   t_abs: float = 0.0, jumps: bool = False) -> Report:
    """The feasibility :class:`Report` of the goals a playback writes (:func:`playback_goals`):
    position, velocity and acceleration of every goal — run-up, lead and settle included — at the
    control rate, in playback time. ``jumps``: also bisect large steps of the continuous path
    (:func:`~gimbalctl.kinematics.find_jumps`). ``duration`` and ``samples`` are the trajectory
    part's; ``extra`` says how long the run-up is and (``problems``), when the start cannot be joined, why."""
    plan = playback_goals(gimbal, source, pb, name, t_abs)
    rep = check_path(gimbal, plan.times, plan.goals)
    extra = {"runup_cycles": plan.first - 1, "start_s": pb.start_at}
    if plan.runup_problem is not None:
        extra["problems"] = [plan.runup_problem]
        extra["runup_problem"] = plan.runup_problem
    # a jump is the path's (a limit forcing another branch), judged on the path, not on the goals
    # (where the lead clamped at a limit would look like one); the goals' steps are judged as speeds
    found: tuple = ()
    keep = np.concatenate(([True], np.diff(plan.samples) > 0))     # the look-ahead repeats the end
    ts, J = plan.samples[keep], plan.joints[keep]
    if jumps and len(ts) >= 2:
        found = check_path(gimbal, ts / pb.scale, J).jumps
        for j in find_jumps(gimbal, source.orientations, ts, J):
            j = dataclasses.replace(j, t_from=j.t_from / pb.scale, t_to=j.t_to / pb.scale)
            if not any(abs(j.t_from - k.t_from) <= 2 * pb.dt and j.joint == k.joint for k in found):
                found += (j,)
    return dataclasses.replace(rep, duration=(float(source.duration) - pb.start_at) / pb.scale,
                               samples=plan.last - plan.first + 1, extra=extra,
                               jumps=tuple(sorted(found, key=lambda j: j.t_from)))


def check_playback(gimbal: Gimbal, traj: Any, pb: Playback, name: str | None = None,
                   winding: str = "short") -> Report:
    """Feasibility of playing ``traj`` as ``pb`` says (rate, lead, speed scale, start, settle): the
    report of exactly the goals the controller will write (:func:`judge_playback`). Below
    :data:`MIN_CHECK_HZ` the path is also judged on samples that dense (a coarse goal grid would
    hide the joint speed between its samples)."""
    name = name or traj.source or "trajectory"
    check_rate(traj, pb.rate, pb.scale)                    # refuses what is too long to check
    src = SplineSource(traj.spline(boundary="rest", winding=winding), traj.start, traj.duration)
    # times in the report and its messages count from the first sample (a file's may be 1.3e9 s)
    rep = judge_playback(gimbal, src, pb, name, 0.0, jumps=True)
    gaps = np.diff(np.asarray(traj.times, dtype=float)) / pb.scale
    # one cycle within rounding (0.015 − 0.010 is 0.00499…; an epoch time in a double is ±2.4e-7 s) is one cycle
    short = np.flatnonzero(gaps < pb.dt * (1.0 - 1e-3))
    if len(short) and not rep.ok:     # name the cause: a step shorter than a cycle is one goal step
        i = int(short[0])
        t0, t1 = float(traj.times[i] - traj.start), float(traj.times[i + 1] - traj.start)   # from the first sample
        more = f" ({len(short) - 1} more such gaps)" if len(short) > 1 else ""
        msg = (f"{name}: keyframes {i + 1} and {i + 2} (t = {t0:.6g} and {t1:.6g} s) are {gaps[i]:.3g} s apart "
               f"in playback, less than one control cycle ({pb.dt:g} s): the move between them is one "
               f"goal step{more}")
        rep = dataclasses.replace(rep, extra={**rep.extra, "problems": [*rep.extra.get("problems", ()), msg]})
    if pb.rate < MIN_CHECK_HZ:
        t, J = sample_and_solve(gimbal, traj, check_rate(traj, pb.rate, pb.scale), name, winding)
        dense = check_path(gimbal, (t - t[0]) / pb.scale, J)
        rep = dataclasses.replace(
            rep, violations=tuple(sorted(rep.violations + dense.violations, key=lambda v: (v.t_start, v.joint))),
            keyholes=dense.keyholes)
    return rep


def retimed_source(gimbal: Gimbal, path: Any, t0: float, duration: float, rate: float, *,
                   scale: float = 1.0, q0: Sequence[float] | None = None,
                   playback: Playback | None = None) -> tuple[RetimedSource, Retimed]:
    """``path`` (anything with ``orientation(t)`` and ``orientation_scalar(t)``) from ``t0`` for
    ``duration`` s, played at ``scale``× speed and slowed down where a joint would exceed its
    limits (:func:`gimbalctl.kinematics.retime`, in playback time). The source runs at scale 1.

    With ``playback`` (its ``start_at`` in the original time, its ``scale`` ignored: ``scale`` is
    it) the time law is judged on the goals that playback writes (:func:`judge_playback`: lead,
    run-up and settle included), so the result plays within the limits as it will be played.

    Raises :class:`InfeasibleError` when no time law makes the path playable."""
    judge = None
    if playback is not None:
        def judge(ts: np.ndarray, taus: np.ndarray) -> Report:
            src = RetimedSource(path, t0, ts, taus * scale, q0)
            start = float(np.interp(playback.start_at / scale, taus, ts))
            return judge_playback(gimbal, src, dataclasses.replace(playback, scale=1.0, start_at=start))
    # a lead turns steps of the joint acceleration into goal-acceleration peaks: round the time law off
    smooth = 2.0 * playback.lead if playback is not None else 0.0
    r = retime(gimbal, lambda tau: path.orientation(t0 + tau * scale), duration / scale, rate, q0,
               judge=judge, smooth=smooth)
    return RetimedSource(path, t0, r.times, r.tau * scale, q0), r


def point_source(gimbal: Gimbal, present_q: Sequence[float], target: Sequence[float], rate: float,
                 duration: float | None = None, max_speed_deg: float | None = 60.0,
                 playback: Playback | None = None) -> tuple[SplineSource | MoveSource | None, str]:
    """The geodesic move from the joints ``present_q`` to ``target`` (w, x, y, z) as a source, and a note.

    A minimum-jerk time law over ``duration`` s, or with a peak speed of ``max_speed_deg`` deg/s;
    retimed where a goal would exceed the joint limits: the goals of ``playback`` (default: at
    ``rate`` without lead), lead, start and settle included. ``(None, note)`` when no time law makes
    the geodesic playable: move in joint space then. An unreachable target raises before anything."""
    from .interpolate import point_to_point

    pb = playback if playback is not None else Playback(rate=rate)
    pb = dataclasses.replace(pb, start_at=0.0, scale=1.0)
    q_now = gimbal.fk_quat_scalar(present_q)
    gimbal.solve_quat(target, present_q)            # unreachable targets fail here, before moving
    vmax = math.radians(max_speed_deg) if duration is None and max_speed_deg is not None else None
    mv = point_to_point(q_now, target, duration=duration, max_velocity=vmax,
                        max_acceleration=None if vmax is None else 4.0 * vmax)
    src = MoveSource(mv, present_q)
    if mv.duration <= 0 or judge_playback(gimbal, src, pb, "point").ok:
        return src, ""
    try:
        rsrc, r = retimed_source(gimbal, mv, 0.0, mv.duration, pb.rate, q0=present_q, playback=pb)
    except InfeasibleError:
        # the geodesic needs a joint to jump (a limit blocks its continuous solution, e.g. a near
        # miss of the lock with a limited roll): go there in joint space instead
        return None, " (geodesic blocked by a joint limit near gimbal lock: moved in joint space)"
    return rsrc, f" (slowed down to keep the joints within their limits: +{r.time_added:.2f} s)"

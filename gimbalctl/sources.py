"""Playback sources: what the controller follows, and how a trajectory or a move becomes one.

A source has a ``duration`` (s) and ``target(t) -> (w, x, y, z)`` for source time ``t``
(clamped to ``[0, duration]``; see :class:`gimbalctl.controller.Source`):

* :class:`SplineSource` — a trajectory's spline, source time 0 at the first keyframe;
* :class:`RetimedSource` — the same path under a slower time law (:func:`retimed_source`);
* :class:`MoveSource` — a point-to-point geodesic move (:func:`point_source`).

Also the one sampling step every consumer of a trajectory shares: :func:`check_rate` (how
dense a feasibility check samples), :func:`solve_samples` / :func:`sample_and_solve`
(sample → :meth:`Gimbal.solve_path_quat` → an :class:`UnreachableError` naming the file and
the sample's time) and :func:`check_playback` (the feasibility report of a playback).
"""
from __future__ import annotations

import bisect
import math
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .errors import InfeasibleError, InputError, UnreachableError
from .kinematics import Gimbal, Report, check_path, retime

if TYPE_CHECKING:
    from .kinematics import Retimed

__all__ = ["SplineSource", "RetimedSource", "MoveSource", "MIN_CHECK_HZ", "MAX_SAMPLES", "check_rate",
           "solve_samples", "sample_and_solve", "check_playback", "retimed_source", "point_source"]

Quat = tuple[float, float, float, float]

#: feasibility is judged on samples at least this dense, whatever the output or control rate:
#: a coarse grid would hide the joint speed between its samples
MIN_CHECK_HZ = 200.0
#: at most this many samples per check (memory: about 1 kB each while solving and checking)
MAX_SAMPLES = 5_000_000


# --------------------------------------------------------------------------- sources

class SplineSource:
    """A trajectory's spline as a controller source; source time 0 = the first keyframe."""

    def __init__(self, spline: Any, t0: float, duration: float):
        self._f = spline.orientation_scalar
        self.t0 = t0
        self.duration = duration

    def target(self, t: float) -> Quat:
        """The orientation at source time ``t`` (clamped to the path)."""
        return self._f(self.t0 + min(max(t, 0.0), self.duration))


class RetimedSource(SplineSource):
    """The same path under a retimed time law: new time → original time by linear interpolation."""

    def __init__(self, spline: Any, t0: float, new_times: np.ndarray, tau: np.ndarray):
        super().__init__(spline, t0, float(new_times[-1]))
        self._ts = new_times.tolist()
        self._tau = tau.tolist()

    def target(self, t: float) -> Quat:
        """The orientation at new time ``t``: the path at the original time it maps to."""
        ts, tau = self._ts, self._tau
        t = min(max(t, 0.0), ts[-1])
        i = min(max(bisect.bisect_right(ts, t) - 1, 0), len(ts) - 2)
        a = (t - ts[i]) / (ts[i + 1] - ts[i])
        return self._f(self.t0 + tau[i] + a * (tau[i + 1] - tau[i]))


class MoveSource:
    """A point-to-point move (interpolate.PointToPoint) as a source."""

    def __init__(self, move: Any):
        self._f = move.orientation_scalar
        self.duration = float(move.duration)

    def target(self, t: float) -> Quat:
        """The orientation ``t`` s into the move."""
        return self._f(min(max(t, 0.0), self.duration))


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


def solve_samples(gimbal: Gimbal, t: np.ndarray, quats: np.ndarray, name: str) -> np.ndarray:
    """Joint angles (N, 3) rad for the samples ``quats`` taken at times ``t`` of the file ``name``.

    An unreachable sample raises :class:`UnreachableError` with ``time`` set and a message
    ``"<name>: t = <time> s (sample <i>): …"``."""
    try:
        return gimbal.solve_path_quat(quats)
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
    return t, solve_samples(gimbal, t, quats, name or traj.source or "trajectory")


def check_playback(gimbal: Gimbal, traj: Any, rate: float, scale: float = 1.0, name: str | None = None,
                   winding: str = "short") -> Report:
    """Feasibility of playing ``traj`` at ``scale``× speed with a control rate of ``rate`` Hz, judged
    on samples at least :data:`MIN_CHECK_HZ` dense in playback time (whatever the control rate)."""
    t, J = sample_and_solve(gimbal, traj, check_rate(traj, rate, scale), name, winding)
    return check_path(gimbal, (t - t[0]) / scale, J)      # in playback time


def retimed_source(gimbal: Gimbal, path: Any, t0: float, duration: float, rate: float, *,
                   scale: float = 1.0, q0: Sequence[float] | None = None) -> tuple[RetimedSource, Retimed]:
    """``path`` (anything with ``orientation(t)`` and ``orientation_scalar(t)``) from ``t0`` for
    ``duration`` s, played at ``scale``× speed and slowed down where a joint would exceed its
    limits (:func:`gimbalctl.kinematics.retime`, in playback time). The source runs at scale 1.

    Raises :class:`InfeasibleError` when no time law makes the path playable."""
    r = retime(gimbal, lambda tau: path.orientation(t0 + tau * scale), duration / scale, rate, q0)
    return RetimedSource(path, t0, r.times, r.tau * scale), r


def point_source(gimbal: Gimbal, present_q: Sequence[float], target: Sequence[float], rate: float,
                 duration: float | None = None, max_speed_deg: float | None = 60.0
                 ) -> tuple[SplineSource | MoveSource | None, str]:
    """The geodesic move from the joints ``present_q`` to ``target`` (w, x, y, z) as a source, and a note.

    A minimum-jerk time law over ``duration`` s, or with a peak speed of ``max_speed_deg`` deg/s;
    retimed where a joint would exceed its limits. ``(None, note)`` when no time law makes the
    geodesic playable: move in joint space then. An unreachable target raises before anything."""
    from .interpolate import point_to_point

    q_now = gimbal.fk_quat_scalar(present_q)
    gimbal.solve_quat(target, present_q)            # unreachable targets fail here, before moving
    vmax = math.radians(max_speed_deg) if duration is None and max_speed_deg is not None else None
    mv = point_to_point(q_now, target, duration=duration, max_velocity=vmax,
                        max_acceleration=None if vmax is None else 4.0 * vmax)
    if mv.duration <= 0:
        return MoveSource(mv), ""
    n = max(int(math.ceil(mv.duration * rate)), 2)
    t = np.linspace(0.0, mv.duration, n + 1)
    J = gimbal.solve_path_quat(mv.orientation(t), present_q)
    if check_path(gimbal, t, J).ok:
        return MoveSource(mv), ""
    try:
        src, r = retimed_source(gimbal, mv, 0.0, mv.duration, rate, q0=present_q)
    except InfeasibleError:
        # the geodesic needs a joint to jump (a limit blocks its continuous solution, e.g. a near
        # miss of the lock with a limited roll): go there in joint space instead
        return None, " (geodesic blocked by a joint limit near gimbal lock: moved in joint space)"
    return src, f" (slowed down to keep the joints within their limits: +{r.time_added:.2f} s)"

"""Time-faithful playback: keep the source's clock and follow its joint path as closely as the limits
allow — the alternative to ``--retime`` (which keeps the path and changes the clock).

:func:`follow` decomposes the trajectory at the playback's grid (source time τ_k = k·h, h = scale/rate),
then runs a jerk-limited follower (ruckig, re-planned every cycle towards the path's position and
velocity :data:`PREVIEW` s ahead, arriving there no sooner than the path does) on the joints, and returns the followed motion as a trajectory on the same
clock (FK of the followed joints, one keyframe a cycle) with its deviation from the source at the same
time. The follower's limits leave room for the playback's lead ``L`` as the live follower's do
(:func:`gimbalctl.tracking.follower_limits`: acceleration ``a_f = amax/2``, jerk ``(amax − a_f)/L``,
velocity ``vmax − L·a_f``), of the limits × :data:`MARGIN`, so the playback's own check (which judges the goals,
lead included) passes. Where the follower lags at the end it goes on until it reaches the last pose at
rest (``catch_up`` s). An unreachable sample is refused as by every playback.

Units: rad, rad/s, s.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .errors import GimbalError
from .kinematics import Gimbal
from .playback import Limits, Playback
from .sources import solve_samples
from .tracking import follower_limits

__all__ = ["Followed", "follow", "MARGIN"]

MARGIN = 0.9           # of the limits the follower plans with (the spline through its samples rounds)
_CATCH_UP_MAX = 30.0   # s: the most the follower may go on after the source's end
VELOCITY_WINDOW = 0.05  # s: the target velocity is the path's mean velocity over ± this
PREVIEW = 0.1           # s: the follower aims at the path this far ahead


class Followed(NamedTuple):
    """The followed motion (a :class:`~gimbalctl.trajectory.Trajectory` on the source's clock, then
    ``catch_up`` s more), its deviation from the source at the same time (rad): RMS, max and the source
    time of the max (s from the start)."""

    trajectory: Any
    rms_deviation: float
    max_deviation: float
    max_time: float
    catch_up: float


def follow(gimbal: Gimbal, traj: Any, playback: Playback, name: str = "trajectory",
           winding: str = "short") -> Followed:
    """The time-faithful, jerk-limited following of ``traj`` played as ``playback`` (see the module)."""
    from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

    from .interpolate.smooth import deviation
    from .trajectory import Trajectory

    dt, h = playback.dt, playback.step
    K = max(1, int(math.ceil(traj.duration / h - 1e-9)))
    tau = np.minimum(np.arange(K + 1) * h, traj.duration)
    quats = traj.spline(boundary="rest", winding=winding).orientation(traj.start + tau)
    J = solve_samples(gimbal, tau, quats, name)
    # the target velocity: a central difference over ±VELOCITY_WINDOW (recorded jitter, differentiated
    # over one cycle, would make the follower chase noise)
    n = max(1, int(round(VELOCITY_WINDOW / dt)))
    idx = np.arange(K + 1)
    lo_i, hi_i = np.maximum(idx - n, 0), np.minimum(idx + n, K)
    V = (J[hi_i] - J[lo_i]) / np.maximum(hi_i - lo_i, 1)[:, None] / dt
    lim = Limits.of(gimbal)
    vmax, amax, jmax = follower_limits([v * MARGIN for v in lim.vmax], [a * MARGIN for a in lim.amax],
                                       playback.lead * playback.scale)
    otg, inp, out = Ruckig(3, dt), InputParameter(3), OutputParameter(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, amax, jmax
    inp.control_interface = ControlInterface.Position
    q, v, a = J[0].tolist(), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    F = [q]
    m = max(1, int(round(PREVIEW / dt)))
    extra = 0
    k = 1
    while True:
        # aim at the path PREVIEW s ahead, to be there in PREVIEW s (not sooner): on a path within the
        # limits that is the path itself; where it is not, the closest the limits allow
        j = min(k - 1 + m, K)
        target = J[j]
        tv = [0.0] * 3 if j >= K else [max(-0.99 * w, min(0.99 * w, x)) for x, w in zip(V[j], vmax)]
        inp.minimum_duration = (j - (k - 1)) * dt if j > k - 1 else None
        inp.current_position, inp.current_velocity, inp.current_acceleration = q, v, a
        inp.target_position = [min(max(x, lo), hi) for x, lo, hi in zip(target.tolist(), lim.lo, lim.hi)]
        inp.target_velocity, inp.target_acceleration = tv, [0.0, 0.0, 0.0]
        res = otg.update(inp, out)
        if res < 0:
            raise GimbalError(f"{name}: the joint follower could not plan at {k * h:.3f} s")
        q, v, a = list(out.new_position), list(out.new_velocity), list(out.new_acceleration)
        F.append(q)
        if k >= K:
            done = res == Result.Finished or (max(abs(x - y) for x, y in zip(q, J[K])) < 1e-7
                                              and max(map(abs, v)) < 1e-6)
            if done or extra * dt > _CATCH_UP_MAX:
                break
            extra += 1
        k += 1
    Fa = np.array(F)
    q_f = gimbal.fk_quat(Fa)
    times = np.arange(len(Fa)) * h
    dev = deviation(q_f[:K + 1], quats)
    played = tau >= playback.start_at - 1e-9        # what a playback from start_at plays
    if played.any():
        dev, tau = dev[played], tau[played]
    i = int(np.argmax(dev))
    out_traj = Trajectory(traj.start + times, q_f, traj.source, fmt=traj.fmt)
    out_traj.notes = traj.notes
    out_traj.warnings = traj.warnings
    out_traj.provenance = dict(traj.provenance)
    out_traj.clock = getattr(traj, "clock", None)
    return Followed(out_traj, float(np.sqrt(np.mean(dev ** 2))), float(dev[i]), float(tau[i]), extra * h)

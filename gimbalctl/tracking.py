"""Live tracking: the latest target of a live stream, the jerk-limited joint follower, and the loop
that follows one on a :class:`~gimbalctl.controller.Controller` (``gimbalctl track``, ``Session.live``).

Live targets cannot be judged before they come, as a playback is: :class:`JointFollower` moves towards
the latest one on a time-optimal, jerk-limited motion (ruckig, re-planned every cycle) whose limits
(:func:`follower_limits`) leave room for the lead, so the goal written — position + lead × velocity —
stays within the velocity and acceleration limits as well as the joint range.

Units: rad, rad/s, rad/s², s.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable, Sequence

from .bus import PacedClock
from .config import GimbalConfig
from .controller import Controller, RunResult
from .errors import GimbalError

__all__ = ["JointFollower", "LiveTarget", "follower_limits", "track"]

Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float]


def follower_limits(vmax: Sequence[float], amax: Sequence[float], lead: float
                    ) -> tuple[list[float], list[float], list[float]]:
    """The follower's own (velocity, acceleration, jerk) limits per joint, such that its goal
    ``q + lead·v`` stays within ``vmax`` and ``amax``: the goal's velocity is ``v + L·a`` and its
    acceleration ``a + L·j``, so the follower plans with ``a_f = amax/2``, jerk ``(amax − a_f)/L``
    and velocity ``vmax − L·a_f`` (at least ``vmax/2``: there the acceleration gives way instead).
    Without a lead: ``vmax``, ``amax`` and a jerk that reaches ``amax`` in 20 ms."""
    if lead <= 0:
        return list(vmax), list(amax), [a / 0.02 for a in amax]
    af = [a * 0.5 for a in amax]
    jmax = [(a - f) / lead for a, f in zip(amax, af)]
    vf = [max(v - lead * f, 0.5 * v) for v, f in zip(vmax, af)]
    af = [min(f, (v - w) / lead) for f, v, w in zip(af, vmax, vf)]
    return vf, af, jmax


class JointFollower:
    """Follows a moving joint-space target: a time-optimal, jerk-limited motion towards the latest
    target (ruckig, re-planned every cycle), at rest when it gets there.

    With a lead ``L`` (s) the goal written is ``q + L·v`` (:meth:`goal`), whose velocity is
    ``v + L·a`` and acceleration ``a + L·j``; the follower's own limits leave room for that:
    acceleration ``a_f = amax/2``, jerk ``(amax − a_f)/L`` and velocity ``vmax − L·a_f``, so the
    goal stays within ``vmax`` and ``amax``. Without a lead: ``amax`` and a jerk that reaches it
    in 20 ms. The output is clamped to the joint limits. Units: rad, s.
    """

    def __init__(self, config: GimbalConfig, q: Sequence[float], scale: float = 1.0, lead: float = 0.0):
        from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig  # only track needs it

        self.lo = tuple(j.min for j in config.joints)
        self.hi = tuple(j.max for j in config.joints)
        vmax = [j.max_velocity * scale for j in config.joints]
        amax = [j.max_acceleration * scale for j in config.joints]
        self.lead = max(0.0, float(lead))
        self.vmax, self.amax, self.jmax = follower_limits(vmax, amax, self.lead)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self._inp.max_velocity, self._inp.max_acceleration, self._inp.max_jerk = self.vmax, self.amax, self.jmax
        self._otg: Any = None
        self._dt = 0.0
        self._ruckig, self._interface = Ruckig, ControlInterface
        self.q = [float(x) for x in q]
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]

    def _update(self, dt: float, target: Sequence[float] | None) -> Joints:
        if self._otg is None or dt != self._dt:
            self._otg, self._dt = self._ruckig(3, dt), dt
        inp = self._inp
        ci = self._interface
        inp.current_position, inp.current_velocity, inp.current_acceleration = self.q, self.v, self.a
        if target is None:                  # brake: come to rest wherever that is
            inp.control_interface = ci.Velocity
            inp.target_velocity = [0.0, 0.0, 0.0]
        else:
            inp.control_interface = ci.Position
            inp.target_position = [min(max(x, lo), hi) for x, lo, hi in zip(target, self.lo, self.hi)]
            inp.target_velocity = [0.0, 0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0, 0.0]
        if self._otg.update(inp, self._out) < 0:      # cannot happen within these limits; be safe anyway
            raise GimbalError(f"the joint follower could not plan from {self.q} to {target}")
        out = self._out
        q = out.new_position
        self.q = [min(max(q[0], self.lo[0]), self.hi[0]), min(max(q[1], self.lo[1]), self.hi[1]),
                  min(max(q[2], self.lo[2]), self.hi[2])]
        self.v, self.a = list(out.new_velocity), list(out.new_acceleration)
        return (self.q[0], self.q[1], self.q[2])

    def step(self, target: Sequence[float], dt: float) -> Joints:
        """One cycle of ``dt`` s towards ``target`` (clamped to the limits); the new position."""
        return self._update(dt, target)

    def brake(self, dt: float) -> Joints:
        """One cycle of braking to rest (no return to where braking began); the new position."""
        return self._update(dt, None)

    def goal(self) -> Joints:
        """The goal to write: position + lead × velocity, clamped to the joint limits."""
        L, q, v = self.lead, self.q, self.v
        return (min(max(q[0] + L * v[0], self.lo[0]), self.hi[0]), min(max(q[1] + L * v[1], self.lo[1]), self.hi[1]),
                min(max(q[2] + L * v[2], self.lo[2]), self.hi[2]))


class LiveTarget:
    """The latest target of a live stream, set from any thread: ``set(quat)``; ``close()`` at end of input;
    ``stop()`` to end the run now (braking), as does the end of the ``owner`` thread when one is set.

    ``accept(q)``, when given, is called by :meth:`set` before the target replaces the previous one and
    raises (e.g. ``UnreachableError``) to refuse it: a refused target never hides the last good one, so
    what the loop follows does not depend on how a burst of lines interleaves with its cycles.
    """

    def __init__(self, accept: Callable[[Quat], object] | None = None) -> None:
        self._accept = accept
        self._lock = threading.Lock()
        self._q: Quat | None = None
        self._t = -math.inf
        self.closed = False
        self.stopped = False
        self.owner: threading.Thread | None = None
        self.received = 0
        self.where = ""

    def set(self, q: Quat, where: str = "") -> None:
        """A new target; ``where`` (e.g. "stdin:12") names its origin in messages. Raises what ``accept`` raises."""
        if self._accept is not None:
            self._accept(q)
        with self._lock:
            self._q, self._t, self.where = q, time.perf_counter(), where
            self.received += 1

    def get(self) -> tuple[Quat | None, float]:
        """(latest quaternion or None, its age in wall-clock seconds)."""
        with self._lock:
            return self._q, time.perf_counter() - self._t

    def close(self) -> None:
        self.closed = True

    def stop(self) -> None:
        """End the run now: the loop brakes and stops (``close`` lets it reach the last target first)."""
        self.stopped = True

    @property
    def halted(self) -> bool:
        """Stopped, or the owner thread (the one giving targets) is gone."""
        return self.stopped or (self.owner is not None and not self.owner.is_alive())


def track(ctl: Controller, live: LiveTarget, *, timeout: float = 0.5, max_time: float = math.inf,
          on_unreachable: Callable[[Exception, str], None] | None = None) -> RunResult:
    """Follow a live stream of orientations within velocity and acceleration limits.

    Each new target is decomposed nearest the previous *target* joints (continuity),
    then a :class:`JointFollower` moves the goal towards it. A target older than
    ``timeout`` s is dropped: the gimbal brakes to a stop and holds. An unreachable
    target is reported through ``on_unreachable(error, where)`` and ignored. The run ends
    when the input is closed and the gimbal has reached the last target (and held it for
    ``settle_s``), after ``max_time`` s, when ``live`` is halted (:meth:`LiveTarget.stop`), or on Ctrl-C.
    The recorded orientation and tracking error are the follower's command (which
    deliberately lags a jumping target within the limits) against the measured pose.
    """
    if not ctl.clock.realtime:
        ctl.clock = PacedClock(ctl.clock)

    lead = ctl.lead       # the same lag compensation as playback, on the follower's velocity

    def body(res: RunResult, t_begin: float) -> None:
        q0 = ctl.start()
        fol = JointFollower(ctl.config, q0, lead=lead)
        q_target: Joints = q0
        last_q: Quat | None = None
        settle_until = math.inf
        deadline = ctl.clock.now() + ctl.dt
        while ctl.clock.now() - t_begin < max_time and not live.halted:
            q, age = live.get()
            if q is not None and age <= timeout:
                if q is not last_q:
                    try:
                        q_target = tuple(ctl.gimbal.solve_quat(q, q_target))  # type: ignore[assignment]
                    except GimbalError as e:      # unreachable: report, keep the last target
                        if on_unreachable is not None:
                            on_unreachable(e, live.where)
                    last_q = q
                following = True
            else:
                q_target = tuple(fol.q)  # type: ignore[assignment]  # stale: brake, stay where it stops
                following = False
            # end of input: reach the last target, come to rest, hold it for the settle time, stop
            if live.closed and all(abs(v) < 1e-9 for v in fol.v) \
                    and all(abs(a - b) < 1e-9 for a, b in zip(fol.q, q_target)):
                now = ctl.clock.now()
                if settle_until == math.inf:
                    settle_until = now + ctl.opt.settle_s
                if now >= settle_until:
                    break
            else:
                settle_until = math.inf
            q = fol.step(q_target, ctl.dt) if following else fol.brake(ctl.dt)
            ctl._cycle(None, fol.goal(), ctl._fk(q), deadline, res, track=following,
                       ref=(q, fol.v), learn=following)        # the servo model's feedforward and correction
            ctl.q_cmd, ctl.v_cmd = list(q), list(fol.v)     # brake from the follower's state, not the lead
            deadline = ctl._pace(deadline)

    return ctl.guarded(body)

"""A point move in the earth frame on a moving base (``point --frame earth``): turn, settle, end.

:class:`EarthTurn` is a target for :func:`gimbalctl.stabilise.run_stabilised`. At the first cycle with a
base attitude it is told where the payload points in E (``begin``); from there it turns to the goal
along the earth-frame geodesic with plain ``point``'s minimum-jerk law (peak speed ``max_speed_deg``
with an acceleration of 4× that per second, or over ``duration`` s: :func:`gimbalctl.interpolate.point_to_point`),
while the stabiliser realises each orientation on the moving base within the joints' limits (the joints
move at the turn's speed plus the base's). After the turn it holds the goal until the earth-frame error
has stayed under ``tolerance_deg`` for ``settle_s`` of cycles on target — *settled* — then ``hold_s``
more, and the run ends (the session's stop action follows, as after any point move). Not settled
within ``settle_timeout`` s of the turn's end (the base moves faster than the joints can follow, or
the goal is out of their reach from this base attitude), it ends anyway and says why (:meth:`outcome`);
so does a turn that cannot begin: no base attitude within ``start_timeout`` s.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

__all__ = ["EarthTurn", "EarthPath"]

Quat = tuple[float, float, float, float]


class EarthTurn:
    """The earth-frame turn to ``goal`` (w, x, y, z in E) and its settle; times in s since the run began."""

    def __init__(self, goal: Sequence[float], *, duration: float | None = None, max_speed_deg: float | None = 60.0,
                 tolerance_deg: float = 1.0, settle_s: float = 0.3, settle_timeout: float = 2.0,
                 hold_s: float = 0.0, start_timeout: float = 5.0):
        self.goal: Quat = tuple(float(x) for x in goal)  # type: ignore[assignment]
        self.duration, self.max_speed_deg = duration, max_speed_deg
        self.tolerance_deg, self.settle_s = float(tolerance_deg), float(settle_s)
        self.settle_timeout, self.hold_s = float(settle_timeout), float(hold_s)
        self.start_timeout = float(start_timeout)
        self.t0: float | None = None           # when the turn began
        self.turn_s = 0.0                      # its length
        self.start: Quat | None = None         # where it began (E)
        self.settled_at: float | None = None   # when the error had stayed under the tolerance settle_s
        self.turn_max_deg = 0.0                # the largest error during the turn, and after it
        self.after_max_deg = 0.0
        self._under: float | None = None       # since when the error has been under the tolerance
        self._f = None
        self._last = math.nan

    def begin(self, t: float, q_now: Sequence[float]) -> None:
        """The turn starts at ``t`` from the payload's earth orientation ``q_now``."""
        from .interpolate import point_to_point

        self.t0, self.start = t, tuple(float(x) for x in q_now)  # type: ignore[assignment]
        vmax = math.radians(self.max_speed_deg) if self.duration is None and self.max_speed_deg else None
        mv = point_to_point(self.start, self.goal, duration=self.duration, max_velocity=vmax,
                            max_acceleration=None if vmax is None else 4.0 * vmax)
        self.turn_s = float(mv.duration)
        self._f = mv.orientation_scalar

    def __call__(self, t: float) -> Quat:
        """The earth-frame target at ``t``."""
        if self._f is None or self.t0 is None:
            return self.goal
        if t - self.t0 >= self.turn_s:
            return self.goal
        return tuple(self._f(max(t - self.t0, 0.0)))  # type: ignore[return-value]

    def observe(self, t: float, err_deg: float, state: int) -> None:
        """The earth-frame error of the cycle at ``t`` (on target: ``state`` 0, locked; 1 saturated)."""
        if self.t0 is None:
            return
        self._last = err_deg
        if t - self.t0 < self.turn_s:
            self.turn_max_deg = max(self.turn_max_deg, err_deg)
            return
        self.after_max_deg = max(self.after_max_deg, err_deg)
        if self.settled_at is not None:
            return
        if state == 0 and err_deg <= self.tolerance_deg:
            if self._under is None:
                self._under = t
            if t - self._under >= self.settle_s - 1e-9:
                self.settled_at = t
        else:
            self._under = None

    def done(self, t: float) -> bool:
        """Settled and held ``hold_s``, or not settled ``settle_timeout`` s after the turn, or no base
        attitude to begin from within ``start_timeout`` s."""
        if self.t0 is None:
            return t >= self.start_timeout
        if self.settled_at is not None:
            return t - self.settled_at >= self.hold_s
        return t - self.t0 - self.turn_s >= self.settle_timeout

    def outcome(self) -> str:
        """What the turn did, for the summary: its length, the error during it and after, and
        whether (when) it settled."""
        if self.t0 is None:
            return "the turn never began (no base attitude)"
        turn = (f"during the {self.turn_s:.2f} s turn max {self.turn_max_deg:.2f}°" if self.turn_s > 0
                else "no turn (on the goal already)")
        if self.settled_at is None:
            return (f"{turn}; NOT settled: the earth-frame error was not under {self.tolerance_deg:g}° for "
                    f"{self.settle_s:g} s within {self.settle_timeout:g} s of the turn's end (last "
                    f"{self._last:.2f}°: the base moves faster than the joints follow, or the goal is beyond "
                    "their reach from this base attitude)")
        held = f", held {self.hold_s:g} s" if self.hold_s > 0 else ""
        return (f"{turn}; settled within {self.tolerance_deg:g}° {self.settled_at - self.t0 - self.turn_s:.2f} s "
                f"after it{held} (max {self.after_max_deg:.2f}° after the turn)")


class EarthPath:
    """A trajectory's earth-frame orientations as a :func:`~gimbalctl.stabilise.run_stabilised` target
    (``play TRAJ --frame earth``) that pauses: ``f(τ)`` (an orientation at trajectory time τ, s) from
    ``τ0``, ``scale`` trajectory s per run s, for ``length`` trajectory s, then ``settle_s`` of its end.

    While ``pause`` (a :class:`threading.Event`, e.g. :class:`gimbalctl.keys.PauseKey`'s) is set, the
    trajectory's clock slows to a stop over ``ramp_s`` (its rate σ falls linearly 1 → 0: the earth target
    decelerates smoothly and the stabiliser goes on holding it on the moving base); cleared, σ rises
    back over ``ramp_s`` and the path goes on where it stopped. :attr:`pauses` counts them; ``say``
    gets "paused"/"resumed" once each."""

    def __init__(self, f: Any, t0: float, scale: float, length: float, *, pause: Any = None,
                 ramp_s: float = 0.5, settle_s: float = 0.3, say: Any = None):
        self.f, self.t0, self.scale, self.length = f, float(t0), float(scale), float(length)
        self.pause, self.ramp_s, self.settle_s, self.say = pause, float(ramp_s), float(settle_s), say
        self.tau = 0.0          # trajectory time played, s from t0
        self.sigma = 1.0        # its rate now (1: playing, 0: paused)
        self.pauses = 0
        self._t: float | None = None
        self._paused = False
        self._end: float | None = None

    def _advance(self, t: float) -> None:
        if self._t is None or t <= self._t:
            self._t = t if self._t is None else self._t
            return
        dt = t - self._t
        self._t = t
        want = 0.0 if self.pause is not None and self.pause.is_set() else 1.0
        if (want == 0.0) != self._paused:
            self._paused = want == 0.0
            self.pauses += self._paused
            if self.say is not None:
                self.say("paused (space resumes)" if self._paused else "resumed")
        s0 = self.sigma
        step = dt / self.ramp_s if self.ramp_s > 0 else 1.0
        self.sigma = min(s0 + step, want) if want > s0 else max(s0 - step, want)
        self.tau = min(self.tau + 0.5 * (s0 + self.sigma) * dt * self.scale, self.length)
        if self.tau >= self.length and self._end is None:
            self._end = t

    def __call__(self, t: float) -> Quat:
        """The earth-frame target at run time ``t`` (s; called with increasing times, twice a cycle)."""
        self._advance(t)
        return tuple(self.f(self.t0 + self.tau))  # type: ignore[return-value]

    def done(self, t: float) -> bool:
        """The path's end reached and held ``settle_s``."""
        return self._end is not None and t - self._end >= self.settle_s

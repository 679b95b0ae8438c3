"""The vehicle's state from ``AUTOPILOT_STATE_FOR_GIMBAL_DEVICE``, as the stabilisation's base
attitude: a :class:`~gimbalctl.base_attitude.PushedBase` fed from the device's receiving thread.

The conversion is done here, once: the vehicle attitude (body FRD in NED, w first) becomes
``q_EB`` (FLU in NWU, :func:`gimbalctl.frames.from_ned`); the sample is stamped at its receipt on
the controller's clock minus the autopilot's own delay estimate (``q_estimated_delay_us``). The body
rate: the rate between the last two samples, with its vertical (earth z) part replaced by the yaw
rate the autopilot intends (``feed_forward_angular_velocity_z``, NED: negated), so that the
stabilisation's prediction leads a commanded turn instead of lagging it.
"""
from __future__ import annotations

import math
from typing import Any, Callable

from .. import frames
from ..base_attitude import BaseSample, PushedBase
from ..so3 import scalar

__all__ = ["VehicleState", "rotate"]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``R(q) · v``."""
    w, x, y, z = q
    p = scalar.quat_multiply(scalar.quat_multiply(q, (0.0, v[0], v[1], v[2])), (w, -x, -y, -z))
    return (p[1], p[2], p[3])


def _rate_between(q0: Quat, q1: Quat, dt: float) -> Vec3:
    """The body rate (rad/s, in the body frame) turning ``q0`` into ``q1`` in ``dt`` s."""
    d = scalar.quat_multiply(frames.conjugate(q0), q1)
    if d[0] < 0:
        d = (-d[0], -d[1], -d[2], -d[3])
    s = math.sqrt(d[1] * d[1] + d[2] * d[2] + d[3] * d[3])
    if s < 1e-12:
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(s, d[0]) / (s * dt)
    return (d[1] * k, d[2] * k, d[3] * k)


class VehicleState:
    """The autopilot's vehicle state. ``clock()`` is the controller's clock (s), on which the samples
    are stamped; :attr:`base` is the stabilisation's source."""

    def __init__(self, clock: Callable[[], float]):
        self.clock = clock
        self.base = PushedBase()
        self.received = 0
        self.yaw_rate: float = math.nan        #: NED yaw rate (rad/s), from the autopilot, NaN if unknown

    def push(self, msg: Any) -> str | None:
        """Take one AUTOPILOT_STATE_FOR_GIMBAL_DEVICE; the reason it is refused, or None."""
        q = tuple(float(x) for x in msg.q)
        if not all(math.isfinite(x) for x in q):
            return "vehicle attitude not finite"
        n = math.sqrt(sum(x * x for x in q))
        if abs(n - 1.0) > 0.01:
            return "vehicle attitude not unit length"
        delay = float(msg.q_estimated_delay_us) * 1e-6
        t = self.clock() - min(max(delay, 0.0), 1.0)
        q_EB = frames.from_ned((q[0] / n, q[1] / n, q[2] / n, q[3] / n))  # type: ignore[arg-type]
        prev = self.base.latest()
        w_B: Vec3 | None = None
        if prev is not None and t > prev.t:
            w_B = _rate_between(prev.q_EB, q_EB, t - prev.t)
        ff = float(msg.feed_forward_angular_velocity_z)
        if w_B is not None and math.isfinite(ff):
            w_E = rotate(q_EB, w_B)
            w_B = rotate(frames.conjugate(q_EB), (w_E[0], w_E[1], -ff))     # NED z down → NWU z up
        wz = float(getattr(msg, "angular_velocity_z", math.nan))
        self.yaw_rate = wz if math.isfinite(wz) else ff
        self.base.push(BaseSample(t, q_EB, w_B))
        self.received += 1
        return None

    def fresh(self, timeout: float) -> BaseSample | None:
        """The newest sample if it is at most ``timeout`` s old on the controller's clock, else None."""
        s = self.base.latest()
        if s is None or self.clock() - s.t > timeout:
            return None
        return s

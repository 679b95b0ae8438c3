"""The servo's profile generator: Goal Position → a piecewise-constant-acceleration trajectory.

Units: pulses, pulse/s, pulse/s², seconds. Profile Velocity ``pv`` and Profile
Acceleration ``pa`` are register values (0.229 rpm and 214.577 rev/min² units, or ms in
time-based mode); Velocity Limit ``vl`` bounds ``pv``. See the e-Manual's profile section
(summarised in ``shared/reference/x-series-control-table.md``).
"""
from __future__ import annotations

import math

from gimbalctl.control_table import ACCEL_UNIT_RPM2, TICKS_PER_REV, VELOCITY_UNIT_RPM

__all__ = ["plan_profile", "VEL_UNIT_PULSES", "ACC_UNIT_PULSES", "Segment"]

VEL_UNIT_PULSES = VELOCITY_UNIT_RPM / 60 * TICKS_PER_REV     # pulse/s per velocity unit
ACC_UNIT_PULSES = ACCEL_UNIT_RPM2 / 3600 * TICKS_PER_REV     # pulse/s² per acceleration unit

#: (t_start s, p_start pulse, v_start pulse/s, acceleration pulse/s²)
Segment = tuple[float, float, float, float]


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def plan_profile(t: float, p0: float, v0: float, goal: float, pv: int, pa: int, vl: int,
                 time_based: bool) -> tuple[list[Segment], float, int]:
    """The profile from position ``p0`` at velocity ``v0`` (time ``t``) to ``goal`` (``pv`` ≠ 0).

    Returns ``(segments, end time, profile type)``; the type is the Moving Status bits 5–4:
    0x30 trapezoid, 0x20 triangle, 0x10 rectangle, 0 none (nothing to do).
    """
    d = goal - p0
    segs: list[tuple[float, float]] = []      # (duration s, acceleration pulse/s²) from v0
    vjump: float | None = None                # rectangular profile: velocity jumps to this
    if time_based:
        T = pv / 1000.0
        ta = min(pa, pv // 2) / 1000.0
        if ta <= 0:
            vjump = d / T
            segs = [(T, 0.0)]
            ptype = 0x10
        else:
            vp = (d - v0 * ta / 2) / (T - ta)
            segs = [(ta, (vp - v0) / ta), (T - 2 * ta, 0.0), (ta, -vp / ta)]
            ptype = 0x20 if 2 * ta >= T - 1e-12 else 0x30
    else:
        vm = (min(pv, vl) if vl > 0 else pv) * VEL_UNIT_PULSES
        if pa == 0:
            vjump = _sign(d) * vm
            segs = [(abs(d) / vm, 0.0)] if d else []
            ptype = 0x10
        else:
            am = pa * ACC_UNIT_PULSES
            segs, reached = _trapezoid(d, v0, vm, am)
            ptype = 0x30 if reached else 0x20
    t0 = t
    p, v = p0, (vjump if vjump is not None else v0)
    out: list[Segment] = []
    for dur, a in segs:
        if dur <= 0:
            continue
        out.append((t0, p, v, a))
        p += v * dur + 0.5 * a * dur * dur
        v += a * dur
        t0 += dur
    return out, t0, ptype if out else 0


def _trapezoid(d: float, v0: float, vm: float, am: float) -> tuple[list[tuple[float, float]], bool]:
    """Velocity-based profile from velocity ``v0`` covering ``d`` pulses and stopping.

    Returns ([(duration s, acceleration)], reached cruise velocity). Brakes first when moving
    away from the goal or when it cannot stop in time (overshoot, then comes back).
    """
    segs: list[tuple[float, float]] = []
    reached = False
    for _ in range(3):
        s = _sign(d) if d != 0 else -_sign(v0)
        if s == 0:
            return segs, reached
        D, V = s * d, s * v0                     # frame where the goal is ahead
        if V < 0:                                # moving away: brake to 0 first
            tb = -V / am
            segs.append((tb, s * am))
            d -= s * (-V * V / (2 * am))         # displacement (negative in frame) shifts remaining
            v0 = 0.0
            continue
        ds = V * V / (2 * am)
        if ds > D + 1e-9:                        # cannot stop before the goal: brake, come back
            tb = V / am
            segs.append((tb, -s * am))
            d -= s * ds
            v0 = 0.0
            continue
        vp = math.sqrt(am * D + V * V / 2)
        if vp >= vm:
            vp = vm
            reached = True
        a1 = am if vp >= V else -am
        t1 = abs(vp - V) / am
        d1 = (vp * vp - V * V) / (2 * a1) if t1 > 0 else 0.0
        t3 = vp / am
        d3 = vp * vp / (2 * am)
        d2 = max(D - d1 - d3, 0.0)
        t2 = d2 / vp if vp > 0 else 0.0
        segs += [(t1, s * a1), (t2, 0.0), (t3, -s * am)]
        return segs, reached
    return segs, reached  # pragma: no cover - at most two braking phases are ever needed

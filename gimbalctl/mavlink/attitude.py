"""``GIMBAL_DEVICE_SET_ATTITUDE`` read as the device acts on it, and targets clipped to what this
gimbal can reach.

:func:`read_set_attitude` turns the message's ``flags``, ``q`` and angular velocities into a
:class:`Command` in the project's frames, or refuses it (:class:`Refused`, with the reason the
device counts): both yaw-frame bits set, a quaternion partly NaN or far from unit length, infinite
numbers, a rate-only command without any rate. The rules (``common.xml``, and what ArduPilot and
PX4 send; see the module docs of :mod:`gimbalctl.mavlink`):

* RETRACT takes precedence over everything, NEUTRAL over everything else;
* all four ``q`` NaN: a rate-only command (rates NaN = that axis not commanded);
* yaw frame: ``YAW_IN_VEHICLE_FRAME`` / ``YAW_IN_EARTH_FRAME``; neither (ArduPilot, older PX4):
  the legacy rule, ``YAW_LOCK`` ⇒ earth frame, else vehicle frame;
* per axis (:func:`modes_of`): a roll or pitch LOCK bit holds that axis to the horizon, an axis
  without it follows the vehicle's.

Frames: MAVLink gives the payload's FRD axes in a z-down reference frame (the vehicle's, or NED);
the project's are FLU in a z-up frame, so both become ``D·R·D`` with ``D = diag(1, −1, −1)``
(:func:`gimbalctl.frames.from_ned`), and rates ``(x, −y, −z)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from .. import frames
from ..errors import GimbalError
from ..so3 import scalar
from ..stabilise_modes import AxisMode, Modes
from . import status as st

__all__ = ["Command", "Refused", "read_set_attitude", "modes_of", "clip_to_reachable", "narrowed", "UNIT_TOLERANCE"]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

#: |‖q‖ − 1| beyond this is a malformed quaternion, not float32 rounding
UNIT_TOLERANCE = 0.01


@dataclass(frozen=True)
class Command:
    """One accepted SET_ATTITUDE. ``kind``: ``attitude`` (``q``: payload FLU in the reference frame,
    z up), ``rate`` (``rates``: rad/s in the reference frame's FLU axes, None per axis not
    commanded), ``retract`` or ``neutral``. ``earth``: yaw in the earth frame; ``locks``: the
    (roll, pitch, yaw) LOCK bits."""

    kind: str
    q: Quat | None = None
    rates: tuple[float | None, float | None, float | None] | None = None
    earth: bool = False
    locks: tuple[bool, bool, bool] = (False, False, False)
    flags: int = 0


@dataclass(frozen=True)
class Refused:
    """A SET_ATTITUDE the device ignores; ``reason`` is what it counts it under."""

    reason: str


def read_set_attitude(flags: int, q: Sequence[float], rates: Sequence[float]) -> Command | Refused:
    """The device's reading of one ``GIMBAL_DEVICE_SET_ATTITUDE`` (``q`` w, x, y, z; ``rates`` x, y, z
    in rad/s, FRD axes, as on the wire)."""
    flags = int(flags)
    locks = (bool(flags & st.ROLL_LOCK), bool(flags & st.PITCH_LOCK), bool(flags & st.YAW_LOCK))
    if flags & st.RETRACT:
        return Command("retract", flags=flags, locks=locks)
    if flags & st.NEUTRAL:
        return Command("neutral", flags=flags, locks=locks)
    vehicle, earth = bool(flags & st.YAW_IN_VEHICLE_FRAME), bool(flags & st.YAW_IN_EARTH_FRAME)
    if vehicle and earth:
        return Refused("both yaw-frame flags")
    if not vehicle and not earth:
        earth = locks[2]                      # the legacy rule
    qs = [float(x) for x in q]
    ws = [float(x) for x in rates]
    if any(math.isinf(x) for x in qs + ws):
        return Refused("infinite value")
    nan_q = [math.isnan(x) for x in qs]
    if all(nan_q):
        if all(math.isnan(x) for x in ws):
            return Refused("no attitude and no rate")
        wx, wy, wz = (None if math.isnan(x) else x for x in ws)
        # FRD → FLU: y and z negate
        return Command("rate", rates=(wx, None if wy is None else -wy, None if wz is None else -wz),
                       earth=earth, locks=locks, flags=flags)
    if any(nan_q):
        return Refused("quaternion partly NaN")
    n = math.sqrt(sum(x * x for x in qs))
    if abs(n - 1.0) > UNIT_TOLERANCE:
        return Refused("quaternion not unit length")
    qn = (qs[0] / n, qs[1] / n, qs[2] / n, qs[3] / n)
    return Command("attitude", q=frames.from_ned(qn), earth=earth, locks=locks, flags=flags)


def _nearest(x: float, p: float) -> float:
    """``x`` plus the whole turns that bring it nearest ``p``."""
    return x + 2.0 * math.pi * math.floor((p - x) / (2.0 * math.pi) + 0.5)


def clip_to_reachable(gimbal: object, q_BP: Quat, previous: Sequence[float]) -> tuple[Quat, tuple[bool, bool, bool]]:
    """``q_BP`` (w, x, y, z) itself when the gimbal reaches it from ``previous`` (joints, rad); else the
    orientation of the joints clamped into their limits — each joint's angle of the target's Euler
    decomposition in the gimbal's own sequence, on the branch and turn nearest ``previous`` that
    needs the least clipping — and which joints were clipped."""
    try:
        gimbal.solve_quat(q_BP, previous)          # type: ignore[attr-defined]
        return q_BP, (False, False, False)
    except GimbalError:
        pass
    seq = gimbal.sequence                          # type: ignore[attr-defined]
    s, z = gimbal.directions, gimbal.zeros         # type: ignore[attr-defined]
    lo, hi = gimbal.lower, gimbal.upper            # type: ignore[attr-defined]
    e0, e1, e2 = scalar.quat_to_euler(q_BP, seq)
    e1b = -e1 if gimbal.symmetric else math.pi - e1  # type: ignore[attr-defined]
    best: tuple[float, tuple[float, float, float]] | None = None
    for th in ((e0, e1, e2), (e0 + math.pi, e1b, e2 + math.pi)):
        joints, cost = [], 0.0
        for n in range(3):
            q = _nearest(z[n] + s[n] * th[n], previous[n])
            c = min(max(q, lo[n]), hi[n])
            # a turn further may clip less (a multi-turn joint near its end)
            for alt in (q - 2.0 * math.pi, q + 2.0 * math.pi):
                ca = min(max(alt, lo[n]), hi[n])
                if abs(ca - alt) + 1e-12 < abs(c - q):
                    q, c = alt, ca
            joints.append(c)
            cost += (c - q) ** 2 * 1e6 + (c - previous[n]) ** 2
        if best is None or cost < best[0]:
            best = (cost, (joints[0], joints[1], joints[2]))
    assert best is not None
    qc = best[1]
    q_out = gimbal.fk_quat_scalar(qc)              # type: ignore[attr-defined]
    clipped = tuple(abs(c - lo[n]) < 1e-12 or abs(c - hi[n]) < 1e-12 for n, c in enumerate(qc))
    return q_out, clipped                          # type: ignore[return-value]


def narrowed(gimbal: Any, margin: float) -> Any:
    """The same gimbal with each joint's range narrowed by ``margin`` rad at both ends (a joint whose
    range is too small keeps its middle): to clip a target with room for the prediction that moves it
    after the clip."""
    from ..kinematics import Gimbal

    lo, hi = [], []
    for a, b in zip(gimbal.lower, gimbal.upper):
        m = min(margin, 0.25 * (b - a))
        lo.append(a + m)
        hi.append(b - m)
    return Gimbal(gimbal.axes, gimbal.directions, gimbal.zeros, lo, hi, gimbal.names)


def modes_of(locks: tuple[bool, bool, bool], follow: tuple[AxisMode, AxisMode, AxisMode]) -> Modes:
    """The stabilisation's per-axis modes of the (roll, pitch, yaw) LOCK bits: a locked roll or pitch is
    ``lock``, an unlocked one ``follow`` with ``follow``'s (yaw, pitch, roll) settings for it. Yaw is
    always ``lock`` here: its frame (earth, or the vehicle's heading) is the device's reference frame."""
    def axis(locked: bool, how: AxisMode) -> AxisMode:
        return AxisMode("lock" if locked else "follow", how.speed, how.deadband, how.expo)
    return Modes(AxisMode("lock"), axis(locks[1], follow[1]), axis(locks[0], follow[2]))

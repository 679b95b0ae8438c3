"""Per-axis stabilisation modes: lock (hold the earth-frame angle) or follow the base's angle.

The earth target ``q_EP`` and the base attitude ``q_EB`` are split into heading ψ, tilt θ and roll φ
(intrinsic ZYX Euler angles in E, NWU: ψ about z from north towards west, θ nose down positive, φ
right side down positive — FLU). Per axis:

* ``lock`` — the target's angle, held in the earth frame, whatever the base does;
* ``follow`` — a follower angle ``f`` chases the base's angle with a dead band ``d`` (rad), a speed
  ``k`` (1/s) and an expo ``x`` (0..1): with ``e`` the base's angle minus ``f`` (wrapped to ±π) and
  ``u = min((|e| − d)/(π/2), 1)`` when ``|e| > d``, ``ḟ = sign(e)·k·(π/2)·((1 − x)·u + x·u³)`` (0 in
  the dead band; expo 0 makes it ``k·(|e| − d)``: a first-order follow with time constant ``1/k``). It
  never steps past the dead band's edge. The target's angle becomes an offset from ``f``. The
  follower starts at the base's angle.
* ``vehicle`` (yaw only) — the heading in the vehicle frame: the base's heading plus the target's,
  at once (a follow without dead band or lag); tilt and roll stay as their own modes say.

All axes locked is the identity (the target untouched; nothing is decomposed): the default. Near a
vertical target (tilt ±90°) heading and roll are one angle (ZYX's gimbal lock): follow modes there
act on their sum.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import InputError
from .so3 import scalar

__all__ = ["AxisMode", "Modes", "MODES", "follow_rate", "parse_mode_option"]

Quat = tuple[float, float, float, float]
MODES = ("lock", "follow", "vehicle")
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class AxisMode:
    """One axis: ``mode`` lock | follow | vehicle (yaw only); ``speed`` 1/s, ``deadband`` rad, ``expo`` 0..1."""

    mode: str = "lock"
    speed: float = 2.0
    deadband: float = 0.0
    expo: float = 0.0

    def check(self, axis: str) -> "AxisMode":
        """Validate (InputError naming the axis and value)."""
        allowed = MODES if axis == "yaw" else MODES[:2]
        if self.mode not in allowed:
            raise InputError(f"stabilise {axis}: expected one of {', '.join(allowed)}, got {self.mode!r}")
        if not (0.0 < self.speed <= 100.0 and math.isfinite(self.speed)):
            raise InputError(f"stabilise {axis} follow speed: expected 0 < speed ≤ 100 (1/s), got {self.speed!r}")
        if not (0.0 <= self.deadband <= math.pi / 2):
            raise InputError(f"stabilise {axis} dead band: expected 0 to 90°, got {math.degrees(self.deadband):g}°")
        if not (0.0 <= self.expo <= 1.0):
            raise InputError(f"stabilise {axis} expo: expected 0 to 1, got {self.expo!r}")
        return self


def follow_rate(e: float, m: AxisMode) -> float:
    """The follower's rate (rad/s) for an error ``e`` (rad, base angle minus follower) in mode ``m``."""
    a = abs(e) - m.deadband
    if a <= 0.0:
        return 0.0
    u = min(a / _HALF_PI, 1.0)
    return math.copysign(m.speed * _HALF_PI * ((1.0 - m.expo) * u + m.expo * u * u * u), e)


def _wrap(x: float) -> float:
    return x - _TWO_PI * math.floor(x / _TWO_PI + 0.5)


class Modes:
    """The three axes' modes and the followers' state. :meth:`apply` each cycle (it advances the
    followers), :meth:`peek` for a look-ahead that does not."""

    def __init__(self, yaw: AxisMode = AxisMode(), pitch: AxisMode = AxisMode(), roll: AxisMode = AxisMode()):
        self.axes = (yaw.check("yaw"), pitch.check("pitch"), roll.check("roll"))
        self.locked = all(a.mode == "lock" for a in self.axes)
        self._f: list[float] | None = None
        self._t: float | None = None

    @classmethod
    def from_config(cls, sc: Any) -> "Modes":
        """From a config's ``[stabilise]`` (:class:`gimbalctl.config.StabiliseConfig`)."""
        return cls(*(AxisMode(a.mode, a.follow_speed, a.deadband, a.expo) for a in (sc.yaw, sc.pitch, sc.roll)))

    def __repr__(self) -> str:
        return "Modes(" + ", ".join(f"{n}={a.mode}" for n, a in zip(("yaw", "pitch", "roll"), self.axes)) + ")"

    def _advance(self, base: tuple[float, float, float], t: float) -> list[float]:
        f = self._f
        if f is None or self._t is None:
            return list(base)
        dt = max(t - self._t, 0.0)
        out = []
        for i, m in enumerate(self.axes):
            e = _wrap(base[i] - f[i])
            step = follow_rate(e, m) * dt
            room = max(abs(e) - m.deadband, 0.0)          # never past the dead band's edge
            if abs(step) > room:
                step = math.copysign(room, step)
            out.append(f[i] + step)
        return out

    def _compose(self, q_EP: Quat, q_EB: Quat, f: list[float], base: tuple[float, float, float]) -> Quat:
        tgt = scalar.quat_to_euler(q_EP, "ZYX")
        out = []
        for i, m in enumerate(self.axes):
            if m.mode == "lock":
                out.append(tgt[i])
            elif m.mode == "vehicle":
                out.append(base[i] + tgt[i])
            else:
                out.append(f[i] + tgt[i])
        return scalar.euler_to_quat((out[0], out[1], out[2]), "ZYX")

    def apply(self, q_EP: Quat, q_EB: Quat, t: float) -> Quat:
        """The earth target of controller time ``t`` (s) with the modes applied; advances the followers."""
        if self.locked:
            return q_EP
        base = scalar.quat_to_euler(q_EB, "ZYX")
        f = self._advance(base, t)
        self._f, self._t = f, t
        return self._compose(q_EP, q_EB, f, base)

    def peek(self, q_EP: Quat, q_EB: Quat, t: float) -> Quat:
        """As :meth:`apply` at time ``t`` without advancing the followers (the lead's look-ahead)."""
        if self.locked:
            return q_EP
        base = scalar.quat_to_euler(q_EB, "ZYX")
        return self._compose(q_EP, q_EB, self._advance(base, t), base)

    def update(self, other: "Modes") -> None:
        """Take ``other``'s settings (from any thread; the running loop uses them from its next cycle);
        the followers start again at the base's angles."""
        self.axes, self.locked = other.axes, other.locked
        self.reset()

    def reset(self) -> None:
        """Forget the followers (they start at the base's angles again)."""
        self._f = self._t = None


def parse_mode_option(text: str, base: Modes | None = None, *, speed: float | None = None,
                      deadband_deg: float | None = None, expo: float | None = None) -> Modes:
    """``--modes yaw=follow,pitch=lock,roll=lock`` (any subset; the rest from ``base``, else lock) with
    the follow settings given (else each axis's own) → :class:`Modes`. Errors name the option."""
    axes = {n: a for n, a in zip(("yaw", "pitch", "roll"), (base.axes if base is not None else
                                                            (AxisMode(), AxisMode(), AxisMode())))}
    for part in filter(None, (p.strip() for p in (text or "").split(","))):
        name, sep, mode = part.partition("=")
        name, mode = name.strip().lower(), mode.strip().lower()
        if not sep or name not in axes:
            raise InputError(f"--modes: expected AXIS=MODE pairs with AXIS yaw, pitch or roll, got {part!r}")
        axes[name] = AxisMode(mode, axes[name].speed, axes[name].deadband, axes[name].expo)
    out = []
    for name, a in axes.items():
        a = AxisMode(a.mode, a.speed if speed is None else speed,
                     a.deadband if deadband_deg is None else math.radians(deadband_deg),
                     a.expo if expo is None else expo)
        out.append(a)
    return Modes(*out)

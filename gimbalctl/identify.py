"""``gimbalctl identify``: excite each joint, fit the servo response model, write ``servo-model.toml``.

Excitation (per joint, the others held where they are): a logarithmic chirp about the joint's
present angle (moved inside the limits first), from ``f0`` to ``f1`` Hz, whose amplitude at each
frequency is the smallest of ``amplitude``, what the joint's velocity limit and what its
acceleration limit allow (× ``limit_scale``), faded in and out, then a slow triangle (friction
shows at low speed). Goals stay a margin inside the joint limits. ``duration`` ≤ 30 s of motion per joint.

Fit (:func:`fit_joint`): the equation error of the model of :mod:`gimbalctl.servo_model`,

    ḡ − q = T·q̇ + M·q̈ + c·tanh(q̇/v₀) + d₀ + d₁·(q − q̄)

by linear least squares, with ḡ the held goal at the read (the mean of the goals before and after
it), q̇ the servo's Present Velocity, q̈ its derivative; every column is smoothed by the same
zero-phase kernel first (which leaves a linear equation unbiased). ``d₀ + d₁·(q − q̄)`` takes the
pose's gravity and is not part of the model. Fit quality: the fitted model simulated from the
goals alone, against the measured angle (RMS in degrees and the NRMSE fit, 1 = perfect).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .config import GimbalConfig
from .errors import InputError
from .servo_model import FRICTION_VELOCITY, JointResponse, ResponseModel

__all__ = ["Excitation", "excitation", "fit_joint", "identify", "Record", "MAX_MOTION_S"]

MAX_MOTION_S = 30.0      # s of servo motion per joint, at most


@dataclass(frozen=True)
class Excitation:
    """How a joint is excited: angles in rad, frequencies in Hz, times in s."""

    amplitude: float = math.radians(8.0)
    f0: float = 0.3
    f1: float = 6.0
    duration: float = 12.0
    triangle: float = 3.0          # s of slow triangle after the chirp (friction)
    limit_scale: float = 0.8       # fraction of the velocity/acceleration limits used
    margin: float = math.radians(3.0)   # kept from the joint limits

    def __post_init__(self) -> None:
        if not (0 < self.amplitude <= math.radians(30)):
            raise InputError(f"identify amplitude: expected 0 to 30 deg, got {math.degrees(self.amplitude):g}")
        if not (0 < self.f0 < self.f1 <= 20):
            raise InputError(f"identify frequencies: expected 0 < f0 < f1 ≤ 20 Hz, got {self.f0:g}, {self.f1:g}")
        if not (1.0 <= self.duration + self.triangle <= MAX_MOTION_S):
            raise InputError(f"identify duration: expected 1 to {MAX_MOTION_S:g} s of motion per joint, "
                             f"got {self.duration + self.triangle:g}")


def excitation(ex: Excitation, center: float, lo: float, hi: float, vmax: float, amax: float,
               rate: float) -> tuple[float, np.ndarray]:
    """(center, goals): the joint's goal at each cycle (rad, ``rate`` Hz), within ``lo + margin`` …
    ``hi − margin``, velocity ≤ ``vmax``·scale and acceleration ≤ ``amax``·scale (rad/s, rad/s²).
    ``center`` is moved inside so the whole excitation fits."""
    dt = 1.0 / rate
    v, a = vmax * ex.limit_scale, amax * ex.limit_scale
    room = 0.5 * (hi - lo) - ex.margin
    if room <= 0:
        raise InputError(f"identify: the joint's range {math.degrees(hi - lo):.1f} deg is too small to excite")
    amp = min(ex.amplitude, room)
    c = min(max(center, lo + ex.margin + amp), hi - ex.margin - amp)
    t = np.arange(0.0, ex.duration, dt)
    k = math.log(ex.f1 / ex.f0) / ex.duration
    f = ex.f0 * np.exp(k * t)                       # instantaneous frequency
    phase = 2 * math.pi * ex.f0 * (np.exp(k * t) - 1.0) / k
    w = 2 * math.pi * f
    A = np.minimum(amp, np.minimum(v / w, a / (w * w)) * 0.9)
    fade = np.minimum(1.0, np.minimum(t, ex.duration - t) / 0.5)
    fade = fade * fade * (3 - 2 * fade)
    chirp = c + A * fade * np.sin(phase)
    # the slow triangle: one period, peak ±amp/2, its velocity a clipped sine (trapezoidal: bounded
    # acceleration at the turns)
    n = int(ex.triangle * rate)
    if n > 4:
        s = np.arange(n) / n
        vel = np.clip(5.0 * np.sin(2 * math.pi * s), -1.0, 1.0)
        pos = np.concatenate([[0.0], np.cumsum(vel[:-1])])
        pos -= 0.5 * (pos.max() + pos.min())
        pos *= 0.5 * amp / max(float(np.max(np.abs(pos))), 1e-12)
        pos -= pos[0]
        chirp = np.concatenate([chirp, c + pos])
    # the limits, checked on the sequence itself (its steps are what the servo is asked to do)
    vv = np.diff(chirp) * rate
    aa = np.diff(vv) * rate
    k = max(float(np.max(np.abs(vv))) / v, float(np.max(np.abs(aa))) / a, 1.0) if len(aa) else 1.0
    if k > 1.0:
        chirp = c + (chirp - c) / k
    return c, np.clip(chirp, lo + ex.margin, hi - ex.margin)


@dataclass
class Record:
    """What one joint's excitation measured: per cycle the goal written (rad), the present angle (rad)
    and velocity (rad/s), and the cycle time ``dt`` (s)."""

    name: str
    goal: np.ndarray
    q: np.ndarray
    v: np.ndarray
    dt: float


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing (σ in samples), edges by reflection."""
    r = int(math.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    xp = np.pad(x, r, mode="reflect")
    return np.convolve(xp, k, mode="valid")


def simulate(jr: JointResponse, goal: np.ndarray, q0: float, v0: float, dt: float, offset: float = 0.0,
             sub: int = 10) -> np.ndarray:
    """The model's angle at each read (rad) driven by the held ``goal`` sequence (+ ``offset``), from
    (``q0``, ``v0``); semi-implicit Euler with ``sub`` steps a cycle. A first-order model (M = 0) is
    integrated exactly."""
    T, M, c = jr.time_constant, jr.inertia, jr.friction
    h = dt / sub
    q, v = q0, v0
    out = np.empty(len(goal))
    for k in range(len(goal)):
        out[k] = q
        g = goal[k] + offset
        for _ in range(sub):
            if M > 0:
                acc = (g - q - T * v - c * math.tanh(v / FRICTION_VELOCITY)) / M
                v += h * acc
                q += h * v
            else:
                v = (g - q - c * math.tanh(v / FRICTION_VELOCITY)) / T
                q += h * v
    return out


def fit_joint(rec: Record, *, sigma_s: float = 0.004, skip_s: float = 0.25) -> tuple[JointResponse, dict[str, float]]:
    """Fit T, M and c of one joint from ``rec`` (see the module doc). Returns the response (with its
    fit quality) and the extra terms (``d0`` rad, ``d1``)."""
    dt = rec.dt
    n = len(rec.q)
    if n < int(2.0 / dt):
        raise InputError(f"identify {rec.name}: {n} samples are too few to fit (need 2 s)")
    gbar = np.empty(n)
    gbar[0] = rec.goal[0]
    gbar[1:] = 0.5 * (rec.goal[:-1] + rec.goal[1:])
    sig = max(1.0, sigma_s / dt)
    q, v = _smooth(rec.q, sig), _smooth(rec.v, sig)
    acc = np.gradient(v, dt)
    y = _smooth(gbar, sig) - q
    qc = q - q.mean()
    X = np.column_stack([v, acc, np.tanh(v / FRICTION_VELOCITY), np.ones(n), qc])
    s = slice(int(skip_s / dt), n - int(skip_s / dt))
    coef, *_ = np.linalg.lstsq(X[s], y[s], rcond=None)
    T, M, c, d0, d1 = (float(x) for x in coef)
    T = max(T, 1e-4)
    M, c = max(M, 0.0), max(c, 0.0)
    jr = JointResponse(rec.name, T, M, c)
    # the pose's offset (d0 at the mean angle) is applied in the simulation, not kept in the model
    sim = simulate(jr, rec.goal - d1 * (rec.q - rec.q.mean()), rec.q[0], rec.v[0], dt, offset=-d0)
    err = (sim - rec.q)[s]
    dev = (rec.q - rec.q.mean())[s]
    rms = float(np.sqrt(np.mean(err ** 2)))
    fit = float(1.0 - np.linalg.norm(err) / max(np.linalg.norm(dev), 1e-12))
    return JointResponse(rec.name, T, M, c, fit_rms=rms, fit=fit), {"d0": d0, "d1": d1}


def identify(ctl: object, joints: Sequence[int], ex: Excitation,
             say: Callable[[str], None] | None = None) -> tuple[ResponseModel, list[Record]]:
    """Excite ``joints`` (indices, base → payload) one after the other on the controller ``ctl``'s bus
    (a :class:`gimbalctl.controller.Controller`, torque on for the run, its stop action after), and
    fit each. Joints not excited keep the datasheet model. Returns the model and the records."""
    from .servo_model import datasheet_model
    cfg: GimbalConfig = ctl.config          # type: ignore[attr-defined]
    records: list[Record] = []

    def body(res, t_begin) -> None:      # noqa: ANN001 - Controller.guarded's body
        q0 = list(ctl.start())        # type: ignore[attr-defined]
        for i in joints:
            j = cfg.joints[i]
            c, goals = excitation(ex, q0[i], j.min, j.max, j.max_velocity, j.max_acceleration, ctl.rate)  # type: ignore[attr-defined]
            start = list(q0)
            start[i] = float(goals[0])
            if say is not None:
                say(f"identify {j.name}: {len(goals) / ctl.rate:.1f} s about {math.degrees(c):.1f} deg "  # type: ignore[attr-defined]
                    f"(±{math.degrees(float(np.max(np.abs(goals - c)))):.1f} deg)")
            ctl.move_joints(start, res)    # type: ignore[attr-defined]
            gq, mq, mv = [], [], []
            deadline = ctl.clock.now() + ctl.dt     # type: ignore[attr-defined]
            for x in goals:
                g = list(start)
                g[i] = float(x)
                st = ctl._cycle(None, g, None, deadline, res, track=False)   # type: ignore[attr-defined]
                gq.append(float(x))
                mq.append(st.positions[i])
                mv.append(st.velocities[i])
                deadline = ctl._pace(deadline)     # type: ignore[attr-defined]
            records.append(Record(j.name, np.array(gq), np.array(mq), np.array(mv), ctl.dt))  # type: ignore[attr-defined]
            ctl.move_joints(q0, res)      # type: ignore[attr-defined]

    ctl.guarded(body)   # type: ignore[attr-defined]
    base = list(datasheet_model(cfg).joints)
    fitted = {r.name: fit_joint(r)[0] for r in records}
    model = ResponseModel(tuple(fitted.get(b.name, b) for b in base), source="identify")
    return model, records

"""Recorded camera poses made into the gimbal's trajectory: frames, relative playback, the end, ease
and smoothing — :class:`Preparation`, applied by :func:`prepared` after a file is read (and cleaned:
:mod:`.clean`).

In this order (frames as in ``DESIGN.md`` "Frames", written in :mod:`gimbalctl.frames`):

1. **the end**: ``end_at`` (s from the first sample) keeps the samples up to there (the pose at
   ``end_at`` interpolated by the geodesic between its neighbours);
2. **frames**: the file's poses are ``q_W_X``, the camera body X (``pose_frame``: ``payload``/``flu``,
   ``optical`` — z forward, x right, y down — or ``frd``) in the world W (``pose_world``: ``nwu``,
   ``ned``, ``enu``); the payload's pose is ``q_E_P = q_E_W · q_W_X · q_P_X⁻¹``
   (:func:`gimbalctl.frames.to_project`);
3. **relative**: ``first`` — the recorded world turned rigidly so that the first pose lands on
   ``relative_to`` (the config's home, or any orientation): ``q_B_P(t) = q_ref · q_E_P(0)⁻¹ · q_E_P(t)``,
   so every later move is the recorded one seen from the start; ``heading`` — only the first pose's
   heading (:func:`heading`: its forward axis's direction on the horizon, the image top's where that
   axis is vertical) is removed, ``q_B_P(t) = Rz(−ψ₀) · q_E_P(t)``: tilt stays as
   recorded (a gravity-aligned world such as a motion-capture room, a base that is level);
   none — the poses are the base-frame targets as they are (``q_B_P = q_E_P``: a level, fixed base);
4. **ease** (``ease`` s, or automatic with ``smooth``): a recording that starts (ends) moving gets a
   time law that starts (ends) at rest — the path kept, the clock slowed over the first (last)
   ``ease`` seconds of playback with a C2 ramp (the duration grows by ``ease/2`` per moving end);
5. **smoothing** (``smooth`` rad): the C2 spline through far fewer knots whose deviation from every
   sample is at most ``smooth`` (:func:`gimbalctl.interpolate.smooth.fit`), reported.

Each step that does something adds one line to ``traj.notes`` and an entry to ``traj.provenance``
(what a recording's header says).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .. import frames, so3
from ..errors import InputError
from ..interpolate import relative_rotvec, slerp
from .model import Trajectory

__all__ = ["Preparation", "prepared", "stopped", "RELATIVE", "POSE_FRAMES", "POSE_WORLDS", "heading", "vertical_angle", "ease_times",
           "EASE_ACCEL", "MOVING", "end_speed"]

Array = NDArray[np.float64]
Quat = tuple[float, float, float, float]

RELATIVE = ("first", "heading")
POSE_FRAMES = tuple(frames.BODIES)
POSE_WORLDS = tuple(frames.WORLDS)
EASE_ACCEL = math.radians(180.0)    # rad/s²: the automatic ease's peak added acceleration
EASE_RANGE = (0.1, 3.0)             # s: the automatic ease's ramp, at least and at most
MOVING = math.radians(1.0)          # rad/s: an end faster than this is "moving"


@dataclass(frozen=True)
class Preparation:
    """What :func:`prepared` does (see the module): ``pose_frame``, ``pose_world``, ``relative``
    (None, ``first`` or ``heading``) with ``relative_to`` (``q_B_P`` of the first pose; ``first`` only)
    and ``relative_name`` (its name in notes), ``end_at`` (s), ``ease`` (s; None: automatic with
    ``smooth``; 0: none), ``smooth`` (rad, None: exact)."""

    pose_frame: str = "payload"
    pose_world: str = "nwu"
    relative: str | None = None
    relative_to: Quat = frames.IDENTITY
    relative_name: str = "identity"
    end_at: float | None = None
    ease: float | None = None
    smooth: float | None = None

    def __post_init__(self) -> None:
        frames.body(self.pose_frame)
        frames.world(self.pose_world)
        if self.relative is not None and self.relative not in RELATIVE:
            raise InputError(f"--relative: expected one of {', '.join(RELATIVE)}, got {self.relative!r}")
        if self.end_at is not None and not (math.isfinite(self.end_at) and self.end_at >= 0):
            raise InputError(f"--end-at: expected a time ≥ 0 s, got {self.end_at!r}")
        if self.ease is not None and not (math.isfinite(self.ease) and 0 <= self.ease <= 60):
            raise InputError(f"--ease: expected 0 to 60 s, got {self.ease!r}")
        if self.smooth is not None and not (math.isfinite(self.smooth) and 0 < self.smooth <= math.radians(10)):
            raise InputError(f"--smooth: expected more than 0 and at most 10 deg, got {math.degrees(self.smooth):g}")

    @property
    def active(self) -> bool:
        return self != Preparation()


#: the first pose closer than this (rad) to straight down/up: ``--relative heading`` says it is ill-defined
HEADING_NOTE = math.radians(0.1)
heading = frames.heading          # the heading of a pose (straight down/up: its image top's)


def vertical_angle(q: Sequence[float]) -> float:
    """The angle (rad, 0..π/2) between the forward (x) axis of pose ``q`` and the vertical: how far
    from nadir or zenith it points."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    r20 = 2.0 * (x * z - w * y)
    return math.acos(min(1.0, abs(r20) / n))


def _end(traj: Trajectory, end_at: float, notes: list[str]) -> tuple[Array, Array, list[int] | None]:
    t, q = traj.times, traj.quats
    rel = end_at
    end_at = traj.start + rel
    if end_at >= traj.end:
        if end_at > traj.end:
            notes.append(f"--end-at {rel:g} s is past the end ({traj.duration:.3f} s): the whole file")
        return t, q, list(traj.lines) if traj.lines else None
    k = int(np.searchsorted(t, end_at, side="right"))     # samples t[:k] <= end_at
    lines = list(traj.lines[:k]) if traj.lines else None
    tt, qq = t[:k], q[:k]
    if tt[-1] < end_at:
        a = (end_at - t[k - 1]) / (t[k] - t[k - 1])
        qb = q[k] * (1.0 if q[k] @ q[k - 1] >= 0 else -1.0)
        tt = np.append(tt, end_at)
        qq = np.vstack([qq, slerp(q[k - 1], qb, a)])
        if lines is not None:
            lines.append(traj.lines[k])                     # type: ignore[index]
    notes.append(f"ends at {rel:g} s (of {traj.duration:.3f} s): {k} of {len(t)} samples")
    return tt, qq, lines


def _frames(q: Array, p: Preparation, notes: list[str], prov: dict[str, str]) -> Array:
    q = frames.to_project(q, p.pose_world, p.pose_frame)
    said, lock = [], ""
    if p.pose_frame not in ("payload", "flu") or p.pose_world != "nwu":
        said.append(f"poses of the {p.pose_frame} frame in a {p.pose_world} world")
    if p.relative == "first":
        ref = np.asarray(p.relative_to, dtype=float)
        q = so3.quat_multiply(so3.quat_multiply(ref, so3.quat_conjugate(q[0])), q)
        said.append(f"relative to the first pose, which becomes {p.relative_name}")
    elif p.relative == "heading":
        psi = heading(q[0])
        v = vertical_angle(q[0])
        if v < HEADING_NOTE:
            lock = _lock_note(q[0], v, psi)
        rz = np.array([math.cos(-psi / 2), 0.0, 0.0, math.sin(-psi / 2)])
        q = so3.quat_multiply(rz, q)
        said.append(f"first heading ({math.degrees(psi):.2f} deg) removed, tilt as recorded")
    if said:
        notes.append("; ".join(said))
        prov["frames"] = "; ".join(said)
    if lock:
        notes.append(lock)
    return q


def _lock_note(q0: Sequence[float], v: float, psi: float) -> str:
    """The note for a first pose ``q0`` within :data:`HEADING_NOTE` (``v`` rad) of straight down/up,
    where its heading (``psi`` rad, removed) is ill-defined: what its view and its image top say."""
    d = math.degrees
    view, top = frames.axis_headings(q0)
    which = "down" if q0[0] * q0[2] - q0[1] * q0[3] > 0 else "up"
    seen = (f"its view has none, its image top's is {d(top):.2f} deg" if v < frames.HEADING_VERTICAL
            else f"its view's is {d(view):.2f} deg, its image top's {d(top):.2f} deg")
    return (f"heading ill-defined: the first pose looks {d(v):.2g} deg from straight {which}, where yaw and roll "
            f"are nearly one angle ({seen}); removed {d(psi):.2f} deg")


def _end_speed(t: Array, q: Array, at_end: bool, window: float = 0.1) -> float:
    """Angular speed (rad/s) at one end: the rotation over ``window`` s (or the first step), robust to
    jitter."""
    if len(t) < 2:
        return 0.0
    if at_end:
        t, q = t[-1] - t[::-1], q[::-1]
    k = min(max(int(np.searchsorted(t, t[0] + window)), 1), len(t) - 1)
    r = relative_rotvec(q[0], q[k])
    return float(np.linalg.norm(r) / (t[k] - t[0]))


def end_speed(t: Array, q: Array, at_end: bool) -> float:
    """Angular speed (rad/s) at the start (``at_end`` False) or end of samples ``t`` (s), ``q``."""
    return _end_speed(t, q, at_end)


def ease_times(t: Array, ramp_in: float, ramp_out: float) -> Array:
    """New times for samples at ``t`` (from 0) under a time law that starts (ends) at rest: over the
    first ``ramp_in`` (last ``ramp_out``) s of the new clock the source speed rises (falls) as
    σ(u) = 3u² − 2u³; elsewhere it is 1. Each ramp covers ``ramp/2`` s of source time."""
    t = np.asarray(t, dtype=float)
    out = t + 0.5 * ramp_in
    if ramp_in > 0:
        a = t < 0.5 * ramp_in
        out[a] = ramp_in * _ramp_inverse(t[a] / ramp_in)
    if ramp_out > 0:
        end = float(t[-1])
        b = t > end - 0.5 * ramp_out
        new_end = end + 0.5 * ramp_in + 0.5 * ramp_out
        out[b] = new_end - ramp_out * _ramp_inverse((end - t[b]) / ramp_out)
    return out


def _ramp_inverse(s: Array) -> Array:
    """u ∈ [0, 1] with ∫₀ᵘ (3v² − 2v³) dv = u³ − u⁴/2 = s (s ∈ [0, 1/2]); Newton from u = (2s)^(1/3)·…"""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 0.5)
    u = np.cbrt(s)
    for _ in range(30):
        f = u ** 3 - 0.5 * u ** 4 - s
        d = 3 * u ** 2 - 2 * u ** 3
        step = np.where(d > 1e-300, f / np.where(d > 1e-300, d, 1.0), 0.0)
        u = np.clip(u - step, 0.0, 1.0)
    return u


def _ease(t: Array, q: Array, p: Preparation, notes: list[str], prov: dict[str, str], clock: list[Array],
          eased: list[float]) -> Array:
    """The new times of samples ``t`` (from 0) under the ease ``p`` asks for (see the module); ``clock``
    gets (new, old) and ``eased`` the ramps (s, start and end; 0: that end not eased) when it eases."""
    if p.ease == 0 or (p.ease is None and p.smooth is None) or len(t) < 3:
        return t
    ramps = []
    for at_end in (False, True):
        w = _end_speed(t, q, at_end)
        if w <= MOVING:
            ramps.append(0.0)
        elif p.ease is not None:
            ramps.append(p.ease)
        else:
            ramps.append(min(max(1.5 * w / EASE_ACCEL, EASE_RANGE[0]), EASE_RANGE[1]))
    half = 0.5 * float(t[-1])
    ramps = [min(r, half) for r in ramps]    # each ramp within its half of the recording
    if not any(ramps):
        return t
    new = ease_times(t, ramps[0], ramps[1])
    clock.extend([new, t])
    eased[:] = ramps
    ends = " and ".join(w for w, r in zip(("starts", "ends"), ramps) if r)
    how = [what for what, r in zip((f"its clock starts from rest over the first {ramps[0]:.2f} s",
                                    f"slows to rest over the last {ramps[1]:.2f} s"), ramps) if r]
    if len(how) == 1:
        how[0] = how[0].replace("slows", "its clock slows")
    text = f"eased: the recording {ends} moving; " + " and ".join(how) + f" (+{new[-1] - t[-1]:.2f} s)"
    notes.append(text)
    prov["ease"] = text
    return new


def prepared(traj: Trajectory, p: Preparation) -> Trajectory:
    """``traj`` (times from 0) with ``p`` applied (see the module); ``notes``/``provenance`` extended."""
    if not p.active:
        return traj
    notes = list(traj.notes)
    prov = dict(getattr(traj, "provenance", {}))
    if p.end_at is not None:
        t, q, lines = _end(traj, p.end_at, notes)
        prov["end_at_s"] = f"{p.end_at:g}"
    else:
        t, q, lines = traj.times, traj.quats, list(traj.lines) if traj.lines else None
    q = _frames(q, p, notes, prov)
    t0 = float(t[0])
    clock: list[Array] = []
    eased = [0.0, 0.0]
    t = _ease(t - t0, q, p, notes, prov, clock, eased)
    if p.smooth is not None and len(t) > 2:
        from ..interpolate.smooth import fit

        f = fit(t, q, p.smooth)
        text = (f"smoothed within {math.degrees(p.smooth):g} deg: {len(t)} samples → {len(f.times)} knots, "
                f"deviation max {math.degrees(f.max_deviation):.3f} deg, RMS {math.degrees(f.rms_deviation):.3f} deg")
        notes.append(text)
        prov["smoothing"] = text
        if lines is not None:
            lines = [lines[i] for i in f.index]
        t, q = f.times, f.quats
    out = Trajectory(t0 + t, q, traj.source, lines=lines, fmt=traj.fmt)
    out.notes = tuple(notes)
    out.warnings = traj.warnings
    out.provenance = prov
    out.clock = (clock[0], clock[1]) if clock else getattr(traj, "clock", None)
    prior = getattr(traj, "eased", (0.0, 0.0))
    if p.end_at is not None and traj.start + p.end_at < traj.end:
        prior = (prior[0], 0.0)                 # cut: the eased end is gone
    out.eased = (eased[0], eased[1]) if clock else prior
    return out


def stopped(traj: Trajectory, end_at: float, ramp: float | None = None) -> Trajectory:
    """``traj`` up to ``end_at`` (s from its first sample), ending at rest: where it is still moving
    there, the clock slows to rest over the last ``ramp`` s (default: from the speed there, as the
    automatic ease), the path kept — a stop, not the abrupt halt of a bare cut. ``clock`` maps the
    new time to the file's (through any earlier ease); notes and provenance kept."""
    part = prepared(traj, Preparation(end_at=end_at))
    t = part.times - part.start
    w = _end_speed(t, part.quats, True)
    if w <= MOVING or len(t) < 3:
        part.notes = traj.notes
        return part
    r = ramp if ramp is not None else min(max(1.5 * w / EASE_ACCEL, EASE_RANGE[0]), EASE_RANGE[1])
    r = min(r, float(t[-1]))
    new = ease_times(t, 0.0, r)
    old = getattr(traj, "clock", None)
    src = np.interp(t, old[0], old[1]) if old is not None else t
    out = Trajectory(part.start + new, part.quats, traj.source, lines=part.lines, fmt=traj.fmt)
    out.notes = traj.notes
    out.warnings = traj.warnings
    out.provenance = dict(part.provenance)
    out.provenance["stop"] = f"brakes to rest over the last {r:.2f} s (moving {math.degrees(w):.1f} deg/s at {end_at:.3f} s)"
    out.clock = (new, src)
    out.stop_ramp = r
    out.eased = (getattr(traj, "eased", (0.0, 0.0))[0], r)
    return out

"""The :class:`Trajectory` type: timed keyframes, validated once, and what is computed from them.

Times in seconds, strictly increasing; quaternions ``(w, x, y, z)`` (scalar first, Hamilton),
normalised when their norm is within :data:`NORM_TOL` of 1 and refused otherwise; signs kept
as given (with ``winding="follow"`` they decide which way a turn of more than 180° goes). A
trajectory interpolates its keyframes with a C2 spline on SO(3) (:mod:`gimbalctl.interpolate`),
samples it at a control rate and reports its peak angular speed and acceleration.
"""
from __future__ import annotations

import math
import os
from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, TrajectoryError
from ..interpolate import Spline, quat_exp
from .euler import euler_angles, euler_to_quat_continuous

__all__ = ["Trajectory", "Peaks", "NORM_TOL", "file_start", "file_start_text"]

Array = NDArray[np.float64]
#: quaternion norms within this of 1 are normalised; others are refused
NORM_TOL = 1e-3


class Peaks(NamedTuple):
    """Peaks of an interpolated trajectory: rad/s, rad/s², and the times (s) they occur."""
    speed: float
    acceleration: float
    speed_time: float
    acceleration_time: float


class Trajectory:
    """Timed keyframes: ``times`` (N,) strictly increasing seconds, ``quats`` (N, 4) unit (w, x, y, z).

    ``source`` names where it came from (a path, for messages); ``lines`` the
    1-based file line of each keyframe when read from a file. Quaternions
    with norms within 1e-3 of 1 are normalised; others, non-finite values,
    non-increasing times or zero keyframes raise
    :class:`~gimbalctl.errors.TrajectoryError`.
    """

    def __init__(self, times: ArrayLike, quats: ArrayLike, source: str | os.PathLike | None = None,
                 *, lines: Sequence[int] | None = None, fmt: str | None = None):
        src = None if source is None else os.fspath(source)
        try:
            t = np.array(times, dtype=np.float64).reshape(-1)
            q = np.array(quats, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise TrajectoryError(f"times and quaternions must be numbers: {e}", file=src) from None
        ln = list(lines) if lines is not None else None

        def fail(msg: str, i: int | None = None) -> TrajectoryError:
            line = ln[i] if (ln is not None and i is not None and i < len(ln)) else None
            where = "" if line is not None or i is None else f"keyframe {i}: "
            return TrajectoryError(where + msg, file=src, line=line)

        if len(t) == 0:
            raise fail("no keyframes: a trajectory needs at least one")
        if q.shape != (len(t), 4):
            raise fail(f"expected {len(t)} quaternions of shape ({len(t)}, 4), got shape {q.shape}")
        if ln is not None and len(ln) != len(t):
            raise fail(f"lines: expected {len(t)} line numbers, got {len(ln)}")
        for i in range(len(t)):
            if not math.isfinite(t[i]):
                raise fail(f"time {t[i]!r} is not finite", i)
            if not np.isfinite(q[i]).all():
                raise fail(f"quaternion {q[i].tolist()} is not finite", i)
        n = np.sqrt(np.einsum("ij,ij->i", q, q))
        for i in np.nonzero(np.abs(n - 1.0) > NORM_TOL)[0]:
            raise fail(f"quaternion norm {n[i]:.6g} is not within {NORM_TOL:g} of 1 "
                       f"(a unit quaternion (w, x, y, z) is expected)", int(i))
        for i in np.nonzero(np.diff(t) <= 0)[0]:
            raise fail(f"time {t[i + 1]!r} s does not increase strictly (previous keyframe at "
                       f"{t[i]!r} s)", int(i) + 1)
        q = q / n[:, None]
        t.setflags(write=False)
        q.setflags(write=False)
        self._t = t
        self._q = q
        self.source: str | None = src
        self.lines: tuple[int, ...] | None = tuple(ln) if ln is not None else None
        self.fmt: str | None = fmt
        self._splines: dict[tuple[str, str], Spline] = {}
        #: what reading did (:mod:`.clean`, :mod:`.recorded`: one line each), warnings about it, and
        #: what a recording's header says of it (key → text)
        self.notes: tuple[str, ...] = ()
        self.warnings: tuple[str, ...] = ()
        self.provenance: dict[str, str] = {}
        #: (times from the start, the file's times from its first sample) when the clock was changed
        #: (an ease, :mod:`.recorded`); None: trajectory time is the file's
        self.clock: tuple[Array, Array] | None = None

    # constructors ------------------------------------------------------------------------

    @classmethod
    def from_euler(cls, times: ArrayLike, angles: ArrayLike, seq: str, *, degrees: bool = False,
                   source: str | None = None) -> "Trajectory":
        """Keyframes from Euler angles (N, 3) in ``seq``; sign-continuous quaternions."""
        a = np.asarray(angles, dtype=np.float64)
        if degrees:
            a = np.deg2rad(a)
        return cls(times, euler_to_quat_continuous(a, seq), source)

    @classmethod
    def from_rotvec(cls, times: ArrayLike, rotvecs: ArrayLike, *, source: str | None = None) -> "Trajectory":
        """Keyframes from rotation vectors (N, 3) in radians (any length; winding kept)."""
        return cls(times, quat_exp(np.asarray(rotvecs, dtype=np.float64)), source)

    # properties --------------------------------------------------------------------------

    @property
    def times(self) -> Array:
        """Keyframe times (N,), seconds, read-only."""
        return self._t

    @property
    def quats(self) -> Array:
        """Keyframe quaternions (N, 4), (w, x, y, z), unit, signs as read; read-only."""
        return self._q

    @property
    def duration(self) -> float:
        """Last minus first keyframe time, seconds."""
        return float(self._t[-1] - self._t[0])

    @property
    def start(self) -> float:
        return float(self._t[0])

    @property
    def end(self) -> float:
        return float(self._t[-1])

    def __len__(self) -> int:
        return len(self._t)

    def __repr__(self) -> str:
        src = f", source={self.source!r}" if self.source else ""
        return f"Trajectory({len(self)} keyframes, {self.duration:g} s{src})"

    def line_of(self, index: int) -> int | None:
        """File line (1-based) of keyframe ``index``, when known."""
        return self.lines[index] if self.lines is not None else None

    # interpolation -----------------------------------------------------------------------

    def spline(self, boundary: str = "rest", winding: str = "short") -> Spline:
        """A new :class:`~gimbalctl.interpolate.Spline` through the keyframes (times as in the file)."""
        return Spline(self._t, self._q, boundary=boundary, winding=winding)  # type: ignore[arg-type]

    def _cached(self, boundary: str, winding: str) -> Spline:
        key = (boundary, winding)
        s = self._splines.get(key)
        if s is None:
            s = self._splines[key] = self.spline(boundary, winding)
        return s

    def sample(self, rate_hz: float, boundary: str = "rest",
               winding: str = "short") -> tuple[Array, Array]:
        """Sample the spline at ``rate_hz``: times ``t0 + n/rate_hz``, n = 0 … ceil(duration·rate).

        Returns ``(t, quats)``: a uniform grid starting at the first keyframe;
        the last sample is at or just after the last keyframe and equals it.
        """
        rate = float(rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"rate_hz: expected a positive finite number, got {rate_hz!r}")
        n = int(math.ceil(self.duration * rate - 1e-9))
        t = self._t[0] + np.arange(n + 1) / rate
        return t, self._cached(boundary, winding).orientation(t)

    def peaks(self, boundary: str = "rest", winding: str = "short",
              samples: int | None = None) -> "Peaks":
        """Peak angular speed (rad/s) and acceleration (rad/s²) of the interpolated trajectory.

        Dense sampling of the spline: at least 64 samples per segment and 4000
        overall (at most about 10⁶), knots included. Returns a :class:`Peaks`.
        """
        if len(self) < 2:
            return Peaks(0.0, 0.0, self.start, self.start)
        s = self._cached(boundary, winding)
        if samples is None:
            samples = min(10 ** 6, max(4000, 64 * (len(self) - 1)))
        per = max(2, samples // (len(self) - 1))
        tau = np.linspace(0.0, 1.0, per)
        t = (self._t[:-1, None] + np.diff(self._t)[:, None] * tau[None, :]).reshape(-1)
        w = s.angular_velocity(t)
        a = s.angular_acceleration(t)
        ws = np.sqrt(np.einsum("ij,ij->i", w, w))
        acc = np.sqrt(np.einsum("ij,ij->i", a, a))
        iw, ia = int(np.argmax(ws)), int(np.argmax(acc))
        return Peaks(float(ws[iw]), float(acc[ia]), float(t[iw]), float(t[ia]))

    def euler(self, seq: str, *, degrees: bool = False, continuous: bool = True,
              winding: str = "short") -> Array:
        """Keyframe Euler angles (N, 3) in ``seq``, rad or degrees (see :func:`euler_angles`)."""
        a = euler_angles(self._q, seq, continuous=continuous, winding=winding)
        return np.rad2deg(a) if degrees else a


def file_start(traj: "Trajectory") -> float:
    """The file's first time (s; absolute, e.g. epoch): ``traj.start``, or where exact integer stamps
    were made to count from the first one (:func:`gimbalctl.trajectory.clean.keyframes`), that stamp."""
    prov = getattr(traj, "provenance", {}) or {}
    if "file_start_stamp" in prov:
        return float(prov["file_start_s"])
    return float(traj.start)


def file_start_text(traj: "Trajectory") -> str:
    """:func:`file_start` in full precision (the exact decimal of an integer stamp): for messages."""
    prov = getattr(traj, "provenance", {}) or {}
    if "file_start_stamp" in prov:
        return str(prov["file_start_s"])
    r = repr(float(traj.start))
    return r[:-2] if r.endswith(".0") else r

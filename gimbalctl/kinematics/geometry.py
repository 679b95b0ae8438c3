"""The gimbal: joint axes, directions, zero offsets, limits; forward kinematics and Jacobian.

Joints are ordered base → payload; joint ``i`` turns about coordinate axis ``a_i`` (x, y or z
of the previous link's frame). The joint angle ``q_i`` (radians) is the servo's own angle
from its centre tick; its geometric angle is ``θ_i = s_i·(q_i − z_i)`` with direction
``s_i = ±1`` and zero offset ``z_i``. Forward kinematics::

    R = Rot(a0, θ0) · Rot(a1, θ1) · Rot(a2, θ2)

i.e. θ are the intrinsic Euler angles of the sequence ``gimbal.sequence`` (e.g. ``"ZYX"``).
``R`` maps payload-frame vectors to base-frame vectors. An *extrinsic* sequence (lower case,
``"xyz"``) is the same product read backwards, so ``Gimbal.from_sequence("xyz")`` is the
gimbal whose joints, base → payload, turn about z, y, x (``"ZYX"``); its Euler angles
``(a, b, c)`` are the joint angles ``(c, b, a)``.

The inverse (joint angles of an orientation) is :mod:`.decompose`; :class:`Gimbal` exposes it
as :meth:`Gimbal.solve_quat`, :meth:`~Gimbal.solve`, :meth:`~Gimbal.solve_path_quat` and
:meth:`~Gimbal.solve_path`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import so3
from ..config import GimbalConfig, load_config, resolve_config
from ..errors import ConfigError, InputError, UnreachableError
from ..so3 import _kernels as _K
from .decompose import Decomposition, deg

__all__ = ["Gimbal", "load_gimbal"]

Array = NDArray[np.float64]
INF = math.inf


class Gimbal:
    """A three-joint gimbal: geometry, limits, forward kinematics and the decomposition.

    Angles in radians. ``lower``/``upper`` bound the servo angle ``q`` of each joint;
    ``max_velocity`` (rad/s) and ``max_acceleration`` (rad/s²) are used by
    :func:`~gimbalctl.kinematics.check_path` and :func:`~gimbalctl.kinematics.retime`.
    Build one with :meth:`from_config` or :meth:`from_sequence`.
    """

    def __init__(self, axes: Sequence[int], directions: Sequence[int] = (1, 1, 1),
                 zeros: Sequence[float] = (0.0, 0.0, 0.0),
                 lower: Sequence[float] = (-INF, -INF, -INF),
                 upper: Sequence[float] = (INF, INF, INF),
                 names: Sequence[str] = ("joint0", "joint1", "joint2"),
                 max_velocity: Sequence[float] = (INF, INF, INF),
                 max_acceleration: Sequence[float] = (INF, INF, INF),
                 config: GimbalConfig | None = None):
        axes = tuple(int(a) for a in axes)
        if len(axes) != 3 or any(a not in (0, 1, 2) for a in axes) or axes[0] == axes[1] \
                or axes[1] == axes[2]:
            raise InputError(f"axes: expected three of 0 (x), 1 (y), 2 (z) with no axis twice in a "
                             f"row, got {axes!r}")
        for what, v in (("directions", directions), ("zeros", zeros), ("lower", lower),
                        ("upper", upper), ("names", names), ("max_velocity", max_velocity),
                        ("max_acceleration", max_acceleration)):
            if len(v) != 3:
                raise InputError(f"{what}: expected 3 values (one per joint, base → payload), got {len(v)}")
        if any(d not in (1, -1) for d in directions):
            raise InputError(f"directions: expected +1 or -1 per joint, got {tuple(directions)!r}")
        for n in range(3):
            if not (lower[n] < upper[n]) or math.isnan(lower[n]) or math.isnan(upper[n]):
                raise InputError(f"limits of joint {n} ({names[n]}): min ({lower[n]}) must be below "
                                 f"max ({upper[n]})")
            if not (max_velocity[n] > 0 and max_acceleration[n] > 0):
                raise InputError(f"joint {n} ({names[n]}): max velocity and acceleration must be > 0")
        self.axes: tuple[int, int, int] = axes  # type: ignore[assignment]
        self.sequence: str = "".join("XYZ"[a] for a in axes)
        self.directions: tuple[int, int, int] = tuple(int(d) for d in directions)  # type: ignore
        self.zeros: tuple[float, float, float] = tuple(float(z) for z in zeros)  # type: ignore
        self.lower: tuple[float, float, float] = tuple(float(x) for x in lower)  # type: ignore
        self.upper: tuple[float, float, float] = tuple(float(x) for x in upper)  # type: ignore
        self.names: tuple[str, str, str] = tuple(str(x) for x in names)  # type: ignore
        self.max_velocity: Array = np.array(max_velocity, dtype=float)
        self.max_acceleration: Array = np.array(max_acceleration, dtype=float)
        self.config = config
        self.symmetric: bool = axes[0] == axes[2]
        self._plan = _K.seq_plan(self.sequence)
        self._rest = tuple(min(max(0.0, self.lower[n]), self.upper[n]) for n in range(3))
        self._solver = Decomposition(self.axes, self.directions, self.zeros, self.lower, self.upper,
                                     self.names, self._rest)  # type: ignore[arg-type]
        # the control loop calls solve_quat every cycle: skip the method layer
        self.solve_quat = self._solver.solve_quat  # type: ignore[method-assign]

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(cls, config: str | Path | GimbalConfig) -> "Gimbal":
        """A gimbal from a :class:`GimbalConfig` or the path of a TOML config.

        Every named orientation given as a rotation must have a solution inside the limits:
        ``ConfigError`` (naming the file and ``orientations.<name>``) otherwise.
        """
        cfg = config if isinstance(config, GimbalConfig) else load_config(config)
        js = cfg.joints
        g = cls(tuple(j.axis_index for j in js), tuple(j.direction for j in js),
                tuple(j.zero for j in js), tuple(j.min for j in js), tuple(j.max for j in js),
                tuple(j.name for j in js), tuple(j.max_velocity for j in js),
                tuple(j.max_acceleration for j in js), config=cfg)
        for oname, o in cfg.orientations.items():
            if o.quat is None:
                continue
            try:
                g.solve_quat(o.quat)
            except UnreachableError as e:
                raise ConfigError(f"orientation is out of reach of the joint limits: {e}",
                                  file=cfg.source, key=f"orientations.{oname}") from None
        return g

    @classmethod
    def from_sequence(cls, seq: str, limits_deg: Sequence[tuple[float, float]] | None = None,
                      directions: Sequence[int] | None = None,
                      offsets_deg: Sequence[float] | None = None,
                      names: Sequence[str] | None = None,
                      max_velocity_deg_s: Sequence[float] | None = None,
                      max_acceleration_deg_s2: Sequence[float] | None = None) -> "Gimbal":
        """A gimbal whose joints turn about the axes of Euler sequence ``seq``.

        ``seq`` intrinsic (``"ZYX"``) names the joint axes base → payload; an
        extrinsic one (``"xyz"``) is taken as the reversed intrinsic sequence
        (``"ZYX"``). ``limits_deg`` are ``(min, max)`` per joint in degrees of the
        servo angle (None: unlimited); ``offsets_deg`` are zero offsets; all per
        joint base → payload.
        """
        so3.check_seq(seq)
        s = seq if seq.isupper() else seq[::-1].upper()
        axes = tuple("XYZ".index(c) for c in s)
        d = math.pi / 180.0
        if limits_deg is None:
            lo, hi = (-INF,) * 3, (INF,) * 3
        else:
            if len(limits_deg) != 3 or any(len(x) != 2 for x in limits_deg):
                raise InputError("limits_deg: expected three (min, max) pairs in degrees")
            lo = tuple(float(x[0]) * d for x in limits_deg)
            hi = tuple(float(x[1]) * d for x in limits_deg)
        zeros = (0.0,) * 3 if offsets_deg is None else tuple(float(x) * d for x in offsets_deg)
        names = tuple(names) if names is not None else tuple(f"{c.lower()}{n}" for n, c in enumerate(s))
        vel = (INF,) * 3 if max_velocity_deg_s is None else tuple(float(x) * d for x in max_velocity_deg_s)
        acc = (INF,) * 3 if max_acceleration_deg_s2 is None else \
            tuple(float(x) * d for x in max_acceleration_deg_s2)
        return cls(axes, directions if directions is not None else (1, 1, 1), zeros, lo, hi, names,
                   vel, acc)

    def __repr__(self) -> str:
        lim = ", ".join(f"{n}[{deg(a)}, {deg(b)}]" for n, a, b in zip(self.names, self.lower, self.upper))
        return f"Gimbal({self.sequence}: {lim})"

    @property
    def rest(self) -> tuple[float, float, float]:
        """Joint state assumed when no previous one is given: q = 0 (servo centre) clipped to limits."""
        return self._rest  # type: ignore[return-value]

    @property
    def limits(self) -> Array:
        """(3, 2) array of (min, max) servo angles, rad."""
        return np.array([self.lower, self.upper])

    # ------------------------------------------------------------------ forward kinematics

    def _theta(self, q: ArrayLike) -> Array:
        a = np.asarray(q, dtype=np.float64)
        if a.shape[-1:] != (3,):
            raise InputError(f"q: expected joint angles of shape (..., 3), got {a.shape}")
        if not np.isfinite(a).all():
            raise InputError("q: joint angles contain NaN or infinite values")
        return (a - np.array(self.zeros)) * np.array(self.directions, dtype=float)

    def fk(self, q: ArrayLike) -> Array:
        """Rotation matrices ``(..., 3, 3)`` of joint angles ``(..., 3)`` (rad)."""
        th = self._theta(q)
        m = [so3.axis_rotation(self.axes[n], th[..., n]) for n in range(3)]
        return m[0] @ m[1] @ m[2]

    def fk_quat(self, q: ArrayLike) -> Array:
        """Unit quaternions ``(..., 4)`` (w, x, y, z; w ≥ 0) of joint angles ``(..., 3)`` (rad):
        the quaternions of the intrinsic Euler angles θ."""
        return _K.euler_to_quat_block(self._theta(q), self._plan)

    def fk_quat_scalar(self, q: Sequence[float]) -> tuple[float, float, float, float]:
        """One quaternion (w, x, y, z; w ≥ 0) of one joint state (rad), plain ``math``."""
        s, z = self.directions, self.zeros
        return _K.euler_to_quat(s[0] * (q[0] - z[0]), s[1] * (q[1] - z[1]), s[2] * (q[2] - z[2]),
                                self._plan)

    def singularity_distance(self, q: ArrayLike) -> Array:
        """δ (rad, in [0, π/2]): angle between the first and the (moved) third joint axis
        lines of joint states ``(..., 3)``; 0 at gimbal lock."""
        th1 = self._theta(q)[..., 1]
        x = np.abs(np.cos(th1)) if not self.symmetric else np.abs(np.sin(th1))
        return np.arcsin(np.minimum(x, 1.0))

    def jacobian(self, q: ArrayLike) -> Array:
        """Spatial Jacobian (3, 3) at one joint state: column i is the base-frame axis of
        joint i times its direction, so ω = J · q̇ (rad/s)."""
        th = self._theta(q).reshape(3)
        cols = []
        R = np.eye(3)
        for n in range(3):
            e = np.zeros(3)
            e[self.axes[n]] = 1.0
            cols.append(R @ e * self.directions[n])
            R = R @ so3.axis_rotation(self.axes[n], th[n])
        return np.stack(cols, axis=1)

    def joint_rates(self, q: ArrayLike, omega: ArrayLike) -> Array:
        """Joint velocities (3,) rad/s producing base-frame angular velocity ``omega`` at
        state ``q`` (least squares at exact lock)."""
        return np.linalg.lstsq(self.jacobian(q), np.asarray(omega, dtype=float), rcond=1e-15)[0]

    # ------------------------------------------------------------------ decomposition (see .decompose)

    def solve_quat(self, q: Sequence[float], previous: Sequence[float] | None = None
                   ) -> tuple[float, float, float]:
        """Joint angles (rad) for orientation ``q`` = (w, x, y, z), nearest ``previous`` (rad).

        The control-loop fast path (plain ``math``). ``q`` need not be exactly unit
        (it is normalised implicitly); ``previous`` None means :attr:`rest`.
        Raises ``UnreachableError`` when no solution lies inside the limits.
        """
        return self._solver.solve_quat(q, previous)

    def solve(self, R: ArrayLike, previous: Sequence[float] | None = None, validate: bool = True
              ) -> Array:
        """Joint angles (3,) rad for rotation matrix ``R`` (3, 3), nearest ``previous``.

        ``R`` is validated (orthonormal within 1e-6, det +1) unless ``validate`` is
        False; ``previous`` None means :attr:`rest`. Raises ``UnreachableError``
        (naming the blocking joint) when no solution lies inside the limits.
        """
        return self._solver.solve(R, previous, validate)

    def solve_path_quat(self, qs: ArrayLike, q0: Sequence[float] | None = None) -> Array:
        """Joint angles (N, 3) rad for a sampled path of quaternions (N, 4) (w, x, y, z).

        The result of calling :meth:`solve_quat` on every sample in turn, starting
        from ``q0`` (None: :attr:`rest`), computed with vectorised numpy. An
        ``UnreachableError`` carries the sample ``index``. (A path to be played starts
        from :meth:`start_state`.)
        """
        return self._solver.solve_path_quat(qs, q0)

    def solve_path(self, Rs: ArrayLike, q0: Sequence[float] | None = None, validate: bool = True
                   ) -> Array:
        """Joint angles (N, 3) rad for a sampled path of rotation matrices (N, 3, 3).

        Same as :meth:`solve_path_quat` on the matrices' quaternions. ``validate``
        refuses non-rotations.
        """
        return self._solver.solve_path(Rs, q0, validate)

    def start_state(self, samples: Iterable[tuple[float, Sequence[float]]],
                    q0: Sequence[float] | None = None) -> Sequence[float] | None:
        """The joint state (rad) a path's decomposition starts from: ``q0`` (None: :attr:`rest`),
        unless the path's first sample is on gimbal lock, where the orientation leaves the split of
        the outer joints free: then the split of the path's departure from the lock (the continuous
        solution's), or ``q0``'s when it has that split. ``samples``: (time s, quaternion) pairs in
        order, read lazily (see :mod:`.decompose`). What plays or judges a path decomposes it from
        this state: :func:`gimbalctl.sources.solve_samples`, :func:`~.feasibility.retime` and the
        playback (:class:`gimbalctl.playback.Goals`)."""
        return self._solver.start_state(samples, q0)


def load_gimbal(spec: str | Path | GimbalConfig | None = None) -> tuple[GimbalConfig, Gimbal]:
    """A config (a path, a shipped config's name, None for the default, or a loaded config) and
    its :class:`Gimbal`, with the named orientations checked reachable (``ConfigError``
    naming ``orientations.<name>`` otherwise). What every command calls."""
    cfg = spec if isinstance(spec, GimbalConfig) else load_config(resolve_config(spec))
    return cfg, Gimbal.from_config(cfg)

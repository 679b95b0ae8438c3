"""The decomposition: joint angles of an orientation, nearest the previous state, inside the
limits, continuous through gimbal lock.

Which solution is chosen
------------------------
Every non-singular orientation has two solution branches (Tait-Bryan:
``(θ0+π, π−θ1, θ2+π)``, proper Euler: ``(θ0+π, −θ1, θ2+π)``), each repeated
every 2π in every joint. Of those inside the joint limits the solver
returns the one nearest the previous joint state in the Euclidean metric of
joint space, ``‖q − q_prev‖₂`` (radians). Per joint this is the short way
round unless a limit blocks it, then the long way.

At gimbal lock (middle joint at ±90° for Tait-Bryan, 0°/180° for proper Euler)
only ``S = θ0 + σθ2`` is determined (σ = ±1 depends on the sequence and the
side of the lock); ``F = θ0 − σθ2`` is free. The Euclidean-nearest solution
keeps F at its previous value, so the outer joints move no more than the
orientation does (a limit in the way moves F the least needed). Within
:data:`NEAR_LOCK` rad of the lock the solver does the same with a tolerance: F
is the value nearest the previous one among those that reproduce R to
:data:`FREE_TOL` rad (the window ``FREE_TOL / sin(δ/2)``), which also removes
the round-off of the stateless split (it grows as 1/δ).

One kernel
----------
``Decomposition._make_kernel`` writes the one nearest-solution kernel (branch choice,
limit-aware 2π representative, the free angle at the lock, via ``_solve_near``); the
stateless split it starts from is Bernardes–Viollet (``so3._kernels.quat_to_euler``). It is
bound twice from that one source: ``solve_quat`` in servo angles (the control loop's
plain-``math`` path, also behind ``solve``) and ``solve_theta`` in geometric angles θ.
``solve_path_quat`` / ``solve_path`` give the results of calling it sample after sample
(from ``q0``, default the rest state), vectorised: branch flips and 2π offsets between
consecutive samples do not depend on the state, so they are decided for all samples at
once (``so3._kernels.quat_to_euler_block``); samples near the lock or where a limit
interferes go through ``solve_theta`` one at a time.

Where a path starts
-------------------
A path's first sample has no previous sample to take F from. When it lies on the lock (within
:data:`LOCK_START`) the orientation leaves F free, and ``q0``'s F (the rest state's, say) is
arbitrary: the first sample leaving the lock would jump to the F the path needs.
:meth:`Decomposition.start_state` takes F from where the path goes next instead: the first samples
that leave the lock, solved by continuity, extrapolated back to the last sample on the lock — the
split the continuous solution has there. ``q0`` is kept when it already has that split (to the
extrapolation's accuracy), when the path never leaves the lock, and whenever the first sample is off
the lock. ``solve_path_quat`` decomposes from the ``q0`` it is given (sample by sample); what plays
or judges a path starts it from ``start_state`` — the check's path solve
(:func:`gimbalctl.sources.solve_samples`), :func:`~.feasibility.retime` and the control loop's
playback (:class:`gimbalctl.playback.Goals`): one rule for the check and the run.

No clipping: an orientation without a solution inside the limits raises
:class:`~gimbalctl.errors.UnreachableError` naming the joint whose limit blocks it.
"""
from __future__ import annotations

import math
from typing import Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import GimbalError, InputError, UnreachableError
from ..so3 import ROTATION_TOL
from ..so3 import _kernels as _K

__all__ = ["Decomposition", "NEAR_LOCK", "FREE_TOL", "WIDE_WINDOW", "LIMIT_SLACK", "LOCK_START",
           "START_LOOKAHEAD", "deg"]

Array = NDArray[np.float64]
Theta = tuple[float, float, float]
PI = math.pi
TWO_PI = 2.0 * math.pi
INV_TWO_PI = 1.0 / TWO_PI
HALF_PI = 0.5 * math.pi
INF = math.inf

#: rad: within this distance δ of gimbal lock the free combination of the outer joints is
#: taken from the previous state (within the FREE_TOL window).
NEAR_LOCK = 2e-3
#: rad: orientation error accepted when the free combination is held near the lock.
FREE_TOL = 1e-13
#: rad: windows narrower than this slide F from the per-joint nearest solution; wider ones
#: (within ~1e-12 rad of the lock) search all 2π combinations of S and F
WIDE_WINDOW = 0.1
#: rad: a solution this close beyond a limit (round-off of an angle exactly at the limit)
#: counts as inside and is returned exactly at the limit.
LIMIT_SLACK = 1e-12

#: rad: a path whose first sample is this close to gimbal lock starts on the lock (the orientation
#: fixes F there only to 2·FREE_TOL/δ ≥ 2e-7 rad); later samples this close still belong to it, the
#: first ones beyond it are the departure that decides F (:meth:`Decomposition.start_state`)
LOCK_START = 1e-6
#: samples :meth:`Decomposition.start_state` looks ahead at most for the departure from the lock
START_LOOKAHEAD = 100_000

_floor = math.floor
_ceil = math.ceil
_sin = math.sin


def deg(x: float) -> str:
    """An angle (rad) as degrees for messages: ``"12.34°"``."""
    return f"{math.degrees(x):.2f}°"


def _rep_out(y: float, lo: float, hi: float) -> float | None:
    """``y`` is the repetition nearest the previous angle but outside [lo, hi] (limits widened
    by LIMIT_SLACK): the nearest repetition inside — the long way — or None."""
    if y > hi:
        y -= TWO_PI * _ceil((y - hi) * INV_TWO_PI)
        if y > hi:
            y -= TWO_PI
        return y if y >= lo else None
    y += TWO_PI * _ceil((lo - y) * INV_TWO_PI)
    if y < lo:
        y += TWO_PI
    return y if y <= hi else None


def _rep(x: float, p: float, lo: float, hi: float) -> float | None:
    """The 2π repetition of angle ``x`` inside [lo, hi] (limits widened by LIMIT_SLACK) nearest
    ``p``; None if there is none. (The kernel inlines the first line.)"""
    y = x + TWO_PI * _floor((p - x) * INV_TWO_PI + 0.5)
    return y if lo <= y <= hi else _rep_out(y, lo, hi)


class Decomposition:
    """The nearest-solution decomposition of one gimbal (built by :class:`~.geometry.Gimbal`,
    whose methods delegate here). Angles in radians; θ = s·(q − z) per joint."""

    def __init__(self, axes: tuple[int, int, int], directions: tuple[int, int, int],
                 zeros: tuple[float, float, float], lower: tuple[float, float, float],
                 upper: tuple[float, float, float], names: tuple[str, str, str],
                 rest: tuple[float, float, float]):
        self.sequence = "".join("XYZ"[a] for a in axes)
        self.symmetric = axes[0] == axes[2]
        self.directions, self.zeros, self.lower, self.upper = directions, zeros, lower, upper
        self.names, self.rest = names, rest
        # geometric limits on θ = s (q − z), and the same widened by LIMIT_SLACK
        glo, ghi = [], []
        for n in range(3):
            s, z = directions[n], zeros[n]
            if s > 0:
                glo.append(lower[n] - z)
                ghi.append(upper[n] - z)
            else:
                glo.append(z - upper[n])
                ghi.append(z - lower[n])
        self._glo: Theta = tuple(glo)  # type: ignore[assignment]
        self._ghi: Theta = tuple(ghi)  # type: ignore[assignment]
        self._L: Theta = tuple(x - LIMIT_SLACK for x in glo)  # type: ignore[assignment]
        self._H: Theta = tuple(x + LIMIT_SLACK for x in ghi)  # type: ignore[assignment]
        self._plan = _K.seq_plan(self.sequence)
        a0, a1, a2 = axes
        # parity a0·(a1 × a2) of a Tait-Bryan sequence: the sign of the lock σ
        self._eps = (a0 - a1) * (a1 - a2) * (a2 - a0) // 2 if not self.symmetric else 0
        #: the kernel in servo angles: ``solve_quat(q, previous=None, index=None)`` → q (rad)
        self.solve_quat = self._make_kernel(joint_space=True)
        #: the same kernel in geometric angles θ (the path solver's sequential steps)
        self.solve_theta = self._make_kernel(joint_space=False)

    # ------------------------------------------------------------------ the kernel

    def _make_kernel(self, joint_space: bool) -> Callable[..., Theta]:
        """The nearest-solution kernel with every constant bound in a closure (no attribute
        look-ups: this is the control loop's hot path).

        One source, two bindings: ``joint_space`` takes and returns servo angles q
        (θ = s·(q − z), the result clamped to the limits against last-bit rounding), the
        other geometric angles θ unchanged (s = 1, z = 0, no clamp) for the path solver.
        """
        bv, symmetric, eps = self._plan.bv, self.symmetric, self._eps
        L0, L1, L2 = self._L
        H0, H1, H2 = self._H
        if joint_space:
            s0, s1, s2 = (float(x) for x in self.directions)
            z0, z1, z2 = self.zeros
            ql0, ql1, ql2 = self.lower
            qh0, qh1, qh2 = self.upper
            rest = self.rest
        else:
            s0 = s1 = s2 = 1.0
            z0 = z1 = z2 = 0.0
            ql0 = ql1 = ql2 = -INF
            qh0 = qh1 = qh2 = INF
            rest = self._prev_theta(None)
        near, unreachable, euler = self._solve_near, self._unreachable, _K.quat_to_euler
        atan2, floor, rep_out = math.atan2, math.floor, _rep_out
        tp, itp, pi, hp = TWO_PI, INV_TWO_PI, PI, HALF_PI
        near_lock = NEAR_LOCK

        def solve(q: Sequence[float], previous: Sequence[float] | None = None,
                  index: int | None = None) -> Theta:
            """Joint angles (rad) for orientation ``q`` = (w, x, y, z) (any scale), nearest
            ``previous`` (rad; None: the rest state), inside the limits; ``index`` goes into
            an UnreachableError."""
            try:
                qw, qx, qy, qz = q
                n = qw * qw + qx * qx + qy * qy + qz * qz
                if not 1e-12 < n < 1e12:
                    raise InputError(f"q: expected a non-zero finite quaternion (w, x, y, z), got {tuple(q)!r}")
                p0, p1, p2 = rest if previous is None else previous
                p0 = s0 * (p0 - z0)
                p1 = s1 * (p1 - z1)
                p2 = s2 * (p2 - z2)
                e0, e1, e2, hab, hcd = euler((qw, qx, qy, qz), bv)
                if symmetric:
                    e1b = -e1
                    delta = e1 if e1 < hp else pi - e1
                else:
                    e1b = pi - e1
                    delta = hp - (e1 if e1 >= 0.0 else -e1)
                if delta < near_lock:
                    # δ accurate to ~1e-16 relative, and the side of the lock
                    delta = 2.0 * atan2(hab, hcd) if hab < hcd else 2.0 * atan2(hcd, hab)
                    sigma = (1 if hcd < hab else -1) if symmetric else (eps if hcd > hab else -eps)
                    t0, t1, t2 = near(e0, e1, e2, delta, sigma, p0, p1, p2, index)
                else:
                    # branch A: (e0, e1, e2); each joint the repetition nearest its previous angle
                    best = None
                    m = e1 + tp * floor((p1 - e1) * itp + 0.5)
                    if not (L1 <= m <= H1):
                        m = rep_out(m, L1, H1)
                    if m is not None:
                        a0 = e0 + tp * floor((p0 - e0) * itp + 0.5)
                        if not (L0 <= a0 <= H0):
                            a0 = rep_out(a0, L0, H0)
                        if a0 is not None:
                            a2 = e2 + tp * floor((p2 - e2) * itp + 0.5)
                            if not (L2 <= a2 <= H2):
                                a2 = rep_out(a2, L2, H2)
                            if a2 is not None:
                                best = (a0, m, a2)
                                cost = (a0 - p0) ** 2 + (m - p1) ** 2 + (a2 - p2) ** 2
                    # branch B: (e0 + π, e1b, e2 + π), skipped when its middle joint alone costs more
                    m = e1b + tp * floor((p1 - e1b) * itp + 0.5)
                    if not (L1 <= m <= H1):
                        m = rep_out(m, L1, H1)
                    if m is not None and (best is None or (m - p1) ** 2 < cost):
                        b0 = e0 + pi
                        b0 += tp * floor((p0 - b0) * itp + 0.5)
                        if not (L0 <= b0 <= H0):
                            b0 = rep_out(b0, L0, H0)
                        if b0 is not None:
                            b2 = e2 + pi
                            b2 += tp * floor((p2 - b2) * itp + 0.5)
                            if not (L2 <= b2 <= H2):
                                b2 = rep_out(b2, L2, H2)
                            if b2 is not None:
                                if best is None or (b0 - p0) ** 2 + (m - p1) ** 2 + (b2 - p2) ** 2 < cost:
                                    best = (b0, m, b2)
                    if best is None:
                        raise unreachable(e0, e1, e2, (p0, p1, p2), index)
                    t0, t1, t2 = best
            except GimbalError:
                raise
            except (TypeError, ValueError, OverflowError):   # NaN/inf/short previous or q
                raise InputError(f"solve_quat: expected q = (w, x, y, z) and previous = 3 finite joint "
                                 f"angles (rad), got {q!r}, {previous!r}") from None
            # θ is inside its limits; the clamp only removes the last-bit rounding of z + sθ
            r0 = z0 + s0 * t0
            r1 = z1 + s1 * t1
            r2 = z2 + s2 * t2
            return (ql0 if r0 < ql0 else qh0 if r0 > qh0 else r0,
                    ql1 if r1 < ql1 else qh1 if r1 > qh1 else r1,
                    ql2 if r2 < ql2 else qh2 if r2 > qh2 else r2)

        return solve

    def _branches(self, e0: float, e1: float, e2: float) -> tuple[Theta, Theta]:
        b1 = -e1 if self.symmetric else PI - e1
        return ((e0, e1, e2), (e0 + PI, b1, e2 + PI))

    def _solve_near(self, e0: float, e1: float, e2: float, delta: float, sigma: int,
                    p0: float, p1: float, p2: float, index: int | None) -> Theta:
        """Near/at the lock: choose S = θ0 + σθ2 (2π repetitions) and F = θ0 − σθ2 within the
        window allowed by FREE_TOL, nearest the previous state, inside the limits."""
        kappa = _sin(0.5 * delta)
        wdw = FREE_TOL / kappa if kappa > 0.0 else INF
        lo, hi, L, H = self._glo, self._ghi, self._L, self._H
        if wdw < WIDE_WINDOW:
            # a narrow window: the per-joint nearest repetitions, then F slid towards F_prev
            # by at most the window (and not past a limit)
            best_cost = INF
            best = None
            for x0, x1, x2 in self._branches(e0, e1, e2):
                m1 = _rep(x1, p1, L[1], H[1])
                a0 = _rep(x0, p0, L[0], H[0])
                a2 = _rep(x2, p2, L[2], H[2])
                if m1 is None or a0 is None or a2 is None:
                    continue
                tlo = max(-wdw, 2.0 * (lo[0] - a0))
                thi = min(wdw, 2.0 * (hi[0] - a0))
                if sigma > 0:
                    tlo, thi = max(tlo, 2.0 * (a2 - hi[2])), min(thi, 2.0 * (a2 - lo[2]))
                else:
                    tlo, thi = max(tlo, 2.0 * (lo[2] - a2)), min(thi, 2.0 * (hi[2] - a2))
                t = (p0 - sigma * p2) - (a0 - sigma * a2)
                t = 0.0 if tlo > thi else min(max(t, tlo), thi)
                b0 = a0 + 0.5 * t
                b2 = a2 - 0.5 * sigma * t
                cost = (b0 - p0) ** 2 + (m1 - p1) ** 2 + (b2 - p2) ** 2
                if cost < best_cost:
                    best_cost = cost
                    best = (min(max(b0, lo[0]), hi[0]), m1, min(max(b2, lo[2]), hi[2]))
            if best is not None:
                return best
        l0, l2, h0, h2 = lo[0], lo[2], hi[0], hi[2]
        Sp = p0 + sigma * p2
        Fp = p0 - sigma * p2
        if sigma > 0:
            Smin, Smax = l0 + l2, h0 + h2
        else:
            Smin, Smax = l0 - h2, h0 - l2
        best = None
        best_cost = INF
        for x0, x1, x2 in self._branches(e0, e1, e2):
            m1 = _rep(x1, p1, L[1], H[1])
            if m1 is None:
                continue
            c1 = (m1 - p1) ** 2
            s = x0 + sigma * x2
            f = x0 - sigma * x2
            m0 = _floor((Sp - s) * INV_TWO_PI + 0.5)
            d = 0
            while True:
                dist = max(0.0, TWO_PI * (d - 0.5))
                if 0.5 * dist * dist + c1 >= best_cost:
                    break
                ms = (m0,) if d == 0 else (m0 + d, m0 - d)
                inside = False
                for m in ms:
                    S = s + TWO_PI * m
                    if S < Smin or S > Smax:
                        continue
                    inside = True
                    # F range from the box: θ0 = (S+F)/2 ∈ [l0,h0], θ2 = σ(S−F)/2 ∈ [l2,h2]
                    if sigma > 0:
                        Flo, Fhi = max(2 * l0 - S, S - 2 * h2), min(2 * h0 - S, S - 2 * l2)
                    else:
                        Flo, Fhi = max(2 * l0 - S, S + 2 * l2), min(2 * h0 - S, S + 2 * h2)
                    if Flo > Fhi:
                        continue
                    F = self._best_free(f, wdw, m, Flo, Fhi, Fp)
                    if F is None:
                        continue
                    cost = 0.5 * ((S - Sp) ** 2 + (F - Fp) ** 2) + c1
                    if cost < best_cost:
                        t0 = 0.5 * (S + F)
                        t2 = 0.5 * sigma * (S - F)
                        best_cost = cost
                        best = (min(max(t0, lo[0]), hi[0]), m1, min(max(t2, lo[2]), hi[2]))
                if not inside and (s + TWO_PI * (m0 - d) < Smin) and (s + TWO_PI * (m0 + d) > Smax):
                    break
                d += 1
                if d > 100_000:  # unbounded limits: the cost test ends the loop long before this
                    break
        if best is None:
            raise self._unreachable(e0, e1, e2, (p0, p1, p2), index)
        return best

    @staticmethod
    def _best_free(f: float, wdw: float, m: int, Flo: float, Fhi: float, Fp: float) -> float | None:
        """F in [Flo, Fhi] ∩ ⋃_{n ≡ m (mod 2)} [f + 2πn − wdw, f + 2πn + wdw], nearest Fp."""
        if wdw >= TWO_PI:
            return min(max(Fp, Flo), Fhi)
        Fc = min(max(Fp, Flo), Fhi)
        n = m + 2 * _floor(((Fc - f) * INV_TWO_PI - m) * 0.5 + 0.5)
        best, bc = None, INF
        for nn in (n - 2, n, n + 2):
            c = f + TWO_PI * nn
            a, b = max(c - wdw, Flo), min(c + wdw, Fhi)
            if a <= b:
                F = min(max(Fp, a), b)
                if (F - Fp) ** 2 < bc:
                    best, bc = F, (F - Fp) ** 2
        return best

    def _unreachable(self, e0: float, e1: float, e2: float, p: Sequence[float],
                     index: int | None) -> UnreachableError:
        """An UnreachableError naming the joint limit that blocks the nearer solution branch."""
        lo, hi, L, H = self._glo, self._ghi, self._L, self._H
        blocks = []
        for x in self._branches(e0, e1, e2):
            worst = None
            for n in range(3):
                if _rep(x[n], p[n], L[n], H[n]) is not None:
                    continue
                # needed servo angle: the repetition nearest the limit interval
                th = x[n] + TWO_PI * _floor((0.5 * (lo[n] + hi[n]) - x[n]) * INV_TWO_PI + 0.5) \
                    if math.isfinite(lo[n] + hi[n]) else x[n]
                qv = self.zeros[n] + self.directions[n] * th
                excess = max(self.lower[n] - qv, qv - self.upper[n])
                if worst is None or excess > worst[0]:
                    worst = (excess, n, qv)
            if worst is None:  # blocked only jointly (outer joints at the lock)
                worst = (0.0, 0, self.zeros[0] + self.directions[0] * x[0])
            blocks.append(worst)
        blocks.sort(key=lambda b: b[0])
        parts = []
        for excess, n, qv in blocks:
            parts.append(f"{self.names[n]} would need {deg(qv)} (limits {deg(self.lower[n])} .. "
                         f"{deg(self.upper[n])})")
        where = f"sample {index}: " if index is not None else ""
        joint = self.names[blocks[0][1]]
        ang = ", ".join(deg(v) for v in (e0, e1, e2))
        return UnreachableError(
            f"{where}orientation out of reach ({self.sequence} angles {ang}): joint limit of "
            f"{joint} blocks it; {parts[0]}; the other solution branch: {parts[1]}",
            joint=joint, index=index)

    # ------------------------------------------------------------------ one sample

    def _prev_theta(self, previous: Sequence[float] | None) -> Theta:
        """θ of a previous joint state (None: the rest state); InputError if it is not 3
        finite angles."""
        if previous is None:
            previous = self.rest
        try:
            p0, p1, p2 = previous
            p0, p1, p2 = float(p0), float(p1), float(p2)
        except (TypeError, ValueError):
            raise InputError(f"previous: expected 3 joint angles (rad), got {previous!r}") from None
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            raise InputError(f"previous: joint angles must be finite, got {previous!r}")
        s, z = self.directions, self.zeros
        return s[0] * (p0 - z[0]), s[1] * (p1 - z[1]), s[2] * (p2 - z[2])

    def solve(self, R: ArrayLike, previous: Sequence[float] | None = None, validate: bool = True
              ) -> Array:
        """Joint angles (3,) rad for one rotation matrix (see ``Gimbal.solve``)."""
        try:
            if isinstance(R, np.ndarray) and R.dtype == np.float64:
                (a, b, c), (d, e, f), (g, h, i) = R.tolist()
            else:
                (a, b, c), (d, e, f), (g, h, i) = [[float(x) for x in r] for r in R]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise InputError(f"R: expected one rotation matrix of shape (3, 3), got "
                             f"{np.shape(R)}") from None
        if validate:
            if not _K.is_rotation(a, b, c, d, e, f, g, h, i, ROTATION_TOL):   # also refuses NaN
                raise InputError(f"R: not a rotation matrix (expected RᵀR = I within "
                                 f"{ROTATION_TOL:g} and det R = +1)")
            if previous is not None:
                self._prev_theta(previous)   # refuses a malformed previous with its own message
        return np.array(self.solve_quat(_K.shepperd(a, b, c, d, e, f, g, h, i), previous))

    # ------------------------------------------------------------------ the start of a path

    def _lock_distance(self, q1: float) -> float:
        """sin δ (≈ δ, rad) of the middle joint at servo angle ``q1`` (rad): 0 at gimbal lock."""
        t1 = self.directions[1] * (q1 - self.zeros[1])
        return abs(math.sin(t1)) if self.symmetric else abs(math.cos(t1))

    def start_state(self, samples: Iterable[tuple[float, Sequence[float]]],
                    q0: Sequence[float] | None = None) -> Sequence[float] | None:
        """The joint state (rad) to decompose a path's first sample from (module doc, "Where a path
        starts"): ``q0`` itself (None: the rest state) unless the first sample is on the lock and the
        path leaves it with a split ``q0`` does not have; then the first sample's solution with the
        departure's split (inside the limits, nearest it).

        ``samples``: the path's (time s, quaternion (w, x, y, z)) in order, consumed lazily: only the
        first one unless it is on the lock, then until three samples have left the lock (at most
        START_LOOKAHEAD). Raises what solving the first sample from ``q0`` raises."""
        it = iter(samples)
        first = next(it, None)
        if first is None:
            return q0
        solve, dist = self.solve_quat, self._lock_distance
        t_lock, q_first = float(first[0]), tuple(first[1])
        P0 = P = solve(q_first, q0, 0)
        if dist(P0[1]) >= LOCK_START:
            return q0
        # the path by continuity from there: the lock's last sample, then the departure's first three
        dep: list[tuple[float, Theta]] = []
        for i, (t, q) in enumerate(it, 1):
            if i > START_LOOKAHEAD:
                break
            try:
                P = solve(tuple(q), P, i)
            except UnreachableError:       # the path solve raises it at that sample; the look-ahead ends
                break
            if dist(P[1]) < LOCK_START:
                if dep:                    # back on the lock
                    break
                t_lock = float(t)
                continue
            dep.append((float(t), P))
            if len(dep) == 3:
                break
        if not dep:
            return q0                      # it never leaves the lock: nothing asks for another split
        ta, A = dep[0]
        seed, tol = A, 0.0
        if len(dep) >= 2 and dep[1][0] > ta > t_lock:
            # the departure extrapolated back to the lock's last sample (to first order: no step in
            # the joint velocity at the start)
            tb, B = dep[1]
            c = (ta - t_lock) / (tb - ta)
            seed = tuple(a + c * (a - b) for a, b in zip(A, B))
            # its error, q0 within which has the split already: the free combination's slide within
            # FREE_TOL at A and B (the window 2·FREE_TOL/sin δ), and the second-order term (from the
            # second divided difference)
            tol = 2.0 * FREE_TOL * ((1.0 + c) / dist(A[1]) + c / dist(B[1]))
            if len(dep) == 3 and dep[2][0] > tb:
                tc, C = dep[2]
                w = (ta - t_lock) * (tb - t_lock) / (tc - ta)
                tol += max(abs(((z - b) / (tc - tb) - (b - a) / (tb - ta)) * w) for a, b, z in zip(A, B, C))
        J0 = solve(q_first, seed, 0)
        if max(abs(x - y) for x, y in zip(J0, P0)) <= tol + LIMIT_SLACK:
            return q0
        return J0

    # ------------------------------------------------------------------ paths (vectorised)

    def solve_path_quat(self, qs: ArrayLike, q0: Sequence[float] | None = None) -> Array:
        """Joint angles (N, 3) rad for quaternions (N, 4) (see ``Gimbal.solve_path_quat``)."""
        Q = np.asarray(qs, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != 4:
            raise InputError(f"qs: expected quaternions of shape (N, 4), got {Q.shape}")
        return self._chain(np.ascontiguousarray(Q.T), q0)

    def solve_path(self, Rs: ArrayLike, q0: Sequence[float] | None = None, validate: bool = True
                   ) -> Array:
        """Joint angles (N, 3) rad for rotation matrices (N, 3, 3) (see ``Gimbal.solve_path``)."""
        M = np.asarray(Rs, dtype=np.float64)
        if M.ndim != 3 or M.shape[1:] != (3, 3):
            raise InputError(f"Rs: expected rotation matrices of shape (N, 3, 3), got {M.shape}")
        c = np.ascontiguousarray(M.reshape(-1, 9).T)   # nine contiguous entries r00 .. r22
        if validate and c.shape[1]:
            e, det = _K.rotation_error_block(c)
            bad = ~((e <= ROTATION_TOL) & (det > 0))
            if bad.any():
                i = int(np.argmax(bad))
                raise InputError(f"Rs: sample {i} is not a rotation matrix (expected RᵀR = I within "
                                 f"{ROTATION_TOL:g} and det R = +1)")
        return self._chain(np.stack(_K.shepperd_block(c)), q0)

    def _chain(self, Qt: Array, q0: Sequence[float] | None) -> Array:
        """The path solver on quaternion components ``Qt`` (4, N) (any scale and sign)."""
        n2 = _K.sumsq_block(*Qt)
        bad = ~((n2 > 1e-12) & (n2 < 1e12))
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"qs: sample {i} is not a non-zero finite quaternion: {Qt[:, i].tolist()!r}")
        N = Qt.shape[1]
        if N == 0:
            return np.empty((0, 3))
        out = [np.empty(N), np.empty(N), np.empty(N)]
        # the stateless split of every sample: branch A, branch B and the distance δ to the
        # lock (from the middle angle: ~1e-16 rad, enough to pick the samples redone one by one)
        e0, mid, e2 = _K.quat_to_euler_block(Qt[0], Qt[1], Qt[2], Qt[3], self._plan)
        if self.symmetric:
            delta = np.minimum(mid, PI - mid)
            b1 = -mid
        else:
            delta = HALF_PI - np.abs(mid)
            b1 = PI - mid
        A, B = [e0, mid, e2], [e0 + PI, b1, e2 + PI]
        P = self._prev_theta(q0)
        near = np.flatnonzero(delta < NEAR_LOCK).tolist()
        lo, hi = self._L, self._H
        # branch flips between consecutive samples do not depend on the state
        cost_same = np.zeros(N - 1)
        for n in range(3):
            d = A[n][1:] - A[n][:-1]
            d -= TWO_PI * np.rint(d * INV_TWO_PI)
            d *= d
            cost_same += d
        # wrap(x)² + wrap(x − π)² ≥ π²/2 for each outer joint, so cost_flip + cost_same ≥ π²:
        # a flip is possible only where cost_same ≥ π²/2
        flip = np.zeros(N - 1, dtype=bool)
        cand = np.flatnonzero(cost_same >= 0.5 * PI * PI)
        if cand.size:
            cost_flip = np.zeros(cand.size)
            for n in range(3):
                d = A[n][cand + 1] - B[n][cand]
                d -= TWO_PI * np.rint(d * INV_TWO_PI)
                cost_flip += d * d
            flip[cand] = cost_flip < cost_same[cand]
        del cost_same
        stops = near + [N]
        si = 0
        a = 0
        chunk = 256
        kernel = self.solve_theta

        def step(i: int, P: Theta) -> Theta:
            t = kernel((float(Qt[0, i]), float(Qt[1, i]), float(Qt[2, i]), float(Qt[3, i])), P, i)
            out[0][i], out[1][i], out[2][i] = t
            return t

        while a < N:
            while stops[si] < a:
                si += 1
            b = stops[si]
            if a == b:  # a near-lock sample: one sequential step
                P = step(a, P)
                a += 1
                continue
            # chains grow 256, 1024, 4096 … after each sequential step, so that a path that
            # keeps meeting a limit costs O(N), not O(N²)
            b = min(b, a + chunk)
            # chain [a, b): first element nearest P among all candidates, then by continuity
            ca = cb = 0.0
            for n in range(3):
                d = A[n][a] - P[n]
                d -= TWO_PI * round(d * INV_TWO_PI)
                ca += d * d
                d = B[n][a] - P[n]
                d -= TWO_PI * round(d * INV_TWO_PI)
                cb += d * d
            start_b = cb < ca
            L = b - a
            uniform = L == 1 or not flip[a:b - 1].any()
            if not uniform:
                beta = np.empty(L, dtype=bool)
                beta[0] = start_b
                np.bitwise_xor.accumulate(flip[a:b - 1], out=beta[1:])
                if start_b:
                    np.logical_not(beta[1:], out=beta[1:])
            first_bad = L
            segs = []
            for n in range(3):
                if uniform:
                    X = (B if start_b else A)[n][a:b].copy()
                else:
                    X = np.where(beta, B[n][a:b], A[n][a:b])
                K = np.empty(L)
                K[0] = round((P[n] - X[0]) * INV_TWO_PI)
                if L > 1:
                    np.rint((X[:-1] - X[1:]) * INV_TWO_PI, out=K[1:])
                np.cumsum(K, out=K)
                K *= TWO_PI
                X += K
                segs.append(X)
                viol = (X < lo[n]) | (X > hi[n])
                if viol.any():
                    first_bad = min(first_bad, int(np.argmax(viol)))
            for n in range(3):
                out[n][a:a + first_bad] = segs[n][:first_bad]
            if first_bad:
                P = (float(segs[0][first_bad - 1]), float(segs[1][first_bad - 1]),
                     float(segs[2][first_bad - 1]))
            a += first_bad
            if first_bad < L:
                # a limit interferes at sample a: solve it sequentially, then chain again
                P = step(a, P)
                a += 1
                chunk = 256
            else:
                chunk *= 4
        # θ → q, clamped only against last-bit rounding (θ is inside its limits)
        qout = np.empty((N, 3))
        for n in range(3):
            col = out[n]
            if self.directions[n] < 0:
                np.negative(col, out=col)
            if self.zeros[n] != 0.0:
                col += self.zeros[n]
            np.clip(col, self.lower[n], self.upper[n], out=col)
            qout[:, n] = col
        return qout

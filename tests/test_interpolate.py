"""gimbalctl.interpolate: slerp, the local C2 spline on SO(3), point-to-point time laws.

Angular velocity/acceleration are checked against finite differences of the
orientation itself, so a wrong Jacobian cannot pass; scipy is the oracle for slerp.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from gimbalctl import so3
from gimbalctl.errors import InputError, LimitError, TrajectoryError
from gimbalctl.interpolate import (PointToPoint, Spline, point_to_point, quat_exp, quat_log,
                                   relative_rotvec, right_jacobian, right_jacobian_inverse, slerp)

RNG_SEED = 20261212


def rng(k: int = 0) -> np.random.Generator:
    return np.random.default_rng(RNG_SEED + k)


def random_quats(n: int, g: np.random.Generator) -> np.ndarray:
    q = g.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_axes(n: int, g: np.random.Generator) -> np.ndarray:
    a = g.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def chain(steps_rad: np.ndarray, g: np.random.Generator) -> np.ndarray:
    """Keyframes whose consecutive relative rotations have the given angles (random axes)."""
    q = [random_quats(1, g)[0]]
    for ang, ax in zip(steps_rad, random_axes(len(steps_rad), g)):
        q.append(so3.quat_multiply(q[-1], so3.rotvec_to_quat(ax * ang)))
    return np.array(q)


def omega_fd(f, t: np.ndarray, e: float = 1e-6) -> np.ndarray:
    """Base-frame angular velocity from central differences of quaternions: ω = 2·(q̇ ⊗ q*)."""
    q = f(t)
    qd = (f(t + e) - f(t - e)) / (2 * e)
    return 2 * so3.quat_multiply(qd, so3.quat_conjugate(q))[..., 1:]


def knot_jumps(S: Spline, fn) -> np.ndarray:
    """Relative jump of ``fn`` across each interior knot (left limit vs value at the knot)."""
    tk = S.times[1:-1]
    left = fn(np.nextafter(tk, -np.inf))
    at = fn(tk)
    return np.linalg.norm(left - at, axis=1) / np.maximum(np.linalg.norm(at, axis=1), 1e-300)


# --------------------------------------------------------------------------- slerp

def test_slerp_matches_scipy_and_hits_ends():
    g = rng(1)
    for q0, q1 in zip(random_quats(20, g), random_quats(20, g)):
        s = np.linspace(0, 1, 11)
        ours = slerp(q0, q1, s)
        ref = Slerp([0, 1], Rotation.from_quat(np.array([q0, q1]), scalar_first=True))(s)
        assert np.all(so3.quat_distance(ours, ref.as_quat(scalar_first=True)) < 1e-12)
        assert so3.quat_distance(ours[0], q0) < 1e-15 and so3.quat_distance(ours[-1], q1) < 1e-12


def test_slerp_constant_angular_speed_and_short_way():
    g = rng(2)
    for ang in (0.1, 1.0, 2.5, math.radians(179)):
        q0 = random_quats(1, g)[0]
        ax = random_axes(1, g)[0]
        q1 = so3.quat_multiply(q0, so3.rotvec_to_quat(ax * ang))
        s = np.linspace(0, 1, 201)
        q = slerp(q0, q1, s)
        steps = so3.quat_distance(q[:-1], q[1:])
        assert np.ptp(steps) < 1e-9 * ang + 1e-15
        assert abs(steps.sum() - ang) < 1e-9
        # -q1 is the same rotation: the same path
        assert np.all(so3.quat_distance(slerp(q0, -q1, s), q) < 1e-12)


def test_slerp_vectorised_shape_and_bad_input():
    q0, q1 = np.array([1.0, 0, 0, 0]), so3.rotvec_to_quat([0, 0, 1.0])
    assert slerp(q0, q1, np.zeros((3, 5))).shape == (3, 5, 4)
    with pytest.raises(InputError, match="norm"):
        slerp([2.0, 0, 0, 0], q1, 0.5)
    with pytest.raises(InputError, match="NaN"):
        slerp(q0, q1, [0.1, float("nan")])


# --------------------------------------------------------------------------- exp/log/Jacobians

def test_exp_log_round_trip_and_follow_winding():
    g = rng(3)
    r = random_axes(200, g) * g.uniform(0, math.pi, (200, 1))
    assert np.allclose(quat_log(quat_exp(r)), r, atol=1e-12)
    long = random_axes(50, g) * g.uniform(math.pi + 0.01, 2 * math.pi - 0.01, (50, 1))
    q = quat_exp(long)
    assert np.all(q[:, 0] < 0)
    assert np.allclose(quat_log(q, "follow"), long, atol=1e-10)
    short = quat_log(q, "short")
    assert np.all(np.linalg.norm(short, axis=1) <= math.pi + 1e-12)
    assert np.all(so3.quat_distance(quat_exp(short), q) < 1e-12)


def test_right_jacobian_is_body_velocity_of_exp():
    g = rng(4)
    e = 1e-6
    for _ in range(20):
        p = random_axes(1, g)[0] * g.uniform(1e-4, 3.0)
        pd = g.normal(size=3)
        qa, qb = quat_exp(p - e * pd), quat_exp(p + e * pd)
        q = quat_exp(p)
        body = 2 * so3.quat_multiply(so3.quat_conjugate(q), (qb - qa) / (2 * e))[1:]
        assert np.allclose(right_jacobian(p) @ pd, body, atol=1e-8)
        assert np.allclose(right_jacobian_inverse(p) @ right_jacobian(p), np.eye(3), atol=1e-12)
    # series branch (tiny angles) agrees with the closed form
    assert np.allclose(right_jacobian([1e-9, 0, 0]), np.eye(3), atol=1e-9)


# --------------------------------------------------------------------------- the spline

STEP_SETS = {
    "random": None,
    "large": np.radians([170, 179, 150, 179, 120, 179]),
    "tiny": np.array([1e-7, 1e-5, 1e-3, 1e-6]),
}


@pytest.mark.parametrize("boundary", ["rest", "natural"])
@pytest.mark.parametrize("steps", list(STEP_SETS))
def test_spline_hits_keyframes_exactly(boundary, steps):
    g = rng(5)
    ang = STEP_SETS[steps]
    q = random_quats(9, g) if ang is None else chain(ang, g)
    t = np.cumsum(g.uniform(0.2, 2.0, len(q)))
    S = Spline(t, q, boundary=boundary)
    got = S.orientation(t)
    assert np.all(so3.quat_distance(got, q) <= 1e-12)
    for tk, qk in zip(t, q):
        assert so3.quat_distance(np.array(S.orientation_scalar(tk)), qk) <= 1e-12


@pytest.mark.parametrize("boundary", ["rest", "natural"])
def test_spline_velocity_and_acceleration_match_finite_differences(boundary):
    g = rng(6)
    q = chain(np.radians([40, 120, 179, 90, 10, 160]), g)
    t = np.cumsum(g.uniform(0.5, 1.5, len(q)))
    S = Spline(t, q, boundary=boundary)
    ts = np.linspace(t[0] + 1e-3, t[-1] - 1e-3, 3001)
    w = S.angular_velocity(ts)
    a = S.angular_acceleration(ts)
    scale_w, scale_a = np.abs(w).max(), np.abs(a).max()
    assert np.abs(omega_fd(S.orientation, ts) - w).max() < 1e-6 * scale_w
    e = 1e-6
    a_fd = (S.angular_velocity(ts + e) - S.angular_velocity(ts - e)) / (2 * e)
    assert np.abs(a_fd - a).max() < 1e-6 * scale_a
    assert scale_w > 0.5 and scale_a > 0.5  # the check is not vacuous


@pytest.mark.parametrize("max_step_deg", [30, 90, 150, 179])
def test_spline_is_c2_at_knots(max_step_deg):
    g = rng(7 + max_step_deg)
    ang = np.radians(g.uniform(1, max_step_deg, 12))
    ang[::3] = math.radians(max_step_deg)
    q = chain(ang, g)
    t = np.cumsum(g.uniform(0.1, 3.0, len(q)))
    for boundary in ("rest", "natural"):
        S = Spline(t, q, boundary=boundary)
        assert knot_jumps(S, S.angular_velocity).max() <= 1e-9
        assert knot_jumps(S, S.angular_acceleration).max() <= 1e-9
        # and the one-sided finite-difference slopes agree (the derivative really is continuous)
        tk = t[1:-1]
        e = 1e-5
        wl = omega_fd(S.orientation, tk - 2 * e, e)
        wr = omega_fd(S.orientation, tk + 2 * e, e)
        assert np.abs(wl - wr).max() < 1e-3 * np.abs(S.angular_velocity(tk)).max()


@pytest.mark.parametrize("steps", [[1e-7, 1e-5, 1e-3, 1e-6, 1e-4],          # series branches
                                   [0.15, 0.19, 0.2, 0.21, 0.25],          # across the series switch
                                   list(np.radians([179.9, 179.99, 179.999]))])
def test_spline_is_c2_for_tiny_and_near_half_turn_steps(steps):
    g = rng(17)
    q = chain(np.array(steps), g)
    t = np.cumsum(g.uniform(0.1, 2.0, len(q)))
    for boundary in ("rest", "natural"):
        S = Spline(t, q, boundary=boundary)
        assert np.all(so3.quat_distance(S.orientation(t), q) <= 1e-12)
        assert knot_jumps(S, S.angular_velocity).max() <= 1e-9
        assert knot_jumps(S, S.angular_acceleration).max() <= 1e-9


def test_rest_boundary_is_at_rest_and_natural_has_zero_acceleration():
    g = rng(8)
    q = chain(np.radians([60, 100, 179]), g)
    t = np.array([0.0, 1.0, 2.5, 3.0])
    S = Spline(t, q, boundary="rest")
    ends = t[[0, -1]]
    assert np.abs(S.angular_velocity(ends)).max() <= 1e-12
    assert np.abs(S.angular_acceleration(ends)).max() <= 1e-12
    # starts from rest smoothly: speed grows like t² (α continuous from 0)
    assert np.linalg.norm(S.angular_velocity(1e-4)) < 1e-5
    N = Spline(t, q, boundary="natural")
    assert np.abs(N.angular_acceleration(ends)).max() <= 1e-12
    assert np.linalg.norm(N.angular_velocity(ends), axis=1).min() > 0.1


def test_two_keyframes_natural_is_slerp_and_rest_is_min_jerk():
    g = rng(9)
    q0, q1 = random_quats(2, g)
    ts = np.linspace(0, 2, 41)
    N = Spline([0, 2], [q0, q1], boundary="natural")
    assert np.all(so3.quat_distance(N.orientation(ts), slerp(q0, q1, ts / 2)) < 1e-12)
    R = Spline([0, 2], [q0, q1], boundary="rest")
    P = point_to_point(q0, q1, duration=2.0)
    assert np.all(so3.quat_distance(R.orientation(ts), P.orientation(ts)) < 1e-12)
    assert np.allclose(R.angular_velocity(ts), P.angular_velocity(ts), atol=1e-12)
    assert np.allclose(R.angular_acceleration(ts), P.angular_acceleration(ts), atol=1e-11)


def test_spline_is_local():
    """Moving keyframe k changes the curve only within two segments each side: no global solve."""
    g = rng(10)
    q = random_quats(12, g)
    t = np.arange(12.0)
    A = Spline(t, q)
    q2 = q.copy()
    q2[6] = random_quats(1, g)[0]
    B = Spline(t, q2)
    far = np.concatenate([np.linspace(0, 4, 50), np.linspace(8, 11, 50)])
    near = np.linspace(5.1, 6.9, 50)
    assert np.array_equal(A.orientation(far), B.orientation(far))
    assert so3.quat_distance(A.orientation(near), B.orientation(near)).min() > 1e-6


@pytest.mark.parametrize("boundary", ["rest", "natural"])
def test_append_equals_building_at_once(boundary):
    g = rng(11)
    q = chain(np.radians(g.uniform(5, 179, 9)), g)
    t = np.cumsum(g.uniform(0.3, 1.0, len(q)))
    full = Spline(t, q, boundary=boundary)
    inc = Spline(t[:1], q[:1], boundary=boundary)
    snapshots = []
    for k in range(1, len(q)):
        inc.append(t[k], q[k])
        snapshots.append(inc.orientation(np.linspace(t[0], t[max(0, k - 2)], 20)))
    ts = np.linspace(t[0] - 0.5, t[-1] + 0.5, 500)
    assert np.array_equal(inc.orientation(ts), full.orientation(ts))
    assert np.array_equal(inc.angular_velocity(ts), full.angular_velocity(ts))
    assert np.array_equal(inc.angular_acceleration(ts), full.angular_acceleration(ts))
    assert np.array_equal(inc.times, t) and len(inc) == len(t)
    # appending never changes the curve before the second-to-last old knot
    for k, snap in enumerate(snapshots, start=1):
        assert np.array_equal(full.orientation(np.linspace(t[0], t[max(0, k - 2)], 20)), snap)
    with pytest.raises(TrajectoryError, match="after the last"):
        inc.append(t[-1], q[0])
    with pytest.raises(TrajectoryError, match="norm"):
        inc.append(t[-1] + 1, [3.0, 0, 0, 0])


def test_orientation_scalar_matches_vectorised():
    g = rng(12)
    q = chain(np.radians(g.uniform(1, 179, 15)), g)
    t = np.cumsum(g.uniform(0.01, 2.0, len(q)))
    S = Spline(t, q)
    ts = np.concatenate([g.uniform(t[0] - 1, t[-1] + 1, 500), t, [t[0] - 5, t[-1] + 5]])
    vec = S.orientation(ts)
    sc = np.array([S.orientation_scalar(float(x)) for x in ts])
    assert np.abs(vec - sc).max() < 1e-14
    assert np.abs(np.array([S.orientation_scalar(np.float64(x)) for x in ts[:20]]) - vec[:20]).max() < 1e-14


def test_outside_range_holds_end_keyframes():
    g = rng(13)
    q = random_quats(4, g)
    S = Spline([1.0, 2.0, 3.0, 4.0], q, boundary="natural")
    assert np.abs(S.quats - q).max() < 1e-15
    q = S.quats
    assert np.array_equal(S.orientation([0.0, -10.0]), np.array([q[0], q[0]]))
    assert np.array_equal(S.orientation([4.0, 99.0]), np.array([q[-1], q[-1]]))
    assert np.all(S.angular_velocity([0.5, 4.5]) == 0.0)
    assert np.all(S.angular_acceleration([0.5, 4.5]) == 0.0)
    one = Spline([0.0], q[:1])
    assert np.array_equal(one.orientation([-1, 0, 1]), np.tile(q[0], (3, 1)))
    assert one.duration == 0.0 and np.all(one.angular_velocity([0.0]) == 0)


def _yaw(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array([math.cos(h), 0.0, 0.0, math.sin(h)])  # sign-continuous in the angle


def _yaw_of(q: np.ndarray) -> np.ndarray:
    return np.degrees(so3.quat_to_euler(q, "ZYX")[..., 0])


def test_winding_short_and_follow():
    q = np.array([_yaw(0), _yaw(270)])
    mid = 3.0
    short = Spline([0, 6], q, winding="short")
    follow = Spline([0, 6], q, winding="follow")
    assert _yaw_of(short.orientation(mid)) == pytest.approx(-45.0, abs=1e-9)
    assert _yaw_of(follow.orientation(mid)) == pytest.approx(135.0, abs=1e-9)
    assert short.angular_velocity(mid)[2] < 0 < follow.angular_velocity(mid)[2]
    # the brief's example: Euler yaw keyframes 0, 100, 190 turn +90° in the last step, both ways,
    # even when the 190° keyframe is stored with w >= 0
    q3 = np.array([_yaw(0), _yaw(100), so3.euler_to_quat([math.radians(190), 0, 0], "ZYX")])
    S = Spline([0, 1, 2], q3)
    yaw = _yaw_of(S.orientation(np.linspace(1.0, 2.0, 21)))
    yaw = np.where(yaw < 0, yaw + 360, yaw)
    assert np.all(np.diff(yaw) > 0) and yaw[0] == pytest.approx(100) and yaw[-1] == pytest.approx(190)
    qf = np.array([_yaw(0), _yaw(100), _yaw(190), _yaw(470)])
    F = Spline([0, 1, 2, 3], qf, winding="follow")
    assert F.angular_velocity(2.5)[2] > 0        # +280° the way the angles wind
    Sh = Spline([0, 1, 2, 3], qf, winding="short")
    assert Sh.angular_velocity(2.6)[2] < 0       # -80° the short way
    with pytest.raises(TrajectoryError, match="full turn"):
        Spline([0, 1], [_yaw(0), _yaw(360)], winding="follow")


def test_follow_winding_with_long_steps_is_c2_and_exact():
    g = rng(16)
    ang = np.radians([200, 250, 300, 340, 190, 350])
    q = [random_quats(1, g)[0]]
    for a, v in zip(ang, random_axes(len(ang), g)):
        q.append(so3.quat_multiply(q[-1], quat_exp(v * a)))   # signs carry the long way
    q = np.array(q)
    t = np.cumsum(g.uniform(0.5, 1.5, len(q)))
    S = Spline(t, q, winding="follow")
    assert np.all(so3.quat_distance(S.orientation(t), q) <= 1e-12)
    assert knot_jumps(S, S.angular_velocity).max() <= 1e-9
    assert knot_jumps(S, S.angular_acceleration).max() <= 1e-9
    ts = np.linspace(t[0] + 1e-3, t[-1] - 1e-3, 2001)
    w = S.angular_velocity(ts)
    assert np.abs(omega_fd(S.orientation, ts) - w).max() < 1e-6 * np.abs(w).max()
    # it really travels the long way: at least the sum of the step angles
    dense = np.linspace(t[0], t[-1], 200001)
    travel = np.linalg.norm(S.angular_velocity(dense), axis=1).sum() * (dense[1] - dense[0])
    assert travel >= ang.sum() * 0.999


def test_spline_refuses_bad_input():
    q = np.array([[1.0, 0, 0, 0]] * 3)
    with pytest.raises(TrajectoryError, match="increase strictly"):
        Spline([0, 1, 1], q)
    with pytest.raises(TrajectoryError, match="norm"):
        Spline([0, 1, 2], q * 1.01)
    with pytest.raises(TrajectoryError, match="not finite"):
        Spline([0, float("nan"), 2], q)
    with pytest.raises(TrajectoryError, match="at least one"):
        Spline([], np.zeros((0, 4)))
    with pytest.raises(InputError, match="boundary"):
        Spline([0, 1, 2], q, boundary="clamped")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="winding"):
        Spline([0, 1, 2], q, winding="long")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="NaN"):
        Spline([0, 1, 2], q).orientation([float("inf")])


def test_knot_velocities_are_the_evaluated_ones():
    g = rng(14)
    q = random_quats(6, g)
    t = np.arange(6.0)
    S = Spline(t, q)
    assert np.allclose(S.knot_velocities(), S.angular_velocity(t), atol=1e-12)
    assert np.allclose(S.knot_accelerations(), S.angular_acceleration(t), atol=1e-11)


# --------------------------------------------------------------------------- point to point

def _profile(P: PointToPoint, n: int = 20001):
    t = np.linspace(0, P.duration, n)
    return t, P.progress(t)


@pytest.mark.parametrize("law,kw", [
    ("min_jerk", {"duration": 2.0}),
    ("min_jerk", {"max_velocity": 1.0, "max_acceleration": 2.0, "max_jerk": 20.0}),
    ("trapezoid", {"max_velocity": 1.0, "max_acceleration": 2.0}),
    ("trapezoid", {"max_velocity": 10.0, "max_acceleration": 2.0}),   # triangular
    ("scurve", {"max_velocity": 1.0, "max_acceleration": 2.0, "max_jerk": 10.0}),
    ("scurve", {"max_velocity": 5.0, "max_acceleration": 2.0, "max_jerk": 10.0}),   # no cruise
    ("scurve", {"max_velocity": 5.0, "max_acceleration": 50.0, "max_jerk": 10.0}),  # a not reached
])
def test_point_to_point_laws(law, kw):
    g = rng(15)
    q0 = random_quats(1, g)[0]
    ang = 2.0
    q1 = so3.quat_multiply(q0, so3.rotvec_to_quat(random_axes(1, g)[0] * ang))
    P = point_to_point(q0, q1, law=law, **kw)
    assert P.angle == pytest.approx(ang, abs=1e-12)
    assert P.duration > 0
    assert np.array_equal(P.orientation(P.duration), q1)
    assert so3.quat_distance(P.orientation(0.0), q0) == 0.0
    t, (s, sd, sdd) = _profile(P)
    assert s[0] == 0.0 and s[-1] == ang
    assert np.all(np.diff(s) >= -1e-15)
    tol = 1 + 1e-9
    if "max_velocity" in kw:
        assert sd.max() <= kw["max_velocity"] * tol
    if "max_acceleration" in kw:
        assert np.abs(sdd).max() <= kw["max_acceleration"] * tol
    if "max_jerk" in kw:
        jerk = np.diff(sdd) / np.diff(t)
        assert np.abs(jerk).max() <= kw["max_jerk"] * (1 + 1e-6)
    # time-optimal given the limits: some limit is reached
    if law != "min_jerk" or "duration" not in kw:
        jerk = np.diff(sdd) / np.diff(t)
        reached = [sd.max() / kw["max_velocity"] if "max_velocity" in kw else 0,
                   np.abs(sdd).max() / kw["max_acceleration"] if "max_acceleration" in kw else 0,
                   np.abs(jerk).max() / kw["max_jerk"] if "max_jerk" in kw else 0]
        assert max(reached) > 0.99
    # ω, α: rest at both ends, right against finite differences
    assert np.abs(P.angular_velocity([0.0, P.duration])).max() == 0.0
    ti = np.linspace(1e-3, P.duration - 1e-3, 301)
    w = P.angular_velocity(ti)
    assert np.abs(omega_fd(P.orientation, ti) - w).max() < 1e-6 * np.abs(w).max()
    e = 1e-6
    if law != "trapezoid":  # the trapezoid's acceleration jumps at its phase boundaries
        a_fd = (P.angular_velocity(ti + e) - P.angular_velocity(ti - e)) / (2 * e)
        assert np.abs(a_fd - P.angular_acceleration(ti)).max() < 1e-5 * np.abs(a_fd).max()
    sc = np.array([P.orientation_scalar(float(x)) for x in ti])
    assert np.abs(sc - P.orientation(ti)).max() < 1e-14


def test_point_to_point_durations():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = _yaw(90)
    ang = math.pi / 2
    P = point_to_point(q0, q1, max_velocity=1.0)
    assert P.duration == pytest.approx(1.875 * ang)
    T = point_to_point(q0, q1, law="trapezoid", max_velocity=1.0, max_acceleration=1.0)
    assert T.duration == pytest.approx(ang / 1.0 + 1.0)
    slow = point_to_point(q0, q1, law="trapezoid", max_velocity=1.0, max_acceleration=1.0, duration=5.0)
    assert slow.duration == 5.0
    _, (s, sd, _) = _profile(slow)
    assert s[-1] == slow.angle and slow.angle == pytest.approx(ang, abs=1e-15) and sd.max() < 1.0
    with pytest.raises(LimitError, match="shorter"):
        point_to_point(q0, q1, law="trapezoid", max_velocity=1.0, max_acceleration=1.0, duration=1.0)
    with pytest.raises(InputError, match="needs"):
        point_to_point(q0, q1, law="scurve", max_velocity=1.0)
    with pytest.raises(InputError, match="needs a duration"):
        point_to_point(q0, q1)
    with pytest.raises(InputError, match="law"):
        point_to_point(q0, q1, law="cubic", duration=1.0)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="positive"):
        point_to_point(q0, q1, duration=-1.0)
    same = point_to_point(q0, q0, law="scurve", max_velocity=1, max_acceleration=1, max_jerk=1)
    assert same.duration == 0.0 and np.array_equal(same.orientation([0.0, 1.0])[1], q0)


def test_relative_rotvec_short_way():
    assert np.allclose(relative_rotvec(_yaw(0), _yaw(270)), [0, 0, -math.pi / 2])
    assert np.allclose(relative_rotvec(_yaw(0), _yaw(270), "follow"), [0, 0, 1.5 * math.pi])

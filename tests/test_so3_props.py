"""Property tests (hypothesis) for gimbalctl.so3: group structure and round trips."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from gimbalctl import so3

# per test, not a global profile: other test files keep their own settings
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True)

TOL = 1e-12
unit = st.floats(-1.0, 1.0, allow_nan=False)
# exact lock values and their neighbours get drawn often
special = st.sampled_from([0.0, math.pi, -math.pi, math.pi / 2, -math.pi / 2,
                           math.pi / 2 + 1e-15, math.pi / 2 - 1e-9, 1e-12, math.pi - 1e-12])
angle = st.one_of(st.floats(-math.pi, math.pi, allow_nan=False), special)


@st.composite
def quats(draw: st.DrawFn) -> np.ndarray:
    q = np.array([draw(unit) for _ in range(4)])
    if draw(st.booleans()):
        # sparse quaternions: axis rotations, half turns, identity
        q = q * np.array([draw(st.sampled_from([0.0, 1.0])) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q[draw(st.integers(0, 3))] = draw(st.sampled_from([1.0, -1.0]))
    return q


def assert_rotation(R: np.ndarray) -> None:
    assert np.abs(R @ R.swapaxes(-1, -2) - np.eye(3)).max() <= 1e-14
    assert np.abs(np.linalg.det(R) - 1.0).max() <= 1e-14


def close_up_to_sign(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> bool:
    return min(np.abs(a - b).max(), np.abs(a + b).max()) <= tol


@SETTINGS
@given(quats())
def test_quat_to_matrix_is_rotation(q: np.ndarray) -> None:
    R = so3.quat_to_matrix(q)
    assert_rotation(R)
    assert_rotation(np.array(so3.scalar.quat_to_matrix(tuple(q.tolist()))))
    assert so3.is_rotation(R)


@SETTINGS
@given(quats())
def test_q_and_minus_q_same_matrix(q: np.ndarray) -> None:
    assert np.abs(so3.quat_to_matrix(q) - so3.quat_to_matrix(-q)).max() <= 1e-15
    assert np.abs(so3.quat_to_matrix(q[None]) - so3.quat_to_matrix(-q[None])).max() <= 1e-15


@SETTINGS
@given(quats())
def test_matrix_quat_round_trip(q: np.ndarray) -> None:
    u = q / np.linalg.norm(q)
    back = so3.matrix_to_quat(so3.quat_to_matrix(q))
    assert back[0] >= 0
    assert abs(np.linalg.norm(back) - 1) <= 1e-15
    assert close_up_to_sign(back, u)
    assert close_up_to_sign(np.array(so3.scalar.matrix_to_quat(so3.scalar.quat_to_matrix(tuple(q)))), u)


@SETTINGS
@given(quats())
def test_exp_log(q: np.ndarray) -> None:
    R = so3.quat_to_matrix(q)
    r = so3.matrix_to_rotvec(R)
    assert np.linalg.norm(r) <= math.pi + 1e-15
    assert np.abs(so3.rotvec_to_matrix(r) - R).max() <= TOL
    rq = so3.quat_to_rotvec(q)
    assert so3.quat_distance(so3.rotvec_to_quat(rq), q) <= TOL
    assert np.abs(so3.rotvec_to_matrix(rq) - R).max() <= TOL


@SETTINGS
@given(st.lists(st.floats(-4.0, 4.0, allow_nan=False), min_size=3, max_size=3))
def test_log_exp(r: list[float]) -> None:
    v = np.array(r)
    R = so3.rotvec_to_matrix(v)
    assert_rotation(R)
    assert np.abs(so3.rotvec_to_matrix(so3.matrix_to_rotvec(R)) - R).max() <= TOL
    if np.linalg.norm(v) < math.pi - 1e-6:
        assert np.abs(so3.matrix_to_rotvec(R) - v).max() <= 1e-11


@SETTINGS
@given(quats(), st.sampled_from(so3.SEQUENCES))
def test_euler_round_trip_from_orientation(q: np.ndarray, seq: str) -> None:
    R = so3.quat_to_matrix(q)
    e = so3.matrix_to_euler(R, seq)
    assert np.isfinite(e).all()
    assert so3.geodesic_distance(R, so3.euler_to_matrix(e, seq)) <= TOL
    eq = so3.quat_to_euler(q, seq)
    assert so3.quat_distance(q, so3.euler_to_quat(eq, seq)) <= TOL
    es = so3.scalar.quat_to_euler(tuple(q.tolist()), seq)
    assert so3.quat_distance(q, so3.scalar.euler_to_quat(es, seq)) <= TOL
    assert np.abs(np.array(es) - eq).max() <= 1e-15


@SETTINGS
@given(angle, angle, angle, st.sampled_from(so3.SEQUENCES))
def test_euler_round_trip_from_angles(a0: float, a1: float, a2: float, seq: str) -> None:
    a = np.array([a0, a1, a2])
    R = so3.euler_to_matrix(a, seq)
    assert_rotation(R)
    assert np.abs(R - Rotation.from_euler(seq, a).as_matrix()).max() <= TOL
    assert np.abs(so3.quat_to_matrix(so3.euler_to_quat(a, seq)) - R).max() <= TOL
    assert close_up_to_sign(np.array(so3.scalar.euler_to_quat(tuple(a), seq)), so3.euler_to_quat(a, seq))
    e = so3.matrix_to_euler(R, seq)
    assert so3.geodesic_distance(R, so3.euler_to_matrix(e, seq)) <= TOL


@SETTINGS
@given(quats(), quats())
def test_group_laws(a: np.ndarray, b: np.ndarray) -> None:
    Ra, Rb = so3.quat_to_matrix(a), so3.quat_to_matrix(b)
    Rab = so3.compose(Ra, Rb)
    assert_rotation(Rab)
    assert np.abs(so3.quat_to_matrix(so3.quat_multiply(a, b)) - Rab).max() <= TOL
    assert np.abs(so3.compose(Ra, so3.inverse(Ra)) - np.eye(3)).max() <= 1e-14
    assert np.abs(so3.quat_to_matrix(so3.quat_conjugate(a)) - so3.inverse(Ra)).max() <= 1e-14
    d = so3.geodesic_distance(Ra, Rb)
    assert 0.0 <= d <= math.pi
    assert abs(d - so3.geodesic_distance(Rb, Ra)) <= 1e-14
    assert abs(d - so3.quat_distance(a, b)) <= 1e-12
    v = np.array([0.3, -1.2, 2.0])
    assert np.abs(so3.apply(Rab, v) - so3.apply(Ra, so3.apply(Rb, v))).max() <= 1e-14

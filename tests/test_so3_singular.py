"""Gimbal lock and the ends of the exp/log maps.

Round trips orientation → Euler → orientation must be ≤ 1e-12 rad at every
distance from the singularity of every sequence, exactly at it too, where
scipy (which zeroes the third angle inside a 1e-7 band) errs by ~1e-8.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gimbalctl import so3

SEQS = so3.SEQUENCES
DELTAS = (1e-15, 1e-12, 1e-9, 1e-6, 1e-3)
TOL = 1e-12
N_OUTER = 200  # random outer-angle pairs per (sequence, lock, delta, side)


def is_proper(seq: str) -> bool:
    return seq[0].lower() == seq[2].lower()


def locks(seq: str) -> tuple[float, ...]:
    """Middle-angle values at which the sequence is singular."""
    return (0.0, math.pi) if is_proper(seq) else (-math.pi / 2, math.pi / 2)


def near_lock_angles(seq: str, lock: float, delta: float, seed: int) -> np.ndarray:
    """Angles with the middle one at ``delta`` from ``lock``, on the valid side(s)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-math.pi, math.pi, size=(N_OUTER, 3))
    if is_proper(seq):
        a[:, 1] = lock + delta if lock == 0.0 else lock - delta
    else:
        # both sides: inside the principal range and beyond it (a different branch)
        side = np.where(np.arange(N_OUTER) % 2 == 0, 1.0, -1.0)
        a[:, 1] = lock + side * delta
    return a


def roundtrip_errors(R: np.ndarray, seq: str) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic error (rad) of R → Euler → R, via matrices and via quaternions."""
    e_m = so3.matrix_to_euler(R, seq)
    q = so3.matrix_to_quat(R)
    e_q = so3.quat_to_euler(q, seq)
    assert np.isfinite(e_m).all() and np.isfinite(e_q).all()
    err_m = so3.geodesic_distance(R, so3.euler_to_matrix(e_m, seq))
    err_q = so3.quat_distance(q, so3.euler_to_quat(e_q, seq))
    # and check the angles with the oracle's own composition
    err_s = so3.geodesic_distance(R, Rotation.from_euler(seq, e_m).as_matrix())
    return np.maximum(err_m, err_s), err_q


@pytest.mark.parametrize("seq", SEQS)
def test_roundtrip_near_lock(seq: str) -> None:
    for li, lock in enumerate(locks(seq)):
        for di, delta in enumerate(DELTAS):
            a = near_lock_angles(seq, lock, delta, seed=100 * li + di)
            R = Rotation.from_euler(seq, a).as_matrix()
            err_m, err_q = roundtrip_errors(R, seq)
            if delta >= 1e-6:
                # outside scipy's 1e-7 band its angles are right: compare them directly
                q = Rotation.from_euler(seq, a).as_quat(scalar_first=True)
                ours = so3.quat_to_euler(q, seq)
                ref = Rotation.from_quat(q, scalar_first=True).as_euler(seq)
                d = np.abs(np.mod(ours - ref + math.pi, 2 * math.pi) - math.pi)
                assert d.max() <= TOL, (seq, lock, delta, d.max())
            assert err_m.max() <= TOL, (seq, lock, delta, err_m.max())
            assert err_q.max() <= TOL, (seq, lock, delta, err_q.max())
            # the scalar paths too
            for m in R[:20].tolist():
                e = so3.scalar.matrix_to_euler(m, seq)
                assert so3.geodesic_distance(np.array(m), so3.euler_to_matrix(e, seq)) <= TOL
            for q in so3.matrix_to_quat(R[20:40]).tolist():
                e = so3.scalar.quat_to_euler(q, seq)
                assert so3.quat_distance(q, so3.scalar.euler_to_quat(e, seq)) <= TOL


def exact_axis_rotation(axis: int, quarter_turns: int) -> np.ndarray:
    """A rotation by quarter_turns·π/2 about a coordinate axis with exact 0/±1 entries."""
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter_turns % 4]
    R = np.zeros((3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[axis, axis] = 1
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


@pytest.mark.parametrize("seq", SEQS)
def test_exactly_at_lock(seq: str) -> None:
    """Middle rotation with exact zeros: valid angles, no NaN, exact round trip."""
    axes = ["xyz".index(c) for c in seq.lower()]
    turns = (0, 2) if is_proper(seq) else (1, 3)
    rng = np.random.default_rng(7)
    outer = rng.uniform(-math.pi, math.pi, size=(50, 2))
    for t in turns:
        mid = exact_axis_rotation(axes[1], t)
        A = so3.axis_rotation(axes[0], outer[:, 0])
        C = so3.axis_rotation(axes[2], outer[:, 1])
        R = A @ mid @ C if seq.isupper() else C @ mid @ A
        e = so3.matrix_to_euler(R, seq)
        assert np.isfinite(e).all()
        expected_mid = {0: 0.0, 1: math.pi / 2, 2: math.pi, 3: -math.pi / 2}[t]
        assert np.abs(e[:, 1] - expected_mid).max() <= 1e-15 * 8
        assert so3.geodesic_distance(R, so3.euler_to_matrix(e, seq)).max() <= TOL
        for m in R[:10].tolist():
            es = so3.scalar.matrix_to_euler(m, seq)
            assert all(math.isfinite(x) for x in es)
            assert so3.geodesic_distance(np.array(m), so3.euler_to_matrix(es, seq)) <= TOL
    # quaternions exactly at lock: identity (proper) / 90° about the middle axis (Tait-Bryan)
    h = math.sqrt(0.5)
    q = np.zeros(4)
    if is_proper(seq):
        q[0] = 1.0
    else:
        q[0] = h
        q[1 + axes[1]] = h
    for qq in (q, -q):
        e = so3.quat_to_euler(qq, seq)
        es = so3.scalar.quat_to_euler(tuple(qq), seq)
        assert np.isfinite(e).all() and all(math.isfinite(x) for x in es)
        assert so3.quat_distance(qq, so3.euler_to_quat(e, seq)) <= TOL
        assert so3.quat_distance(qq, so3.scalar.euler_to_quat(es, seq)) <= TOL


def scipy_roundtrip_error(seq: str, lock: float, delta: float) -> float:
    a = near_lock_angles(seq, lock, delta, seed=5)
    r = Rotation.from_euler(seq, a)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        back = Rotation.from_euler(seq, r.as_euler(seq))
    return float((r.inv() * back).magnitude().max())


def test_scipy_errs_where_we_do_not() -> None:
    """The claim is checked, not assumed: scipy's band loses > 1e-9 rad somewhere."""
    worst_scipy = 0.0
    for seq in ("ZYX", "xyz", "ZYZ", "zxz"):
        for lock in locks(seq):
            for delta in (1e-9, 3e-8, 9e-8):
                worst_scipy = max(worst_scipy, scipy_roundtrip_error(seq, lock, delta))
                a = near_lock_angles(seq, lock, delta, seed=5)
                R = Rotation.from_euler(seq, a).as_matrix()
                ours = so3.geodesic_distance(R, so3.euler_to_matrix(so3.matrix_to_euler(R, seq), seq))
                assert ours.max() <= TOL
    assert worst_scipy > 1e-9


# --------------------------------------------------------------------------- rotation vectors

@pytest.fixture(scope="module")
def axes() -> np.ndarray:
    a = np.random.default_rng(8).normal(size=(500, 3))
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    # coordinate axes too (exact zeros in the matrix)
    return np.vstack([a, np.eye(3), -np.eye(3)])


@pytest.mark.parametrize("theta", [0.0, 1e-12, math.pi - 1e-12, math.pi])
def test_rotvec_edges(axes: np.ndarray, theta: float) -> None:
    r = axes * theta
    ref = Rotation.from_rotvec(r)
    # exp, both ways in
    R = so3.rotvec_to_matrix(r)
    assert np.abs(R - ref.as_matrix()).max() <= TOL
    q = so3.rotvec_to_quat(r)
    assert (q[:, 0] >= 0).all()
    assert np.abs(np.linalg.norm(q, axis=-1) - 1).max() <= 4e-16
    expected_q = np.hstack([np.full((len(r), 1), math.cos(theta / 2)), axes * math.sin(theta / 2)])
    err = np.minimum(np.abs(q - expected_q).max(-1), np.abs(q + expected_q).max(-1))
    assert err.max() <= 1e-15
    # log from the quaternion: relative accuracy even for tiny angles
    rq = so3.quat_to_rotvec(expected_q)
    rm = so3.matrix_to_rotvec(ref.as_matrix())
    if theta == 0.0:
        assert np.array_equal(rq, np.zeros_like(r)) and np.abs(rm).max() == 0.0
        assert np.array_equal(R, np.broadcast_to(np.eye(3), R.shape))
    elif theta < 1.0:
        assert np.abs(rq - r).max() <= 1e-12 * theta
        # from a matrix the input entries only carry 1e-16 absolute
        assert np.abs(rm - r).max() <= 1e-15
        assert np.abs(rm - ref.as_rotvec()).max() <= 1e-15
    else:
        for got in (rq, rm):
            n = np.linalg.norm(got, axis=-1)
            assert np.abs(n - theta).max() <= 1e-12
            # the same rotation; at θ = π either sign of the axis
            back = so3.rotvec_to_matrix(got)
            assert np.abs(back - ref.as_matrix()).max() <= TOL
            cos_axis = np.abs(np.einsum("ij,ij->i", got / n[:, None], axes))
            assert np.abs(cos_axis - 1).max() <= 1e-12
            if theta < math.pi:
                # below π the vector is unique
                assert np.abs(got - r).max() <= 1e-11
    # the other way round: exp(log R) = R at these angles
    assert np.abs(so3.rotvec_to_matrix(rm) - ref.as_matrix()).max() <= TOL
    assert so3.quat_distance(so3.rotvec_to_quat(rq), expected_q).max() <= TOL


def test_rotvec_series_region_matches_scipy() -> None:
    """Across the switch between series and closed form (θ ≈ 1e-3) nothing jumps."""
    rng = np.random.default_rng(9)
    axis = rng.normal(size=(2000, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    theta = np.geomspace(1e-8, 1e-1, 2000)[:, None]
    r = axis * theta
    q = so3.rotvec_to_quat(r)
    ref = Rotation.from_rotvec(r).as_quat(scalar_first=True)
    assert np.abs(q - ref).max() <= 1e-16 * 4
    back = so3.quat_to_rotvec(ref)
    assert (np.abs(back - r) <= 1e-14 * theta).all()

"""The rotation kernels: each formula's plain-float form and its numpy block form agree.

``gimbalctl.so3._kernels`` writes every formula once in two forms side by side; these tests
keep the two from drifting apart (the public API is tested against scipy elsewhere). Pure
arithmetic agrees to the bit; where ``math`` and numpy differ (``hypot`` against the square
root of the squares, libm's ``atan2``/``sin``/``cos`` against numpy's) to a few ulps.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.so3 import _kernels as K

N = 400


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(20240610)


def quats(rng: np.random.Generator, n: int = N) -> np.ndarray:
    """Random quaternions of any scale and sign, with some near the identity and near π."""
    q = rng.normal(size=(n, 4)) * rng.uniform(0.2, 5.0, (n, 1))
    q[: n // 8, 1:] *= 1e-7                      # tiny angles
    q[n // 8: n // 4, 0] *= 1e-9                 # angles near π
    return q


def test_hamilton_floats_and_arrays_agree(rng):
    p, q = quats(rng), quats(rng)
    rows = K.hamilton_rows(p, q)
    assert np.array_equal(rows, np.array([K.hamilton(a, b) for a, b in zip(p.tolist(), q.tolist())]))
    assert np.allclose(rows, so3.quat_multiply(p, q), rtol=0, atol=1e-12)


def test_rotate_is_the_rotation_matrix(rng):
    q = so3.quat_normalize(quats(rng))
    v = rng.normal(size=(N, 3))
    got = np.array([K.rotate(a, b) for a, b in zip(q.tolist(), v.tolist())])
    assert np.allclose(got, np.einsum("nij,nj->ni", so3.quat_to_matrix(q), v), atol=1e-14)


def test_quat_to_matrix_forms_agree(rng):
    q = quats(rng)
    w, x, y, z = np.ascontiguousarray(q.T)
    out = np.empty((N, 9))
    K.quat_to_matrix_block(w, x, y, z, K.sumsq_block(w, x, y, z), out)
    one = [K.quat_to_matrix(*r, sum(c * c for c in r)) for r in q.tolist()]
    assert np.allclose(out, np.array(one).reshape(N, 9), rtol=0, atol=1e-15)


def test_shepperd_forms_agree_and_pick_the_largest_component(rng):
    R = so3.quat_to_matrix(quats(rng))
    c = np.ascontiguousarray(R.reshape(-1, 9).T)
    block = np.stack(K.shepperd_block(c), axis=1)
    one = np.array([K.shepperd(*r) for r in R.reshape(-1, 9).tolist()])
    assert np.array_equal(block, one)
    # 4·q_b·q: the chosen component is 4·q_b² (|4·q_b·q|² = 16·q_b²), the largest of the four
    big = np.abs(one).argmax(axis=1)
    assert np.allclose(one[np.arange(N), big], (one * one).sum(axis=1) / 4, rtol=1e-12)
    assert (one[np.arange(N), big] >= 1.0 - 1e-12).all()


def test_rotation_test_forms_agree(rng):
    R = so3.quat_to_matrix(quats(rng))
    R[::3] *= 1 + rng.uniform(-3e-6, 3e-6, (len(R[::3]), 1, 1))
    R[1::7] = -R[1::7]
    e, det = K.rotation_error_block(np.ascontiguousarray(R.reshape(-1, 9).T))
    block = (e <= so3.ROTATION_TOL) & (det > 0)
    one = [K.is_rotation(*r, so3.ROTATION_TOL) for r in R.reshape(-1, 9).tolist()]
    assert block.tolist() == one and 0 < sum(one) < N


@pytest.mark.parametrize("seq", so3.SEQUENCES)
def test_bernardes_viollet_forms_agree(rng, seq):
    q = quats(rng)
    p = K.seq_plan(seq)
    block = np.stack(K.quat_to_euler_block(*np.ascontiguousarray(q.T), p), axis=1)
    one = np.array([K.quat_to_euler(r, p.bv)[:3] for r in q.tolist()])
    assert np.allclose(block, one, rtol=0, atol=4e-15)
    assert np.abs(one[:, [0, 2]]).max() <= math.pi and np.abs(block[:, [0, 2]]).max() <= math.pi
    # the round trip through the Euler → quaternion kernels
    back = K.euler_to_quat_block(one, p)
    assert np.allclose(back, np.array([K.euler_to_quat(*a, p) for a in one.tolist()]), rtol=0, atol=1e-15)
    assert so3.quat_distance(back, q).max() < 1e-12


def test_exp_and_log_forms_agree(rng):
    r = rng.normal(size=(N, 3)) * np.where(rng.uniform(size=(N, 1)) < 0.3, 1e-5, 2.0)
    w, k = K.exp_coeffs_block(K.sumsq_block(*np.ascontiguousarray(r.T)))
    block = np.concatenate([w[:, None], r * k[:, None]], axis=1)
    one = np.array([K.exp_quat(*v) for v in r.tolist()])
    assert np.allclose(block, one, rtol=0, atol=1e-16)
    # log: either sign of w (a turn of more than π when w < 0)
    u = so3.quat_normalize(quats(rng))
    s = np.sqrt(K.sumsq_block(*np.ascontiguousarray(u[:, 1:].T)))
    kb = K.log_coeff_block(u[:, 0].copy(), s)
    ko = np.array([K.log_coeff(a, b) for a, b in zip(u[:, 0].tolist(), s.tolist())])
    assert np.allclose(kb, ko, rtol=1e-15, atol=0)
    # exp(log(q)) = q, literally (the winding kept in the sign of w)
    rv = u[:, 1:] * ko[:, None]
    assert np.allclose(np.array([K.exp_quat(*v) for v in rv.tolist()]), u, atol=1e-14)


def test_angles_forms_agree(rng):
    q = quats(rng)
    block = K.quat_angle_block(*np.ascontiguousarray(q.T))
    assert np.allclose(block, [K.quat_angle(*r) for r in q.tolist()], rtol=0, atol=1e-15)
    R = so3.quat_to_matrix(q)
    mb = K.matrix_angle_block(R)
    assert np.allclose(mb, [K.matrix_angle(*m) for m in R.reshape(-1, 9).tolist()], rtol=0, atol=1e-15)
    assert np.allclose(mb, block, rtol=0, atol=1e-12)


def test_unit_factor_forms_agree(rng):
    q = quats(rng)
    n2 = K.sumsq_block(*np.ascontiguousarray(q.T))
    one = np.array([K.unit_factor(a, b) for a, b in zip(q[:, 0].tolist(), n2.tolist())])
    assert np.array_equal(K.unit_factor_block(q[:, 0].copy(), n2.copy()), one)
    u = q * one[:, None]
    assert np.allclose(np.linalg.norm(u, axis=1), 1.0, rtol=0, atol=1e-15) and (u[:, 0] >= 0).all()

"""gimbalctl.so3 against scipy.spatial.transform.Rotation (the test-only oracle).

Every public function, every one of the 24 Euler sequences, 10⁴ seeded random
rotations each, agreement ≤ 1e-12 (quaternions up to sign).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gimbalctl import so3

N = 10_000
TOL = 1e-12
SEQS = so3.SEQUENCES


def random_quats(n: int, seed: int) -> np.ndarray:
    """Uniform random unit quaternions (w, x, y, z)."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sp(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def assert_quat_close(a: np.ndarray, b: np.ndarray, tol: float = TOL) -> None:
    """Equal up to sign, per quaternion."""
    err = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert err.max() <= tol, f"max quaternion error {err.max():.3g}"


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| modulo 2π (so −π and π agree)."""
    d = np.mod(a - b + math.pi, 2 * math.pi) - math.pi
    return np.abs(d)


@pytest.fixture(scope="module")
def Q() -> np.ndarray:
    return random_quats(N, 1)


@pytest.fixture(scope="module")
def Q2() -> np.ndarray:
    return random_quats(N, 2)


@pytest.fixture(scope="module")
def M(Q: np.ndarray) -> np.ndarray:
    return sp(Q).as_matrix()


def test_sequences_are_the_24() -> None:
    assert len(SEQS) == 24 == len(set(SEQS))
    for s in SEQS:
        # scipy accepts every one of them
        Rotation.from_euler(s, [0.1, 0.2, 0.3])
    assert sum(s.isupper() for s in SEQS) == 12
    assert {"ZYX", "XYZ", "ZYZ", "XYX", "zyx", "xyz", "zxz", "yzy"} <= set(SEQS)


# --------------------------------------------------------------------------- quaternions

def test_quat_to_matrix(Q: np.ndarray) -> None:
    R = so3.quat_to_matrix(Q)
    assert R.shape == (N, 3, 3)
    assert np.abs(R - sp(Q).as_matrix()).max() <= TOL


def test_quat_to_matrix_unnormalised(Q: np.ndarray) -> None:
    scale = np.random.default_rng(3).uniform(0.01, 100.0, size=(N, 1))
    assert np.abs(so3.quat_to_matrix(Q * scale) - sp(Q).as_matrix()).max() <= TOL


def test_matrix_to_quat(Q: np.ndarray, M: np.ndarray) -> None:
    q = so3.matrix_to_quat(M)
    assert q.shape == (N, 4)
    assert (q[:, 0] >= 0).all()
    assert np.abs(np.linalg.norm(q, axis=-1) - 1).max() <= 1e-15 * 4
    assert_quat_close(q, Rotation.from_matrix(M).as_quat(scalar_first=True))
    assert_quat_close(q, Q)


def test_matrix_to_quat_all_shepperd_branches() -> None:
    """Rotations near π about x, y, z and near identity pick each of the four branches."""
    rng = np.random.default_rng(4)
    base = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]], float)
    q = base[rng.integers(0, 4, N)] + rng.normal(scale=0.2, size=(N, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    M = sp(q).as_matrix()
    assert_quat_close(so3.matrix_to_quat(M), q)
    assert (so3.matrix_to_quat(M)[:, 0] >= 0).all()


def test_quat_multiply(Q: np.ndarray, Q2: np.ndarray) -> None:
    p = so3.quat_multiply(Q, Q2)
    assert_quat_close(p, (sp(Q) * sp(Q2)).as_quat(scalar_first=True))
    # broadcasting: one quaternion against many
    p1 = so3.quat_multiply(Q[0], Q2)
    assert_quat_close(p1, (sp(Q[:1]) * sp(Q2)).as_quat(scalar_first=True))


def test_quat_conjugate(Q: np.ndarray) -> None:
    c = so3.quat_conjugate(Q)
    assert_quat_close(c, sp(Q).inv().as_quat(scalar_first=True))
    assert np.array_equal(c[:, 0], Q[:, 0])


def test_quat_normalize(Q: np.ndarray) -> None:
    scale = np.random.default_rng(5).uniform(1e-3, 1e3, size=(N, 1))
    u = so3.quat_normalize(Q * scale)
    assert np.abs(u - Q).max() <= TOL
    assert np.abs(u - sp(Q * scale).as_quat(scalar_first=True)).max() <= TOL


# --------------------------------------------------------------------------- rotation vectors

@pytest.fixture(scope="module")
def RV() -> np.ndarray:
    """Rotation vectors with |r| uniform in [0, π)."""
    rng = np.random.default_rng(6)
    axis = rng.normal(size=(N, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0, math.pi, size=(N, 1))


def test_rotvec_to_matrix(RV: np.ndarray) -> None:
    assert np.abs(so3.rotvec_to_matrix(RV) - Rotation.from_rotvec(RV).as_matrix()).max() <= TOL


def test_rotvec_to_quat(RV: np.ndarray) -> None:
    q = so3.rotvec_to_quat(RV)
    assert (q[:, 0] >= 0).all()
    assert_quat_close(q, Rotation.from_rotvec(RV).as_quat(scalar_first=True))


def test_rotvec_beyond_pi() -> None:
    """|r| > π is still a valid rotation (same as 2π − |r| about −axis)."""
    rng = np.random.default_rng(7)
    r = rng.normal(size=(N, 3)) * 3.0
    assert np.abs(so3.rotvec_to_matrix(r) - Rotation.from_rotvec(r).as_matrix()).max() <= 1e-11


def test_matrix_to_rotvec(Q: np.ndarray, M: np.ndarray) -> None:
    r = so3.matrix_to_rotvec(M)
    ref = Rotation.from_matrix(M).as_rotvec()
    assert (np.linalg.norm(r, axis=-1) <= math.pi + 1e-15).all()
    assert np.abs(r - ref).max() <= TOL


def test_quat_to_rotvec(Q: np.ndarray) -> None:
    assert np.abs(so3.quat_to_rotvec(Q) - sp(Q).as_rotvec()).max() <= TOL
    # sign of q does not matter
    assert np.abs(so3.quat_to_rotvec(-Q) - sp(Q).as_rotvec()).max() <= TOL


# --------------------------------------------------------------------------- Euler angles

def random_angles(n: int, seq: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-math.pi, math.pi, size=(n, 3))
    if seq[0].lower() == seq[2].lower():
        a[:, 1] = rng.uniform(0, math.pi, size=n)
    else:
        a[:, 1] = rng.uniform(-math.pi / 2, math.pi / 2, size=n)
    return a


@pytest.mark.parametrize("seq", SEQS)
def test_euler_to_matrix_and_quat(seq: str) -> None:
    a = random_angles(N, seq, 8)
    ref = Rotation.from_euler(seq, a)
    assert np.abs(so3.euler_to_matrix(a, seq) - ref.as_matrix()).max() <= TOL
    q = so3.euler_to_quat(a, seq)
    assert (q[:, 0] >= 0).all()
    assert_quat_close(q, ref.as_quat(scalar_first=True))
    # angles outside the principal ranges are still rotations
    b = np.random.default_rng(9).uniform(-10, 10, size=(N, 3))
    assert np.abs(so3.euler_to_matrix(b, seq) - Rotation.from_euler(seq, b).as_matrix()).max() <= 1e-11


def _scipy_euler(r: Rotation, seq: str) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return r.as_euler(seq)


def lock_distance(angles: np.ndarray, seq: str) -> np.ndarray:
    """Distance (rad) of the middle angle from gimbal lock."""
    mid = angles[..., 1]
    if seq[0].lower() == seq[2].lower():
        return np.minimum(np.abs(mid), np.abs(math.pi - mid))
    return math.pi / 2 - np.abs(mid)


@pytest.mark.parametrize("seq", SEQS)
def test_quat_and_matrix_to_euler(Q: np.ndarray, M: np.ndarray, seq: str) -> None:
    ref = _scipy_euler(sp(Q), seq)
    far = lock_distance(ref, seq) > 1e-6
    for ours in (so3.quat_to_euler(Q, seq), so3.matrix_to_euler(M, seq)):
        assert ours.shape == (N, 3)
        assert np.isfinite(ours).all()
        # principal ranges
        assert (np.abs(ours[:, [0, 2]]) <= math.pi).all()
        if seq[0].lower() == seq[2].lower():
            assert ((ours[:, 1] >= 0) & (ours[:, 1] <= math.pi)).all()
        else:
            assert (np.abs(ours[:, 1]) <= math.pi / 2).all()
        assert angle_diff(ours[far], ref[far]).max() <= TOL
        # anything inside the band: compare as matrices
        assert np.abs(Rotation.from_euler(seq, ours).as_matrix() - M).max() <= TOL


# --------------------------------------------------------------------------- group operations

def test_geodesic_distance(M: np.ndarray, Q: np.ndarray, Q2: np.ndarray) -> None:
    M2 = sp(Q2).as_matrix()
    d = so3.geodesic_distance(M, M2)
    ref = (sp(Q).inv() * sp(Q2)).magnitude()
    assert np.abs(d - ref).max() <= TOL
    assert np.abs(so3.geodesic_distance(M, M)).max() <= 1e-15


def test_geodesic_distance_tiny_and_near_pi(M: np.ndarray) -> None:
    rng = np.random.default_rng(10)
    axis = rng.normal(size=(N, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    for theta in (1e-10, 1e-7, 1e-4, 1.0, math.pi - 1e-6, math.pi - 1e-9, math.pi - 1e-12):
        delta = Rotation.from_rotvec(axis * theta)
        M2 = (Rotation.from_matrix(M) * delta).as_matrix()
        d = so3.geodesic_distance(M, M2)
        # the matrix product itself carries ~1e-16 absolute error
        assert np.abs(d - theta).max() <= 1e-14 + 1e-12 * theta, theta


def test_compose_inverse_apply(M: np.ndarray, Q: np.ndarray, Q2: np.ndarray) -> None:
    M2 = sp(Q2).as_matrix()
    assert np.abs(so3.compose(M, M2) - (sp(Q) * sp(Q2)).as_matrix()).max() <= TOL
    assert np.abs(so3.inverse(M) - sp(Q).inv().as_matrix()).max() <= TOL
    v = np.random.default_rng(11).normal(size=(N, 3))
    assert np.abs(so3.apply(M, v) - sp(Q).apply(v)).max() <= TOL
    # one rotation applied to many vectors, many rotations to one vector
    assert np.abs(so3.apply(M[0], v) - sp(Q[0]).apply(v)).max() <= TOL
    assert np.abs(so3.apply(M, v[0]) - sp(Q).apply(v[0])).max() <= TOL


def test_convention_hamilton_scalar_first() -> None:
    """A +90° turn about z maps x to y; w comes first; a ⊗ b applies b first."""
    h = math.sqrt(0.5)
    qz = np.array([h, 0, 0, h])
    qx = np.array([h, h, 0, 0])
    assert np.allclose(so3.apply(so3.quat_to_matrix(qz), [1, 0, 0]), [0, 1, 0], atol=1e-15)
    ab = so3.quat_to_matrix(so3.quat_multiply(qz, qx))
    assert np.allclose(ab, so3.quat_to_matrix(qz) @ so3.quat_to_matrix(qx), atol=1e-15)
    # x-turn first takes y to z, then z stays under the z-turn
    assert np.allclose(so3.apply(ab, [0, 1, 0]), [0, 0, 1], atol=1e-15)
    # intrinsic ZYX is yaw-pitch-roll: R = Rz·Ry·Rx; extrinsic xyz is the same matrix
    a = [0.3, -0.2, 0.1]
    assert np.allclose(so3.euler_to_matrix(a, "ZYX"), so3.euler_to_matrix(a[::-1], "xyz"), atol=1e-15)
    Rz = so3.axis_rotation(2, 0.3)
    assert np.allclose(Rz @ [1, 0, 0], [math.cos(0.3), math.sin(0.3), 0])


def test_broadcast_leading_dims(Q: np.ndarray) -> None:
    q = Q[:24].reshape(2, 3, 4, 4)
    R = so3.quat_to_matrix(q)
    assert R.shape == (2, 3, 4, 3, 3)
    assert so3.matrix_to_quat(R).shape == (2, 3, 4, 4)
    assert so3.matrix_to_euler(R, "ZYX").shape == (2, 3, 4, 3)
    assert so3.quat_to_euler(q, "zxz").shape == (2, 3, 4, 3)
    assert so3.matrix_to_rotvec(R).shape == (2, 3, 4, 3)
    assert so3.geodesic_distance(R, R[0, 0, 0]).shape == (2, 3, 4)
    assert np.allclose(so3.matrix_to_euler(R, "ZYX").reshape(-1, 3),
                       so3.matrix_to_euler(R.reshape(-1, 3, 3), "ZYX"), atol=0)
    # a single rotation gives unbatched shapes
    assert so3.quat_to_euler(Q[0], "ZYX").shape == (3,)
    assert so3.matrix_to_quat(R[0, 0, 0]).shape == (4,)
    assert so3.geodesic_distance(R[0, 0, 0], R[0, 0, 1]).shape == ()


# --------------------------------------------------------------------------- scalar fast paths

def test_quat_to_matrix_scalar(Q: np.ndarray, M: np.ndarray) -> None:
    got = np.array([so3.scalar.quat_to_matrix(q) for q in Q.tolist()])
    assert np.abs(got - M).max() <= TOL


def test_matrix_to_quat_scalar(Q: np.ndarray, M: np.ndarray) -> None:
    got = np.array([so3.scalar.matrix_to_quat(m) for m in M.tolist()])
    assert (got[:, 0] >= 0).all()
    assert_quat_close(got, Q)
    assert np.abs(got - so3.matrix_to_quat(M)).max() <= 1e-15 * 4


def test_quat_multiply_scalar(Q: np.ndarray, Q2: np.ndarray) -> None:
    got = np.array([so3.scalar.quat_multiply(a, b) for a, b in zip(Q.tolist(), Q2.tolist())])
    assert_quat_close(got, (sp(Q) * sp(Q2)).as_quat(scalar_first=True))


@pytest.mark.parametrize("seq", SEQS)
def test_euler_scalar(Q: np.ndarray, M: np.ndarray, seq: str) -> None:
    ql, ml = Q.tolist(), M.tolist()
    ref = _scipy_euler(sp(Q), seq)
    far = lock_distance(ref, seq) > 1e-6
    from_q = np.array([so3.scalar.quat_to_euler(q, seq) for q in ql])
    from_m = np.array([so3.scalar.matrix_to_euler(m, seq) for m in ml])
    for got in (from_q, from_m):
        assert angle_diff(got[far], ref[far]).max() <= TOL
        assert np.abs(Rotation.from_euler(seq, got).as_matrix() - M).max() <= TOL
    # the scalar path is the vector path, number for number
    assert np.abs(from_q - so3.quat_to_euler(Q, seq)).max() <= 1e-15
    a = random_angles(N, seq, 12)
    back = np.array([so3.scalar.euler_to_quat(x, seq) for x in a.tolist()])
    assert (back[:, 0] >= 0).all()
    assert_quat_close(back, Rotation.from_euler(seq, a).as_quat(scalar_first=True))


def test_single_rotation_fast_paths_match_batches(Q: np.ndarray, Q2: np.ndarray, M: np.ndarray) -> None:
    """One rotation goes through the scalar code; the numbers must be those of the batch path."""
    rng = np.random.default_rng(13)
    idx = rng.choice(N, 200, replace=False)
    M2 = sp(Q2).as_matrix()
    rv = sp(Q).as_rotvec()
    v = rng.normal(size=(N, 3))
    cases = [
        (so3.quat_to_matrix, (Q,)), (so3.matrix_to_quat, (M,)), (so3.quat_multiply, (Q, Q2)),
        (so3.quat_to_rotvec, (Q,)), (so3.rotvec_to_quat, (rv,)), (so3.rotvec_to_matrix, (rv,)),
        (so3.matrix_to_rotvec, (M,)), (so3.geodesic_distance, (M, M2)), (so3.compose, (M, M2)),
        (so3.inverse, (M,)), (so3.apply, (M, v)),
    ]
    for seq in ("ZYX", "xzx", "YXZ", "zyz"):
        a = so3.quat_to_euler(Q, seq)
        cases += [(lambda q, s=seq: so3.quat_to_euler(q, s), (Q,)),
                  (lambda R, s=seq: so3.matrix_to_euler(R, s), (M,)),
                  (lambda x, s=seq: so3.euler_to_quat(x, s), (a,)),
                  (lambda x, s=seq: so3.euler_to_matrix(x, s), (a,))]
    for f, args in cases:
        batch = f(*(x[idx] for x in args))
        for n, i in enumerate(idx[:50]):
            single = f(*(x[i] for x in args))
            assert np.shape(single) == batch.shape[1:]
            assert np.abs(single - batch[n]).max() <= 1e-15, f  # a few ulp of values ≤ π


def test_empty_and_non_contiguous_inputs(Q: np.ndarray, M: np.ndarray) -> None:
    assert so3.quat_to_matrix(np.zeros((0, 4))).shape == (0, 3, 3)
    assert so3.matrix_to_euler(np.zeros((0, 3, 3)), "ZYX").shape == (0, 3)
    assert so3.quat_to_euler(np.zeros((0, 4)), "zyz").shape == (0, 3)
    assert so3.rotvec_to_matrix(np.zeros((2, 0, 3))).shape == (2, 0, 3, 3)
    assert so3.geodesic_distance(np.zeros((0, 3, 3)), np.eye(3)).shape == (0,)
    # strided and transposed views give the same numbers as contiguous copies
    Mt = M.transpose(0, 2, 1)  # the inverse rotations, not C-contiguous
    assert np.abs(so3.matrix_to_quat(Mt) - so3.matrix_to_quat(np.ascontiguousarray(Mt))).max() == 0
    assert np.abs(Rotation.from_euler("ZYX", so3.matrix_to_euler(Mt, "ZYX")).as_matrix() - Mt).max() <= TOL
    qf = np.asfortranarray(Q[::3])
    assert np.abs(so3.quat_to_euler(qf, "xyz") - so3.quat_to_euler(Q[::3].copy(), "xyz")).max() == 0
    assert np.abs(so3.quat_to_matrix(qf) - sp(Q[::3]).as_matrix()).max() <= TOL

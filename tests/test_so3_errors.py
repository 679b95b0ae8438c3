"""Bad input to gimbalctl.so3: a ValueError (InputError) that names the argument and the problem."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.errors import InputError

NAN, INF = math.nan, math.inf


def raises(match: str):
    """InputError (which is a ValueError) whose message matches ``match``."""
    return pytest.raises(InputError, match=match)


def test_input_error_is_value_error() -> None:
    assert issubclass(InputError, ValueError)
    with pytest.raises(ValueError):
        so3.quat_to_matrix([0.0, 0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- quaternions

QUAT_FUNCS = [
    so3.quat_to_matrix,
    so3.quat_normalize,
    so3.quat_to_rotvec,
    lambda q: so3.quat_to_euler(q, "ZYX"),
    lambda q: so3.quat_to_euler(q, "zxz"),
    lambda q: so3.quat_distance(q, [1, 0, 0, 0]),
]
SCALAR_QUAT_FUNCS = [
    so3.scalar.quat_to_matrix,
    lambda q: so3.scalar.quat_to_euler(q, "ZYX"),
    lambda q: so3.scalar.quat_to_euler(q, "XYX"),
]


@pytest.mark.parametrize("f", QUAT_FUNCS + SCALAR_QUAT_FUNCS)
def test_zero_quaternion(f) -> None:
    with raises(r"^q: zero quaternion"):
        f((0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("f", QUAT_FUNCS)
def test_zero_quaternion_in_a_batch_names_the_index(f) -> None:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 5000, 1))
    q[2, 4321] = 0.0
    with raises(r"^q: zero quaternion.*at index \(2, 4321\)"):
        f(q)


@pytest.mark.parametrize("f", QUAT_FUNCS + SCALAR_QUAT_FUNCS)
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_quaternion(f, bad: float) -> None:
    with raises(r"^q: contains NaN or infinite"):
        f((1.0, bad, 0.0, 0.0))


def test_non_finite_quaternion_batch_index() -> None:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (10, 1))
    q[7, 2] = NAN
    with raises(r"^q: contains NaN or infinite values at index \(7,\)"):
        so3.quat_to_matrix(q)


@pytest.mark.parametrize("name,f", [
    ("a", lambda q: so3.quat_multiply(q, [1, 0, 0, 0])),
    ("b", lambda q: so3.quat_multiply([1, 0, 0, 0], q)),
    ("q", so3.quat_conjugate),
])
def test_algebra_refuses_non_finite(name: str, f) -> None:
    with raises(rf"^{name}: contains NaN"):
        f([NAN, 0, 0, 0])


@pytest.mark.parametrize("f", QUAT_FUNCS + [so3.quat_conjugate])
@pytest.mark.parametrize("shape", [(3,), (5,), (2, 3), (4, 3), ()])
def test_quaternion_wrong_shape(f, shape: tuple[int, ...]) -> None:
    with raises(r"^q: expected shape \(\.\.\., 4\), got " + re_shape(shape)):
        f(np.ones(shape))


def re_shape(shape: tuple[int, ...]) -> str:
    return str(shape).replace("(", r"\(").replace(")", r"\)")


@pytest.mark.parametrize("f", SCALAR_QUAT_FUNCS)
@pytest.mark.parametrize("bad", [(1.0, 0.0, 0.0), (1, 0, 0, 0, 0), "wxyz", None, ("a", 0, 0, 0)])
def test_scalar_quaternion_malformed(f, bad) -> None:
    with raises(r"^q: expected one quaternion \(w, x, y, z\)"):
        f(bad)


def test_not_numbers() -> None:
    with raises(r"^q: expected an array of numbers"):
        so3.quat_to_matrix(["a", "b", "c", "d"])
    with raises(r"^R: expected an array of numbers"):
        so3.matrix_to_quat([[1, 0, 0], [0, 1], [0, 0, 1]])


def test_huge_but_finite_quaternion_is_fine() -> None:
    q = np.array([1e200, 1e200, 0.0, 0.0])
    expected = so3.quat_to_matrix([1.0, 1.0, 0.0, 0.0])
    assert np.allclose(so3.quat_to_matrix(q), expected, atol=1e-15)
    assert np.allclose(so3.quat_to_matrix(np.tile(q, (3, 1))), expected, atol=1e-15)
    assert np.allclose(so3.scalar.quat_to_matrix(q.tolist()), expected, atol=1e-15)
    assert np.allclose(so3.quat_normalize(q), [math.sqrt(0.5), math.sqrt(0.5), 0, 0])
    assert np.allclose(so3.scalar.quat_to_euler(q.tolist(), "xyz"), [math.pi / 2, 0, 0])
    for seq in ("xyz", "ZYZ"):
        ref = so3.quat_to_euler([1.0, 1.0, 0.0, 0.0], seq)
        assert np.allclose(so3.quat_to_euler(np.tile(q, (3, 1)), seq), ref, atol=1e-15)
        assert np.allclose(so3.quat_to_euler(q, seq), ref, atol=1e-15)
    assert np.allclose(so3.quat_to_rotvec(np.tile(q, (3, 1))), [math.pi / 2, 0, 0], atol=1e-15)
    assert np.allclose(so3.quat_to_rotvec(q), [math.pi / 2, 0, 0], atol=1e-15)


# --------------------------------------------------------------------------- matrices

def rot_z(t: float) -> np.ndarray:
    return so3.axis_rotation(2, t)


MATRIX_FUNCS = [
    so3.matrix_to_quat,
    so3.matrix_to_rotvec,
    lambda R: so3.matrix_to_euler(R, "ZYX"),
    lambda R: so3.matrix_to_euler(R, "yxy"),
    so3.inverse,
    lambda R: so3.apply(R, [1.0, 0.0, 0.0]),
]
SCALAR_MATRIX_FUNCS = [
    so3.scalar.matrix_to_quat,
    lambda R: so3.scalar.matrix_to_euler(R, "ZYX"),
]


def bad_matrices() -> list[tuple[str, np.ndarray]]:
    R = rot_z(0.3)
    off = R.copy()
    off[0, 1] += 1e-5           # not orthonormal by 1e-5
    scaled = R * (1 + 3e-6)      # norm off by 6e-6
    reflect = np.diag([1.0, 1.0, -1.0]) @ R  # det −1, orthonormal
    return [("off", off), ("scaled", scaled), ("reflection", reflect), ("minus_identity", -np.eye(3)),
            ("zeros", np.zeros((3, 3))), ("shear", np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1.0]]))]


@pytest.mark.parametrize("f", MATRIX_FUNCS + SCALAR_MATRIX_FUNCS)
@pytest.mark.parametrize("label,M", bad_matrices())
def test_not_a_rotation(f, label: str, M: np.ndarray) -> None:
    with raises(r"^R: not a rotation matrix.*RᵀR = I within 1e-06 and det R = \+1"):
        f(M)


@pytest.mark.parametrize("f", MATRIX_FUNCS + SCALAR_MATRIX_FUNCS)
def test_within_tolerance_is_accepted(f) -> None:
    R = rot_z(0.3)
    R[0, 1] += 2e-7
    f(R)  # no error
    assert so3.is_rotation(R)


@pytest.mark.parametrize("f", MATRIX_FUNCS + SCALAR_MATRIX_FUNCS)
def test_non_finite_matrix(f) -> None:
    R = rot_z(0.3)
    R[1, 1] = NAN
    with raises(r"^R: contains NaN or infinite values"):
        f(R)
    R[1, 1] = INF
    with raises(r"^R: contains NaN or infinite values"):
        f(R)


@pytest.mark.parametrize("f", MATRIX_FUNCS)
def test_bad_matrix_in_batch_names_the_index(f) -> None:
    R = np.broadcast_to(rot_z(0.3), (2, 6000, 3, 3)).copy()
    R[1, 5000] = np.diag([1.0, -1.0, 1.0])
    with raises(r"^R: not a rotation matrix at index \(1, 5000\)"):
        f(R)


@pytest.mark.parametrize("f", MATRIX_FUNCS)
@pytest.mark.parametrize("shape", [(3,), (9,), (3, 4), (4, 3), (2, 2), (5, 3, 2)])
def test_matrix_wrong_shape(f, shape: tuple[int, ...]) -> None:
    with raises(r"^R: expected shape \(\.\.\., 3, 3\), got " + re_shape(shape)):
        f(np.ones(shape))


@pytest.mark.parametrize("f", SCALAR_MATRIX_FUNCS)
@pytest.mark.parametrize("bad", [np.eye(4), [[1, 0, 0], [0, 1, 0]], [1, 0, 0], None])
def test_scalar_matrix_malformed(f, bad) -> None:
    with raises(r"^R: expected one 3×3 rotation matrix"):
        f(bad)


def test_two_matrix_functions_name_which() -> None:
    good, bad = rot_z(0.1), -np.eye(3)
    for f in (so3.compose, so3.geodesic_distance):
        with raises(r"^Ra: not a rotation"):
            f(bad, good)
        with raises(r"^Rb: not a rotation"):
            f(good, bad)
        with raises(r"^Rb: expected shape"):
            f(good, np.eye(2))


def test_validate_false_skips_the_check() -> None:
    M = rot_z(0.3) * 1.01
    assert np.isfinite(so3.matrix_to_quat(M, validate=False)).all()
    assert np.isfinite(so3.matrix_to_euler(M, "ZYX", validate=False)).all()
    assert np.isfinite(so3.scalar.matrix_to_euler(M, "ZYX", validate=False)).all()


def test_is_rotation() -> None:
    good = np.broadcast_to(rot_z(0.2), (4, 3, 3)).copy()
    good[1] = -np.eye(3)
    good[2, 0, 0] = NAN
    good[3] *= 1.00001
    assert so3.is_rotation(good).tolist() == [True, False, False, False]
    assert so3.is_rotation(good[3], tol=1e-4)
    assert so3.is_rotation(np.eye(3)).shape == ()


# --------------------------------------------------------------------------- rotation vectors, angles, vectors

@pytest.mark.parametrize("f", [so3.rotvec_to_matrix, so3.rotvec_to_quat])
def test_bad_rotvec(f) -> None:
    with raises(r"^r: contains NaN or infinite"):
        f([0.0, NAN, 0.0])
    with raises(r"^r: contains NaN or infinite"):
        f([INF, 0.0, 0.0])
    with raises(r"^r: expected shape \(\.\.\., 3\), got \(4,\)"):
        f([0.0, 0.0, 0.0, 1.0])


def test_bad_vector_for_apply() -> None:
    with raises(r"^v: expected shape \(\.\.\., 3\), got \(2,\)"):
        so3.apply(np.eye(3), [1.0, 0.0])
    with raises(r"^v: contains NaN"):
        so3.apply(np.eye(3), [1.0, NAN, 0.0])


@pytest.mark.parametrize("f", [so3.euler_to_matrix, so3.euler_to_quat, so3.scalar.euler_to_quat])
def test_bad_angles(f) -> None:
    with raises(r"^angles: contains NaN or infinite"):
        f([0.1, NAN, 0.3], "ZYX")
    with raises(r"^angles: contains NaN or infinite"):
        f([0.1, 0.2, -INF], "ZYX")
    with raises(r"^angles: expected"):
        f([0.1, 0.2], "ZYX")
    with raises(r"^angles: expected"):
        f([0.1, 0.2, 0.3, 0.4], "ZYX")


# --------------------------------------------------------------------------- sequences

SEQ_FUNCS = [
    lambda s: so3.check_seq(s),
    lambda s: so3.euler_to_matrix([0.1, 0.2, 0.3], s),
    lambda s: so3.euler_to_quat([0.1, 0.2, 0.3], s),
    lambda s: so3.matrix_to_euler(np.eye(3), s),
    lambda s: so3.quat_to_euler([1.0, 0.0, 0.0, 0.0], s),
    lambda s: so3.quat_to_euler(np.tile([1.0, 0, 0, 0], (4, 1)), s),
    lambda s: so3.scalar.quat_to_euler((1.0, 0.0, 0.0, 0.0), s),
    lambda s: so3.scalar.matrix_to_euler(np.eye(3), s),
    lambda s: so3.scalar.euler_to_quat((0.1, 0.2, 0.3), s),
]


@pytest.mark.parametrize("f", SEQ_FUNCS)
@pytest.mark.parametrize("seq", ["ZZY", "XyZ", "abc", "XY", "XYZX", "", "xxy", "zyy", "X Y", "ZYX "])
def test_unknown_sequence(f, seq: str) -> None:
    with raises(rf"^seq: unknown Euler sequence {re_repr(seq)}; expected 3 axis letters"):
        f(seq)


def re_repr(s: str) -> str:
    import re
    return re.escape(repr(s))


@pytest.mark.parametrize("f", SEQ_FUNCS)
@pytest.mark.parametrize("seq", [None, 3, ("Z", "Y", "X"), ["Z", "Y", "X"]])
def test_sequence_not_a_string(f, seq) -> None:
    with raises(r"^seq: expected an Euler sequence name"):
        f(seq)


def test_every_valid_sequence_is_accepted() -> None:
    for s in so3.SEQUENCES:
        assert so3.check_seq(s) == s


def test_axis_rotation_axis() -> None:
    with raises(r"^axis: expected 0 \(x\), 1 \(y\) or 2 \(z\), got 3"):
        so3.axis_rotation(3, 0.1)

"""Input checks of :mod:`gimbalctl.so3`: every refusal and its message, in one place.

Bad input raises :class:`gimbalctl.errors.InputError` (a ``ValueError``) naming the argument:
wrong shape, NaN/inf, a zero quaternion, an unknown sequence, or a matrix that is not a
rotation (every entry of ``R·Rᵀ − I`` within :data:`ROTATION_TOL` and ``det R > 0``). In a
batch the message gives the index of the first offender.
"""
from __future__ import annotations

import math
import reprlib
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..files import excerpt
from . import _kernels as K
from ._kernels import TINY2, SeqPlan

Array = NDArray[np.float64]
ROTATION_TOL = 1e-6
_INF = math.inf
_isfinite = math.isfinite

ZERO_QUAT_MSG = "zero quaternion has no rotation (expected a non-zero (w, x, y, z))"

#: All 24 sequence names: 12 intrinsic (upper case) and 12 extrinsic (lower case).
SEQUENCES: tuple[str, ...] = tuple(
    s for s in (a + b + c for a in "XYZ" for b in "XYZ" for c in "XYZ") if s[0] != s[1] != s[2]
) + tuple(
    s for s in (a + b + c for a in "xyz" for b in "xyz" for c in "xyz") if s[0] != s[1] != s[2]
)


# --------------------------------------------------------------------------- sequences

@lru_cache(maxsize=None)
def _parse_seq_cached(seq: str) -> SeqPlan:
    if len(seq) != 3 or not (seq.isupper() or seq.islower()) \
            or any(c not in "xyzXYZ" for c in seq) or seq[0].lower() == seq[1].lower() \
            or seq[1].lower() == seq[2].lower():
        raise InputError(
            f"seq: unknown Euler sequence {excerpt(seq)}; expected 3 axis letters from x, y, z with no "
            "axis twice in a row, all upper case (intrinsic, e.g. 'ZYX') or all lower case "
            "(extrinsic, e.g. 'xyz')")
    return K.seq_plan(seq)


def parse_seq(seq: str) -> SeqPlan:
    """The plan of sequence ``seq``; InputError for anything that is not a sequence name."""
    if not isinstance(seq, str):
        raise InputError(f"seq: expected an Euler sequence name such as 'ZYX' or 'xyz', "
                         f"got {type(seq).__name__} {reprlib.repr(seq)}")
    return _parse_seq_cached(seq)


#: Parsed form of every valid sequence name, for the scalar fast path.
SEQ_TABLE: dict[str, SeqPlan] = {s: parse_seq(s) for s in SEQUENCES}


def seq_fast(seq: str) -> SeqPlan:
    """:func:`parse_seq` with a dictionary look-up first (the scalar fast path)."""
    try:
        return SEQ_TABLE[seq]
    except (KeyError, TypeError):
        return parse_seq(seq)  # raises for anything not in the table


# --------------------------------------------------------------------------- arrays

def array(x: ArrayLike, name: str, tail: tuple[int, ...]) -> Array:
    """``x`` as a float array of shape (..., *tail)."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an array of numbers with shape (..., "
                         f"{', '.join(map(str, tail))}), got {type(x).__name__}") from None
    if a.ndim < len(tail) or a.shape[a.ndim - len(tail):] != tail:
        raise InputError(f"{name}: expected shape (..., {', '.join(map(str, tail))}), got {a.shape}")
    return a


def where(a: Array, flat_index: int, tail: int) -> str:
    """`` at index (i, j)`` of a flat row index of ``a`` (empty for a single row)."""
    lead = a.shape[:a.ndim - tail]
    if not lead:
        return ""
    return f" at index {tuple(int(x) for x in np.unravel_index(flat_index, lead))}"


def finite(a: Array, name: str) -> None:
    """Raise for the first non-finite row of ``a`` (shape (..., k))."""
    if not np.isfinite(a).all():
        bad = int(np.argmin(np.isfinite(a.reshape(-1, a.shape[-1])).all(axis=-1)))
        raise InputError(f"{name}: contains NaN or infinite values{where(a, bad, 1)}")


def quat(q: ArrayLike, name: str = "q") -> Array:
    """Finite quaternion array (..., 4)."""
    a = array(q, name, (4,))
    finite(a, name)
    return a


def zero_quat(a: Array, name: str) -> None:
    """Raise for the first zero quaternion in ``a`` (finite, shape (..., 4))."""
    with np.errstate(over="ignore"):
        n2 = np.einsum("...i,...i->...", a, a).reshape(-1)
    bad = np.flatnonzero(~(n2 >= TINY2))
    if bad.size:
        raise InputError(f"{name}: {ZERO_QUAT_MSG}{where(a, int(bad[0]), 1)}")


def block_norm2(u: Array, name: str, a: Array, offset: int) -> tuple[Array, ...] | None:
    """Columns w, x, y, z and |q|² of a block; InputError on a zero quaternion; None when |q|²
    overflows (finite but huge entries: the caller rescales the block and starts again)."""
    w, x, y, z = np.ascontiguousarray(u.T)
    with np.errstate(over="ignore"):
        n2 = K.sumsq_block(w, x, y, z)
    if not n2.min() >= TINY2 or not n2.max() < _INF:
        bad = np.flatnonzero(~(n2 >= TINY2))
        if bad.size:
            raise InputError(f"{name}: {ZERO_QUAT_MSG}{where(a, offset + int(bad[0]), 1)}")
        return None
    return w, x, y, z, n2


def zero_in_block(tot: Array, name: str, a: Array, offset: int) -> None:
    """Raise if some ``|(a, b)| + |(c, d)|`` of the Euler kernel says a zero quaternion."""
    if not tot.min() >= 1e-12:
        bad = offset + int(np.flatnonzero(~(tot >= 1e-12))[0])
        raise InputError(f"{name}: {ZERO_QUAT_MSG}{where(a, bad, 1)}")


def rotation_block(c: Array, name: str, a: Array, offset: int) -> None:
    """Raise unless every matrix of the block ``c`` (9, n) is a rotation."""
    e, det = K.rotation_error_block(c)
    if e.max() <= ROTATION_TOL and det.min() > 0:  # NaN fails both
        return
    bad = offset + int(np.flatnonzero(~((e <= ROTATION_TOL) & (det > 0)))[0])
    what = "contains NaN or infinite values" if not np.isfinite(c).all() else "not a rotation matrix"
    raise InputError(f"{name}: {what}{where(a, bad, 2)} (expected RᵀR = I within "
                     f"{ROTATION_TOL:g} and det R = +1)")


# --------------------------------------------------------------------------- one rotation

def unpack_quat(q: object, name: str = "q") -> tuple[float, float, float, float, float]:
    """(w, x, y, z, |q|²) of one quaternion, refusing a zero, non-finite or malformed one;
    a finite quaternion whose |q|² overflows is rescaled."""
    try:
        w, x, y, z = map(float, q)  # type: ignore[call-overload]
        n = w * w + x * x + y * y + z * z
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected one quaternion (w, x, y, z) of 4 numbers, "
                         f"got {q!r}") from None
    if not TINY2 <= n < _INF:
        if not (_isfinite(w) and _isfinite(x) and _isfinite(y) and _isfinite(z)):
            raise InputError(f"{name}: contains NaN or infinite values: {q!r}")
        if n < TINY2:
            raise InputError(f"{name}: {ZERO_QUAT_MSG}")
        m = max(abs(w), abs(x), abs(y), abs(z))
        w, x, y, z = w / m, x / m, y / m, z / m
        n = w * w + x * x + y * y + z * z
    return w, x, y, z, n


def unpack_matrix(R: object, validate: bool, name: str = "R") -> tuple[float, ...]:
    """The nine entries of one 3×3 matrix (rows), refused unless it is a rotation
    (when ``validate``)."""
    if isinstance(R, np.ndarray):
        R = R.tolist()
    try:
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R  # type: ignore[misc]
        ok = not validate or K.is_rotation(r00, r01, r02, r10, r11, r12, r20, r21, r22,
                                           ROTATION_TOL)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected one 3×3 rotation matrix (3 rows of 3 numbers), "
                         f"got {R!r}") from None
    if not ok:
        what = ("contains NaN or infinite values"
                if not all(_isfinite(v) for v in (r00, r01, r02, r10, r11, r12, r20, r21, r22))
                else "not a rotation matrix")
        raise InputError(f"{name}: {what} (expected RᵀR = I within {ROTATION_TOL:g} and "
                         f"det R = +1), got {R!r}")
    return r00, r01, r02, r10, r11, r12, r20, r21, r22

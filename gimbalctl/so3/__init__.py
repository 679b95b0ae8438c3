"""The rotation group SO(3): quaternions, matrices, rotation vectors and Euler angles.

Conventions (the same everywhere in gimbalctl):

* Quaternions are scalar first ``(w, x, y, z)``, Hamilton product, unit norm.
  ``q`` and ``-q`` are the same rotation; conversions to quaternions
  (``matrix_to_quat``, ``rotvec_to_quat``, ``euler_to_quat``) return ``w >= 0``;
  the algebra (multiply, conjugate, normalize) keeps the sign it is given.
  Functions that read a quaternion as a rotation normalise it first.
* A rotation matrix ``R`` maps payload-frame vectors to base-frame vectors.
* Rotation vectors ``r = θ·v`` (radians, unit axis ``v``), ``|r| <= π``.
* Euler sequences use scipy's letters: upper case is intrinsic (``"ZYX"``:
  ``R = Rz(a)·Ry'(b)·Rx''(c)``), lower case extrinsic (``"xyz"``: first about
  fixed x, then y, then z, ``R = Rz(c)·Ry(b)·Rx(a)``). All 12 sequences.
  Angles in radians; the first and third are returned in ``[-π, π]``, the
  middle one in ``[-π/2, π/2]`` (Tait-Bryan) or ``[0, π]`` (proper Euler).

One name per operation. The functions here take float arrays of shape ``(..., 4)``,
``(..., 3, 3)`` or ``(..., 3)`` and broadcast over the leading dimensions. For one rotation
in the control loop, :mod:`gimbalctl.so3.scalar` has the same operations in plain ``math``
(tuples in, tuples out: ``so3.scalar.quat_to_euler(q, "ZYX")``); an array function given
exactly one rotation uses that code, so both give the same numbers.

Bad input raises :class:`gimbalctl.errors.InputError` (a ``ValueError``)
naming the argument: wrong shape, NaN/inf, a zero quaternion, an unknown
sequence, or a matrix that is not a rotation (every entry of ``R·Rᵀ − I``
within 1e-6 and ``det R > 0``; ``validate=False`` skips that check where the
caller knows better). In a batch the message gives the index of the first
offender.

Layout: every formula is written once in ``_kernels`` (plain-float and numpy block form side
by side), the checks and their messages in ``_checks``, the array functions in ``_array`` and
the scalar ones in ``scalar``. Bulk work runs in blocks of 4096 rows so that the
temporaries stay in cache (``benchmarks/bench_so3.py`` compares with scipy in one run).

Euler decomposition follows Bernardes & Viollet (2022), "Quaternion to Euler
angles conversion: a direct, general and computationally efficient method",
without the zeroing of the third angle near gimbal lock that scipy applies
(which costs scipy up to 2.7e-8 rad of round-trip error): the half-difference
angle multiplies only terms that vanish at lock, so keeping it exact makes the
round trip exact everywhere.
"""
from __future__ import annotations

from . import scalar
from ._array import (apply, axis_rotation, check_seq, compose, euler_to_matrix, euler_to_quat,
                     geodesic_distance, inverse, is_rotation, matrix_to_euler, matrix_to_quat,
                     matrix_to_rotvec, quat_conjugate, quat_distance, quat_multiply,
                     quat_normalize, quat_to_euler, quat_to_matrix, quat_to_rotvec,
                     rotvec_to_matrix, rotvec_to_quat)
from ._checks import ROTATION_TOL, SEQUENCES

__all__ = [
    "quat_to_matrix", "matrix_to_quat", "quat_multiply", "quat_conjugate", "quat_normalize",
    "rotvec_to_matrix", "matrix_to_rotvec", "rotvec_to_quat", "quat_to_rotvec",
    "euler_to_matrix", "matrix_to_euler", "euler_to_quat", "quat_to_euler",
    "geodesic_distance", "quat_distance", "compose", "inverse", "apply", "is_rotation", "check_seq",
    "axis_rotation", "SEQUENCES", "ROTATION_TOL", "scalar",
]

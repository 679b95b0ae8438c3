"""What every trajectory reader shares: the keyframe cap, number fields, the check of a file's keyframes.

A reader (one module per format: :mod:`.csvfmt`, :mod:`.tum`, :mod:`.jsonfmt`) turns text into
times, quaternions and the 1-based line of each keyframe, and hands them to :func:`_make`,
which refuses a bad norm or a time that does not increase *naming the file line* before the
:class:`~.model.Trajectory` is built. Readers look :data:`MAX_KEYFRAMES` up here when they
run (``reading.MAX_KEYFRAMES``), so there is one cap to change.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..errors import TrajectoryError
from ..files import excerpt
from .model import NORM_TOL, Trajectory

__all__ = ["MAX_KEYFRAMES"]

#: the most keyframes a trajectory file may have (memory and time of ``check`` grow with it)
MAX_KEYFRAMES = 200_000


def _too_many(text: str, name: str, line: int) -> TrajectoryError:
    """The refusal of a file with more than :data:`MAX_KEYFRAMES` keyframes, at ``line``."""
    lines = text.count("\n") + 1
    return TrajectoryError(f"more than {MAX_KEYFRAMES} keyframes, the most a trajectory may have "
                           f"(this file has {lines} lines); thin it out or split it", file=name, line=line)


def _num(s: str, name: str, line: int, what: str) -> float:
    """The finite number in text field ``s`` (``what`` names the field in a refusal)."""
    s = s.strip()
    if s == "":
        raise TrajectoryError(f"{what}: empty field", file=name, line=line)
    try:
        v = float(s)
    except ValueError:
        raise TrajectoryError(f"{what}: {excerpt(s)} is not a number", file=name, line=line) from None
    if not math.isfinite(v):
        raise TrajectoryError(f"{what}: {excerpt(s)} is not a finite number", file=name, line=line)
    return v


def _make(times: list[float], quats: ArrayLike, name: str, lines: list[int], fmt: str) -> Trajectory:
    """The trajectory of a file's keyframes; a bad norm or time is refused naming its file line."""
    q = np.asarray(quats, dtype=np.float64)
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    for i in range(len(times)):
        if abs(n[i] - 1.0) > NORM_TOL:
            hint = " (zero quaternion)" if n[i] == 0 else ""
            raise TrajectoryError(f"quaternion norm {n[i]:.6g}{hint} is not within {NORM_TOL:g} of 1",
                                  file=name, line=lines[i])
        if i and not times[i] > times[i - 1]:
            raise TrajectoryError(f"time {times[i]!r} s does not increase strictly (line {lines[i - 1]} "
                                  f"has {times[i - 1]!r} s)", file=name, line=lines[i])
    return Trajectory(times, q, name, lines=lines, fmt=fmt)


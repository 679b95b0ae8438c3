"""What every trajectory reader shares: the keyframe cap, number fields, the check of a file's keyframes.

A reader (one module per format: :mod:`.csvfmt`, :mod:`.tum`, :mod:`.jsonfmt`) turns text into
times, quaternions and the 1-based line of each keyframe, and hands them to :func:`_make`,
which refuses a bad norm or a time that does not increase *naming the file line* before the
:class:`~.model.Trajectory` is built. Readers look :data:`MAX_KEYFRAMES` up here when they
run (``reading.MAX_KEYFRAMES``), so there is one cap to change.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Sequence

from numpy.typing import ArrayLike

from ..errors import TrajectoryError
from ..files import excerpt
from .model import Trajectory

if TYPE_CHECKING:
    from .clean import Cleaning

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


def _make(times: Sequence[float | int], quats: ArrayLike, name: str, lines: list[int], fmt: str,
          clean: "Cleaning | None" = None, **unit: Any) -> Trajectory:
    """The trajectory of a file's keyframes by ``clean`` (:func:`.clean.keyframes`: time unit, duplicate
    timestamps, gaps, norms; a refusal names its file line); ``unit``: ``unit=``, ``said=``,
    ``unit_line=`` of :func:`.clean.keyframes`."""
    from .clean import keyframes

    return keyframes(times, quats, name, lines, fmt, clean, **unit)

"""The TUM trajectory reader: ``timestamp tx ty tz qx qy qz qw`` a line.

Whitespace separated, ``#`` comments, blank lines ignored; the quaternion is scalar *last*
(the TUM RGB-D benchmark's order); positions are read (they must be numbers) and ignored.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import TrajectoryError
from ..files import iter_lines
from . import reading
from .kitti import is_kitti_line, read_kitti
from .model import Trajectory

if TYPE_CHECKING:
    from .clean import Cleaning
from .reading import _make, _num, _too_many

__all__ = ["read_tum"]


def read_tum(text: str, name: str, *, euler: str | None = None, degrees: bool | None = None,
             clean: "Cleaning | None" = None) -> Trajectory:
    """The trajectory in TUM ``text`` (``name`` in messages); TUM has no angles, so ``euler`` and
    ``degrees`` do not apply (they are accepted, as by every reader, and ignored)."""
    times: list[float] = []
    quats: list[list[float]] = []
    lines: list[int] = []
    last = 0
    labels = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
    for i, raw in enumerate(iter_lines(text), start=1):
        last = i
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        if not times and len(f) == 12 and is_kitti_line(s):
            return read_kitti(text, name, clean=clean)        # KITTI poses in a .txt: 3×4 matrices
        if len(f) != 8:
            extra = " (commas: is this a CSV file? name it .csv)" if "," in s else ""
            raise TrajectoryError(f"expected 8 fields 'timestamp tx ty tz qx qy qz qw', got {len(f)}{extra}",
                                  file=name, line=i)
        if len(times) >= reading.MAX_KEYFRAMES:
            raise _too_many(text, name, i)
        v = [_num(x, name, i, labels[n]) for n, x in enumerate(f)]
        times.append(v[0])
        quats.append([v[7], v[4], v[5], v[6]])
        lines.append(i)
    if not times:
        raise TrajectoryError("no keyframes (expected lines 'timestamp tx ty tz qx qy qz qw')",
                              file=name, line=max(1, last))
    return _make(times, np.array(quats), name, lines, "tum", clean)

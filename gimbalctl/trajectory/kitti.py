"""KITTI odometry pose files: one pose a line, the 3×4 matrix ``[R | t]`` row-major (12 numbers).

The file carries no times: frame ``k`` is at ``k × FRAME_S`` s (KITTI's camera runs at 10 Hz; the
sequence's ``times.txt`` agrees to a few ms), said in a note. ``R`` maps the left camera's axes into
the first camera's frame: an optical camera (z forward, x right, y down), so play it with
``--pose-frame optical --relative first``. Positions are read (they must be numbers) and ignored; a
matrix further than :data:`ORTHO_TOL` from a rotation is refused naming its line. Detected by content:
a ``.txt`` whose lines have 12 numbers (a TUM file has 8).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import so3
from ..errors import TrajectoryError
from ..files import iter_lines
from . import reading
from .model import Trajectory
from .reading import _make, _num, _too_many

if TYPE_CHECKING:
    from .clean import Cleaning

__all__ = ["read_kitti", "is_kitti_line", "FRAME_S", "ORTHO_TOL"]

FRAME_S = 0.1        # s between frames (10 Hz)
ORTHO_TOL = 1e-4     # |RᵀR − I| (max entry): the files print 6 to 9 significant digits


def is_kitti_line(line: str) -> bool:
    """Whether a (non-comment) line is a KITTI pose: 12 whitespace-separated numbers."""
    f = line.split()
    if len(f) != 12:
        return False
    try:
        for x in f:
            float(x)
    except ValueError:
        return False
    return True


def read_kitti(text: str, name: str, *, euler: str | None = None, degrees: bool | None = None,
               clean: "Cleaning | None" = None) -> Trajectory:
    """The trajectory of KITTI pose ``text`` (``name`` in messages): frame k at k·FRAME_S s."""
    mats: list[list[float]] = []
    lines: list[int] = []
    last = 0
    for i, raw in enumerate(iter_lines(text), start=1):
        last = i
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        if len(f) != 12:
            raise TrajectoryError(f"expected 12 numbers (a 3×4 pose matrix, row-major), got {len(f)}",
                                  file=name, line=i)
        if len(mats) >= reading.MAX_KEYFRAMES:
            raise _too_many(text, name, i)
        mats.append([_num(x, name, i, f"entry {n + 1}") for n, x in enumerate(f)])
        lines.append(i)
    if not mats:
        raise TrajectoryError("no poses (expected lines of 12 numbers: the 3×4 matrix [R | t])",
                              file=name, line=max(1, last))
    R = np.array(mats).reshape(-1, 3, 4)[:, :, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ORTHO_TOL) | (det <= 0))
    if len(bad):
        k = int(bad[0])
        raise TrajectoryError(f"the pose's 3×3 part is not a rotation (|RᵀR − I| = {err[k]:.2g}, det "
                              f"{det[k]:.4g})", file=name, line=lines[k])
    q = so3.matrix_to_quat(R, validate=False)
    out = _make([k * FRAME_S for k in range(len(mats))], q, name, lines, "kitti", clean)
    out.notes = (f"KITTI poses carry no times: frames {FRAME_S:g} s apart (10 Hz)",) + out.notes
    return out

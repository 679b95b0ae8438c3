"""The CSV trajectory reader: a header naming the columns, one keyframe a line.

Comma separated, ``#`` comments, blank lines ignored; the columns (any order, each once) are
the time ``t`` (also ``time`` or ``t_s``, seconds) and exactly one orientation set —
quaternion ``qw,qx,qy,qz``, rotation vector ``rx,ry,rz``, or Euler angles ``yaw,pitch,roll``
/ ``e1,e2,e3`` with the sequence from a ``# euler: SEQ`` line (or ``euler=``) and the unit
from a ``_deg``/``_rad`` suffix (or ``degrees=``); the full rules are in
:mod:`gimbalctl.trajectory`. A CSV without a header is refused: its quaternion order cannot
be known.
"""
from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .. import so3
from ..errors import InputError, TrajectoryError
from ..files import excerpt, iter_lines
from ..interpolate import quat_exp
from . import reading
from .euroc import is_named_header, read_euroc
from .euler import TB_AXIS_NAME, euler_to_quat_continuous
from .model import Trajectory

if TYPE_CHECKING:
    from .clean import Cleaning
from .reading import _make, _num, _too_many

__all__ = ["read_csv"]

_TIME_NAMES = ("t", "time", "t_s", "t_ms", "t_us", "t_ns")

_EULER_RE = re.compile(r"^#\s*euler\s*:\s*(\S*)\s*$", re.IGNORECASE)
_COL_RE = re.compile(r"^(yaw|pitch|roll|e1|e2|e3|rx|ry|rz)(?:_(deg|rad))?$")


_KIND_NAMES = {"quat": "quaternion qw,qx,qy,qz", "rotvec": "rotation vector rx,ry,rz",
               "tb": "Euler yaw,pitch,roll", "e123": "Euler e1,e2,e3"}


def _column_kind(col: str) -> str:
    """Which orientation representation a (known) column name belongs to."""
    if col in ("qw", "qx", "qy", "qz"):
        return "quat"
    base = col.split("_")[0]
    if base in ("rx", "ry", "rz"):
        return "rotvec"
    return "tb" if base in ("yaw", "pitch", "roll") else "e123"


def _is_numeric_row(fields: list[str]) -> bool:
    try:
        for f in fields:
            float(f)
        return True
    except ValueError:
        return False


class _CsvColumns(NamedTuple):
    """What a CSV header says: the time column, the orientation columns (in ``want`` order), units."""
    kind: str
    time: int                 # index of the time column
    idx: list[int]            # indices of the orientation columns, in ``want`` order
    want: tuple[str, ...]     # base names in value order (qw,qx,qy,qz | rx,ry,rz | yaw,pitch,roll | e1,e2,e3)
    scale: list[float]        # radians per unit of each value column


def _csv_header(header: list[str], hline: int, name: str, degrees: bool | None) -> _CsvColumns:
    """Validate a CSV header (everything but the Euler sequence)."""
    seen: dict[str, int] = {}
    for j, col in enumerate(header):
        if col == "":
            raise TrajectoryError(f"header column {j + 1} is empty", file=name, line=hline)
        if col in seen:
            raise TrajectoryError(f"header names column {excerpt(col)} twice", file=name, line=hline)
        seen[col] = j
    tcols = [c for c in header if c in _TIME_NAMES]
    qcols = [c for c in header if c in ("qw", "qx", "qy", "qz")]
    other = [c for c in header if c not in _TIME_NAMES and c not in qcols]
    unknown = [c for c in other if not _COL_RE.match(c)]
    if unknown:
        sep = next((c for c in (";", "\t", " ") if c in unknown[0]), None)
        hint = f" (columns are separated by commas, not {sep!r})" if sep else ""
        raise TrajectoryError(
            f"unknown column {excerpt(unknown[0])}{hint}; expected t and one of: qw,qx,qy,qz | rx,ry,rz | "
            "yaw,pitch,roll (with _deg/_rad and '# euler: SEQ') | e1,e2,e3", file=name, line=hline)
    if len(tcols) != 1:
        raise TrajectoryError("header needs exactly one time column 't' (seconds; or t_ms, t_us, t_ns)" if not tcols else
                              f"header has more than one time column: {', '.join(tcols)}",
                              file=name, line=hline)
    kinds = {_column_kind(c) for c in qcols + other}
    if len(kinds) != 1:
        if not kinds:
            raise TrajectoryError("header has a time column but no orientation columns "
                                  "(qw,qx,qy,qz | rx,ry,rz | yaw,pitch,roll | e1,e2,e3)",
                                  file=name, line=hline)
        raise TrajectoryError("header mixes orientation representations ("
                              f"{', '.join(_KIND_NAMES[k] for k in sorted(kinds))}); use exactly one",
                              file=name, line=hline)
    kind = kinds.pop()
    ti = seen[tcols[0]]
    if kind == "quat":
        missing = [c for c in ("qw", "qx", "qy", "qz") if c not in seen]
        if missing:
            raise TrajectoryError(f"quaternion columns incomplete: missing {', '.join(missing)}",
                                  file=name, line=hline)
        want: tuple[str, ...] = ("qw", "qx", "qy", "qz")
        return _CsvColumns(kind, ti, [seen[c] for c in want], want, [1.0] * 4)
    want = {"rotvec": ("rx", "ry", "rz"), "tb": ("yaw", "pitch", "roll"), "e123": ("e1", "e2", "e3")}[kind]
    have = {c.split("_")[0]: c for c in other}
    if len(have) != len(other):
        raise TrajectoryError("header names the same angle twice (with different units)",
                              file=name, line=hline)
    missing = [w for w in want if w not in have]
    if missing:
        raise TrajectoryError(f"{'rotation vector' if kind == 'rotvec' else 'Euler angle'} columns "
                              f"incomplete: missing {', '.join(missing)}", file=name, line=hline)
    scale = []
    for w in want:
        col = have[w]
        unit = col.split("_")[1] if "_" in col else None
        if unit is None:
            if kind == "rotvec":
                unit = "deg" if degrees else "rad"   # rotation vectors default to radians
            elif degrees is None:
                raise TrajectoryError(f"unit of column {col!r} not declared: name it {col}_deg or "
                                      f"{col}_rad, or pass --in-units deg (or rad)", file=name, line=hline)
            else:
                unit = "deg" if degrees else "rad"
        elif degrees is not None and (unit == "deg") != bool(degrees):
            raise TrajectoryError(f"column {col!r} says {unit} but --in-units {'deg' if degrees else 'rad'} was given",
                                  file=name, line=hline)
        scale.append(math.pi / 180.0 if unit == "deg" else 1.0)
    return _CsvColumns(kind, ti, [seen[have[w]] for w in want], want, scale)


def _csv_sequence(cols: _CsvColumns, seq_decl: tuple[str, int] | None, euler: str | None,
                  name: str, hline: int) -> tuple[str, list[int]]:
    """The Euler sequence of Euler columns and the permutation of the value columns it implies."""
    if seq_decl is None and euler is None:
        raise TrajectoryError("Euler angle columns need the sequence: add a line '# euler: ZYX' "
                              "(or the right sequence) or pass --in-euler ZYX", file=name, line=hline)
    if seq_decl is not None and euler is not None and seq_decl[0] != euler:
        raise TrajectoryError(f"the file declares '# euler: {seq_decl[0]}' but --in-euler {euler} "
                              "was given", file=name, line=seq_decl[1])
    seq = seq_decl[0] if seq_decl is not None else euler
    assert seq is not None
    if cols.kind != "tb":
        return seq, [0, 1, 2]
    axes = ["xyz".index(c) for c in seq.lower()]
    if len(set(axes)) != 3:
        raise TrajectoryError(f"yaw,pitch,roll columns need a Tait-Bryan sequence (three "
                              f"different axes), not {seq}; use columns e1,e2,e3", file=name, line=hline)
    return seq, [cols.want.index(TB_AXIS_NAME[a]) for a in axes]


def read_csv(text: str, name: str, *, euler: str | None = None, degrees: bool | None = None,
             clean: "Cleaning | None" = None) -> Trajectory:
    """The trajectory in CSV ``text`` (``name`` in messages); ``euler``/``degrees`` as in
    :func:`~gimbalctl.trajectory.read_trajectory`."""
    seq_decl: tuple[str, int] | None = None
    header: list[str] | None = None
    cols: _CsvColumns | None = None
    order: tuple[str, list[int]] | None = None     # Euler sequence and column permutation, once known
    hline = last = 0
    times: list[float] = []
    values: list[list[float]] = []
    lines_out: list[int] = []
    for i, raw in enumerate(iter_lines(text), start=1):
        last = i
        s = raw.strip()
        if not s:
            continue
        if s.startswith("#"):
            if header is None and hline == 0 and seq_decl is None and is_named_header(s):
                return read_euroc(text, name, clean=clean)    # EuRoC: the header is a '#' line
            m = _EULER_RE.match(s)
            if m:
                seq = m.group(1)
                try:
                    so3.check_seq(seq)
                except InputError:
                    raise TrajectoryError(
                        f"unknown Euler sequence {excerpt(seq)} in '# euler:' line; expected 3 axis "
                        "letters like ZYX (upper case intrinsic) or zyx (lower case extrinsic)",
                        file=name, line=i) from None
                if seq_decl is not None and seq_decl[0] != seq:
                    raise TrajectoryError(f"second '# euler:' line says {seq} but line {seq_decl[1]} "
                                          f"said {seq_decl[0]}", file=name, line=i)
                seq_decl = (seq, i)
            continue
        if header is None and not times and hline == 0 and is_named_header(s):
            return read_euroc(text, name, clean=clean)        # EuRoC / rostopic: their own header
        fields = [f.strip() for f in s.split(",")]
        if header is None:
            if _is_numeric_row(fields):
                raise TrajectoryError(
                    "no header: the first line is numbers, so the column order (and the "
                    "quaternion order) cannot be known; add a header such as 't,qw,qx,qy,qz'",
                    file=name, line=i)
            header, hline = fields, i
            cols = _csv_header(header, hline, name, degrees)
            if cols.kind in ("tb", "e123") and (seq_decl is not None or euler is not None):
                order = _csv_sequence(cols, seq_decl, euler, name, hline)
            continue
        assert cols is not None
        if len(fields) != len(header):
            raise TrajectoryError(f"expected {len(header)} fields as in the header (line {hline}), got "
                                  f"{len(fields)}", file=name, line=i)
        if len(times) >= reading.MAX_KEYFRAMES:
            raise _too_many(text, name, i)
        times.append(_num(fields[cols.time], name, i, f"column {header[cols.time]!r}"))
        values.append([_num(fields[j], name, i, f"column {header[j]!r}") for j in cols.idx])
        lines_out.append(i)
    if header is None or cols is None:
        raise TrajectoryError("empty: no header and no keyframes; expected a header such as "
                              "'t,qw,qx,qy,qz'", file=name, line=max(1, last))
    if cols.kind in ("tb", "e123") and order is None:
        order = _csv_sequence(cols, seq_decl, euler, name, hline)
    if not times:
        raise TrajectoryError("header but no keyframes", file=name, line=hline)
    arr = np.array(values)
    if cols.kind == "quat":
        quats = arr
    elif cols.kind == "rotvec":
        quats = quat_exp(arr * np.array(cols.scale))
    else:
        assert order is not None
        seq, perm = order
        quats = euler_to_quat_continuous(arr[:, perm] * np.array(cols.scale)[perm], seq)
    tname = header[cols.time]
    said = tname[2:] if tname.startswith("t_") else None
    return _make(times, quats, name, lines_out, "csv", clean, said=said, unit_line=hline)

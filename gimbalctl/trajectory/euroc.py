"""Dataset CSV files read as they are: EuRoC/ASL ground truth and ``rostopic echo -p`` CSV.

Recognised by the header (:func:`is_named_header`), which names every column, units in brackets:

* EuRoC/ASL: ``#timestamp, p_RS_R_x [m], …, q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1],
  …`` — the header is the first line and starts with ``#``; the time is in nanoseconds (the
  ground-truth files do not say so; the sensor files say ``#timestamp [ns]``, which is read as said);
* ``rostopic echo -p`` of a pose or IMU topic: ``%time, field.header.stamp, …, field.pose.orientation.x,
  …`` — nanoseconds; ``field.header.stamp`` (the message's stamp) is preferred to ``%time`` (receipt).

The orientation is the one complete group of quaternion columns named ``q…_w, q…_x, q…_y, q…_z`` or
``….orientation.{w,x,y,z}`` (any order, scalar position taken from the names); every other column
(positions, velocities, biases, covariances) is ignored by name. A header with no or two complete
quaternion groups is refused naming them. Spaces after commas, CRLF line ends and ``#`` lines after
the header are accepted. Integer stamps are kept exact (1.4e18 ns has more digits than a double).
"""
from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from ..errors import TrajectoryError
from ..files import excerpt, iter_lines
from . import reading
from .model import Trajectory
from .reading import _make, _num, _too_many

if TYPE_CHECKING:
    from .clean import Cleaning

__all__ = ["read_euroc", "write_euroc", "is_named_header"]

_FIELD_RE = re.compile(r"^\s*(.*?)\s*(?:\[([^\]]*)\])?\s*$")
_QUAT_RE = re.compile(r"^(q.*?|.*orientation|.*quaternion)[._]?([wxyz])$", re.IGNORECASE)
_TIME_PREFER = ("timestamp", "field.header.stamp", "%time")
_UNITS = {"ns": "ns", "us": "us", "µs": "us", "ms": "ms", "s": "s"}


def _fields(line: str) -> list[tuple[str, str | None]]:
    """``(name, unit)`` of each comma-separated header field (``#`` of the first one dropped)."""
    s = line.strip()
    if s.startswith("#"):
        s = s[1:]
    out = []
    for f in s.split(","):
        m = _FIELD_RE.match(f)
        assert m is not None
        out.append((m.group(1), m.group(2)))
    return out


def is_named_header(line: str) -> bool:
    """Whether ``line`` (the first non-blank line of a file) is a header this reader reads: EuRoC's
    ``#timestamp…`` or rostopic's ``%time,…``, with commas."""
    s = line.strip()
    if "," not in s:
        return False
    first = _fields(s)[0][0].lower()
    return (s.startswith("#") and first == "timestamp") or (first == "%time" and not s.startswith("#"))


def read_euroc(text: str, name: str, *, euler: str | None = None, degrees: bool | None = None,
               clean: "Cleaning | None" = None) -> Trajectory:
    """The trajectory in EuRoC/rostopic CSV ``text`` (``name`` in messages); quaternion columns only, so
    ``euler`` and ``degrees`` do not apply."""
    header: list[tuple[str, str | None]] | None = None
    hline = last = 0
    ti = 0
    qi: list[int] = []
    said: str | None = None
    times: list[float | int] = []
    quats: list[list[float]] = []
    lines: list[int] = []
    for i, raw in enumerate(iter_lines(text), start=1):
        last = i
        s = raw.strip()
        if not s:
            continue
        if header is None:
            if not is_named_header(s):
                raise TrajectoryError("expected a header '#timestamp, …, q_RS_w [], q_RS_x [], …' (EuRoC) or "
                                      f"'%time, …' (rostopic), got {excerpt(s)}", file=name, line=i)
            header, hline = _fields(s), i
            ti, qi, said = _columns(header, name, i)
            continue
        if s.startswith("#"):
            continue
        f = s.split(",")
        if len(f) != len(header):
            raise TrajectoryError(f"expected {len(header)} fields as in the header (line {hline}), got {len(f)}",
                                  file=name, line=i)
        if len(times) >= reading.MAX_KEYFRAMES:
            raise _too_many(text, name, i)
        ts = f[ti].strip()
        times.append(int(ts) if ts.isdigit() else _num(ts, name, i, f"column {header[ti][0]!r}"))
        quats.append([_num(f[j], name, i, f"column {header[j][0]!r}") for j in qi])
        lines.append(i)
    if header is None:
        raise TrajectoryError("empty: no header and no samples", file=name, line=max(1, last))
    if not times:
        raise TrajectoryError("header but no samples", file=name, line=hline)
    tr = _make(times, np.array(quats), name, lines, "euroc", clean, unit="ns", said=said, unit_line=hline)
    if any(n.lower() == "%time" or n.lower().startswith("field.") for n, _ in header):
        tr.provenance["dialect"] = "rostopic echo -p CSV"      # read as EuRoC's kind; named as what it is
    return tr


def _columns(header: list[tuple[str, str | None]], name: str, line: int) -> tuple[int, list[int], str | None]:
    """The time column, the quaternion columns (w, x, y, z) and the time unit the header says."""
    names = [n.lower() for n, _ in header]
    ti = next((names.index(t) for t in _TIME_PREFER if t in names), None)
    if ti is None:
        raise TrajectoryError("no time column (timestamp, %time or field.header.stamp)", file=name, line=line)
    unit = header[ti][1]
    said = None
    if unit:
        said = _UNITS.get(unit.strip().lower())
        if said is None:
            raise TrajectoryError(f"time column unit [{excerpt(unit)}]: expected ns, us, ms or s",
                                  file=name, line=line)
    groups: dict[str, dict[str, int]] = {}
    for j, n in enumerate(names):
        m = _QUAT_RE.match(n)
        if m:
            groups.setdefault(m.group(1).rstrip("._"), {})[m.group(2).lower()] = j
    full = {g: c for g, c in groups.items() if len(c) == 4}
    if len(full) != 1:
        what = ("no quaternion columns (q…_w, q…_x, q…_y, q…_z or ….orientation.w, …)" if not full else
                f"more than one quaternion ({', '.join(sorted(full))}): cannot tell which is the orientation")
        raise TrajectoryError(what, file=name, line=line)
    cols = next(iter(full.values()))
    return ti, [cols[c] for c in "wxyz"], said


def write_euroc(traj: Trajectory, *, euler: str | None, degrees: bool, rotvec: bool, winding: str) -> str:
    """EuRoC ground-truth CSV: zero positions, ``q_RS_*`` (w, x, y, z); times in integer nanoseconds
    when every time is a whole number of them (as EuRoC writes), else ``#timestamp [s]`` in full
    precision (so a round trip is exact either way)."""
    if euler is not None or rotvec:
        raise TrajectoryError("EuRoC CSV holds quaternions only (no --out-euler / --out-rotvec)")
    times = traj.times.tolist()
    prov = getattr(traj, "provenance", {}) or {}
    origin = 0
    if "file_start_stamp" in prov:     # times from the file's first integer stamp: put it back exactly
        origin = int(prov["file_start_stamp"]) * {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}[prov["time_unit"]]
    ns = [round(t * 1e9) for t in times]
    exact = all(n / 1e9 == t for n, t in zip(ns, times))
    if exact:
        stamps = [str(origin + n) for n in ns]
    else:
        stamps = [repr(t + origin / 1e9) for t in times]
    out = [f"#timestamp [{'ns' if exact else 's'}],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
           "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for t, q in zip(stamps, traj.quats.tolist()):
        out.append(f"{t},0,0,0," + ",".join(repr(x) for x in q))
    return "\n".join(out) + "\n"

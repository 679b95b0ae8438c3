"""Timed orientation trajectories and their files (CSV, TUM, JSON).

A :class:`Trajectory` is a list of keyframes: times in seconds (strictly
increasing) and unit quaternions ``(w, x, y, z)`` (scalar first, Hamilton).
Quaternion signs are kept as read: with ``winding="follow"`` they decide which
way a turn of more than 180° goes (see :mod:`gimbalctl.interpolate`). Readers
of Euler angles and rotation vectors build sign-continuous quaternions, so
the winding of the angles survives.

File formats
------------
**CSV** — comma separated, one header line naming the columns, ``#`` comments,
blank lines ignored. Columns (any order, each once):

* time: ``t`` (also ``time`` or ``t_s``), seconds;
* and exactly one orientation set:

  - quaternion ``qw,qx,qy,qz`` (named, so ``qx,qy,qz,qw`` is just as clear);
  - rotation vector ``rx,ry,rz`` (radians unless ``degrees=True``; or named
    ``rx_deg,…`` / ``rx_rad,…``);
  - Euler angles, with the sequence declared by a comment line
    ``# euler: ZYX`` or the ``euler=`` argument (scipy's letters: upper case
    intrinsic, lower case extrinsic) and the unit by a ``_deg``/``_rad`` suffix
    on every angle column or the ``degrees=`` argument. Columns are either
    ``yaw,pitch,roll`` — the angles about z, y and x, placed by the sequence's
    axes (Tait-Bryan sequences only) — or ``e1,e2,e3``, the sequence's first,
    second and third angle (any sequence).

  A CSV without a header is refused: its quaternion order cannot be known.

**TUM** — ``timestamp tx ty tz qx qy qz qw`` per line, whitespace separated,
``#`` comments; scalar *last*; positions are read (must be numbers) and ignored.

**JSON** — either a list of keyframes or an object::

    {"format": "gimbalctl-trajectory", "version": 1,
     "description": "optional text",
     "euler": "ZYX", "degrees": true,          # only for "angles" keyframes
     "keyframes": [{"t": 0.0, "q": [w, x, y, z]}, ...]}

  Each keyframe has ``"t"`` (s) and exactly one of ``"q"`` (scalar first),
  ``"rotvec"`` (rad) or ``"angles"`` (Euler, needs ``"euler"`` and the unit).

Validation, for every format: a known header / schema; finite numbers;
quaternion norms within 1e-3 of 1 are normalised, others refused; times
strictly increasing; at least one keyframe. Every refusal is a
:class:`~gimbalctl.errors.TrajectoryError` with the file and the 1-based line.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import reprlib
import sys
from json.decoder import JSONArray, JSONObject
from json.scanner import py_make_scanner
from pathlib import Path
from typing import Any, Literal, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import so3
from .errors import InputError, TrajectoryError
from .files import MAX_TRAJECTORY_BYTES, decode_utf8, excerpt, iter_lines, read_user_bytes
from .interpolate import Spline, quat_exp

__all__ = [
    "Trajectory", "read_trajectory", "write_trajectory", "parse_trajectory",
    "format_trajectory", "detect_format", "euler_angles", "euler_to_quat_continuous",
    "FORMATS", "NORM_TOL", "Peaks", "write_output", "MAX_KEYFRAMES", "MAX_JSON_DEPTH",
]

Array = NDArray[np.float64]
Fmt = Literal["csv", "tum", "json"]
FORMATS: tuple[str, ...] = ("csv", "tum", "json")
#: quaternion norms within this of 1 are normalised; others are refused
NORM_TOL = 1e-3
_SUFFIX_FMT = {".csv": "csv", ".tum": "tum", ".txt": "tum", ".json": "json"}
_TIME_NAMES = ("t", "time", "t_s")
_TB_AXIS_NAME = {2: "yaw", 1: "pitch", 0: "roll"}   # axis index -> Tait-Bryan name


# --------------------------------------------------------------------------- Euler helpers

def euler_to_quat_continuous(angles: ArrayLike, seq: str) -> Array:
    """Quaternions (..., 4) of Euler angles (rad) *without* sign canonicalisation.

    The product of the three half-angle quaternions is a continuous function
    of the angles, so angles that wind (0°, 190°, 380° of yaw) give
    quaternions whose signs carry the winding.
    """
    so3.check_seq(seq)
    a = np.asarray(angles, dtype=np.float64)
    intrinsic = seq.isupper()
    axes = ["xyz".index(c) for c in seq.lower()]
    order = (0, 1, 2) if intrinsic else (2, 1, 0)
    q = np.zeros(a.shape[:-1] + (4,))
    q[..., 0] = 1.0
    for n in order:
        e = np.zeros(a.shape[:-1] + (4,))
        e[..., 0] = np.cos(0.5 * a[..., n])
        e[..., 1 + axes[n]] = np.sin(0.5 * a[..., n])
        q = so3.quat_multiply(q, e)
    return q


def _nearest_euler(prev: tuple[float, float, float] | None, q: Sequence[float], seq: str,
                   proper: bool) -> tuple[float, float, float]:
    """The Euler triple of ``q`` nearest ``prev`` (both branches, 2π shifts, lock split)."""
    a, b, c = so3.scalar.quat_to_euler(tuple(float(x) for x in q), seq)  # type: ignore[arg-type]
    if prev is None:
        return (a, b, c)
    pi, two_pi = math.pi, 2.0 * math.pi
    cands = [(a, b, c), (a + pi, (-b if proper else pi - b), c + pi)]
    locks = (0.0, pi) if proper else (-0.5 * pi, 0.5 * pi)
    if min(abs(b - m) for m in locks) < 1e-9:
        # at gimbal lock only a ± c is fixed: keep the previous first angle if that reproduces q
        qn = tuple(float(x) for x in q)
        for sgn in (1.0, -1.0):
            trial = (prev[0], b, c + sgn * (prev[0] - a))
            qt = so3.scalar.euler_to_quat(trial, seq)
            dot = abs(qt[0] * qn[0] + qt[1] * qn[1] + qt[2] * qn[2] + qt[3] * qn[3])
            if dot > 1.0 - 1e-15:
                cands.insert(0, trial)
                break
    best: tuple[float, float, float] = cands[0]
    best_d = math.inf
    for ca, cb, cc in cands:
        sa = ca + two_pi * round((prev[0] - ca) / two_pi)
        sb = cb + two_pi * round((prev[1] - cb) / two_pi)
        sc = cc + two_pi * round((prev[2] - cc) / two_pi)
        dd = (sa - prev[0]) ** 2 + (sb - prev[1]) ** 2 + (sc - prev[2]) ** 2
        if dd < best_d - 1e-12:
            best, best_d = (sa, sb, sc), dd
    return best


def euler_angles(quats: ArrayLike, seq: str, *, continuous: bool = True,
                 winding: str = "short") -> Array:
    """Euler angles (N, 3) in radians of keyframe quaternions (N, 4) in sequence ``seq``.

    With ``continuous`` (default) the angles are tracked along the geodesic
    from each keyframe to the next (in steps under 60°; ``winding`` "short" or
    "follow" as in :class:`~gimbalctl.interpolate.Spline`): each keyframe gets,
    among the triples that give its rotation (both branches, any multiple of
    2π per angle), the one nearest the tracked angles; at gimbal lock the free
    split keeps the previous first angle. So Euler keyframes that wind (0°,
    190°, 380° of yaw) come back as they went in. The first row has the
    principal values of :func:`gimbalctl.so3.quat_to_euler`. Without
    ``continuous``: principal values only.
    """
    from .interpolate import quat_log, _check_winding
    _check_winding(winding)
    so3.check_seq(seq)
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    if not continuous or len(q) < 2:
        return so3.quat_to_euler(q, seq)
    proper = seq[0].lower() == seq[2].lower()
    steps = quat_log(so3.quat_multiply(so3.quat_conjugate(q[:-1]), q[1:]), winding)  # type: ignore[arg-type]
    out = np.empty((len(q), 3))
    prev = _nearest_euler(None, q[0], seq, proper)
    out[0] = prev
    for n in range(1, len(q)):
        r = steps[n - 1]
        ang = float(np.sqrt(r @ r))
        m = int(math.ceil(ang / (math.pi / 3)))
        if m > 1:
            sub = so3.quat_multiply(q[n - 1], quat_exp(np.outer(np.arange(1, m) / m, r)))
            for qs in sub:
                prev = _nearest_euler(prev, qs, seq, proper)
        prev = _nearest_euler(prev, q[n], seq, proper)
        out[n] = prev
    return out


# --------------------------------------------------------------------------- Trajectory

class Peaks(NamedTuple):
    """Peaks of an interpolated trajectory: rad/s, rad/s², and the times (s) they occur."""
    speed: float
    acceleration: float
    speed_time: float
    acceleration_time: float


class Trajectory:
    """Timed keyframes: ``times`` (N,) strictly increasing seconds, ``quats`` (N, 4) unit (w, x, y, z).

    ``source`` names where it came from (a path, for messages); ``lines`` the
    1-based file line of each keyframe when read from a file. Quaternions
    with norms within 1e-3 of 1 are normalised; others, non-finite values,
    non-increasing times or zero keyframes raise
    :class:`~gimbalctl.errors.TrajectoryError`.
    """

    def __init__(self, times: ArrayLike, quats: ArrayLike, source: str | os.PathLike | None = None,
                 *, lines: Sequence[int] | None = None, fmt: str | None = None):
        src = None if source is None else os.fspath(source)
        try:
            t = np.array(times, dtype=np.float64).reshape(-1)
            q = np.array(quats, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise TrajectoryError(f"times and quaternions must be numbers: {e}", file=src) from None
        ln = list(lines) if lines is not None else None

        def fail(msg: str, i: int | None = None) -> TrajectoryError:
            line = ln[i] if (ln is not None and i is not None and i < len(ln)) else None
            where = "" if line is not None or i is None else f"keyframe {i}: "
            return TrajectoryError(where + msg, file=src, line=line)

        if len(t) == 0:
            raise fail("no keyframes: a trajectory needs at least one")
        if q.shape != (len(t), 4):
            raise fail(f"expected {len(t)} quaternions of shape ({len(t)}, 4), got shape {q.shape}")
        if ln is not None and len(ln) != len(t):
            raise fail(f"lines: expected {len(t)} line numbers, got {len(ln)}")
        for i in range(len(t)):
            if not math.isfinite(t[i]):
                raise fail(f"time {t[i]!r} is not finite", i)
            if not np.isfinite(q[i]).all():
                raise fail(f"quaternion {q[i].tolist()} is not finite", i)
        n = np.sqrt(np.einsum("ij,ij->i", q, q))
        for i in np.nonzero(np.abs(n - 1.0) > NORM_TOL)[0]:
            raise fail(f"quaternion norm {n[i]:.6g} is not within {NORM_TOL:g} of 1 "
                       f"(a unit quaternion (w, x, y, z) is expected)", int(i))
        for i in np.nonzero(np.diff(t) <= 0)[0]:
            raise fail(f"time {t[i + 1]!r} s does not increase strictly (previous keyframe at "
                       f"{t[i]!r} s)", int(i) + 1)
        q = q / n[:, None]
        t.setflags(write=False)
        q.setflags(write=False)
        self._t = t
        self._q = q
        self.source: str | None = src
        self.lines: tuple[int, ...] | None = tuple(ln) if ln is not None else None
        self.fmt: str | None = fmt
        self._splines: dict[tuple[str, str], Spline] = {}

    # constructors ------------------------------------------------------------------------

    @classmethod
    def from_euler(cls, times: ArrayLike, angles: ArrayLike, seq: str, *, degrees: bool = False,
                   source: str | None = None) -> "Trajectory":
        """Keyframes from Euler angles (N, 3) in ``seq``; sign-continuous quaternions."""
        a = np.asarray(angles, dtype=np.float64)
        if degrees:
            a = np.deg2rad(a)
        return cls(times, euler_to_quat_continuous(a, seq), source)

    @classmethod
    def from_rotvec(cls, times: ArrayLike, rotvecs: ArrayLike, *, source: str | None = None) -> "Trajectory":
        """Keyframes from rotation vectors (N, 3) in radians (any length; winding kept)."""
        return cls(times, quat_exp(np.asarray(rotvecs, dtype=np.float64)), source)

    # properties --------------------------------------------------------------------------

    @property
    def times(self) -> Array:
        """Keyframe times (N,), seconds, read-only."""
        return self._t

    @property
    def quats(self) -> Array:
        """Keyframe quaternions (N, 4), (w, x, y, z), unit, signs as read; read-only."""
        return self._q

    @property
    def duration(self) -> float:
        """Last minus first keyframe time, seconds."""
        return float(self._t[-1] - self._t[0])

    @property
    def start(self) -> float:
        return float(self._t[0])

    @property
    def end(self) -> float:
        return float(self._t[-1])

    def __len__(self) -> int:
        return len(self._t)

    def __repr__(self) -> str:
        src = f", source={self.source!r}" if self.source else ""
        return f"Trajectory({len(self)} keyframes, {self.duration:g} s{src})"

    def line_of(self, index: int) -> int | None:
        """File line (1-based) of keyframe ``index``, when known."""
        return self.lines[index] if self.lines is not None else None

    # interpolation -----------------------------------------------------------------------

    def spline(self, boundary: str = "rest", winding: str = "short") -> Spline:
        """A new :class:`~gimbalctl.interpolate.Spline` through the keyframes (times as in the file)."""
        return Spline(self._t, self._q, boundary=boundary, winding=winding)  # type: ignore[arg-type]

    def _cached(self, boundary: str, winding: str) -> Spline:
        key = (boundary, winding)
        s = self._splines.get(key)
        if s is None:
            s = self._splines[key] = self.spline(boundary, winding)
        return s

    def sample(self, rate_hz: float, boundary: str = "rest",
               winding: str = "short") -> tuple[Array, Array]:
        """Sample the spline at ``rate_hz``: times ``t0 + n/rate_hz``, n = 0 … ceil(duration·rate).

        Returns ``(t, quats)``: a uniform grid starting at the first keyframe;
        the last sample is at or just after the last keyframe and equals it.
        """
        rate = float(rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"rate_hz: expected a positive finite number, got {rate_hz!r}")
        n = int(math.ceil(self.duration * rate - 1e-9))
        t = self._t[0] + np.arange(n + 1) / rate
        return t, self._cached(boundary, winding).orientation(t)

    def peaks(self, boundary: str = "rest", winding: str = "short",
              samples: int | None = None) -> "Peaks":
        """Peak angular speed (rad/s) and acceleration (rad/s²) of the interpolated trajectory.

        Dense sampling of the spline: at least 64 samples per segment and 4000
        overall (at most about 10⁶), knots included. Returns a :class:`Peaks`.
        """
        if len(self) < 2:
            return Peaks(0.0, 0.0, self.start, self.start)
        s = self._cached(boundary, winding)
        if samples is None:
            samples = min(10 ** 6, max(4000, 64 * (len(self) - 1)))
        per = max(2, samples // (len(self) - 1))
        tau = np.linspace(0.0, 1.0, per)
        t = (self._t[:-1, None] + np.diff(self._t)[:, None] * tau[None, :]).reshape(-1)
        w = s.angular_velocity(t)
        a = s.angular_acceleration(t)
        ws = np.sqrt(np.einsum("ij,ij->i", w, w))
        acc = np.sqrt(np.einsum("ij,ij->i", a, a))
        iw, ia = int(np.argmax(ws)), int(np.argmax(acc))
        return Peaks(float(ws[iw]), float(acc[ia]), float(t[iw]), float(t[ia]))

    def euler(self, seq: str, *, degrees: bool = False, continuous: bool = True,
              winding: str = "short") -> Array:
        """Keyframe Euler angles (N, 3) in ``seq``, rad or degrees (see :func:`euler_angles`)."""
        a = euler_angles(self._q, seq, continuous=continuous, winding=winding)
        return np.rad2deg(a) if degrees else a


# --------------------------------------------------------------------------- reading

#: the most keyframes a trajectory file may have (memory and time of ``check`` grow with it)
MAX_KEYFRAMES = 200_000
#: the deepest nesting of JSON arrays/objects read (a trajectory needs 3)
MAX_JSON_DEPTH = 32


def detect_format(path: str | os.PathLike, text: str | None = None) -> str:
    """``csv``, ``tum`` or ``json`` from the file suffix, else from the content."""
    suffix = Path(path).suffix.lower()
    if suffix in _SUFFIX_FMT:
        return _SUFFIX_FMT[suffix]
    if text is not None:
        for raw in iter_lines(text):
            line = raw.strip()
            if not line:
                continue
            if line[0] in "[{":
                return "json"
            if line.startswith("#"):
                continue
            return "csv" if "," in line else "tum"
    raise TrajectoryError(f"cannot tell the format from suffix {excerpt(suffix)} or the content; "
                          "use .csv, .tum/.txt or .json, or name it (fmt=/--from)", file=os.fspath(path))


def _check_fmt(fmt: str) -> str:
    if fmt not in FORMATS:
        raise InputError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    return fmt


def read_trajectory(path: str | os.PathLike, *, fmt: str | None = None, euler: str | None = None,
                    degrees: bool | None = None) -> Trajectory:
    """Read a trajectory file (format from ``fmt``, else the suffix, else the content).

    ``euler``: Euler sequence for Euler-angle columns (when the file has no
    ``# euler:`` line; a different one is refused). ``degrees``: unit of angle
    columns without a ``_deg``/``_rad`` suffix. ``path`` ``"-"`` reads stdin.
    Only regular files of at most :data:`~gimbalctl.files.MAX_TRAJECTORY_BYTES`
    bytes and :data:`MAX_KEYFRAMES` keyframes are read.
    """
    name = os.fspath(path)

    def error(message: str, *, line: int | None = None) -> TrajectoryError:
        return TrajectoryError(message, file=name, line=line)

    data = read_user_bytes(name, what="trajectory file", limit=MAX_TRAJECTORY_BYTES, error=error)
    text = decode_utf8(data, what="trajectory file", error=error)
    del data
    if fmt is None:
        fmt = detect_format(name, text) if name != "-" else detect_format("x", text)
    return parse_trajectory(text, fmt=fmt, name=name, euler=euler, degrees=degrees)


def parse_trajectory(text: str, *, fmt: str, name: str = "<string>", euler: str | None = None,
                     degrees: bool | None = None) -> Trajectory:
    """Parse trajectory ``text`` in format ``fmt``; ``name`` is used in error messages."""
    _check_fmt(fmt)
    if euler is not None:
        try:
            so3.check_seq(euler)
        except InputError as e:
            raise TrajectoryError(f"--euler: {e}", file=name) from None
    if fmt == "csv":
        return _read_csv(text, name, euler, degrees)
    if fmt == "tum":
        return _read_tum(text, name)
    return _read_json(text, name, euler, degrees)


def _too_many(text: str, name: str, line: int) -> TrajectoryError:
    lines = text.count("\n") + 1
    return TrajectoryError(f"more than {MAX_KEYFRAMES} keyframes, the most a trajectory may have "
                           f"(this file has {lines} lines); thin it out or split it", file=name, line=line)


def _num(s: str, name: str, line: int, what: str) -> float:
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
        raise TrajectoryError("header needs exactly one time column 't' (seconds)" if not tcols else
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
                                      f"{col}_rad, or pass degrees (--degrees)", file=name, line=hline)
            else:
                unit = "deg" if degrees else "rad"
        elif degrees is not None and (unit == "deg") != bool(degrees):
            raise TrajectoryError(f"column {col!r} says {unit} but degrees={degrees} was given",
                                  file=name, line=hline)
        scale.append(math.pi / 180.0 if unit == "deg" else 1.0)
    return _CsvColumns(kind, ti, [seen[have[w]] for w in want], want, scale)


def _csv_sequence(cols: _CsvColumns, seq_decl: tuple[str, int] | None, euler: str | None,
                  name: str, hline: int) -> tuple[str, list[int]]:
    """The Euler sequence of Euler columns and the permutation of the value columns it implies."""
    if seq_decl is None and euler is None:
        raise TrajectoryError("Euler angle columns need the sequence: add a line '# euler: ZYX' "
                              "(or the right sequence) or pass euler (--euler)", file=name, line=hline)
    if seq_decl is not None and euler is not None and seq_decl[0] != euler:
        raise TrajectoryError(f"the file declares '# euler: {seq_decl[0]}' but euler={euler!r} "
                              "was given", file=name, line=seq_decl[1])
    seq = seq_decl[0] if seq_decl is not None else euler
    assert seq is not None
    if cols.kind != "tb":
        return seq, [0, 1, 2]
    axes = ["xyz".index(c) for c in seq.lower()]
    if len(set(axes)) != 3:
        raise TrajectoryError(f"yaw,pitch,roll columns need a Tait-Bryan sequence (three "
                              f"different axes), not {seq}; use columns e1,e2,e3", file=name, line=hline)
    return seq, [cols.want.index(_TB_AXIS_NAME[a]) for a in axes]


def _read_csv(text: str, name: str, euler: str | None, degrees: bool | None) -> Trajectory:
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
        if len(times) >= MAX_KEYFRAMES:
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
    return _make(times, quats, name, lines_out, "csv")


def _make(times: list[float], quats: ArrayLike, name: str, lines: list[int], fmt: str) -> Trajectory:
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


def _read_tum(text: str, name: str) -> Trajectory:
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
        if len(f) != 8:
            extra = " (commas: is this a CSV file? name it .csv)" if "," in s else ""
            raise TrajectoryError(f"expected 8 fields 'timestamp tx ty tz qx qy qz qw', got {len(f)}{extra}",
                                  file=name, line=i)
        if len(times) >= MAX_KEYFRAMES:
            raise _too_many(text, name, i)
        v = [_num(x, name, i, labels[n]) for n, x in enumerate(f)]
        times.append(v[0])
        quats.append([v[7], v[4], v[5], v[6]])
        lines.append(i)
    if not times:
        raise TrajectoryError("no keyframes (expected lines 'timestamp tx ty tz qx qy qz qw')",
                              file=name, line=max(1, last))
    return _make(times, np.array(quats), name, lines, "tum")


# ---- JSON with line numbers ---------------------------------------------------------------

class _JObj(dict):  # type: ignore[type-arg]
    line: int = 0


class _JList(list):  # type: ignore[type-arg]
    line: int = 0


class _OutOfRange(float):
    """A JSON number beyond a double's range (its value ±inf); ``literal`` is its text."""
    literal: str = ""


class _LineDecoder(json.JSONDecoder):
    """A JSON decoder whose objects and arrays remember the line they start on.

    It refuses, as a TrajectoryError naming the line, nesting deeper than
    :data:`MAX_JSON_DEPTH` and more arrays, objects or numbers than
    :data:`MAX_KEYFRAMES` keyframes need; numbers beyond a double's range
    become :class:`_OutOfRange` (never an int too long to convert).
    """

    def __init__(self, text: str, name: str):
        super().__init__(parse_int=self._int, parse_float=self._float)
        self._text, self._name = text, name
        self._pos, self._line = 0, 1     # the last position looked up and its line (lookups move forward)
        self._depth = 0
        self._nodes = 0                  # arrays and objects
        self._numbers = 0

        def enter(end: int) -> int:
            line = self._line_of(end - 1)
            self._depth += 1
            self._nodes += 1
            if self._depth > MAX_JSON_DEPTH:
                raise TrajectoryError(f"invalid JSON: nested deeper than {MAX_JSON_DEPTH} levels",
                                      file=name, line=line)
            if self._nodes > 2 * MAX_KEYFRAMES + 2:
                raise TrajectoryError(f"more than {2 * MAX_KEYFRAMES + 2} JSON arrays and objects: "
                                      f"a trajectory has at most {MAX_KEYFRAMES} keyframes",
                                      file=name, line=line)
            return line

        def parse_object(s_and_end: Any, *args: Any, **kw: Any) -> Any:
            line = enter(s_and_end[1])
            try:
                obj, new_end = JSONObject(s_and_end, *args, **kw)
            finally:
                self._depth -= 1
            o = _JObj(obj)
            o.line = line
            return o, new_end

        def parse_array(s_and_end: Any, scan_once: Any) -> Any:
            line = enter(s_and_end[1])
            try:
                arr, new_end = JSONArray(s_and_end, scan_once)
            finally:
                self._depth -= 1
            a = _JList(arr)
            a.line = line
            return a, new_end

        self.parse_object = parse_object
        self.parse_array = parse_array
        self.scan_once = py_make_scanner(self)

    def _line_of(self, pos: int) -> int:
        if pos >= self._pos:
            self._line += self._text.count("\n", self._pos, pos)
            self._pos = pos
            return self._line
        return self._text.count("\n", 0, pos) + 1

    def _count_number(self) -> None:
        self._numbers += 1
        if self._numbers > 8 * MAX_KEYFRAMES + 16:
            raise TrajectoryError(f"more than {8 * MAX_KEYFRAMES + 16} numbers: a trajectory has at "
                                  f"most {MAX_KEYFRAMES} keyframes", file=self._name, line=self._line)

    def _float(self, s: str) -> float:
        self._count_number()
        f = float(s)
        if math.isinf(f):
            big = _OutOfRange(f)
            big.literal = s
            return big
        return f

    def _int(self, s: str) -> int | float:
        if len(s) <= 18:                 # exact as an int; longer ones go through float (no digit limit)
            self._count_number()
            return int(s)
        return self._float(s)


def _jquote(v: Any) -> str:
    """A short quote of a JSON value for a message."""
    if isinstance(v, _OutOfRange):
        return excerpt(v.literal)
    if isinstance(v, str):
        return excerpt(v)
    if v is None or isinstance(v, bool):
        return json.dumps(v)
    return reprlib.repr(v)


def _jnum(v: Any, name: str, line: int, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TrajectoryError(f"{what}: expected a number, got {_jquote(v)}", file=name, line=line)
    if isinstance(v, _OutOfRange):
        raise TrajectoryError(f"{what}: {_jquote(v)} is out of range (not a finite number)",
                              file=name, line=line)
    f = float(v)
    if not math.isfinite(f):
        raise TrajectoryError(f"{what}: {v} is not a finite number", file=name, line=line)
    return f


def _read_json(text: str, name: str, euler: str | None, degrees: bool | None) -> Trajectory:
    if not text.strip():
        raise TrajectoryError("empty: expected a JSON list of keyframes {\"t\": …, \"q\": [w, x, y, z]}",
                              file=name, line=1)
    lead = len(text) - len(text.lstrip())
    try:
        doc, end = _LineDecoder(text, name).raw_decode(text, lead)
    except json.JSONDecodeError as e:
        raise TrajectoryError(f"invalid JSON: {e.msg}", file=name, line=e.lineno) from None
    except RecursionError:
        raise TrajectoryError("invalid JSON: nested too deeply", file=name, line=1) from None
    rest = text[end:]
    if rest.strip():
        extra = end + len(rest) - len(rest.lstrip())
        raise TrajectoryError("extra data after the JSON document", file=name,
                              line=text.count("\n", 0, extra) + 1)
    seq = euler
    unit_deg = degrees
    top_line = getattr(doc, "line", 1)
    if isinstance(doc, dict):
        allowed = {"format", "version", "description", "euler", "degrees", "keyframes"}
        for k in doc:
            if k not in allowed:
                raise TrajectoryError(f"unknown key {excerpt(k)} at the top level; allowed: "
                                      f"{', '.join(sorted(allowed))}", file=name, line=top_line)
        if "format" in doc and doc["format"] != "gimbalctl-trajectory":
            raise TrajectoryError(f"format {_jquote(doc['format'])} is not 'gimbalctl-trajectory'",
                                  file=name, line=top_line)
        if "version" in doc and doc["version"] != 1:
            raise TrajectoryError(f"version {_jquote(doc['version'])} is not supported (expected 1)",
                                  file=name, line=top_line)
        if "euler" in doc:
            fs = doc["euler"]
            try:
                so3.check_seq(fs)
            except InputError:
                raise TrajectoryError(f"unknown Euler sequence {_jquote(fs)}", file=name,
                                      line=top_line) from None
            if euler is not None and euler != fs:
                raise TrajectoryError(f"the file declares euler {fs!r} but euler={euler!r} was given",
                                      file=name, line=top_line)
            seq = fs
        if "degrees" in doc:
            if not isinstance(doc["degrees"], bool):
                raise TrajectoryError("'degrees' must be true or false", file=name, line=top_line)
            if degrees is not None and degrees != doc["degrees"]:
                raise TrajectoryError(f"the file declares degrees={str(doc['degrees']).lower()} but "
                                      f"degrees={degrees} was given", file=name, line=top_line)
            unit_deg = doc["degrees"]
        if "keyframes" not in doc:
            raise TrajectoryError("no 'keyframes' list", file=name, line=top_line)
        frames = doc["keyframes"]
        if not isinstance(frames, list):
            raise TrajectoryError("'keyframes' must be a list", file=name, line=top_line)
    elif isinstance(doc, list):
        frames = doc
    else:
        raise TrajectoryError("expected a list of keyframes or an object with 'keyframes'",
                              file=name, line=1)
    if not frames:
        raise TrajectoryError("no keyframes", file=name, line=getattr(frames, "line", top_line))
    if len(frames) > MAX_KEYFRAMES:
        raise _too_many(text, name, getattr(frames[MAX_KEYFRAMES], "line", top_line))
    times: list[float] = []
    quats: list[Any] = []
    lines: list[int] = []
    kind_seen: str | None = None
    for n, kf in enumerate(frames):
        ln = getattr(kf, "line", getattr(frames, "line", 1))
        if not isinstance(kf, dict):
            raise TrajectoryError(f"keyframe {n} must be an object {{\"t\": …, \"q\": [w, x, y, z]}}",
                                  file=name, line=ln)
        for k in kf:
            if k not in ("t", "q", "rotvec", "angles"):
                raise TrajectoryError(f"keyframe {n}: unknown key {excerpt(k)} (expected t and one of q, "
                                      "rotvec, angles)", file=name, line=ln)
        if "t" not in kf:
            raise TrajectoryError(f"keyframe {n}: missing 't'", file=name, line=ln)
        kinds = [k for k in ("q", "rotvec", "angles") if k in kf]
        if len(kinds) != 1:
            raise TrajectoryError(f"keyframe {n}: needs exactly one of 'q', 'rotvec', 'angles'"
                                  + (f", got {', '.join(kinds)}" if kinds else ""), file=name, line=ln)
        kind = kinds[0]
        if kind_seen is not None and kind != kind_seen:
            raise TrajectoryError(f"keyframe {n}: uses {kind!r} but earlier keyframes use {kind_seen!r}",
                                  file=name, line=ln)
        kind_seen = kind
        t = _jnum(kf["t"], name, ln, f"keyframe {n}: 't'")
        v = kf[kind]
        size = 4 if kind == "q" else 3
        if not isinstance(v, list) or len(v) != size:
            raise TrajectoryError(f"keyframe {n}: {kind!r} must be a list of {size} numbers"
                                  + (" [w, x, y, z]" if kind == "q" else ""), file=name, line=ln)
        vals = [_jnum(x, name, ln, f"keyframe {n}: {kind!r}") for x in v]
        if kind == "angles":
            if seq is None:
                raise TrajectoryError("'angles' keyframes need the sequence: top-level \"euler\": "
                                      "\"ZYX\" (or pass --euler)", file=name, line=ln)
            if unit_deg is None:
                raise TrajectoryError("'angles' keyframes need the unit: top-level \"degrees\": "
                                      "true/false (or pass --degrees)", file=name, line=ln)
            a = np.deg2rad(vals) if unit_deg else np.array(vals)
            vals = euler_to_quat_continuous(a, seq).tolist()
        elif kind == "rotvec":
            vals = quat_exp(np.array(vals)).tolist()
        times.append(t)
        quats.append(vals)
        lines.append(ln)
    return _make(times, np.array(quats, dtype=np.float64), name, lines, "json")


# --------------------------------------------------------------------------- writing

def _f(x: float) -> str:
    r = repr(float(x))
    return "0.0" if r == "-0.0" else r


def _euler_columns(seq: str, degrees: bool) -> list[str]:
    axes = ["xyz".index(c) for c in seq.lower()]
    unit = "deg" if degrees else "rad"
    if len(set(axes)) == 3:
        return [f"{_TB_AXIS_NAME[a]}_{unit}" for a in axes]
    return [f"e{n}_{unit}" for n in (1, 2, 3)]


def format_trajectory(traj: Trajectory, fmt: str, *, euler: str | None = None,
                      degrees: bool = False, rotvec: bool = False, winding: str = "short") -> str:
    """The text of ``traj`` in ``fmt`` (see :func:`write_trajectory`)."""
    _check_fmt(fmt)
    if euler is not None:
        so3.check_seq(euler)
    if euler is not None and rotvec:
        raise InputError("choose Euler angles or rotation vectors, not both")
    if fmt == "tum" and (euler is not None or rotvec):
        raise InputError("TUM files hold quaternions only (timestamp tx ty tz qx qy qz qw); "
                         "drop --euler or write csv/json")
    t, q = traj.times, traj.quats
    out = io.StringIO()
    if fmt == "tum":
        out.write("# timestamp tx ty tz qx qy qz qw (gimbalctl: orientation only, positions 0)\n")
        for ti, (w, x, y, z) in zip(t, q):
            out.write(f"{_f(ti)} 0 0 0 {_f(x)} {_f(y)} {_f(z)} {_f(w)}\n")
        return out.getvalue()
    if euler is not None:
        ang = euler_angles(q, euler, winding=winding)
        # degrees are rounded to 1e-12° (2e-14 rad) so a spreadsheet shows 45.0, not 45.00000000000003
        vals = np.round(np.rad2deg(ang), 12) + 0.0 if degrees else ang
    elif rotvec:
        vals = np.rad2deg(_unwrapped_rotvec(q)) if degrees else _unwrapped_rotvec(q)
    else:
        vals = q
    if fmt == "csv":
        if euler is not None:
            out.write(f"# euler: {euler}\n")
            cols = _euler_columns(euler, degrees)
        elif rotvec:
            cols = ["rx_deg", "ry_deg", "rz_deg"] if degrees else ["rx", "ry", "rz"]
        else:
            cols = ["qw", "qx", "qy", "qz"]
        out.write(",".join(["t"] + cols) + "\n")
        for ti, row in zip(t, vals):
            out.write(",".join([_f(ti)] + [_f(v) for v in row]) + "\n")
        return out.getvalue()
    # json
    key = "angles" if euler is not None else ("rotvec" if rotvec else "q")
    head: dict[str, Any] = {"format": "gimbalctl-trajectory", "version": 1}
    if euler is not None:
        head["euler"] = euler
        head["degrees"] = bool(degrees)
    out.write("{\n")
    for k, v in head.items():
        out.write(f"  {json.dumps(k)}: {json.dumps(v)},\n")
    if rotvec and degrees:
        raise InputError("JSON rotation vectors are in radians; drop --degrees")
    out.write('  "keyframes": [\n')
    for n, (ti, row) in enumerate(zip(t, vals)):
        sep = "," if n < len(t) - 1 else ""
        out.write(f'    {{"t": {_f(ti)}, "{key}": [{", ".join(_f(v) for v in row)}]}}{sep}\n')
    out.write("  ]\n}\n")
    return out.getvalue()


def _unwrapped_rotvec(q: Array) -> Array:
    """Rotation vectors of quaternions, signs as stored (|r| may exceed π: winding kept)."""
    from .interpolate import quat_log
    return quat_log(q, "follow")


def write_trajectory(traj: Trajectory, path: str | os.PathLike, *, fmt: str | None = None,
                     euler: str | None = None, degrees: bool = False, rotvec: bool = False,
                     winding: str = "short") -> None:
    """Write ``traj`` to ``path`` (format from ``fmt`` or the suffix; ``"-"`` writes stdout).

    CSV/JSON hold quaternions (w, x, y, z) unless ``euler`` (a sequence) asks
    for Euler angles — radians, or degrees with ``degrees`` — made continuous
    from row to row along the path (see :func:`euler_angles`; ``winding`` says
    which way steps over 180° go), or ``rotvec`` for rotation
    vectors. TUM holds quaternions (scalar last) with zero positions. Numbers
    are written with full precision (``repr``), so a round trip is exact
    (degrees: to 1e-12°).
    """
    name = os.fspath(path)
    if fmt is None:
        if name == "-":
            fmt = "csv"
        else:
            suffix = Path(name).suffix.lower()
            if suffix not in _SUFFIX_FMT:
                raise InputError(f"{name}: cannot tell the output format from suffix {suffix!r}; "
                                 "use .csv, .tum/.txt or .json, or name it (--to)")
            fmt = _SUFFIX_FMT[suffix]
    write_output(name, format_trajectory(traj, fmt, euler=euler, degrees=degrees, rotvec=rotvec,
                                         winding=winding))


def write_output(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` ('-' = standard output); a failure is an InputError naming the path."""
    name = os.fspath(path)
    if name == "-":
        sys.stdout.write(text)
        return
    try:
        Path(name).write_text(text, encoding="utf-8")
    except OSError as e:
        raise InputError(f"{name}: cannot write: {e.strerror or e}") from None


"""The trajectory file formats: a registry by name and suffix, and reading and writing through it.

:data:`REGISTRY` lists every format once: its name (``--from``/``--to``), the file suffixes
that select it, its reader and its writer. A new file format is a reader module (and,
if it can be written, a writer) plus one line here; the names, the suffix table and the
messages that list them follow from the registry.

A reader is ``read(text, name, *, euler, degrees, clean) -> Trajectory`` (``name`` for messages;
readers of formats without angles ignore ``euler`` and ``degrees``; ``clean``: the
:class:`~.clean.Cleaning` its raw keyframes go through), a writer
``write(traj, *, euler, degrees, rotvec, winding) -> str``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, Protocol

from .. import so3
from ..errors import InputError, TrajectoryError
from ..files import MAX_TRAJECTORY_BYTES, decode_utf8, excerpt, iter_lines, read_user_bytes
from .clean import Cleaning
from .csvfmt import read_csv
from .euroc import is_named_header, read_euroc, write_euroc
from .kitti import is_kitti_line, read_kitti
from .rosbag import read_mcap
from .jsonfmt import read_json
from .model import Trajectory
from .tum import read_tum
from .writers import write_csv, write_json, write_output, write_tum

if TYPE_CHECKING:
    from .recorded import Preparation

__all__ = ["Format", "REGISTRY", "FORMATS", "detect_format", "read_trajectory", "parse_trajectory",
           "format_trajectory", "write_trajectory"]


class Reader(Protocol):
    def __call__(self, text: str, name: str, *, euler: str | None,
                 degrees: bool | None, clean: Cleaning | None = None) -> Trajectory: ...


class Writer(Protocol):
    def __call__(self, traj: Trajectory, *, euler: str | None, degrees: bool, rotvec: bool,
                 winding: str) -> str: ...


class Format(NamedTuple):
    """A trajectory file format: its name, the suffixes that select it, its reader and writer (None:
    read only); ``binary``: the reader takes the file's bytes, not its text."""
    name: str
    suffixes: tuple[str, ...]
    read: Reader
    write: Writer | None
    binary: bool = False


#: every trajectory file format, in the order messages list them
REGISTRY: tuple[Format, ...] = (
    Format("csv", (".csv",), read_csv, write_csv),
    Format("tum", (".tum", ".txt"), read_tum, write_tum),
    Format("json", (".json",), read_json, write_json),
    Format("euroc", (), read_euroc, write_euroc),     # a .csv whose header is EuRoC's or rostopic's
    Format("mcap", (".mcap",), read_mcap, None, binary=True),   # a ROS 2 bag: one topic of poses
    Format("kitti", (), read_kitti, None),            # a .txt of 3×4 pose matrices (KITTI odometry)
)
FORMATS: tuple[str, ...] = tuple(f.name for f in REGISTRY)
_BY_NAME = {f.name: f for f in REGISTRY}
_SUFFIX_FMT = {s: f.name for f in REGISTRY for s in f.suffixes}


def _suffixes() -> str:
    """The suffixes for a message: ``.csv, .tum/.txt or .json``."""
    each = ["/".join(f.suffixes) for f in REGISTRY if f.suffixes]
    return ", ".join(each[:-1]) + " or " + each[-1] if len(each) > 1 else each[0]


def _format(fmt: str) -> Format:
    if fmt not in FORMATS:
        raise InputError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    return _BY_NAME[fmt]


def detect_format(path: str | os.PathLike, text: str | None = None) -> str:
    """``csv``, ``tum``, ``json`` (or ``euroc``, by its header) from the file suffix, else from the content."""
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
            if is_named_header(line):
                return "euroc"
            if is_kitti_line(line):
                return "kitti"
            if line.startswith("#"):
                continue
            return "csv" if "," in line else "tum"
    raise TrajectoryError(f"cannot tell the format from suffix {excerpt(suffix)} or the content; "
                          f"use {_suffixes()}, or name it (fmt=/--from)", file=os.fspath(path))


def read_trajectory(path: str | os.PathLike, *, fmt: str | None = None, euler: str | None = None,
                    degrees: bool | None = None, clean: Cleaning | None = None,
                    prepare: "Preparation | None" = None) -> Trajectory:
    """Read a trajectory file (format from ``fmt``, else the suffix, else the content).

    ``euler``: Euler sequence for Euler-angle columns (when the file has no
    ``# euler:`` line; a different one is refused). ``degrees``: unit of angle
    columns without a ``_deg``/``_rad`` suffix. ``clean``: the time unit and the policies for
    duplicate timestamps, gaps and norms (:mod:`.clean`); ``prepare``: frames, smoothing and the
    end (:mod:`.recorded`), applied after. ``path`` ``"-"`` reads stdin.
    Only regular files of at most :data:`~gimbalctl.files.MAX_TRAJECTORY_BYTES`
    bytes and :data:`~.reading.MAX_KEYFRAMES` keyframes are read.
    """
    name = os.fspath(path)

    def error(message: str, *, line: int | None = None) -> TrajectoryError:
        return TrajectoryError(message, file=name, line=line)

    data = read_user_bytes(name, what="trajectory file", limit=MAX_TRAJECTORY_BYTES, error=error)
    if fmt is None and data.startswith(b"\x89MCAP"):
        fmt = "mcap"
    if fmt is not None and _format(fmt).binary:
        traj = _format(fmt).read(data, name, euler=euler, degrees=degrees, clean=clean)  # type: ignore[arg-type]
        if prepare is not None:
            from .recorded import prepared
            traj = prepared(traj, prepare)
        return traj
    text = decode_utf8(data, what="trajectory file", error=error)
    del data
    if fmt is None:
        fmt = detect_format(name, text) if name != "-" else detect_format("x", text)
    return parse_trajectory(text, fmt=fmt, name=name, euler=euler, degrees=degrees, clean=clean,
                            prepare=prepare)


def parse_trajectory(text: str, *, fmt: str, name: str = "<string>", euler: str | None = None,
                     degrees: bool | None = None, clean: Cleaning | None = None,
                     prepare: "Preparation | None" = None) -> Trajectory:
    """Parse trajectory ``text`` in format ``fmt``; ``name`` is used in error messages."""
    spec = _format(fmt)
    if spec.binary:
        raise InputError(f"format {fmt}: binary; read it from its file (read_trajectory)")
    if euler is not None:
        try:
            so3.check_seq(euler)
        except InputError as e:
            raise TrajectoryError(f"--in-euler: {e}", file=name) from None
    traj = spec.read(text, name, euler=euler, degrees=degrees, clean=clean)
    if prepare is not None:
        from .recorded import prepared
        traj = prepared(traj, prepare)
    return traj


def format_trajectory(traj: Trajectory, fmt: str, *, euler: str | None = None,
                      degrees: bool = False, rotvec: bool = False, winding: str = "short") -> str:
    """The text of ``traj`` in ``fmt`` (see :func:`write_trajectory`)."""
    spec = _format(fmt)
    if spec.write is None:
        raise InputError(f"format {fmt} is read, not written: use one of "
                         f"{', '.join(f.name for f in REGISTRY if f.write is not None)}")
    if euler is not None:
        so3.check_seq(euler)
    if euler is not None and rotvec:
        raise InputError("choose Euler angles or rotation vectors, not both")
    return spec.write(traj, euler=euler, degrees=degrees, rotvec=rotvec, winding=winding)


def write_trajectory(traj: Trajectory, path: str | os.PathLike, *, fmt: str | None = None,
                     euler: str | None = None, degrees: bool = False, rotvec: bool = False,
                     winding: str = "short") -> None:
    """Write ``traj`` to ``path`` (format from ``fmt`` or the suffix; ``"-"`` writes stdout).

    CSV/JSON hold quaternions (w, x, y, z) unless ``euler`` (a sequence) asks
    for Euler angles — radians, or degrees with ``degrees`` — made continuous
    from row to row along the path (see :func:`~.euler.euler_angles`; ``winding`` says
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
                                 f"use {_suffixes()}, or name it (--to)")
            fmt = _SUFFIX_FMT[suffix]
    write_output(name, format_trajectory(traj, fmt, euler=euler, degrees=degrees, rotvec=rotvec,
                                         winding=winding))

"""The JSON trajectory reader: a list of keyframes, or a ``gimbalctl-trajectory`` object.

The schema (the top-level keys, keyframes with ``"t"`` and one of ``"q"``, ``"rotvec"`` or
``"angles"``) is in :mod:`gimbalctl.trajectory`. The decoder remembers the line each object
and array starts on, so every refusal names its line; while it parses it refuses nesting
deeper than :data:`MAX_JSON_DEPTH` and more values than :data:`~.reading.MAX_KEYFRAMES`
keyframes need, and numbers beyond a double's range are quoted briefly, never converted.
"""
from __future__ import annotations

import json
import math
import reprlib
from json.decoder import JSONArray, JSONObject
from json.scanner import py_make_scanner
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import so3
from ..errors import InputError, TrajectoryError
from ..files import excerpt
from ..interpolate import quat_exp
from . import reading
from .euler import euler_to_quat_continuous
from .model import Trajectory

if TYPE_CHECKING:
    from .clean import Cleaning
from .reading import _make, _too_many

__all__ = ["read_json", "MAX_JSON_DEPTH", "FORMAT_NAME"]

#: the deepest nesting of JSON arrays/objects read (a trajectory needs 3)
MAX_JSON_DEPTH = 32
#: the value of a trajectory object's ``"format"`` key
FORMAT_NAME = "gimbalctl-trajectory"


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
    :data:`~.reading.MAX_KEYFRAMES` keyframes need; numbers beyond a double's range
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
            if self._nodes > 2 * reading.MAX_KEYFRAMES + 2:
                raise TrajectoryError(f"more than {2 * reading.MAX_KEYFRAMES + 2} JSON arrays and "
                                      f"objects: a trajectory has at most {reading.MAX_KEYFRAMES} keyframes",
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
        if self._numbers > 8 * reading.MAX_KEYFRAMES + 16:
            raise TrajectoryError(f"more than {8 * reading.MAX_KEYFRAMES + 16} numbers: a trajectory has "
                                  f"at most {reading.MAX_KEYFRAMES} keyframes", file=self._name,
                                  line=self._line)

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


def read_json(text: str, name: str, *, euler: str | None = None, degrees: bool | None = None,
             clean: "Cleaning | None" = None) -> Trajectory:
    """The trajectory in JSON ``text`` (``name`` in messages); ``euler``/``degrees`` as in
    :func:`~gimbalctl.trajectory.read_trajectory` (a file that declares them must agree)."""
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
        if "format" in doc and doc["format"] != FORMAT_NAME:
            raise TrajectoryError(f"format {_jquote(doc['format'])} is not {FORMAT_NAME!r}",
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
                raise TrajectoryError(f"the file declares euler {fs!r} but --in-euler {euler} was given",
                                      file=name, line=top_line)
            seq = fs
        if "degrees" in doc:
            if not isinstance(doc["degrees"], bool):
                raise TrajectoryError("'degrees' must be true or false", file=name, line=top_line)
            if degrees is not None and degrees != doc["degrees"]:
                raise TrajectoryError(f"the file declares degrees={str(doc['degrees']).lower()} but "
                                      f"--in-units {'deg' if degrees else 'rad'} was given", file=name, line=top_line)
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
    if len(frames) > reading.MAX_KEYFRAMES:
        raise _too_many(text, name, getattr(frames[reading.MAX_KEYFRAMES], "line", top_line))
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
                                      "\"ZYX\" (or pass --in-euler ZYX)", file=name, line=ln)
            if unit_deg is None:
                raise TrajectoryError("'angles' keyframes need the unit: top-level \"degrees\": "
                                      "true/false (or pass --in-units deg or rad)", file=name, line=ln)
            a = np.deg2rad(vals) if unit_deg else np.array(vals)
            vals = euler_to_quat_continuous(a, seq).tolist()
        elif kind == "rotvec":
            vals = quat_exp(np.array(vals)).tolist()
        times.append(t)
        quats.append(vals)
        lines.append(ln)
    return _make(times, np.array(quats, dtype=np.float64), name, lines, "json", clean)

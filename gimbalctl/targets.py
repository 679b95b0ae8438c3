"""Single targets from the command line and from live JSON lines → unit quaternions (w, x, y, z).

Forms (the same on the CLI and in ``track``'s JSON lines):

* quaternion ``W,X,Y,Z`` / ``{"q": [w, x, y, z]}`` — scalar first; norms within
  1e-3 of 1 are normalised, others refused;
* Euler ``SEQ:A,B,C`` / ``{"euler": [a, b, c], "seq": "ZYX", "degrees": true}`` —
  scipy's sequence letters, radians unless degrees are asked for;
* look-at ``X,Y,Z`` / ``{"look_at": [x, y, z]}`` — point the payload's x axis
  (the optical axis) along the base-frame direction, keeping its y axis
  horizontal (no roll). Straight up or down, the heading of ``current`` is kept.
"""
from __future__ import annotations

import json
import math
import re
from typing import Any, Sequence

from . import so3
from .errors import InputError

__all__ = ["parse_quat", "parse_euler", "parse_vector", "look_at", "parse_json_target",
           "MAX_LINE_BYTES", "MAX_LINE_DEPTH"]

Quat = tuple[float, float, float, float]


def _numbers(text: str, n: int, what: str) -> list[float]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != n:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what}: expected numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what}: expected finite numbers, got {text!r}")
    return vals


def _unit(q: Sequence[float], what: str) -> Quat:
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > 1e-3:
        raise InputError(f"{what}: quaternion norm {n:.6g} is not 1 (expected unit w, x, y, z)")
    w, x, y, z = (v / n for v in q)
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def parse_quat(text: str, what: str = "--quat") -> Quat:
    """``"W,X,Y,Z"`` → unit quaternion; errors name ``what`` (the option the text came from)."""
    return _unit(_numbers(text, 4, what), what)


def parse_euler(text: str, degrees: bool = False) -> Quat:
    """``"ZYX:30,60,0"`` → unit quaternion (angles in radians unless ``degrees``)."""
    seq, sep, rest = text.partition(":")
    if not sep:
        raise InputError(f"--euler: expected SEQ:A,B,C (e.g. ZYX:30,60,0), got {text!r}")
    try:
        so3.check_seq(seq)
    except ValueError as e:
        raise InputError(f"--euler: {e}") from None
    a = _numbers(rest, 3, "--euler")
    if degrees:
        a = [math.radians(x) for x in a]
    return tuple(float(x) for x in so3.scalar.euler_to_quat((a[0], a[1], a[2]), seq))  # type: ignore[return-value]


def degrees_hint(text: str) -> str | None:
    """When the angles of an ``--euler SEQ:A,B,C`` read as radians look like degrees (any
    |value| > 2π, or all integers with one above 3), the sentence that says so; else None."""
    _, _, rest = text.partition(":")
    try:
        a = [float(x) for x in rest.split(",")]
    except ValueError:
        return None
    if any(abs(x) > 2 * math.pi for x in a) or (all(x == int(x) for x in a) and any(abs(x) > 3 for x in a)):
        return (f"--euler {text} is read as radians ({', '.join(f'{math.degrees(x):.4g}°' for x in a)}); "
                "these look like degrees: add --degrees")
    return None


def parse_vector(text: str, what: str = "--look-at") -> tuple[float, float, float]:
    v = _numbers(text, 3, what)
    return (v[0], v[1], v[2])


def look_at(direction: Sequence[float], current: Quat | None = None) -> Quat:
    """Orientation whose x axis points along ``direction`` (base frame) with its y axis horizontal."""
    dx, dy, dz = direction
    m = max(abs(dx), abs(dy), abs(dz))        # scaled first: no overflow or underflow in the squares
    if not m > 0:
        raise InputError("look-at: direction must not be zero")
    dx, dy, dz = dx / m, dy / m, dz / m
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n * m < 1e-9:
        raise InputError("look-at: direction must not be zero")
    x = (dx / n, dy / n, dz / n)
    # y = z_world × x, normalised; straight up/down: keep the current heading
    y = (-x[1], x[0], 0.0)
    ny = math.hypot(y[0], y[1])
    if ny < 1e-6:
        R = so3.scalar.quat_to_matrix(current or (1.0, 0.0, 0.0, 0.0))
        yc = (R[0][1], R[1][1], R[2][1])
        d = sum(a * b for a, b in zip(yc, x))
        y = tuple(a - d * b for a, b in zip(yc, x))  # type: ignore[assignment]
        ny = math.sqrt(sum(a * a for a in y))
        if ny < 1e-6:
            y, ny = (0.0, 1.0, 0.0), 1.0
    y = (y[0] / ny, y[1] / ny, y[2] / ny)
    z = (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])
    R = ((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2]))
    return so3.scalar.matrix_to_quat(R)


#: the longest live line parsed, bytes (a target is under 200)
MAX_LINE_BYTES = 4096
#: the deepest nesting of JSON arrays/objects in a live line (a target needs 2)
MAX_LINE_DEPTH = 8
_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"?')


def _json_depth(line: str) -> int:
    """How deeply JSON arrays and objects nest in ``line`` (brackets inside strings ignored)."""
    depth = deepest = 0
    for ch in _STRINGS.sub("", line):
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _json_int(s: str) -> int | float:
    # longer integers go through float: no digit limit (ValueError), no overflow (they become inf)
    return int(s) if len(s) <= 18 else float(s)


def parse_json_target(line: str, current: Quat | None = None) -> Quat:
    """One JSON line of ``track``'s input → unit quaternion. Raises InputError saying what is wrong.

    Lines longer than :data:`MAX_LINE_BYTES` or nested deeper than
    :data:`MAX_LINE_DEPTH` are refused before they are parsed.
    """
    size = len(line) if line.isascii() else len(line.encode("utf-8", "surrogatepass"))
    if size > MAX_LINE_BYTES:
        raise InputError(f"line of {size} bytes is longer than {MAX_LINE_BYTES} bytes, the most a "
                         "live target line may have")
    if line.count("[") + line.count("{") > MAX_LINE_DEPTH and _json_depth(line) > MAX_LINE_DEPTH:
        raise InputError(f"JSON nested deeper than {MAX_LINE_DEPTH} levels "
                         "(a target is {\"q\": [w, x, y, z]})")
    try:
        obj: Any = json.loads(line, parse_int=_json_int)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON ({e.msg} at column {e.colno})") from None
    except RecursionError:
        raise InputError(f"JSON nested deeper than {MAX_LINE_DEPTH} levels") from None
    if not isinstance(obj, dict):
        raise InputError("expected a JSON object such as {\"q\": [w, x, y, z]}")
    keys = [k for k in ("q", "euler", "look_at") if k in obj]
    if len(keys) != 1:
        raise InputError("expected exactly one of \"q\", \"euler\", \"look_at\"")
    k = keys[0]
    v = obj[k]
    n = 4 if k == "q" else 3
    if not (isinstance(v, list) and len(v) == n
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and all(math.isfinite(x) for x in v)):
        raise InputError(f"\"{k}\" must be an array of {n} finite numbers")
    if k == "q":
        return _unit(v, "\"q\"")
    if k == "look_at":
        return look_at(v, current)
    seq = obj.get("seq")
    if not isinstance(seq, str):
        raise InputError("\"euler\" needs \"seq\", e.g. {\"euler\": [30, 60, 0], \"seq\": \"ZYX\", \"degrees\": true}")
    try:
        so3.check_seq(seq)
    except ValueError as e:
        raise InputError(str(e)) from None
    deg = obj.get("degrees", False)
    if not isinstance(deg, bool):
        raise InputError("\"degrees\" must be true or false")
    a = [math.radians(x) for x in v] if deg else [float(x) for x in v]
    return so3.scalar.euler_to_quat((a[0], a[1], a[2]), seq)

"""Base attitude sources (:class:`~gimbalctl.base_attitude.BaseSource`) outside the simulator.

* :class:`FileBase` — a base-motion file (any trajectory format gimbalctl reads, cleaned and its
  frames converted as a trajectory file's are — the CLI's ``--base-duplicates``, ``--base-pose-world
  ned`` …: :mod:`gimbalctl.commands.earth` — its orientations are ``q_EB``) played on the controller's clock from the first :meth:`~FileBase.latest` call: for
  runs on buses without a simulated moving base (the emulator, a bench rig on a turntable script).
* :func:`parse_base_line` and :class:`LineBase` — JSON lines ``{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]}``
  from stdin or UDP (:mod:`gimbalctl.live`'s readers: malformed lines reported and skipped, floods
  skimmed), loopback by default.

The simulated base's own IMU is in the simulator (``sim://?base=FILE``), MAVLink's in its module;
they hand the controller the same :class:`BaseSample`.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

from .base_attitude import BaseSample, BaseSource, PushedBase
from .errors import InputError

__all__ = ["FileBase", "parse_base_line", "LineBase", "open_line_reader", "load_json_line", "parse_rate_target",
           "RateTarget"]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

_RATE_STEP = 1e-4        # s: the central difference of FileBase's body rate (error ~1e-8 rad/s)


def _body_rate(q0: tuple[float, float, float, float], q1: tuple[float, float, float, float],
               dt: float) -> tuple[float, float, float]:
    """The body rate (rad/s) turning ``q0`` into ``q1`` in ``dt`` s."""
    from .so3 import _kernels as _K
    w, x, y, z = _K.hamilton((q0[0], -q0[1], -q0[2], -q0[3]), q1)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    k = _K.log_coeff(w, math.sqrt(x * x + y * y + z * z)) / dt
    return (x * k, y * k, z * k)


class FileBase(BaseSource):
    """A base-motion file as a base attitude source, on ``clock`` (a bus clock: ``now()`` in s).

    ``latest()`` gives the file's attitude and body rate at ``now − t0`` (``t0``: the time of the first
    call), exactly (no latency); after the file's end, its last attitude at rest."""

    def __init__(self, trajectory: Any, clock: Any = None, source: str = ""):
        from .trajectory import Trajectory
        if not isinstance(trajectory, Trajectory):
            raise InputError(f"base file: expected a Trajectory, got {type(trajectory).__name__}")
        self.trajectory = trajectory
        self.source = source or str(trajectory.source or "<trajectory>")
        self._spline = trajectory.spline(boundary="rest")
        self._clock = clock
        self._t0: float | None = None
        self.count = 0

    @classmethod
    def from_file(cls, path: str | Path, clock: Any = None, **reading: Any) -> "FileBase":
        """Read ``path`` (errors name the file and line) with ``reading``: the keyword arguments of
        :func:`gimbalctl.trajectory.read_trajectory` (``clean=``, ``prepare=`` for the frames …; the
        CLI's ``--base-*`` options give them)."""
        from .trajectory import read_trajectory
        return cls(read_trajectory(path, **reading), clock, source=str(path))

    def bind(self, clock: Any) -> None:
        """Play on ``clock`` (``now()`` in s; the controller's), from its next :meth:`latest` call."""
        self._clock, self._t0 = clock, None

    def latest(self) -> BaseSample:
        if self._clock is None:
            raise InputError("FileBase: no clock: bind(clock) first (the controller's)")
        now = float(self._clock.now())
        if self._t0 is None:
            self._t0 = now
        tf = self.trajectory.start + (now - self._t0)
        f = self._spline.orientation_scalar
        q = f(tf)
        # the body rate as a central difference of the scalar path (the array evaluation costs ~100 µs)
        h = _RATE_STEP
        self.count += 1
        return BaseSample(now, q, _body_rate(f(tf - h), f(tf + h), 2 * h))


def parse_base_line(obj: Any, where: str = "", degrees: bool = False) -> tuple[float | None, Quat, Vec3 | None]:
    """One decoded JSON object ``{"t": s, "q": [w,x,y,z], "w": [wx,wy,wz]}`` → ``(t or None, q_EB, w_B or
    None)``; ``w`` in rad/s (deg/s with ``degrees``), in the base frame. Raises InputError naming
    ``where`` (e.g. ``udp:3``)."""
    pre = f"{where}: " if where else ""
    if not isinstance(obj, dict):
        raise InputError(f"{pre}expected a JSON object like {{\"q\": [w, x, y, z]}}")
    unknown = sorted(set(obj) - {"t", "q", "w"})
    if unknown:
        raise InputError(f"{pre}unknown key(s) {', '.join(map(repr, unknown))}: expected t, q, w")

    def vec(key: str, n: int) -> list[float]:
        v = obj[key]
        if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                             for x in v):
            raise InputError(f"{pre}{key!r}: expected {n} numbers")
        out = [float(x) for x in v]
        if not all(math.isfinite(x) and abs(x) < 1e6 for x in out):
            raise InputError(f"{pre}{key!r}: expected finite numbers")
        return out

    if "q" not in obj:
        raise InputError(f"{pre}missing 'q' (the base attitude, [w, x, y, z])")
    q = vec("q", 4)
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > 1e-2:
        raise InputError(f"{pre}'q': expected a unit quaternion (w, x, y, z), norm {n:.4g}")
    qt = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    w = None
    if "w" in obj:
        wv = vec("w", 3)
        k = math.pi / 180.0 if degrees else 1.0
        w = (wv[0] * k, wv[1] * k, wv[2] * k)
    t = None
    if "t" in obj:
        tv = obj["t"]
        if not isinstance(tv, (int, float)) or isinstance(tv, bool) or not math.isfinite(float(tv)):
            raise InputError(f"{pre}'t': expected a number of seconds")
        t = float(tv)
    return t, qt, w


def load_json_line(text: str) -> Any:
    """One live JSON line decoded, with the limits of ``track``'s lines (size, depth; no NaN)."""
    import json

    from .targets import MAX_LINE_BYTES, MAX_LINE_DEPTH, _json_depth

    def no_constant(name: str) -> float:
        raise InputError(f"{name} is not a number")

    if len(text.encode("utf-8", "surrogatepass")) > MAX_LINE_BYTES:
        raise InputError(f"line longer than {MAX_LINE_BYTES} bytes")
    if text.count("[") + text.count("{") > MAX_LINE_DEPTH and _json_depth(text) > MAX_LINE_DEPTH:
        raise InputError(f"JSON nested deeper than {MAX_LINE_DEPTH} levels")
    try:
        return json.loads(text, parse_constant=no_constant)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON ({e.msg} at column {e.colno})") from None


class RateTarget:
    """An angular-rate target: ``rate`` (rad/s) about the axes of ``frame`` (``earth`` or ``base``)."""

    __slots__ = ("rate", "frame")

    def __init__(self, rate: tuple[float, float, float], frame: str):
        self.rate, self.frame = rate, frame


MAX_RATE = 20.0     # rad/s: a rate target's largest component


def parse_rate_target(obj: Any) -> RateTarget:
    """``{"rate": [wx, wy, wz], "frame": "earth"|"base", "degrees": bool}`` (frame default earth, rad/s
    unless degrees) → :class:`RateTarget`; InputError saying what is wrong."""
    if not isinstance(obj, dict) or "rate" not in obj:
        raise InputError('expected {"rate": [wx, wy, wz]}')
    unknown = sorted(set(obj) - {"rate", "frame", "degrees"})
    if unknown:
        raise InputError(f"unknown key(s) {', '.join(map(repr, unknown))} in a rate target: "
                         "expected rate, frame, degrees")
    v = obj["rate"]
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in v)):
        raise InputError('"rate" must be an array of 3 numbers (rad/s, or deg/s with "degrees": true)')
    deg = obj.get("degrees", False)
    if not isinstance(deg, bool):
        raise InputError('"degrees" must be true or false')
    k = math.pi / 180.0 if deg else 1.0
    w = tuple(float(x) * k for x in v)
    if not all(math.isfinite(x) and abs(x) <= MAX_RATE for x in w):
        raise InputError(f'"rate": each component within ±{MAX_RATE:g} rad/s')
    frame = obj.get("frame", "earth")
    if frame not in ("earth", "base"):
        raise InputError(f'"frame" must be "earth" or "base", got {frame!r}')
    return RateTarget(w, frame)  # type: ignore[arg-type]


class LineBase(PushedBase):
    """Base attitudes from JSON lines (:func:`parse_base_line`), pushed by a reader thread.

    Sample times: a line's ``t`` is the sender's clock; the first line's ``t`` is aligned with the
    controller clock ``now()`` at its arrival and later ones keep their spacing from it (a sender
    that is late stays late: set the source's latency), or, without ``t``, the arrival time."""

    def __init__(self, now: Callable[[], float] | None = None, degrees: bool = False):
        super().__init__()
        self._now = now or time.perf_counter
        self.degrees = degrees
        self.closed = False
        self._offset: float | None = None

    def bind(self, clock: Any) -> None:
        """Time stamps on ``clock`` (``now()`` in s; the controller's)."""
        self._now = clock.now
        self._offset = None

    def line(self, obj: Any, where: str = "") -> None:
        """One decoded JSON line; raises InputError (the reader reports it and goes on)."""
        self.set(parse_base_line(obj, where, self.degrees), where)

    # the Target interface of gimbalctl.live's readers
    def parse_line(self, text: str, where: str = "") -> tuple[float | None, Any, Any]:
        """A JSON line → ``(t, q_EB, w_B)`` (InputError for a malformed one: reported, skipped)."""
        return parse_base_line(load_json_line(text), "", self.degrees)

    def set(self, parsed: Any, where: str = "") -> None:
        """One parsed line (:meth:`parse_line`) becomes the newest sample."""
        t, q, w = parsed
        now = self._now()
        if t is None:
            ts = now
        else:
            if self._offset is None:
                self._offset = now - t
            ts = t + self._offset
        self.push(BaseSample(ts, q, w))

    def close(self) -> None:
        """End of input (stdin): nothing more comes; the samples go stale."""
        self.closed = True


def open_line_reader(base: LineBase, *, udp: str | None, allow_remote: bool = False,
                     say: Callable[[str], None] | None = None,
                     option: str = "--base-udp") -> Callable[[Any], Callable[[], None]]:
    """Open the input of ``base`` now (``udp`` ``HOST:PORT`` — loopback unless ``allow_remote`` — or
    stdin: errors before anything moves) and return ``start(session) → stop()``, which starts the
    reader thread (warnings rate-limited to ``say``); ``option`` names the address in messages."""
    from . import live

    source = live.udp_socket(udp, allow_remote, option) if udp else live.stdin_fd()
    report = live.Warnings(say or (lambda text: None))

    def start(session: Any) -> Callable[[], None]:
        if not isinstance(source, int) and say is not None:
            say(f"base attitude: listening on udp {live.udp_name(source)}")
        stop = live.start_reader(base, source, report=report, current=lambda: None)

        def stop_all() -> None:
            stop()
            report.flush()
        return stop_all

    return start

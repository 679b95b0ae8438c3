"""Gimbal configuration: TOML files → frozen, validated dataclasses.

Conventions
-----------
* A joint angle ``q`` (radians inside, ``*_deg`` in files) is the servo's own
  angle, measured from its centre tick 2048: ``ticks = 2048 + q · 4096 / 2π``.
  Limits (``min_deg``, ``max_deg``) are on ``q``.
* The geometric rotation of a joint is ``direction · (q − zero)`` about its
  ``axis`` (x, y or z of the previous link's frame), so forward kinematics is
  ``R = Rot(a0, s0(q0 − z0)) · Rot(a1, s1(q1 − z1)) · Rot(a2, s2(q2 − z2))``.
* Joints are listed base → payload.

The file layout (see configs/*.toml for complete examples)::

    [gimbal]                      name, mjcf (model file in sim/), description, servo_model (file)
    [bus]                         url, baud, rate_hz, latency_timer_ms, watchdog_ms, realtime_priority
    [stop]                        on_exit = "torque_off" | "hold" | "park"
    [sim]                         sim:// options (e.g. payload_mass = 1.0, payload_com = [0.05, 0, 0.02])
    [[joints]]                    three tables, base → payload
    [orientations.home]           quat = [w, x, y, z] | euler = "ZYX" + deg = [a, b, c]
    [orientations.park]           ... | joints_deg = [q0, q1, q2]
    [stabilise]                   timeout_ms, latency_ms, on_stale = "hold" | "neutral", integral,
                                  yaw = "lock" | "follow" | "vehicle", pitch/roll = "lock" | "follow",
                                  follow_speed (1/s), deadband_deg, expo (0..1), and per axis
                                  yaw_follow_speed, pitch_deadband_deg, roll_expo, …

Everything is validated once, at load; an error names the file, the key and
what is allowed. This module is data only: whether the named orientations are
reachable within the joint limits needs the kinematics, and is checked where the
gimbal is built (:func:`gimbalctl.kinematics.load_gimbal`, ``Gimbal.from_config``).
"""
from __future__ import annotations

import math
import reprlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .control_table import BAUD_CODES, CENTER_TICK, MULTITURN_MAX, SERVO_MODELS, TICKS_PER_REV, ServoModel
from .errors import ConfigError
from .files import EXCERPT_CHARS, excerpt

__all__ = [
    "SERVO_MODELS", "ServoModel", "JointConfig", "BusConfig", "NamedOrientation",
    "GimbalConfig", "load_config", "parse_config", "default_config_path", "resolve_config",
    "CONFIG_DIR", "DEFAULT_CONFIG", "POSITION_RANGE_DEG", "EXTENDED_RANGE_DEG", "StabiliseAxis",
    "StabiliseConfig",
]

# servo-model facts (model numbers, speeds, gains, …) and the tick scale: gimbalctl.control_table
EXTENDED_MAX_TICK = MULTITURN_MAX
#: servo angle range (deg) of position mode (ticks 0..4095) and extended position mode
POSITION_RANGE_DEG = (-CENTER_TICK * 360.0 / TICKS_PER_REV, (TICKS_PER_REV - 1 - CENTER_TICK) * 360.0 / TICKS_PER_REV)
EXTENDED_RANGE_DEG = ((-EXTENDED_MAX_TICK - CENTER_TICK) * 360.0 / TICKS_PER_REV,
                      (EXTENDED_MAX_TICK - CENTER_TICK) * 360.0 / TICKS_PER_REV)

AXES = ("x", "y", "z")
STOP_ACTIONS = ("torque_off", "hold", "park")
DEFAULT_CONFIG = "yaw-pitch-roll"
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


@dataclass(frozen=True)
class JointConfig:
    """One joint/servo. Angles in radians (converted from the file's degrees)."""

    name: str
    id: int
    servo: str
    axis: str                 # "x" | "y" | "z"
    direction: int            # +1 | -1
    zero: float               # rad
    min: float                # rad, on the servo angle q
    max: float                # rad
    max_velocity: float       # rad/s
    max_acceleration: float   # rad/s²
    mode: int                 # 3 position, 4 extended position
    homing_offset: int | None = None   # pulses: the Homing Offset calibrate left in the servo (checked at connect)

    @property
    def model(self) -> ServoModel:
        return SERVO_MODELS[self.servo]

    @property
    def axis_index(self) -> int:
        return AXES.index(self.axis)


@dataclass(frozen=True)
class BusConfig:
    url: str = "sim://"
    baud: int = 4_000_000
    rate_hz: float = 200.0
    latency_timer_ms: int = 1
    watchdog_ms: int = 100     # bus watchdog armed on real servos; 0 disables
    realtime_priority: int = 0  # SCHED_FIFO priority of the control loop (1..99); 0 = normal scheduling


@dataclass(frozen=True)
class NamedOrientation:
    """A named pose: an orientation (unit quaternion w,x,y,z) or, for a joint pose, joint angles (rad)."""

    name: str
    quat: tuple[float, float, float, float] | None = None
    joints: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class StabiliseAxis:
    """One earth-frame axis of stabilisation (heading, tilt or roll; see :mod:`gimbalctl.stabilise_modes`):
    ``mode`` lock | follow | vehicle (heading only), ``follow_speed`` 1/s, ``deadband`` rad, ``expo`` 0..1."""

    mode: str = "lock"
    follow_speed: float = 2.0
    deadband: float = 0.0
    expo: float = 0.0


@dataclass(frozen=True)
class StabiliseConfig:
    """``[stabilise]``: a base attitude older than ``timeout`` s is stale (``on_stale``: hold | neutral);
    ``latency`` s: the source's delay beyond its time stamps; ``integral`` 1/s: the gain on the measured
    joint error (0: off); the three axes' modes."""

    timeout: float = 0.1
    latency: float = 0.0
    on_stale: str = "hold"
    integral: float = 3.0
    yaw: StabiliseAxis = field(default_factory=StabiliseAxis)
    pitch: StabiliseAxis = field(default_factory=StabiliseAxis)
    roll: StabiliseAxis = field(default_factory=StabiliseAxis)


@dataclass(frozen=True)
class GimbalConfig:
    name: str
    joints: tuple[JointConfig, JointConfig, JointConfig]
    bus: BusConfig = field(default_factory=BusConfig)
    orientations: Mapping[str, NamedOrientation] = field(default_factory=dict)
    stop: str = "torque_off"
    mjcf: str | None = None
    description: str = ""
    source: str | None = None   # path of the file it came from
    servo_model: str | None = None   # [gimbal] servo_model: a servo-model.toml (gimbalctl identify), as written
    sim: Mapping[str, str] = field(default_factory=dict)   # [sim]: sim:// options (the URL's query wins)
    stabilise: StabiliseConfig = field(default_factory=StabiliseConfig)

    def servo_model_path(self) -> Path | None:
        """The ``servo_model`` file, relative to the config file; None when the config names none."""
        if self.servo_model is None:
            return None
        p = Path(self.servo_model)
        return p if p.is_absolute() or not self.source else Path(self.source).resolve().parent / p

    @property
    def sequence(self) -> str:
        """Intrinsic Euler sequence of the joint axes, base → payload, e.g. "ZYX"."""
        return "".join(j.axis.upper() for j in self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(j.id for j in self.joints)

    def joint(self, name: str) -> JointConfig:
        for j in self.joints:
            if j.name == name:
                return j
        raise ConfigError(f"no joint named {_quote(name)}; joints are {', '.join(self.joint_names)}",
                          file=self.source)


# --------------------------------------------------------------------------- parsing

class _Reader:
    """Typed access to one TOML table that records which keys were used."""

    def __init__(self, table: Mapping[str, Any], prefix: str, file: str | None):
        if not isinstance(table, Mapping):
            raise ConfigError(f"expected a table, got {type(table).__name__}", file=file, key=prefix)
        self.table, self.prefix, self.file = table, prefix, file
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def err(self, k: str, msg: str) -> ConfigError:
        return ConfigError(msg, file=self.file, key=self.key(k))

    def get(self, k: str, types: type | tuple[type, ...], default: Any = ..., what: str = "") -> Any:
        self.used.add(k)
        if k not in self.table:
            if default is ...:
                raise self.err(k, f"missing key ({what or _typename(types)} required)")
            return default
        v = self.table[k]
        if isinstance(v, bool) and bool not in _as_tuple(types):
            raise self.err(k, f"expected {what or _typename(types)}, got {_quote(v)}")
        if not isinstance(v, types):
            raise self.err(k, f"expected {what or _typename(types)}, got {type(v).__name__} {_quote(v)}")
        return v

    def number(self, k: str, default: Any = ...) -> float:
        v = self.get(k, (int, float), default, "a number")
        if v is not None and v is not ... and not math.isfinite(v):
            raise self.err(k, f"expected a finite number, got {_quote(v)}")
        return float(v) if v is not None else v

    def finish(self, allowed_extra: tuple[str, ...] = ()) -> None:
        unknown = [k for k in self.table if k not in self.used and k not in allowed_extra]
        if unknown:
            allowed = ", ".join(sorted(self.used | set(allowed_extra)))
            raise self.err(_key_name(unknown[0]), f"unknown key; allowed here: {allowed}")


def _quote(v: Any) -> str:
    """A user's value quoted briefly for a message: a string as :func:`~gimbalctl.files.excerpt`
    quotes it (escaped, a short prefix and the whole size), any other value as its ``repr``,
    with long arrays, tables and strings inside them cut short (:mod:`reprlib`)."""
    return excerpt(v) if isinstance(v, str) else reprlib.repr(v)


def _key_name(k: str) -> str:
    """A key of the user's document as a message names it: itself when short and printable, else
    its excerpt."""
    return k if len(k) <= EXCERPT_CHARS and k.isprintable() else excerpt(k)


def _as_tuple(t: type | tuple[type, ...]) -> tuple[type, ...]:
    return t if isinstance(t, tuple) else (t,)


def _typename(t: type | tuple[type, ...]) -> str:
    names = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
             list: "an array", dict: "a table"}
    return " or ".join(names.get(x, x.__name__) for x in _as_tuple(t))


def _parse_joint(tbl: Mapping[str, Any], i: int, file: str | None) -> JointConfig:
    r = _Reader(tbl, f"joints[{i}]", file)
    name = r.get("name", str)
    if not name.isidentifier():
        raise r.err("name", f"expected an identifier (letters, digits, _), got {_quote(name)}")
    sid = r.get("id", int)
    if not 0 <= sid <= 252:
        raise r.err("id", f"servo id must be 0..252, got {sid}")
    servo = r.get("servo", str)
    if servo not in SERVO_MODELS:
        raise r.err("servo", f"unknown servo model {_quote(servo)}; known: {', '.join(SERVO_MODELS)}")
    axis = r.get("axis", str)
    if axis not in AXES:
        raise r.err("axis", f"expected one of x, y, z, got {_quote(axis)}")
    direction = r.get("direction", int, 1)
    if direction not in (1, -1):
        raise r.err("direction", f"expected 1 or -1, got {direction}")
    zero = r.number("zero_deg", 0.0)
    if not -360.0 <= zero <= 360.0:
        raise r.err("zero_deg", f"zero offset must be within -360..360 deg, got {zero}")
    lo = r.number("min_deg")
    hi = r.number("max_deg")
    if lo >= hi:
        raise r.err("min_deg", f"min_deg ({lo}) must be below max_deg ({hi})")
    mode_name = r.get("mode", str, None)
    model = SERVO_MODELS[servo]
    pos_lo, pos_hi = POSITION_RANGE_DEG
    if mode_name is None:
        mode = 3 if (lo >= pos_lo and hi <= pos_hi) else 4
    elif mode_name in ("position", "extended"):
        mode = 3 if mode_name == "position" else 4
    else:
        raise r.err("mode", f"expected \"position\" or \"extended\", got {_quote(mode_name)}")
    if mode not in model.modes:
        raise r.err("mode", f"{servo} does not support operating mode {mode}")
    if mode == 3 and (lo < pos_lo or hi > pos_hi):
        raise r.err("max_deg" if hi > pos_hi else "min_deg",
                    f"position mode allows {pos_lo:.3f} <= angle <= {pos_hi:.3f} deg (ticks 0..4095 "
                    f"around the centre tick {CENTER_TICK}); got [{lo}, {hi}]; "
                    "use mode = \"extended\" for multi-turn travel")
    ext_lo, ext_hi = EXTENDED_RANGE_DEG
    if mode == 4 and (lo < ext_lo or hi > ext_hi):
        raise r.err("max_deg" if hi > ext_hi else "min_deg",
                    f"extended position mode allows {ext_lo:.1f} .. {ext_hi:.1f} deg (ticks "
                    f"±{EXTENDED_MAX_TICK}, about ±256 turns); got [{lo}, {hi}]")
    vmax_servo = model.no_load_speed * 180 / math.pi
    vel = r.number("max_velocity_deg_s")
    if not 0 < vel <= vmax_servo:
        raise r.err("max_velocity_deg_s", f"must be in (0, {vmax_servo:.1f}] deg/s "
                    f"(the {servo}'s no-load speed), got {vel}")
    acc = r.number("max_acceleration_deg_s2")
    if not 0 < acc <= 100_000:
        raise r.err("max_acceleration_deg_s2", f"must be in (0, 100000] deg/s², got {acc}")
    homing = r.get("homing_offset", int, None)
    if homing is not None and not -1_044_479 <= homing <= 1_044_479:
        raise r.err("homing_offset", f"expected -1044479..1044479 pulses, got {homing}")
    r.finish()
    d = math.pi / 180
    return JointConfig(name, sid, servo, axis, direction, zero * d, lo * d, hi * d, vel * d, acc * d, mode,
                       homing)


def _parse_orientation(name: str, tbl: Any, file: str | None) -> NamedOrientation:
    r = _Reader(tbl, f"orientations.{_key_name(name)}", file)
    kinds = [k for k in ("quat", "euler", "joints_deg") if k in tbl]
    if len(kinds) != 1:
        raise r.err("quat", "give exactly one of quat = [w, x, y, z], euler = \"SEQ\" with deg = [a, b, c], "
                    "or joints_deg = [q0, q1, q2]")
    kind = kinds[0]
    if kind == "quat":
        q = _numbers(r, "quat", 4)
        n = math.sqrt(sum(x * x for x in q))
        if abs(n - 1.0) > 1e-3:
            raise r.err("quat", f"quaternion norm {n:.6g} is not 1 (w, x, y, z)")
        r.finish()
        return NamedOrientation(name, quat=tuple(x / n for x in q))  # type: ignore[arg-type]
    if kind == "euler":
        from . import so3
        seq = r.get("euler", str)
        try:
            so3.check_seq(seq)
        except ValueError as e:
            raise r.err("euler", str(e)) from None
        a = _numbers(r, "deg", 3)
        r.finish()
        q = so3.matrix_to_quat(so3.euler_to_matrix([x * math.pi / 180 for x in a], seq))
        return NamedOrientation(name, quat=tuple(float(x) for x in q))  # type: ignore[arg-type]
    j = _numbers(r, "joints_deg", 3)
    r.finish()
    return NamedOrientation(name, joints=tuple(x * math.pi / 180 for x in j))  # type: ignore[arg-type]


def _parse_stabilise(r: _Reader) -> StabiliseConfig:
    """The ``[stabilise]`` table (every key optional)."""
    timeout = r.number("timeout_ms", 100.0)
    if not 1.0 <= timeout <= 10_000.0:
        raise r.err("timeout_ms", f"expected 1..10000 ms, got {timeout:g}")
    latency = r.number("latency_ms", 0.0)
    if not 0.0 <= latency <= 1000.0:
        raise r.err("latency_ms", f"expected 0..1000 ms, got {latency:g}")
    on_stale = r.get("on_stale", str, "hold")
    if on_stale not in ("hold", "neutral"):
        raise r.err("on_stale", f"expected \"hold\" or \"neutral\", got {_quote(on_stale)}")

    def setting(k: str, default: float, lo: float, hi: float, what: str) -> float:
        v = r.number(k, default)
        if not lo <= v <= hi:
            raise r.err(k, f"expected {what}, got {v:g}")
        return v

    integral = setting("integral", 3.0, 0.0, 50.0, "0..50 (1/s; 0: off)")
    speed = setting("follow_speed", 2.0, 0.01, 100.0, "0.01..100 (1/s)")
    band = setting("deadband_deg", 0.0, 0.0, 90.0, "0..90 deg")
    expo = setting("expo", 0.0, 0.0, 1.0, "0..1")
    axes = []
    for name in ("yaw", "pitch", "roll"):
        modes = ("lock", "follow", "vehicle") if name == "yaw" else ("lock", "follow")
        mode = r.get(name, str, "lock")
        if mode not in modes:
            raise r.err(name, f"expected one of {', '.join(modes)}, got {_quote(mode)}")
        axes.append(StabiliseAxis(mode, setting(f"{name}_follow_speed", speed, 0.01, 100.0, "0.01..100 (1/s)"),
                                  math.radians(setting(f"{name}_deadband_deg", band, 0.0, 90.0, "0..90 deg")),
                                  setting(f"{name}_expo", expo, 0.0, 1.0, "0..1")))
    r.finish()
    return StabiliseConfig(timeout / 1000.0, latency / 1000.0, on_stale, integral, *axes)


def _numbers(r: _Reader, k: str, n: int) -> list[float]:
    v = r.get(k, list, what=f"an array of {n} numbers")
    if len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise r.err(k, f"expected an array of {n} numbers, got {_quote(v)}")
    if not all(math.isfinite(x) for x in v):
        raise r.err(k, f"expected finite numbers, got {_quote(v)}")
    return [float(x) for x in v]


def parse_config(data: Mapping[str, Any], source: str | None = None) -> GimbalConfig:
    """Validate a TOML document (already parsed) into a :class:`GimbalConfig`."""
    top = _Reader(data, "", source)
    g = _Reader(top.get("gimbal", dict, what="a [gimbal] table"), "gimbal", source)
    name = g.get("name", str)
    _check_name(name, source, "gimbal.name")
    mjcf = g.get("mjcf", str, None)
    servo_model = g.get("servo_model", str, None)
    description = g.get("description", str, "")
    g.finish()

    b = _Reader(top.get("bus", dict, {}, "a [bus] table"), "bus", source)
    url = b.get("url", str, "sim://")
    baud = b.get("baud", int, 4_000_000)
    bauds = tuple(BAUD_CODES)
    if baud not in bauds:
        raise b.err("baud", f"expected one of {', '.join(map(str, bauds))}, got {baud}")
    rate = b.number("rate_hz", 200.0)
    if not 10.0 <= rate <= 2000.0:
        raise b.err("rate_hz", f"control rate must be within 10..2000 Hz, got {rate}")
    latency = b.get("latency_timer_ms", int, 1)
    if not 1 <= latency <= 16:
        raise b.err("latency_timer_ms", f"expected 1..16, got {latency}")
    watchdog = b.get("watchdog_ms", int, 100)
    if watchdog and not 20 <= watchdog <= 127 * 20:
        raise b.err("watchdog_ms", f"expected 0 (off) or 20..2540 ms, got {watchdog}")
    rt = b.get("realtime_priority", int, 0)
    if not 0 <= rt <= 99:
        raise b.err("realtime_priority", f"expected 0 (off) or a SCHED_FIFO priority 1..99, got {rt}")
    b.finish()
    bus = BusConfig(url, baud, rate, latency, watchdog, rt)

    s = _Reader(top.get("stop", dict, {}, "a [stop] table"), "stop", source)
    stop = s.get("on_exit", str, "torque_off")
    if stop not in STOP_ACTIONS:
        raise s.err("on_exit", f"expected one of {', '.join(STOP_ACTIONS)}, got {_quote(stop)}")
    s.finish()

    jl = top.get("joints", list, what="an array of three [[joints]] tables")
    if len(jl) != 3:
        raise top.err("joints", f"a gimbal has exactly 3 joints (base → payload), got {len(jl)}")
    joints = tuple(_parse_joint(t, i, source) for i, t in enumerate(jl))
    for i in range(1, 3):
        if joints[i].axis == joints[i - 1].axis:
            raise ConfigError(f"consecutive joints cannot share an axis ({joints[i].axis}): "
                              "the gimbal would lose a degree of freedom", file=source,
                              key=f"joints[{i}].axis")
    seen: dict[Any, int] = {}
    for i, j in enumerate(joints):
        for attr in ("id", "name"):
            v = getattr(j, attr)
            if (attr, v) in seen:
                raise ConfigError(f"duplicate joint {attr} {_quote(v)} (also joints[{seen[(attr, v)]}])",
                                  file=source, key=f"joints[{i}].{attr}")
            seen[(attr, v)] = i

    o_tbl = top.get("orientations", dict, {}, "an [orientations] table")
    for oname in o_tbl:
        _check_name(oname, source, "orientations")
    orientations = {k: _parse_orientation(k, v, source) for k, v in o_tbl.items()}
    for oname, o in orientations.items():
        if o.joints is not None:
            for j, v in zip(joints, o.joints):
                if not j.min - 1e-12 <= v <= j.max + 1e-12:
                    d = 180.0 / math.pi
                    raise ConfigError(f"joint {j.name} angle {v * d:g} deg is outside its limits "
                                      f"{j.min * d:g} .. {j.max * d:g} deg", file=source,
                                      key=f"orientations.{_key_name(oname)}.joints_deg")
    if stop == "park" and "park" not in orientations:
        raise ConfigError("stop.on_exit = \"park\" needs an [orientations.park] entry",
                          file=source, key="stop.on_exit")
    sim: dict[str, str] = {}
    for k, v in top.get("sim", dict, {}, "a [sim] table").items():
        if isinstance(v, list) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            v = ",".join(repr(float(x)) for x in v)
        elif isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise ConfigError(f"expected a number, a string or an array of numbers, got {_quote(v)}",
                              file=source, key=f"sim.{k}")
        sim[str(k)] = str(v)
    stab = _parse_stabilise(_Reader(top.get("stabilise", dict, {}, "a [stabilise] table"), "stabilise", source))
    top.finish()
    return GimbalConfig(name, joints, bus, orientations, stop, mjcf, description, source,  # type: ignore[arg-type]
                        servo_model, sim, stabilise=stab)


#: TOML integers are 64-bit signed (toml.io, "Integer"); tomllib accepts any length
_TOML_INT = (-(1 << 63), (1 << 63) - 1)
#: deepest nesting of arrays and inline tables read (a config needs 2)
_MAX_TOML_DEPTH = 32


def _toml_line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _toml_too_deep(text: str) -> int:
    """The line where ``[``/``{`` first nest deeper than :data:`_MAX_TOML_DEPTH` (a rough scan:
    strings and comments are not told apart; only used to say where a document goes too deep)."""
    import re
    depth = 0
    for m in re.finditer(r"[\[{]|[\]}]", text):
        depth = depth + 1 if m.group() in "[{" else max(0, depth - 1)
        if depth > _MAX_TOML_DEPTH:
            return _toml_line(text, m.start())
    return 1


def _check_toml_values(data: Mapping[str, Any], file: str) -> None:
    """Refuse integers outside TOML's 64-bit range and nesting deeper than
    :data:`_MAX_TOML_DEPTH`, naming the key (an iterative walk: no recursion)."""
    stack: list[tuple[str, Any, int]] = [("", data, 0)]
    while stack:
        key, v, depth = stack.pop()
        if isinstance(v, (dict, list)):
            if depth > _MAX_TOML_DEPTH:
                raise ConfigError(f"arrays and tables nested deeper than {_MAX_TOML_DEPTH} levels",
                                  file=file, key=key)
            if isinstance(v, dict):
                names = (_key_name(k) for k in v)
                children = [(f"{key}.{k}" if key else k, x) for k, x in zip(names, v.values())]
            else:
                children = [(f"{key}[{n}]", x) for n, x in enumerate(v)]
            stack.extend((k, x, depth + 1) for k, x in children)
        elif isinstance(v, int) and not isinstance(v, bool) and not _TOML_INT[0] <= v <= _TOML_INT[1]:
            raise ConfigError(f"integer of {len(str(abs(v)))} digits is out of range: TOML integers "
                              f"are 64-bit, {_TOML_INT[0]} .. {_TOML_INT[1]}", file=file, key=key)


def _check_name(name: str, file: str | None, key: str) -> None:
    """Refuse a name with a control character: names end up in one-line messages and recording headers."""
    from .files import control_char
    i = control_char(name)
    if i >= 0:
        raise ConfigError(f"name {excerpt(name)} has a control character (U+{ord(name[i]):04X}) at position "
                          f"{i + 1}; a name is printed on one line, in messages and recordings",
                          file=file, key=key)


def load_config(path: str | Path) -> GimbalConfig:
    """Read and validate a TOML config file. Errors name the file and key (or line).

    Only a regular UTF-8 file of at most :data:`~gimbalctl.files.MAX_CONFIG_BYTES`
    bytes is read; integers must fit TOML's 64 bits, nesting at most 32 levels deep.
    """
    from .files import MAX_CONFIG_BYTES, decode_utf8, read_user_bytes

    name = str(path)

    def error(message: str, *, line: int | None = None) -> ConfigError:
        return ConfigError(f"line {line}: {message}" if line else f"cannot read config: {message}",
                           file=name)

    data = read_user_bytes(name, what="config file", limit=MAX_CONFIG_BYTES, error=error)
    text = decode_utf8(data, what="config file", error=error)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", file=name) from None
    except RecursionError:
        raise ConfigError(f"line {_toml_too_deep(text)}: not valid TOML: arrays or inline tables nested "
                          f"deeper than {_MAX_TOML_DEPTH} levels", file=name) from None
    except ValueError:               # an integer longer than Python's int-from-text limit (4300 digits)
        import re
        m = re.search(r"[0-9][0-9_]{300,}", text)
        where = f"line {_toml_line(text, m.start())}: " if m else ""
        raise ConfigError(f"{where}not valid TOML: a number is too long; TOML integers are 64-bit, "
                          f"{_TOML_INT[0]} .. {_TOML_INT[1]}", file=name) from None
    _check_toml_values(doc, name)
    return parse_config(doc, name)


def default_config_path() -> Path:
    """The default config (``configs/yaw-pitch-roll.toml``)."""
    return CONFIG_DIR / f"{DEFAULT_CONFIG}.toml"


def resolve_config(spec: str | Path | None) -> Path:
    """A config path from a CLI value: a path, or the name of a shipped config; None → default."""
    if spec is None:
        return default_config_path()
    p = Path(spec)
    if p.exists():
        return p
    shipped = CONFIG_DIR / f"{spec}.toml"
    if shipped.exists():
        return shipped
    names = sorted(x.stem for x in CONFIG_DIR.glob("*.toml"))
    raise ConfigError(f"no such config file; shipped configs: {', '.join(names)}", file=str(spec))

"""The Foxglove channels of a run: topics, schemas and per-cycle encoders, shared by the live view
(:mod:`gimbalctl.view`) and MCAP recordings (:mod:`gimbalctl.mcap_log`), so both carry the same bytes.

Topics::

    /tf             foxglove.FrameTransforms (protobuf), from the MEASURED joints:
                    base → <joint0>_link → <joint1>_link → <joint2>_link → payload (→ camera, when the
                    config has a camera mount), and base → target (the commanded orientation)
    /gimbal/state   gimbalctl/msg/GimbalState (ros2msg schema, CDR): one control cycle (see STATE_MSG)
    /gimbal/target  foxglove.PoseInFrame (protobuf) in frame base: the commanded orientation
    /gimbal/scene   foxglove.SceneUpdate (protobuf): primitives locked to the frames — a base plate, one
                    shaft per joint along its axis, the payload box with its optical (x) axis, a target arrow
    /gimbal/log     foxglove.Log (protobuf): notes, e.g. how the run stopped

Frames are FLU; a transform's rotation maps child-frame vectors to parent-frame vectors (so the chain
base → payload composes to ``R_BP = fk(joints)``). Every origin is the same point: the joint axes meet.

Time: a message's log time (and every stamp in it) is the wall clock at the run's first cycle, in ns since
the epoch, plus the cycle's bus-clock time ``t_s``: a sim:// run keeps its sim time line.

The per-cycle encoders are plain ``struct`` code (a few µs a cycle); only the channels, the scene and the log
messages need the ``foxglove`` package (``.venv/bin/pip install -e '.[view]'``), imported when asked for.
"""
from __future__ import annotations

import importlib
import math
import struct
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Mapping, Sequence

from .config import GimbalConfig
from .errors import InputError

__all__ = ["TF", "STATE", "TARGET", "SCENE", "LOG", "STATE_SCHEMA_NAME", "STATE_MSG", "STATE_FIELDS",
           "STATE_LAYOUTS", "require", "frame_names", "camera_mount", "CycleEncoder", "decode_state",
           "Channels", "open_channels", "scene_update", "log_message"]

TF = "/tf"
STATE = "/gimbal/state"
TARGET = "/gimbal/target"
SCENE = "/gimbal/scene"
LOG = "/gimbal/log"

DEG = 180.0 / math.pi
Quat = tuple[float, float, float, float]

# Python module → the distribution that provides it (named in the error when it is missing)
_PACKAGES = {"foxglove": "foxglove-sdk", "mcap": "mcap"}


def require(modules: Sequence[str], what: str) -> list[ModuleType]:
    """Import ``modules`` (e.g. ``("foxglove",)``) or raise InputError naming the ``view`` extra."""
    out, missing = [], []
    for name in modules:
        try:
            out.append(importlib.import_module(name))
        except ImportError:
            missing.append(_PACKAGES.get(name, name))
    if missing:
        raise InputError(f"{what} needs {' and '.join(missing)}, which {'is' if len(missing) == 1 else 'are'} "
                         "not installed: .venv/bin/pip install -e '.[view]'")
    return out


# --------------------------------------------------------------------------- the state message

#: fields of gimbalctl/msg/GimbalState in order (name, ros2msg type, array length or 0); angles in degrees
STATE_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("t_s", "float64", 0),              # time since the run began, s (bus clock: sim time on sim://)
    ("traj_t_s", "float64", 0),         # trajectory (source) time, s; NaN outside the trajectory
    ("src_t_s", "float64", 0),          # the file's time of the pose played (traj_t_s before retiming and
                                        # easing), s from its first sample; NaN outside the trajectory
    ("target_q", "float64", 4),         # commanded orientation w, x, y, z (base frame)
    ("cmd_deg", "float64", 3),          # goal position sent to each servo (servo angle)
    ("meas_deg", "float64", 3),         # present position read back
    ("cmd_vel_deg_s", "float64", 3),    # commanded joint velocity (step between goals × control rate)
    ("vel_deg_s", "float64", 3),        # present velocity read back
    ("err_deg", "float64", 0),          # angle between the target and fk(measured joints)
    ("margin_deg", "float64", 3),       # measured joint to its nearest limit (negative: outside)
    ("speed_margin_deg_s", "float64", 3),   # joint speed limit minus |measured velocity|
    ("cycle_us", "float64", 0),         # time spent in the cycle (solve + write + read), µs
    ("cycle", "uint32", 0),             # cycle number since the recording began, from 0
    ("overrun", "bool", 0),             # the cycle missed its deadline
    ("fault", "string", 0),             # empty, or the fault of this cycle (servo error bits, missed read)
)
STATE_SCHEMA_NAME = "gimbalctl/msg/GimbalState"


def _state_msg(fields: Sequence[tuple[str, str, int]]) -> str:
    return ("# One control cycle of gimbalctl. Joints base -> payload; angles in degrees, times in seconds.\n"
            + "".join(f"{t}{f'[{n}]' if n else ''} {name}\n" for name, t, n in fields))


STATE_MSG = _state_msg(STATE_FIELDS)
_FIELDS_V1 = tuple(f for f in STATE_FIELDS if f[0] != "src_t_s")
#: the schema text of every GimbalState layout a recording may carry → its fields: the present one and
#: the one before ``src_t_s`` (recordings made before it was added still read back, without that column)
STATE_LAYOUTS: dict[str, tuple[tuple[str, str, int], ...]] = {STATE_MSG: STATE_FIELDS,
                                                               _state_msg(_FIELDS_V1): _FIELDS_V1}


def _cdr(fields: Sequence[tuple[str, str, int]]) -> struct.Struct:
    # CDR (little endian): encapsulation header, the float64s (8-aligned from the header's end), uint32,
    # bool, 3 bytes padding to the string's uint32 length (which counts the closing NUL), the string.
    return struct.Struct(f"<4s{sum(n or 1 for _, t, n in fields if t == 'float64')}dI?3xI")


_STATE = _cdr(STATE_FIELDS)
_STRUCTS = {f: _cdr(f) for f in STATE_LAYOUTS.values()}
_CDR_LE = b"\x00\x01\x00\x00"


def decode_state(data: bytes, fields: Sequence[tuple[str, str, int]] = STATE_FIELDS) -> dict[str, Any]:
    """One /gimbal/state message → {field: float, tuple, int, bool or str} (the inverse of
    :meth:`CycleEncoder.state`); ``fields``: its layout (:data:`STATE_LAYOUTS` of its schema text)."""
    st = _STATE if fields is STATE_FIELDS else _STRUCTS.get(tuple(fields)) or _cdr(fields)
    if len(data) < st.size + 1 or data[:4] != _CDR_LE:
        raise ValueError("not a little-endian CDR GimbalState message")
    v = st.unpack_from(data)
    n = v[-1]
    if n < 1 or st.size + n > len(data):
        raise ValueError("GimbalState: bad fault string length")
    out: dict[str, Any] = {}
    i = 1
    for name, typ, k in fields:
        if typ == "string":
            out[name] = data[st.size:st.size + n - 1].decode("utf-8", "replace")
        elif k:
            out[name] = tuple(v[i:i + k])
            i += k
        else:
            out[name] = v[i]
            i += 1
    return out


# --------------------------------------------------------------------------- protobuf, by hand

def _varint(n: int) -> bytes:
    if n < 0x80:
        return bytes((n,))
    if n < 0x4000:
        return bytes((n & 0x7F | 0x80, n >> 7))
    out = bytearray()
    while n >= 0x80:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _field(number: int, body: bytes) -> bytes:
    """A length-delimited protobuf field (wire type 2)."""
    return _varint(number << 3 | 2) + _varint(len(body)) + body


def _string(number: int, s: str) -> bytes:
    return _field(number, s.encode("utf-8"))


# Quaternion {x = 1, y = 2, z = 3, w = 4}: tagged doubles (proto3 leaves zeros out: one axis and w for a joint)
_QUAT4 = struct.Struct("<BdBdBdBd")


def _quat_fields(q: Quat) -> bytes:
    return _QUAT4.pack(0x09, q[1], 0x11, q[2], 0x19, q[3], 0x21, q[0])


def frame_names(config: GimbalConfig) -> tuple[str, ...]:
    """The frame chain base → one link per joint → payload (→ camera), as published on /tf."""
    chain = ("base",) + tuple(f"{j.name}_link" for j in config.joints) + ("payload",)
    return chain + (("camera",) if camera_mount(config) is not None else ())


def camera_mount(config: GimbalConfig) -> Quat | None:
    """The camera's fixed rotation from the payload (R_PC as w, x, y, z), when the config has one.

    Read from a ``camera`` attribute of the config with ``quat`` (w, x, y, z); None when there is none.
    """
    cam = getattr(config, "camera", None)
    q = getattr(cam, "quat", None) if cam is not None else None
    return tuple(float(x) for x in q) if q is not None else None  # type: ignore[return-value]


class CycleEncoder:
    """Encodes one control cycle for /tf, /gimbal/target and /gimbal/state (no foxglove import needed).

    Angles in, radians; out, as documented per topic. ``rate_hz`` turns the step between consecutive
    goals into the commanded velocity.
    """

    def __init__(self, config: GimbalConfig, rate_hz: float):
        self.config = config
        self.rate = float(rate_hz)
        js = config.joints
        self._tags = tuple(0x09 + 8 * j.axis_index for j in js)      # the Quaternion field of each joint axis
        self._sz = tuple((j.direction * 0.5, j.zero) for j in js)
        self._lo = tuple(j.min for j in js)
        self._hi = tuple(j.max for j in js)
        self._vmax = tuple(j.max_velocity for j in js)
        names = frame_names(config)
        self._links = [self._names(names[i], names[i + 1]) + b"\x2a\x12" for i in range(3)]
        # transforms that do not move with the joints: their bytes but the stamp are fixed
        fixed = [(names[3], names[4], (1.0, 0.0, 0.0, 0.0))]
        cam = camera_mount(config)
        if cam is not None:
            fixed.append(("payload", "camera", cam))
        self._fixed = [self._names(p, c) + _field(5, _quat_fields(q)) for p, c, q in fixed]
        self._target = self._names("base", "target") + b"\x2a\x24"
        self._base = _string(2, "base")
        self._sec = -1
        self._sec_field = b""
        self._heads: dict[int, tuple[struct.Struct, tuple[bytes, ...], tuple[bytes, ...]]] = {}

    @staticmethod
    def _names(parent: str, child: str) -> bytes:
        # FrameTransform: parent_frame_id = 2, child_frame_id = 3, translation = 4 (zero: an empty Vector3)
        return _string(2, parent) + _string(3, child) + b"\x22\x00"

    def stamp(self, ns: int) -> bytes:
        """google.protobuf.Timestamp {seconds = 1, nanos = 2} of ``ns`` as field 1 (the seconds cached)."""
        sec, nsec = divmod(ns, 1_000_000_000)
        if sec != self._sec:
            self._sec, self._sec_field = sec, b"\x08" + _varint(sec)
        body = self._sec_field + (b"\x10" + _varint(nsec) if nsec else b"")
        return b"\x0a" + bytes((len(body),)) + body

    def _head(self, n: int) -> tuple[struct.Struct, tuple[bytes, ...], tuple[bytes, ...]]:
        """For an ``n``-byte stamp: one Struct packing the three links and the target (each FrameTransform:
        field 1 of FrameTransforms, its fixed bytes, the rotation's doubles, the stamp last), their fixed
        bytes, and the transforms that do not move (complete but for the stamp)."""
        links = tuple(b"\x0a" + _varint(len(p) + 18 + n) + p for p in self._links)
        target = b"\x0a" + _varint(len(self._target) + 36 + n) + self._target
        fixed = tuple(b"\x0a" + _varint(len(p) + n) + p for p in self._fixed)
        fmt = "<" + "".join(f"{len(h)}sBdBd{n}s" for h in links) + f"{len(target)}sBdBdBdBd{n}s"
        self._heads[n] = h = (struct.Struct(fmt), links + (target,), fixed)
        return h

    def tf(self, ns: int, meas: Sequence[float], target: Quat) -> bytes:
        """foxglove.FrameTransforms of the measured joints ``meas`` (rad) and the ``target`` frame."""
        st = self.stamp(ns)
        packer, (h0, h1, h2, ht), fixed = self._heads.get(len(st)) or self._head(len(st))
        (s0, z0), (s1, z1), (s2, z2) = self._sz
        a0, a1, a2 = s0 * (meas[0] - z0), s1 * (meas[1] - z1), s2 * (meas[2] - z2)
        t0, t1, t2 = self._tags
        sin, cos = math.sin, math.cos
        out = packer.pack(h0, t0, sin(a0), 0x21, cos(a0), st, h1, t1, sin(a1), 0x21, cos(a1), st,
                          h2, t2, sin(a2), 0x21, cos(a2), st,
                          ht, 0x09, target[1], 0x11, target[2], 0x19, target[3], 0x21, target[0], st)
        return out + fixed[0] + st if len(fixed) == 1 else out + b"".join(f + st for f in fixed)

    def target(self, ns: int, target: Quat) -> bytes:
        """foxglove.PoseInFrame {timestamp 1, frame_id 2, pose 3 {position 1, orientation 2}} in base."""
        return self.stamp(ns) + self._base + b"\x1a\x28\x0a\x00\x12\x24" + _quat_fields(target)

    def state(self, cycle: int, t: float, traj_t: float | None, target: Quat, cmd: Sequence[float],
              prev_cmd: Sequence[float] | None, meas: Sequence[float], vel: Sequence[float], err: float,
              cycle_s: float, overrun: bool, fault: str, src_t: float | None = None) -> bytes:
        """gimbalctl/msg/GimbalState (CDR) of one cycle; angles in rad, times in s (written as STATE_FIELDS
        says). ``prev_cmd``: the previous cycle's goal (None for the first: commanded velocity 0);
        ``src_t``: the file's time of the pose played (None: NaN)."""
        r, D = self.rate, DEG
        lo, hi, vm = self._lo, self._hi, self._vmax
        c0, c1, c2 = cmd
        m0, m1, m2 = meas
        v0, v1, v2 = vel
        if prev_cmd is None:
            w0 = w1 = w2 = 0.0
        else:
            w0, w1, w2 = (c0 - prev_cmd[0]) * r * D, (c1 - prev_cmd[1]) * r * D, (c2 - prev_cmd[2]) * r * D
        fb = fault.encode("utf-8") if fault else b""
        return _STATE.pack(
            _CDR_LE, t, math.nan if traj_t is None else traj_t, math.nan if src_t is None else src_t,
            target[0], target[1], target[2], target[3],
            c0 * D, c1 * D, c2 * D, m0 * D, m1 * D, m2 * D, w0, w1, w2, v0 * D, v1 * D, v2 * D, err * D,
            min(m0 - lo[0], hi[0] - m0) * D, min(m1 - lo[1], hi[1] - m1) * D, min(m2 - lo[2], hi[2] - m2) * D,
            (vm[0] - abs(v0)) * D, (vm[1] - abs(v1)) * D, (vm[2] - abs(v2)) * D, cycle_s * 1e6,
            cycle & 0xFFFFFFFF, bool(overrun), len(fb) + 1) + fb + b"\x00"


# --------------------------------------------------------------------------- foxglove channels

@dataclass
class Channels:
    """The foxglove channels of one run in one foxglove ``Context`` (one per sink kind)."""

    tf: Any
    state: Any
    target: Any
    scene: Any
    log: Any

    def subscribed(self) -> bool:
        """Whether any sink (a subscribed client, an MCAP file) takes a per-cycle channel."""
        return self.tf.has_sinks() or self.state.has_sinks() or self.target.has_sinks()


def open_channels(fg: ModuleType, context: Any, config: GimbalConfig,
                  metadata: Mapping[str, str] | None = None) -> Channels:
    """The five channels in ``context``; ``metadata`` (plus the joint names) goes on the state channel."""
    m = fg.messages
    meta = {"joints": ",".join(config.joint_names), "frames": ",".join(frame_names(config)),
            **{str(k): str(v) for k, v in (metadata or {}).items()}}

    def proto(topic: str, msg: Any) -> Any:
        return fg.Channel(topic, schema=msg.get_schema(), message_encoding="protobuf", context=context)

    state = fg.Channel(STATE, schema=fg.Schema(name=STATE_SCHEMA_NAME, encoding="ros2msg",
                                               data=STATE_MSG.encode()),
                       message_encoding="cdr", context=context, metadata=meta)
    return Channels(tf=proto(TF, m.FrameTransforms), state=state, target=proto(TARGET, m.PoseInFrame),
                    scene=proto(SCENE, m.SceneUpdate), log=proto(LOG, m.Log))


def _stamp(m: ModuleType, ns: int) -> Any:
    return m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(m: ModuleType, xyz: Sequence[float] = (0.0, 0.0, 0.0), q: Quat = (1.0, 0.0, 0.0, 0.0)) -> Any:
    return m.Pose(position=m.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                  orientation=m.Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]))


# a cylinder's axis is its z: these turn z onto x, y or z
_Z_ONTO = ((math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0), (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0),
           (1.0, 0.0, 0.0, 0.0))
_JOINT_COLOURS = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17))


def scene_update(fg: ModuleType, config: GimbalConfig, ns: int) -> bytes:
    """foxglove.SceneUpdate of the gimbal as primitives locked to its frames (sizes in m, illustrative)."""
    m = fg.messages

    def colour(rgb: Sequence[float], a: float = 1.0) -> Any:
        return m.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def entity(eid: str, frame: str, **prims: Any) -> Any:
        return m.SceneEntity(timestamp=_stamp(m, ns), frame_id=frame, id=eid, frame_locked=True, **prims)

    names = frame_names(config)
    ents = [entity("base", "base", cylinders=[m.CylinderPrimitive(
        pose=_pose(m, (0.0, 0.0, -0.075)), size=m.Vector3(x=0.16, y=0.16, z=0.02),
        bottom_scale=1.0, top_scale=1.0, color=colour((0.35, 0.35, 0.38)))])]
    for n, j in enumerate(config.joints):
        length = 0.13 - 0.03 * n
        ents.append(entity(names[n + 1], names[n + 1], cylinders=[m.CylinderPrimitive(
            pose=_pose(m, q=_Z_ONTO[j.axis_index]), size=m.Vector3(x=0.012, y=0.012, z=length),
            bottom_scale=1.0, top_scale=1.0, color=colour(_JOINT_COLOURS[n % 3]))]))
    ents.append(entity("payload", "payload",
                       cubes=[m.CubePrimitive(pose=_pose(m), size=m.Vector3(x=0.08, y=0.05, z=0.04),
                                              color=colour((0.2, 0.2, 0.2)))],
                       arrows=[m.ArrowPrimitive(pose=_pose(m, (0.04, 0.0, 0.0)), shaft_length=0.12,
                                                shaft_diameter=0.008, head_length=0.03, head_diameter=0.02,
                                                color=colour((0.84, 0.15, 0.16)))]))
    ents.append(entity("target", "target", arrows=[m.ArrowPrimitive(
        pose=_pose(m, (0.04, 0.0, 0.0)), shaft_length=0.16, shaft_diameter=0.004, head_length=0.03,
        head_diameter=0.014, color=colour((0.58, 0.40, 0.74), 0.6))]))
    return m.SceneUpdate(entities=ents).encode()


def log_message(fg: ModuleType, ns: int, text: str, warning: bool = False) -> bytes:
    """foxglove.Log of a note (e.g. "stopped: interrupted")."""
    m = fg.messages
    level = m.LogLevel.Warning if warning else m.LogLevel.Info
    return m.Log(timestamp=_stamp(m, ns), level=level, message=text, name="gimbalctl").encode()

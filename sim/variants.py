"""Simulated gimbals that are not the model: payload, friction, inertia and gain overrides.

The controller's datasheet model (:func:`gimbalctl.playback.servo_lag_time`) and the shipped MJCF
describe one nominal gimbal. A :class:`Variant` edits the loaded MuJoCo model and each servo's
firmware so a test or a benchmark can run against a gimbal that differs from what the controller
assumes (``sim://?payload_mass=1.0&payload_com=0.05,0,0.02``). :func:`parse_settings`,
:func:`apply_settings` and :func:`with_servos` start servos with control-table values (or a model) that a
previous set-up left wrong (``gimbalctl emulate --set/--servo``, for ``doctor``).

Keys (URL query or keywords of ``open_bus``); a key may end in ``.JOINT`` (``friction_scale.pitch=3``)
to change one joint only, where it is a joint's property:

=====================  ==================================================================================
``payload_mass``       kg: the mass of the body carried by the last joint (the payload and its bracket;
                       nominally 0.2 kg); its inertia scales with the mass (same shape)
``payload_com``        m, ``x,y,z``: its centre of mass in its body frame (FLU at zero angles)
``payload_inertia_scale``  × its rotational inertia (after ``payload_mass``)
``friction_scale``     × the joint's Coulomb friction (MJCF ``frictionloss``, 0.03 N·m nominal)
``friction``           N·m: the joint's Coulomb friction
``armature_scale``     × the joint's reflected rotor inertia (MJCF ``armature``)
``damping_scale``      × the joint's mechanical viscous damping (not the motor's back-EMF)
``p_gain_scale``       × the servo's effective position P gain: the register still reads its value,
                       the loop acts as if it were scaled (firmware ``p_divisor``), a gimbal whose servo
                       is not the datasheet's
``p_gain``, ``d_gain``, ``i_gain``  register values written at power-on (RAM: a reboot restores the
                       factory gains, as on a real servo configured by a setup script)
``mount_zero_deg``     deg: how the servo is really mounted: the servo angle at the joint's geometric
                       zero (the config says ``zero_deg``; calibrate finds the truth)
``mount_direction``    1 or -1: the real direction of the servo on its joint
=====================  ==================================================================================
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from gimbalctl import control_table as ct
from gimbalctl.config import GimbalConfig
from gimbalctl.control_table import POSITION_D_GAIN, POSITION_I_GAIN, POSITION_P_GAIN
from gimbalctl.errors import InputError

__all__ = ["Variant", "VARIANT_KEYS", "GLOBAL_KEYS", "JOINT_KEYS", "parse_settings", "apply_settings", "with_servos"]

#: keys about the whole gimbal
GLOBAL_KEYS = ("payload_mass", "payload_com", "payload_inertia_scale")
#: keys about one joint (or every joint without a ``.JOINT`` suffix)
JOINT_KEYS = ("friction_scale", "friction", "armature_scale", "damping_scale", "p_gain_scale",
              "p_gain", "d_gain", "i_gain", "mount_zero_deg", "mount_direction")
VARIANT_KEYS = GLOBAL_KEYS + JOINT_KEYS
_GAIN_ITEMS = {"p_gain": POSITION_P_GAIN, "d_gain": POSITION_D_GAIN, "i_gain": POSITION_I_GAIN}
_RANGES = {"payload_mass": (1e-3, 20.0), "payload_inertia_scale": (1e-2, 100.0), "friction_scale": (0.0, 100.0),
           "friction": (0.0, 10.0), "armature_scale": (1e-2, 100.0), "damping_scale": (0.0, 100.0),
           "p_gain_scale": (0.01, 100.0), "mount_zero_deg": (-360.0, 360.0), "mount_direction": (-1.0, 1.0)}


def _number(key: str, v: Any, lo: float, hi: float) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"sim:// option {key}={v!r}: expected a number in {lo:g}..{hi:g}") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise InputError(f"sim:// option {key}={v!r}: expected a number in {lo:g}..{hi:g}")
    return x


@dataclass(frozen=True)
class Variant:
    """Overrides of the nominal simulated gimbal. ``joints[name][key]`` per joint (``"*"``: every joint)."""

    payload_mass: float | None = None
    payload_com: tuple[float, float, float] | None = None
    payload_inertia_scale: float | None = None
    joints: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return self.payload_mass is None and self.payload_com is None and self.payload_inertia_scale is None \
            and not self.joints

    # ------------------------------------------------------------------ parsing
    @classmethod
    def pop_from(cls, options: dict[str, Any], joint_names: tuple[str, ...]) -> "Variant":
        """Remove the variant keys from ``options`` (a URL query or keywords) and return them; errors name
        the key, the allowed range, and the joints for an unknown ``.JOINT``."""
        glob: dict[str, Any] = {}
        joints: dict[str, dict[str, float]] = {}
        for key in list(options):
            base, _, joint = str(key).partition(".")
            if base not in VARIANT_KEYS:
                continue
            v = options.pop(key)
            if base in GLOBAL_KEYS:
                if joint:
                    raise InputError(f"sim:// option {key}: {base} is about the payload, not one joint")
                if base == "payload_com":
                    parts = str(v).split(",") if not isinstance(v, (tuple, list)) else list(v)
                    if len(parts) != 3:
                        raise InputError(f"sim:// option payload_com={v!r}: expected x,y,z in m")
                    glob[base] = tuple(_number("payload_com", p, -1.0, 1.0) for p in parts)
                else:
                    glob[base] = _number(key, v, *_RANGES[base])
                continue
            if joint and joint not in joint_names:
                raise InputError(f"sim:// option {key}: no joint {joint!r} (joints: {', '.join(joint_names)})")
            if base in _GAIN_ITEMS:
                it = _GAIN_ITEMS[base]
                x = _number(key, v, it.lo if it.lo is not None else 0, it.hi if it.hi is not None else 16383)
                if x != int(x):
                    raise InputError(f"sim:// option {key}={v!r}: expected a whole register value")
            else:
                x = _number(key, v, *_RANGES[base])
                if base == "mount_direction" and x not in (1.0, -1.0):
                    raise InputError(f"sim:// option {key}={v!r}: expected 1 or -1")
            joints.setdefault(joint or "*", {})[base] = x
        return cls(joints=joints, **glob)

    def joint(self, name: str) -> dict[str, float]:
        """The overrides of joint ``name`` (its own over the every-joint ones)."""
        return {**self.joints.get("*", {}), **self.joints.get(name, {})}

    # ------------------------------------------------------------------ applying
    def mounted(self, config: Any) -> Any:
        """``config`` with the real mounting (``mount_zero_deg``, ``mount_direction``) in place of its own:
        the config the simulated world is built on (the bus keeps the user's)."""
        joints = []
        for j in config.joints:
            o = self.joint(j.name)
            joints.append(dataclasses.replace(
                j, zero=math.radians(o["mount_zero_deg"]) if "mount_zero_deg" in o else j.zero,
                direction=int(o.get("mount_direction", j.direction))))
        return dataclasses.replace(config, joints=tuple(joints))

    def firmware_physics(self, name: str, physics: Mapping[str, float]) -> dict[str, float]:
        """The firmware physics of joint ``name``: ``physics`` with ``p_gain_scale`` folded into ``p_divisor``."""
        out = dict(physics)
        s = self.joint(name).get("p_gain_scale")
        if s is not None:
            out["p_divisor"] = float(out.get("p_divisor", 128.0)) / s
        return out

    def power_on_registers(self, name: str) -> list[tuple[Any, int]]:
        """(item, value) register writes joint ``name``'s servo gets at power-on."""
        j = self.joint(name)
        return [(it, int(j[k])) for k, it in _GAIN_ITEMS.items() if k in j]

    def apply_model(self, model: Any, joint_names: tuple[str, ...], back_emf: Mapping[str, float]) -> None:
        """Edit the compiled MuJoCo ``model`` in place: payload body, then each joint's friction, armature
        and mechanical damping (``back_emf[name]``, N·m·s/rad, is the motor's part of the MJCF damping).
        Derived constants are recomputed."""
        import mujoco
        jid = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joint_names}
        body = int(model.jnt_bodyid[jid[joint_names[-1]]])
        if self.payload_mass is not None:
            ratio = self.payload_mass / float(model.body_mass[body])
            model.body_mass[body] = self.payload_mass
            model.body_inertia[body] = np.asarray(model.body_inertia[body]) * ratio
        if self.payload_inertia_scale is not None:
            model.body_inertia[body] = np.asarray(model.body_inertia[body]) * self.payload_inertia_scale
        if self.payload_com is not None:
            model.body_ipos[body] = self.payload_com
            # the principal axes stay the body's own (a point mass moved, not a rotated camera)
            model.body_iquat[body] = (1.0, 0.0, 0.0, 0.0)
        for n in joint_names:
            o = self.joint(n)
            d = int(model.jnt_dofadr[jid[n]])
            if "friction" in o:
                model.dof_frictionloss[d] = o["friction"]
            if "friction_scale" in o:
                model.dof_frictionloss[d] = float(model.dof_frictionloss[d]) * o["friction_scale"]
            if "armature_scale" in o:
                model.dof_armature[d] = float(model.dof_armature[d]) * o["armature_scale"]
            if "damping_scale" in o:
                b = back_emf[n]
                mech = max(0.0, float(model.dof_damping[d]) - b)
                model.dof_damping[d] = b + mech * o["damping_scale"]
        data = mujoco.MjData(model)
        mujoco.mj_setConst(model, data)

    def describe(self) -> str:
        """The overrides as URL query text (``payload_mass=1&friction_scale=3``), '' when none."""
        parts = []
        if self.payload_mass is not None:
            parts.append(f"payload_mass={self.payload_mass:g}")
        if self.payload_com is not None:
            parts.append("payload_com=" + ",".join(f"{x:g}" for x in self.payload_com))
        if self.payload_inertia_scale is not None:
            parts.append(f"payload_inertia_scale={self.payload_inertia_scale:g}")
        for j, kv in self.joints.items():
            for k, v in kv.items():
                parts.append(f"{k}{'' if j == '*' else '.' + j}={v:g}")
        return "&".join(parts)


# --------------------------------------------------------------------------- settings a set-up left

def parse_settings(specs: Sequence[str], ids: Sequence[int]) -> list[tuple[int, ct.Item, int]]:
    """``ID:ITEM=VALUE`` texts (``2:return_delay_time=250``, ``*:Drive Mode=1``; ITEM a control-table
    name, case and ``_``/space free) → (id, item, value); errors name the text and what is allowed."""
    out = []
    items = {it.name.lower().replace(" ", "_"): it for it in ct.SERVO_MODELS["XM430-W350"].items.values()}
    for spec in specs:
        who, sep, rest = spec.partition(":")
        name, eq, val = rest.partition("=")
        if not sep or not eq:
            raise InputError(f"--set {spec!r}: expected ID:ITEM=VALUE, e.g. 2:return_delay_time=250")
        key = name.strip().lower().replace(" ", "_")
        it = items.get(key)
        if it is None or not it.writable:
            raise InputError(f"--set {spec!r}: no writable item {name!r}; e.g. "
                             + ", ".join(k for k, i in items.items() if i.writable and i.eeprom))
        try:
            v = int(val, 0)
        except ValueError:
            raise InputError(f"--set {spec!r}: the value must be an integer") from None
        targets = list(ids) if who.strip() == "*" else None
        if targets is None:
            try:
                targets = [int(who)]
            except ValueError:
                raise InputError(f"--set {spec!r}: ID must be a servo id or *") from None
            if targets[0] not in ids:
                raise InputError(f"--set {spec!r}: no servo id {targets[0]} (ids: {', '.join(map(str, ids))})")
        out += [(t, it, v) for t in targets]
    return out


def apply_settings(world: Any, settings: Sequence[tuple[int, ct.Item, int]]) -> None:
    """Write each (id, item, value) into the world's servo with that id, as a previous set-up left it
    (torque off: EEPROM too); a value the servo refuses raises InputError naming it."""
    by_id = {fw.id: fw for fw in world.servos}
    for sid, it, v in settings:
        fw = by_id[sid]
        if fw.write_value(it.address, v):
            raise InputError(f"--set {sid}:{it.name}={v}: the servo refuses it ({fw.last_error_message})")


def with_servos(config: GimbalConfig, specs: Sequence[str]) -> GimbalConfig:
    """The config with the servo models ``ID=MODEL`` swapped in (an emulated gimbal wired with other servos)."""
    joints = list(config.joints)
    for spec in specs:
        who, _, model = spec.partition("=")
        if model not in ct.SERVO_MODELS:
            raise InputError(f"--servo {spec!r}: expected ID=MODEL, MODEL one of {', '.join(ct.SERVO_MODELS)}")
        k = [i for i, j in enumerate(joints) if str(j.id) == who.strip()]
        if not k:
            raise InputError(f"--servo {spec!r}: no servo id {who!r}")
        joints[k[0]] = dataclasses.replace(joints[k[0]], servo=model)
    return dataclasses.replace(config, joints=tuple(joints))  # type: ignore[arg-type]

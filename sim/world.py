"""The simulated gimbal: a MuJoCo model with one X-series :class:`Firmware` per joint.

Angles: the firmware sees the *servo angle* ``q`` (rad from the centre tick
2048, the bus convention); MuJoCo's joint holds the geometric angle
``θ = direction·(q − zero)`` of the config (see :mod:`gimbalctl.config`), so
the payload orientation is ``R = Π Rot(axis_i, θ_i)``.

Stepping. Every physics step (``timestep``, 1 ms by default) each servo's
firmware controls its joint. Two exact-to-a-fraction-of-a-pulse ways to run it:

* the **fast path** (default): while a firmware's controller is a P-D law
  with feedforward on its profile (I gain 0 — the factory setting), World
  maps it onto the MJCF actuator (an integrator whose activation is the
  position trajectory, gain kp, affine bias −kp·θ − kd·θ̇ + feedforward,
  ``forcerange`` ±τ_stall·PWM-limit) and steps in C with
  ``mujoco.mj_step(m, d, nstep=k)`` between events: host writes, profile
  segment ends, chord-tolerance limits in acceleration phases (0.25 pulse),
  the bus-watchdog deadline, and 1-step chunks while the output is
  saturated (overload timing);
* the **slow path**: :meth:`Firmware.tick` in Python every step (used when
  any servo has an I gain, or with ``fast=False``), torque through
  ``qfrc_applied``.

Back-EMF: joint damping = mechanical + τ_stall/ω0 while torque is on, the
mechanical part only while it is off (open motor, back-drivable joint).
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import math
from pathlib import Path
from typing import Any

import numpy as np

from gimbalctl.bus import RAD_PER_TICK
from gimbalctl.config import GimbalConfig
from gimbalctl.errors import ConfigError, InputError

from gimbalctl.so3._kernels import hamilton as _hamilton

from .firmware import Firmware

__all__ = ["World", "mjcf_path", "MODEL_FILES"]

MODEL_FILES = ("yaw-pitch-roll.xml", "yaw-roll-pitch.xml", "yaw-pitch-roll-xl430.xml")
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def mjcf_path(config: GimbalConfig) -> Path:
    """The MJCF file a config names (``[gimbal] mjcf``): shipped model name, or a path
    (relative to the config file). Defaults to ``<config name>.xml``."""
    name = config.mjcf or f"{config.name}.xml"
    candidates = []
    p = Path(name)
    if p.is_absolute():
        candidates.append(p)
    else:
        if config.source:
            candidates.append(Path(config.source).resolve().parent / p)
        candidates.append(Path(str(importlib.resources.files("gimbalctl_sim") / name)))
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(f"MJCF model {name!r} not found (looked in {', '.join(str(c.parent) for c in candidates)}); "
                      f"shipped models: {', '.join(MODEL_FILES)}", file=config.source, key="gimbal.mjcf")


def _shaft_zeros(config: GimbalConfig) -> GimbalConfig:
    """``config`` with each joint's zero moved to the shaft's: a calibrated ``zero_deg`` is on the reading
    *with* the Homing Offset (Present Position = shaft + offset), the world mounts the bare shaft."""
    joints = tuple(j if not j.homing_offset else dataclasses.replace(j, zero=j.zero - j.homing_offset * RAD_PER_TICK)
                   for j in config.joints)
    return dataclasses.replace(config, joints=joints)


class World:
    """MuJoCo model + one firmware per joint, base → payload. Build with :meth:`from_config`."""

    def __init__(self, config: GimbalConfig, model: Any, servos: list[Firmware], *,
                 fast: bool = True, max_chunk: float = 0.01):
        import mujoco
        self._mj = mujoco
        self.config = config
        self.model = model
        self.data = mujoco.MjData(model)
        self.servos = servos
        self.fast = bool(fast)
        self.dt = float(model.opt.timestep)
        self._max_chunk_steps = max(1, int(round(max_chunk / self.dt)))
        self._nsteps = 0
        self.base: Any = None      # a moving base's drive (base_motion.BaseDrive), or None: fixed in E
        m = model
        self._jid, self._qadr, self._dadr, self._act, self._actadr = [], [], [], [], []
        for j in config.joints:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j.name)
            if jid < 0:
                raise ConfigError(f"the MJCF model has no joint named {j.name!r} "
                                  f"(joints: {', '.join(m.joint(i).name for i in range(m.njnt))})",
                                  file=config.source, key="gimbal.mjcf")
            act = [a for a in range(m.nu) if m.actuator_trnid[a, 0] == jid]
            if len(act) != 1 or m.actuator_dyntype[act[0]] != mujoco.mjtDyn.mjDYN_INTEGRATOR \
                    or not m.actuator_forcelimited[act[0]]:
                raise ConfigError(f"joint {j.name!r} needs exactly one <general dyntype=\"integrator\" "
                                  "forcelimited=\"true\"> actuator in the MJCF model",
                                  file=config.source, key="gimbal.mjcf")
            self._jid.append(jid)
            self._qadr.append(int(m.jnt_qposadr[jid]))
            self._dadr.append(int(m.jnt_dofadr[jid]))
            self._act.append(act[0])
            self._actadr.append(int(m.actuator_actadr[act[0]]))
        self._sign = [float(j.direction) for j in config.joints]
        self._zero = [float(j.zero) for j in config.joints]
        self._check_axes()
        self._b = [fw.back_emf_damping for fw in servos]
        self._mech = [max(0.0, float(m.dof_damping[d]) - b) for d, b in zip(self._dadr, self._b)]
        self._torque_cache = [None, None, None]
        self._law_cache: list[Any] = [None, None, None]
        self._mode = ""          # "fast" | "slow"
        self._versions: tuple[int, ...] = ()
        self._use_slow = False
        # numpy views of the arrays the fast path touches (attribute access builds a new view: ~µs)
        self._views = (m.actuator_gainprm, m.actuator_biasprm, m.actuator_forcerange,
                       self.data.act, self.data.ctrl, self.data.qpos, self.data.qvel)
        self._dof_damping = m.dof_damping
        self._afrc = self.data.actuator_force
        self._rows = [(i, fw, self._act[i], self._actadr[i], self._qadr[i], self._dadr[i], self._sign[i],
                       self._zero[i]) for i, fw in enumerate(servos)]
        self._quat_sensor = self._sensor_adr(mujoco.mjtSensor.mjSENS_FRAMEQUAT)
        self._gyro_sensor = self._sensor_adr(mujoco.mjtSensor.mjSENS_GYRO)
        for i, fw in enumerate(servos):
            fw.attach(self._sampler(i), self._clock_fn)
        self._sync_damping()
        mujoco.mj_forward(m, self.data)
        # Nothing reads the sensors while stepping (servos sample qpos/qvel; payload_quat and
        # payload_rate run mj_forward on demand), so they are not evaluated every step: ~10-30 %
        # of the step time on this small model.
        self._sensor_bit = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        m.opt.disableflags |= self._sensor_bit
        # Constraint islands pay off for many bodies; for one 3-joint chain the discovery is pure
        # overhead (~10 % of a step). The constraint problem solved is the same.
        if hasattr(mujoco.mjtDisableBit, "mjDSBL_ISLAND"):
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, config: GimbalConfig, *, timestep: float = 0.001, fast: bool = True,
                    firmware_version: int = 52, max_chunk: float = 0.01, base: Any = None,
                    variant: Any = None,
                    **physics: Any) -> "World":
        """Load the config's MJCF model, one firmware per joint (ids, operating modes and calibrated Homing
        Offsets from the config).

        ``timestep`` in s (physics and firmware tick); ``physics`` goes to every :class:`Firmware`;
        ``base``: a :class:`~gimbalctl_sim.base_motion.BaseOptions` to drive the base along a file;
        ``variant`` (a :class:`~gimbalctl_sim.variants.Variant`) makes the gimbal differ from the nominal one.
        """
        import mujoco
        if not (isinstance(timestep, (int, float)) and 1e-5 <= timestep <= 0.01):
            raise InputError(f"timestep must be within 1e-5..0.01 s, got {timestep!r}")
        path = mjcf_path(config)
        try:
            if base is not None:
                from .base_motion import moving_base_model
                model = moving_base_model(path)
            else:
                model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as e:
            raise ConfigError(f"cannot load MJCF model {path}: {e}", file=config.source,
                              key="gimbal.mjcf") from None
        model.opt.timestep = float(timestep)
        servos = []
        for j in config.joints:
            fw_physics = variant.firmware_physics(j.name, physics) if variant is not None else physics
            fw = Firmware(j.servo, j.id, firmware_version=firmware_version, **fw_physics)
            # EEPROM as a previous set-up left it: the config's operating mode, and the Homing Offset
            # calibrate wrote (a real servo keeps it across power cycles; a fresh sim has only the config)
            err = fw.write(11, bytes([j.mode]))
            if j.homing_offset is not None:
                err = err or fw.write(20, j.homing_offset.to_bytes(4, "little", signed=True))
            for it, v in (variant.power_on_registers(j.name) if variant is not None else []):
                err = err or fw.write_value(it.address, v)
            if err:
                raise ConfigError(f"joint {j.name}: {fw.last_error_message}", file=config.source)
            servos.append(fw)
        config = _shaft_zeros(config)
        if variant is not None:
            variant.apply_model(model, config.joint_names, {j.name: fw.back_emf_damping
                                                            for j, fw in zip(config.joints, servos)})
            config = variant.mounted(config)
        world = cls(config, model, servos, fast=fast, max_chunk=max_chunk)
        if base is not None:
            base.attach(world)
        return world

    def _check_axes(self) -> None:
        m, d = self.model, self._mj.MjData(self.model)
        self._mj.mj_kinematics(m, d)
        for i in (1, 2):      # the joints must form the config's chain, base → payload
            b, parent = int(m.jnt_bodyid[self._jid[i]]), int(m.jnt_bodyid[self._jid[i - 1]])
            while b not in (0, parent):
                b = int(m.body_parentid[b])
            if b != parent:
                names = self.config.joint_names
                raise ConfigError(f"the MJCF joints are not chained in the config's order "
                                  f"({' → '.join(names)}): {names[i]!r} is not carried by {names[i - 1]!r}",
                                  file=self.config.source, key="gimbal.mjcf")
        for i, j in enumerate(self.config.joints):
            ax = d.xaxis[self._jid[i]]
            if not np.allclose(ax, _AXES[j.axis], atol=1e-6):
                raise ConfigError(f"joint {j.name!r}: the MJCF axis at zero is {np.round(ax, 4).tolist()}, "
                                  f"the config says {j.axis}", file=self.config.source, key=f"joints[{i}].axis")

    def _sensor_adr(self, kind: int) -> int | None:
        m = self.model
        for s in range(m.nsensor):
            if m.sensor_type[s] == kind:
                return int(m.sensor_adr[s])
        return None

    def _clock_fn(self) -> float:
        return self._nsteps * self.dt

    def _sampler(self, i: int):
        qpos, qvel = self.data.qpos, self.data.qvel
        qa, da, s, z = self._qadr[i], self._dadr[i], self._sign[i], self._zero[i]

        def sample() -> tuple[float, float, float]:
            return self._nsteps * self.dt, z + s * float(qpos[qa]), s * float(qvel[da])
        return sample

    # ------------------------------------------------------------------ state access
    @property
    def time(self) -> float:
        """Simulation time, s."""
        return self._nsteps * self.dt

    def joint_positions(self) -> np.ndarray:
        """True (unquantised) servo angles q (rad, from the centre tick), base → payload."""
        qp = self.data.qpos
        return np.array([z + s * qp[a] for z, s, a in zip(self._zero, self._sign, self._qadr)])

    def joint_velocities(self) -> np.ndarray:
        """True servo angular velocities q̇ (rad/s), base → payload."""
        qv = self.data.qvel
        return np.array([s * qv[a] for s, a in zip(self._sign, self._dadr)])

    def set_joint_positions(self, q: Any) -> None:
        """Place the joints at servo angles ``q`` (rad), at rest. Use with torque off (like moving by hand)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise InputError(f"set_joint_positions: expected 3 finite angles, got {q!r}")
        for i in range(3):
            self.data.qpos[self._qadr[i]] = self._sign[i] * (q[i] - self._zero[i])
            self.data.qvel[self._dadr[i]] = 0.0
            self.data.act[self._actadr[i]] = self.data.qpos[self._qadr[i]]
        self._mj.mj_forward(self.model, self.data)
        self._law_cache = [None, None, None]

    def _forward_with_sensors(self) -> None:
        opt = self.model.opt
        opt.disableflags &= ~self._sensor_bit
        try:
            self._mj.mj_forward(self.model, self.data)
        finally:
            opt.disableflags |= self._sensor_bit

    def payload_quat(self) -> np.ndarray:
        """Payload orientation (w, x, y, z), w ≥ 0, in the base frame (the framequat sensor), now."""
        q = self.payload_earth_quat()
        if self.base is not None:
            b = self.base.quat()
            q = np.array(_hamilton((b[0], -b[1], -b[2], -b[3]), tuple(q)))
        return -q if q[0] < 0 else q

    def payload_earth_quat(self) -> np.ndarray:
        """The payload's true earth-frame orientation ``q_EP`` (w, x, y, z), w ≥ 0 (the framequat
        sensor: MuJoCo's world frame is E), now."""
        self._forward_with_sensors()
        if self._quat_sensor is None:
            raise ConfigError("the MJCF model has no framequat sensor for the payload", key="gimbal.mjcf")
        q = np.array(self.data.sensordata[self._quat_sensor:self._quat_sensor + 4])
        q /= np.linalg.norm(q)
        return -q if q[0] < 0 else q

    def base_quat(self) -> tuple[float, float, float, float]:
        """The base's true attitude ``q_EB`` (w, x, y, z) now; identity for a fixed base."""
        return (1.0, 0.0, 0.0, 0.0) if self.base is None else self.base.quat()

    def payload_rate(self) -> np.ndarray:
        """Payload angular velocity (rad/s) in the payload frame (the gyro sensor), now."""
        self._forward_with_sensors()
        if self._gyro_sensor is None:
            raise ConfigError("the MJCF model has no gyro sensor for the payload", key="gimbal.mjcf")
        return np.array(self.data.sensordata[self._gyro_sensor:self._gyro_sensor + 3])

    # ------------------------------------------------------------------ stepping
    def advance_to(self, t: float) -> None:
        """Step until the simulation time reaches ``t`` (s), rounded down to whole steps. Cheap when near."""
        n = int((t - self._nsteps * self.dt) / self.dt + 1e-6)
        if n > 0:
            self.step(n)

    def step(self, n: int = 1) -> None:
        """``n`` physics steps, every firmware ticked every step."""
        if n <= 0:
            return
        s0, s1, s2 = self.servos
        v = (s0.config_version, s1.config_version, s2.config_version)
        if v != self._versions:              # something changed since the last step: re-check
            self._sync_damping()
            self._versions = v
            self._use_slow = not self.fast or s0.python_only() or s1.python_only() or s2.python_only()
        run = self._slow if self._use_slow else self._fast
        if self.base is not None:      # a moving base is driven step by step (base_motion.py)
            self.base.run(run, n)
        else:
            run(n)

    def _sync_damping(self) -> None:
        dd = self._dof_damping
        for i, fw in enumerate(self.servos):
            on = fw.torque_enabled
            if self._torque_cache[i] is not on:
                dd[self._dadr[i]] = self._mech[i] + (self._b[i] if on else 0.0)
                self._torque_cache[i] = on

    def _fast(self, n: int) -> None:
        mj, m, d = self._mj, self.model, self.data
        dt = self.dt
        gain, bias, frange, act, ctrl, qpos, qvel = self._views
        afrc = self._afrc
        if self._mode != "fast":
            d.qfrc_applied[:] = 0.0
            self._law_cache = [None, None, None]
            self._mode = "fast"
        applied = self._law_cache
        rows = self._rows
        laws: list[Any] = [None, None, None]
        valid = [0.0, 0.0, 0.0]
        maxk = self._max_chunk_steps
        while n > 0:
            t0 = self._nsteps * dt
            k = n if n < maxk else maxk
            t1 = t0 + k * dt
            chords = None
            for i, fw, a, aa, qa, da, s, z in rows:
                law, h = fw.chunk_law(t0, dt)
                if h < t1 - 1e-12:
                    k = max(1, min(k, int((h - t0) / dt + 1e-6)))
                    t1 = t0 + k * dt
                laws[i] = law
                valid[i] = h
                if law[5] != 0.0:                 # a profile is running: chord over the final chunk
                    chords = (chords or []) + [i]
                    continue
                if law is applied[i]:
                    continue                      # unchanged static law: act stays at q*
                self._apply(i, law, applied[i])
            if chords:
                for i in chords:
                    law = laws[i] = self.servos[i].law(t0, t1)
                    self._apply(i, law, applied[i])
            mj.mj_step(m, d, nstep=k)
            self._nsteps += k
            # book-keeping only where something may happen: an event time, or an output at its
            # limit (MuJoCo's clipped actuator force of the last step) that may start an overload
            af = afrc.tolist()
            for i, fw, a, aa, qa, da, s, z in rows:
                F = laws[i][3]
                if t1 >= valid[i] - 1e-12 or fw._sat_time or (F > 0.0 and abs(af[a]) >= F * 0.999999):
                    was = fw.torque_enabled
                    fw.after_chunk(t1, k * dt, z + s * float(qpos[qa]), s * float(qvel[da]), laws[i], t0)
                    if fw.torque_enabled is not was:
                        self._sync_damping()
            n -= k

    def _apply(self, i: int, law: tuple, old: tuple | None) -> None:
        """Put servo i's law on its MJCF actuator (θ space: direction and zero applied)."""
        kp, kd, b0, F, qs, qds = law
        s = self._sign[i]
        a = self._act[i]
        gain, bias, frange, act, ctrl = self._views[:5]
        if old is None or old[0] != kp or old[1] != kd or old[2] != b0 or old[3] != F or old[5] != qds:
            gain[a, 0] = kp
            bias[a, 0] = s * (b0 + kd * qds)
            bias[a, 1] = -kp
            bias[a, 2] = -kd
            frange[a, 0] = -F
            frange[a, 1] = F
            ctrl[a] = s * qds
        act[self._actadr[i]] = s * (qs - self._zero[i]) if kp or kd else 0.0
        self._law_cache[i] = law

    def _slow(self, n: int) -> None:
        mj, m, d = self._mj, self.model, self.data
        servos, dt = self.servos, self.dt
        if self._mode != "slow":
            for a in self._act:
                m.actuator_gainprm[a, 0] = 0.0
                m.actuator_biasprm[a, :3] = 0.0
                d.ctrl[a] = 0.0
            self._law_cache = [None, None, None]
            self._mode = "slow"
        qpos, qvel, qfrc = self._views[5], self._views[6], d.qfrc_applied
        rows = list(zip(servos, self._qadr, self._dadr, self._sign, self._zero))
        for _ in range(n):
            t = self._nsteps * dt
            for fw, qa, da, s, z in rows:
                was = fw.torque_enabled
                qfrc[da] = s * fw.tick(t, dt, z + s * qpos[qa], s * qvel[da])
                if fw.torque_enabled is not was:
                    self._sync_damping()
            mj.mj_step(m, d)
            self._nsteps += 1

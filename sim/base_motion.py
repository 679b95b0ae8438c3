"""A moving base for ``sim://``: the MJCF base body driven along a base-motion file, and its IMU.

``sim://?base=FILE`` (any trajectory format gimbalctl reads; the file's orientations are the base
attitude ``q_EB``, base FLU in earth NWU, its first keyframe at sim time 0; read as its URL options
``base_time_unit=``, ``base_duplicates=``, ``base_max_gap=``/``base_gaps=``, ``base_pose_world=ned``,
``base_pose_frame=frd`` … say: the options ``--base-time-unit`` … of the earth-frame commands, which
add them) turns the model's
``base`` body into a driven body: a ball joint (about the base origin) with a large armature ``A``
and three motors, whose torque each physics step is ``A·(ω_chord + k·e − ω_act)/dt``: the step's body
rate becomes the chord rate to the file's next attitude (plus a small drift correction ``k·e``). So the
base follows the file (to ~1e-6 rad) while the
gimbal on it feels the motion physically: the joints carry the reaction (inertial) torques of the
payload, gravity turns with the base. Rotation only: the base does not translate.

The MuJoCo world frame is E. ``World.base_quat()`` is the true ``q_EB``, ``World.payload_earth_quat()``
the payload's true earth-frame orientation (its framequat sensor), ``World.payload_quat()`` stays in
the base frame.

The base IMU (:class:`BaseImu`, a :class:`~gimbalctl.base_attitude.BaseSource`): samples the true base
attitude and body rate at ``imu_rate`` Hz (on the physics step grid), adds ``imu_noise`` (rad, the
std of a random small rotation) and ``gyro_noise`` (rad/s std per axis), and hands each sample out
``imu_latency`` s after it was true; a sample's ``t`` is when it was true (sim time), so a
controller's prediction covers the latency. Noise is seeded (``imu_seed``): runs are repeatable.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gimbalctl.base_attitude import BaseSample, BaseSource
from gimbalctl.bus import pop_float
from gimbalctl.errors import ConfigError, InputError
from gimbalctl.so3 import _kernels as _K

__all__ = ["BaseMotion", "BaseImu", "BaseDrive", "BaseOptions", "pop_base_options", "moving_base_model",
           "ARMATURE"]

ARMATURE = 1.0e3          # kg·m² on each base DOF: the gimbal's reactions (≤ a few N·m) move it < 1e-5 rad/s²
_KP = 50.0                # 1/s: the drive's position correction (a velocity), against integration drift
MAX_STEPS = 20_000_000    # the precomputed motion's length (steps): 5.5 h at 1 ms


class BaseMotion:
    """The base attitude of a base-motion file on the physics step grid: ``q_EB`` (w, x, y, z) and body
    rate ``w_B`` (rad/s) at ``t_k = k·dt`` from the file's first keyframe (held after its last: at rest,
    the spline's boundary), and ``chord``: the constant body rate from ``q_k`` to ``q_{k+1}`` — what
    the drive gives the base over step k, so its (semi-implicit Euler) integration lands on ``q_{k+1}``."""

    def __init__(self, trajectory: Any, dt: float, source: str = ""):
        from gimbalctl.trajectory import Trajectory
        if not isinstance(trajectory, Trajectory):
            raise InputError(f"base motion: expected a Trajectory, got {type(trajectory).__name__}")
        self.source = source or str(trajectory.source or "<trajectory>")
        self.dt = float(dt)
        self.duration = float(trajectory.duration)
        n = int(math.ceil(self.duration / self.dt)) + 2
        if n > MAX_STEPS:
            raise InputError(f"{self.source}: a base motion of {self.duration:.0f} s is longer than "
                             f"{MAX_STEPS * self.dt:.0f} s at timestep {self.dt:g} s")
        sp = trajectory.spline(boundary="rest")
        t = trajectory.start + np.arange(n) * self.dt
        q = sp.orientation(t)
        w_E = sp.angular_velocity(t)            # the spline's rates are in its reference frame, E
        qc = q * np.array([1.0, -1.0, -1.0, -1.0])
        self.q = q
        self.w_B = _rotate_rows(qc, w_E)
        step = _K.hamilton_rows(qc[:-1], q[1:])
        step *= np.where(step[:, :1] < 0, -1.0, 1.0)
        s = np.linalg.norm(step[:, 1:], axis=1)
        k = _K.log_coeff_block(step[:, 0].copy(), s)
        chord = step[:, 1:] * (k / self.dt)[:, None]
        self.chord = np.vstack([chord, np.zeros((1, 3))])

    @classmethod
    def from_file(cls, path: str | Path, dt: float, reading: dict[str, str] | None = None) -> "BaseMotion":
        """Read ``path`` (any trajectory format; errors name the file and line) with the base file's
        reading options ``reading`` in URL form (``{"base_duplicates": "mean", "base_pose_world":
        "ned", …}``: :func:`gimbalctl.commands.earth.reading_from_query`, the declaration and mapping
        of ``--base-duplicates`` …)."""
        from gimbalctl.commands.earth import read_base_file, reading_from_query
        kwargs = reading_from_query(reading) if reading else None
        return cls(read_base_file(str(path), kwargs, url=True), dt, source=str(path))

    def index(self, t: float) -> int:
        """The step index of sim time ``t`` (clamped to the motion's end)."""
        k = int(t / self.dt + 1e-6)
        return min(max(k, 0), len(self.q) - 1)


def _rotate_rows(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``q ⊗ v ⊗ q⁻¹`` row by row: vectors ``v`` (N, 3) rotated by unit quaternions ``q`` (N, 4)."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def moving_base_model(path: str | Path) -> Any:
    """The MJCF model at ``path`` with its ``base`` body on a driven ball joint (see the module)."""
    import mujoco
    spec = mujoco.MjSpec.from_file(str(path))
    body = spec.body("base")
    if body is None:
        raise ConfigError(f"{path}: a moving base (sim://?base=) needs a body named 'base' carrying the gimbal",
                          key="gimbal.mjcf")
    if body.parent is not spec.worldbody and body.parent.name != spec.worldbody.name:
        raise ConfigError(f"{path}: the 'base' body must be a child of the world body", key="gimbal.mjcf")
    body.add_joint(name="base_ball", type=mujoco.mjtJoint.mjJNT_BALL, armature=ARMATURE, damping=0.0)
    for i, axis in enumerate("xyz"):
        gear = [0.0] * 6
        gear[i] = 1.0
        spec.add_actuator(name=f"base_{axis}", target="base_ball", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gear=gear, gainprm=[1.0] + [0.0] * 9, biasprm=[0.0] * 10)
    return spec.compile()


class BaseImu(BaseSource):
    """The simulated base's IMU (see the module). ``latest()`` never blocks; call from the thread that
    steps the world (the control loop's)."""

    def __init__(self, world: Any, *, rate_hz: float = 200.0, latency: float = 0.002, noise: float = 0.0,
                 gyro_noise: float = 0.0, seed: int = 0):
        self.world = world
        self.period = 1.0 / float(rate_hz)
        self.latency = float(latency)
        self.noise, self.gyro_noise = float(noise), float(gyro_noise)
        self._rng = np.random.default_rng(int(seed))
        self._next = 0.0
        self._queue: deque[tuple[float, BaseSample]] = deque()
        self._latest: BaseSample | None = None
        self.count = 0

    def sample(self, t: float, q: tuple[float, float, float, float], w: tuple[float, float, float]) -> None:
        """The true base state ``(q_EB, w_B)`` at sim time ``t``: measured if a sample is due."""
        if t + 1e-9 < self._next:
            return
        self._next = max(self._next + self.period, t + 0.5 * self.period) if self._next else t + self.period
        if self.noise:
            e = self._rng.normal(0.0, self.noise, 3)
            q = _K.hamilton(q, _K.exp_quat(float(e[0]), float(e[1]), float(e[2])))
        if self.gyro_noise:
            g = self._rng.normal(0.0, self.gyro_noise, 3)
            w = (w[0] + float(g[0]), w[1] + float(g[1]), w[2] + float(g[2]))
        self._queue.append((t + self.latency, BaseSample(t, q, w)))

    def latest(self) -> BaseSample | None:
        now = self.world.time + 1e-9
        queue = self._queue
        while queue and queue[0][0] <= now:
            self._latest = queue.popleft()[1]
            self.count += 1
        return self._latest


class BaseDrive:
    """Drives a world's ``base_ball`` joint along a :class:`BaseMotion`, one physics step at a time,
    and feeds the IMU. Made by :func:`attach`."""

    def __init__(self, world: Any, motion: BaseMotion, imu: BaseImu | None):
        import mujoco
        m = world.model
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "base_ball")
        if jid < 0:
            raise ConfigError("the world was not built with a moving base (moving_base_model)", key="gimbal.mjcf")
        self.world, self.motion, self.imu = world, motion, imu
        self._qa, self._da = int(m.jnt_qposadr[jid]), int(m.jnt_dofadr[jid])
        self._ctrl = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"base_{a}") for a in "xyz"]
        self._A = float(m.dof_armature[self._da])
        self._body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
        d = world.data
        d.qpos[self._qa:self._qa + 4] = motion.q[0]
        d.qvel[self._da:self._da + 3] = motion.w_B[0]
        mujoco.mj_forward(m, d)

    def quat(self) -> tuple[float, float, float, float]:
        """The true base attitude ``q_EB`` now (the ball joint's; the base body sits unrotated in the world)."""
        qp = self.world.data.qpos
        a = self._qa
        q = (float(qp[a]), float(qp[a + 1]), float(qp[a + 2]), float(qp[a + 3]))
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)

    def rate(self) -> tuple[float, float, float]:
        """The true base body rate ``w_B`` (rad/s) now."""
        qv = self.world.data.qvel
        a = self._da
        return (float(qv[a]), float(qv[a + 1]), float(qv[a + 2]))

    def run(self, step: Callable[[int], None], n: int) -> None:
        """``n`` physics steps through ``step(1)``, the base torque set before each, the IMU fed after."""
        w = self.world
        mot, ctrl, A, imu = self.motion, w.data.ctrl, self._A, self.imu
        cx, cy, cz = self._ctrl
        dt = w.dt
        for _ in range(n):
            k = mot.index(w.time)
            qd = mot.q[k]
            q = self.quat()
            wb = self.rate()
            # the error rotation in the body frame (small): 2·vec(q⁻¹ ⊗ q_des), sign-agnostic
            ew, ex, ey, ez = _K.hamilton((q[0], -q[1], -q[2], -q[3]),
                                         (float(qd[0]), float(qd[1]), float(qd[2]), float(qd[3])))
            s = 2.0 * _KP if ew >= 0 else -2.0 * _KP
            c = mot.chord[k]
            # the torque that makes the step's velocity the chord's (+ a drift correction): the base's
            # armature dwarfs the gimbal's reactions, so this is what the base does, to ~1e-6
            for i, a, e in ((0, cx, ex), (1, cy, ey), (2, cz, ez)):
                ctrl[a] = A * (float(c[i]) + s * e - wb[i]) / dt
            step(1)
            if imu is not None:
                imu.sample(w.time, self.quat(), self.rate())


@dataclass(frozen=True)
class BaseOptions:
    """The ``sim://`` options of a moving base: the motion file, the IMU's settings, and the file's
    reading options (``(("base_duplicates", "mean"), …)``: URL form, as ``--base-duplicates mean``)."""

    path: str
    imu_rate: float = 200.0
    imu_latency: float = 0.002
    imu_noise: float = 0.0
    gyro_noise: float = 0.0
    imu_seed: int = 0
    reading: tuple[tuple[str, str], ...] = ()

    def attach(self, world: Any) -> tuple[BaseDrive, BaseImu]:
        """Drive ``world`` (built by :func:`moving_base_model`) along the file; returns the drive and its IMU."""
        motion = BaseMotion.from_file(self.path, world.dt, dict(self.reading))
        rate = min(self.imu_rate, 1.0 / world.dt)
        imu = BaseImu(world, rate_hz=rate, latency=self.imu_latency, noise=self.imu_noise,
                      gyro_noise=self.gyro_noise, seed=self.imu_seed)
        drive = BaseDrive(world, motion, imu)
        world.base = drive
        imu.sample(world.time, drive.quat(), drive.rate())
        return drive, imu


BASE_OPTIONS = ("base", "imu_rate", "imu_latency", "imu_noise", "gyro_noise", "imu_seed")
#: the same, as an error lists them (the base file's reading options are a family: ``base_…``)
BASE_OPTIONS_SAID = BASE_OPTIONS + ("base_<reading option> (base_time_unit, base_duplicates, base_max_gap, "
                                    "base_gaps, base_pose_world, …)",)
_READING = "base_"       # the prefix of the base file's reading options (checked where the file is read)


def pop_base_options(options: dict[str, Any]) -> BaseOptions | None:
    """Remove the moving-base options from ``sim://`` options; None when ``base`` is not given (then
    any ``imu_*`` option is an error: the IMU is the moving base's)."""
    path = options.pop("base", None)
    reading = tuple((k, str(options.pop(k))) for k in sorted(options) if k.startswith(_READING))
    if path is None:
        given = [k for k in BASE_OPTIONS if k in options] + [k for k, _ in reading]
        if given:
            raise InputError(f"sim:// option(s) {', '.join(given)} need a moving base: add base=FILE "
                             "(a base-motion trajectory file)")
        return None
    path = str(path)
    if not path:
        raise InputError("sim:// option base=: expected a base-motion trajectory file")
    rate = pop_float(options, "imu_rate", 200.0, "sim", 1.0, 100_000.0)
    lat = pop_float(options, "imu_latency", 0.002, "sim", 0.0, 1.0)
    noise = pop_float(options, "imu_noise", 0.0, "sim", 0.0, 0.5)
    gyro = pop_float(options, "gyro_noise", 0.0, "sim", 0.0, 10.0)
    seed = pop_float(options, "imu_seed", 0, "sim", 0, 2 ** 32 - 1)
    if seed != int(seed):  # type: ignore[arg-type]
        raise InputError(f"sim:// option imu_seed={seed:g}: expected a whole number")
    if reading:
        from gimbalctl.commands.earth import reading_from_query
        reading_from_query(dict(reading))             # a bad option refused now, before the world is built
    return BaseOptions(path, rate, lat, noise, gyro, int(seed), reading)  # type: ignore[arg-type]

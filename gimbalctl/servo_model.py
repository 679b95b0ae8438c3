"""The servo response model the controller inverts, its file (``servo-model.toml``), and the correction.

Per joint, the goal-to-position response of a position-mode servo is modelled as

    M·q̈ + T·q̇ + q + c·tanh(q̇/v₀) = g          (angles in rad, the goal g held between writes)

``T`` (s) is the lag time constant (back-EMF damping over the position gain, b/kp: 46 ms for an XM430
at P = 800), ``M = J/kp`` (s²) the inertia term and ``c = f/kp`` (rad) the Coulomb friction, all in
goal units (what the goal must add to move the joint). The datasheet model is ``T`` alone
(:func:`datasheet_model`); ``gimbalctl identify`` measures all three (:mod:`gimbalctl.identify`).

The controller's lead (:func:`gimbalctl.playback.lead_time`) is the slowest joint's ``T`` plus half a
cycle; :class:`Compensator` adds the rest of the inverse per joint — its own ``T`` against the
common lead, ``M·q̈`` and the friction term — and, when switched on, the closed-loop correction.

The correction (``--correction on``) is an outer PI loop on each joint's measured error against
the path without lead: it removes what no feedforward model holds (gravity of an off-axis payload,
a model that is off), is bounded (±``limit``) and stops integrating towards a joint limit.
Why not an adaptive lead (online estimation of T): the largest mismatches seen (a heavy payload
whose centre of mass is off the axis) are pose-dependent offsets, not a different lag, and an
estimator of T loses its excitation whenever the gimbal holds still; a PI loop needs neither.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from .config import GimbalConfig, JointConfig
from .errors import ConfigError, InputError

__all__ = ["JointResponse", "ResponseModel", "datasheet_model", "load_servo_model", "dumps_servo_model",
           "Compensator", "servo_model_of", "FRICTION_VELOCITY", "CORRECTION_KP", "CORRECTION_KI", "CORRECTION_LIMIT"]

#: rad/s: the friction term's tanh width (a smooth sign that does not chatter at rest)
FRICTION_VELOCITY = 0.05
CORRECTION_KP = 0.5        # outer loop proportional gain (goal rad per rad of error)
CORRECTION_KI = 10.0       # outer loop integral gain, 1/s
CORRECTION_LIMIT = math.radians(5.0)   # rad: the correction never moves a goal further than this


@dataclass(frozen=True)
class JointResponse:
    """One joint's response model: ``time_constant`` T (s), ``inertia`` M = J/kp (s²), ``friction``
    c = f/kp (rad); ``fit_rms`` (rad) and ``fit`` (NRMSE fit, 1 = perfect) when identified."""

    name: str
    time_constant: float
    inertia: float = 0.0
    friction: float = 0.0
    fit_rms: float | None = None
    fit: float | None = None


@dataclass(frozen=True)
class ResponseModel:
    """The joints' response models, base → payload; ``source`` says where they came from."""

    joints: tuple[JointResponse, ...]
    source: str = "datasheet"
    notes: dict[str, str] = field(default_factory=dict)

    def lead(self, dt: float) -> float:
        """The common lead (s): the slowest joint's T + half a control cycle ``dt`` (the zero-order hold)."""
        return max(j.time_constant for j in self.joints) + 0.5 * dt

    @property
    def feedforward(self) -> bool:
        """True when the model has more than one common lag (per-joint T, inertia or friction)."""
        ts = {j.time_constant for j in self.joints}
        return len(ts) > 1 or any(j.inertia or j.friction for j in self.joints)


def datasheet_model(config: GimbalConfig) -> ResponseModel:
    """The model ``--lead auto`` assumes without a file: each servo's datasheet lag (back-EMF/P gain)."""
    from .playback import servo_lag_time
    return ResponseModel(tuple(JointResponse(j.name, servo_lag_time(j.servo)) for j in config.joints))


_KEYS = {"time_constant_ms": (0.1, 2000.0), "inertia_ms2": (0.0, 1e5), "friction_deg": (0.0, 20.0)}


def load_servo_model(path: str | Path, config: GimbalConfig) -> ResponseModel:
    """Read a ``servo-model.toml`` (as :func:`dumps_servo_model` writes) for ``config``'s joints.
    Every joint of the config must be in it; errors name the file and the key."""
    p = Path(path)
    where = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"--servo-model {p}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ConfigError("not a UTF-8 text file", file=where) from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", file=where) from None
    joints = doc.get("joints")
    if not isinstance(joints, dict):
        raise ConfigError("expected a [joints.NAME] table per joint (gimbalctl identify writes one)", file=where)
    unknown = sorted(set(joints) - set(config.joint_names))
    if unknown:
        raise ConfigError(f"joint(s) {', '.join(unknown)} not in the config "
                          f"(joints: {', '.join(config.joint_names)})", file=where, key="joints")
    out = []
    for i, j in enumerate(config.joints):
        t = joints.get(j.name)
        if not isinstance(t, dict):
            raise ConfigError(f"no [joints.{j.name}] table", file=where, key=f"joints.{j.name}")
        _check_servo(t, j, i, where, config)
        vals: dict[str, float] = {}
        for k, v in t.items():
            if k in ("fit_rms_deg", "fit_percent", "servo", "id"):
                continue
            if k not in _KEYS:
                raise ConfigError(f"unknown key (known: {', '.join(_KEYS)})", file=where, key=f"joints.{j.name}.{k}")
            lo, hi = _KEYS[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
                raise ConfigError(f"expected a number in {lo:g}..{hi:g}, got {v!r}", file=where,
                                  key=f"joints.{j.name}.{k}")
            vals[k] = float(v)
        if "time_constant_ms" not in vals:
            raise ConfigError("missing", file=where, key=f"joints.{j.name}.time_constant_ms")
        out.append(JointResponse(j.name, vals["time_constant_ms"] / 1e3, vals.get("inertia_ms2", 0.0) / 1e6,
                                 math.radians(vals.get("friction_deg", 0.0))))
    notes = {k: str(v) for k, v in doc.items() if k != "joints" and isinstance(v, (str, int, float))}
    return ResponseModel(tuple(out), source=where, notes=notes)


def _check_servo(t: dict, j: JointConfig, i: int, where: str, config: GimbalConfig) -> None:
    """Refuse a joint table identified on another servo: its ``servo`` model or ``id`` (when written) must
    be the config's. A model measured on other servos gives a lead that is off by their difference
    (an XM430's 46 ms on an XL430 of 95 ms doubles the tracking error), so it is an error, not a warning."""
    src = config.source or config.name
    for key, want in (("servo", j.servo), ("id", j.id)): 
        if key not in t:
            continue
        got = t[key]
        if got != want:
            raise ConfigError(f"joint {j.name} was identified on {key} {got!r}, the config {src} has "
                              f"joints[{i}].{key} = {want!r}: this model is for another servo or gimbal; "
                              f"run gimbalctl identify --config {src} again", file=where,
                              key=f"joints.{j.name}.{key}")


def dumps_servo_model(model: ResponseModel, config: GimbalConfig, header: Sequence[str] = ()) -> str:
    """The TOML text of ``model`` (what :func:`load_servo_model` reads); ``header`` lines become comments."""
    lines = [f"# {h}" for h in header]
    lines += ["# servo response model: M·q̈ + T·q̇ + q + c·tanh(q̇/v₀) = goal (see gimbalctl/servo_model.py)",
              f'config = "{config.name}"', ""]
    for jr, j in zip(model.joints, config.joints):
        lines += [f"[joints.{j.name}]", f'servo = "{j.servo}"', f"id = {j.id}",
                  f"time_constant_ms = {jr.time_constant * 1e3:.3f}",
                  f"inertia_ms2 = {jr.inertia * 1e6:.2f}", f"friction_deg = {math.degrees(jr.friction):.4f}"]
        if jr.fit_rms is not None:
            lines.append(f"fit_rms_deg = {math.degrees(jr.fit_rms):.4f}")
        if jr.fit is not None:
            lines.append(f"fit_percent = {100 * jr.fit:.1f}")
        lines.append("")
    return "\n".join(lines)


def servo_model_of(spec: "str | Path | ResponseModel | None", cfg: GimbalConfig) -> "ResponseModel | None":
    """The :class:`~gimbalctl.servo_model.ResponseModel` of ``spec`` (a path, a model, or None: the file
    ``cfg`` names, if any)."""
    if isinstance(spec, ResponseModel):
        if tuple(j.name for j in spec.joints) != cfg.joint_names:
            raise InputError(f"servo_model: its joints {[j.name for j in spec.joints]} are not the config's "
                             f"{list(cfg.joint_names)}")
        return spec
    if spec is None:
        path = cfg.servo_model_path()
        return None if path is None else load_servo_model(path, cfg)
    return load_servo_model(spec, cfg)


class Compensator:
    """The per-joint inverse of ``model`` beside the common lead ``lead`` (s), and the correction.

    Each cycle :meth:`shape` takes the goal the playback computed (lead included) and the path
    without lead ``ref = (q, dq/dt)`` (rad, rad/s of real time), or None outside a trajectory (a
    start move, a settle: the goal is then its own reference, its derivatives its differences),
    and returns the goal to write; :meth:`observe` takes the measured joints of the same cycle.
    ``lo``/``hi``: the joint limits (the correction does not wind up against them); ``amax``: the
    joints' acceleration limits (rad/s², bound the acceleration estimate).
    """

    def __init__(self, model: ResponseModel, lead: float, dt: float, lo: Sequence[float], hi: Sequence[float],
                 amax: Sequence[float], *,
                 feedforward: bool = True, correction: bool = False, kp: float = CORRECTION_KP,
                 ki: float = CORRECTION_KI, limit: float = CORRECTION_LIMIT):
        self.model = model
        self.dt = float(dt)
        self.lead = float(lead)
        self.feedforward = feedforward
        self.correction = correction
        self.kp, self.ki, self.limit = float(kp), float(ki), float(limit)
        self.lo, self.hi, self.amax = tuple(lo), tuple(hi), tuple(amax)
        self._T = [j.time_constant + 0.5 * dt - lead for j in model.joints] if lead > 0 else [0.0] * 3
        self._M = [j.inertia for j in model.joints]
        self._c = [j.friction for j in model.joints]
        self.reset()

    def reset(self) -> None:
        """Forget the history and the correction (a new run starts from rest)."""
        self.integral = [0.0, 0.0, 0.0]
        self._v: list[float] | None = None
        self._g: list[float] | None = None
        self._ref: list[float] | None = None
        self._out: list[float] = [0.0, 0.0, 0.0]
        self.update = False

    @property
    def offset(self) -> list[float]:
        """The correction now (rad per joint): integral + proportional part of the last error."""
        return list(self._out)

    def shape(self, goal: Sequence[float], ref: tuple[Sequence[float], Sequence[float]] | None,
              update: bool) -> tuple[float, float, float]:
        """The goal to write this cycle (rad). ``update``: the measured error of this cycle (passed to
        :meth:`observe`) feeds the correction (a trajectory or a hold; not a start move or braking)."""
        dt = self.dt
        if ref is not None:
            q, v, T = list(ref[0]), list(ref[1]), self._T
        else:
            q, T = list(goal), (0.0, 0.0, 0.0)
            prev = self._g if self._g is not None else q
            v = [(x - y) / dt for x, y in zip(q, prev)]
        v0 = self._v if self._v is not None else v
        self._g, self._v = q, v
        out = list(goal)
        if self.feedforward:
            M, c, amax = self._M, self._c, self.amax
            for i in range(3):
                # the acceleration estimate is bounded by the joint's limit: a goal path never
                # legitimately exceeds it, a join of two paths (run-up → trajectory) may for a cycle
                a = min(max((v[i] - v0[i]) / dt, -amax[i]), amax[i])
                out[i] += T[i] * v[i] + M[i] * a + c[i] * math.tanh(v[i] / FRICTION_VELOCITY)
        if self.correction:
            for i in range(3):
                out[i] += self._out[i]
        self._ref = q
        self.update = update
        return out[0], out[1], out[2]

    def observe(self, measured: Sequence[float], written: Sequence[float]) -> None:
        """The joints measured this cycle (rad) and the goal written (clamped): update the correction
        from the error against this cycle's reference (PI, bounded, no wind-up into a limit)."""
        if not self.correction or not self.update or self._ref is None:
            return
        lim, dt = self.limit, self.dt
        for i in range(3):
            e = self._ref[i] - measured[i]
            at_hi = written[i] >= self.hi[i] - 1e-9 and e > 0
            at_lo = written[i] <= self.lo[i] + 1e-9 and e < 0
            if not (at_hi or at_lo):
                self.integral[i] = min(max(self.integral[i] + self.ki * dt * e, -lim), lim)
            self._out[i] = min(max(self.integral[i] + self.kp * e, -lim), lim)

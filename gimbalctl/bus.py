"""The hardware boundary: the ServoBus protocol, tick/radian conversion, the backend registry.

A backend implements a handful of small hooks (``_open``, ``_close``,
``_set_torque``, ``_write_goal_ticks``, ``_read_raw``, ``_read_reg``,
``_write_reg``, ``_reboot``) in raw register units. Everything shared —
limit checks, tick conversion, idempotent open/close, torque off on close —
lives here, in :class:`ServoBus`, so each backend stays small.

Backends are chosen by URL scheme and imported lazily::

    sim://?realtime=1                               in-process MuJoCo, sim time (realtime=1: paced)
    dxl:///dev/ttyUSB0?baud=4000000                 real servos (or the emulator's pty)

A distribution declares its backends as entry points in the ``gimbalctl.buses`` group
(``scheme = "module:Class"``, :mod:`gimbalctl.plugins`): gimbalctl its ``dxl`` backend, the
simulated hardware its ``sim`` one. :func:`register_backend` adds one at run time.

Units: joint angles in radians measured from the servo's centre tick 2048
(``ticks = 2048 + q·4096/2π``); velocities in rad/s (register unit 0.229 rpm).
"""
from __future__ import annotations

import importlib
import math
import os
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, Sequence
from urllib.parse import parse_qsl, urlsplit

from .config import GimbalConfig
from .control_table import CENTER_TICK, TICKS_PER_REV, VELOCITY_UNIT, Item
from .errors import BusError, InputError, LimitError
from .plugins import BUSES, entry_points

__all__ = [
    "ServoBus", "ServoState", "Clock", "WallClock", "PacedClock", "open_bus", "default_bus", "BUS_ENV", "register_backend", "backends",
    "rad_to_ticks", "ticks_to_rad", "VELOCITY_UNIT", "parse_bus_url", "pop_float", "pop_bool",
]

RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
TICKS_PER_RAD = TICKS_PER_REV / (2.0 * math.pi)
LIMIT_TOL = 1e-9                                 # rad: float noise allowed at a limit


def rad_to_ticks(q: float) -> int:
    """Servo angle (rad from the centre) → Goal Position ticks (rounded)."""
    return int(round(CENTER_TICK + q / RAD_PER_TICK))


def ticks_to_rad(t: int) -> float:
    """Present/Goal Position ticks → servo angle (rad from the centre)."""
    return (t - CENTER_TICK) * RAD_PER_TICK


# --------------------------------------------------------------------------- clocks

class Clock(ABC):
    """What the controller paces itself with: ``now()`` in seconds, ``sleep_until(t)``."""

    @abstractmethod
    def now(self) -> float:
        """Current time, s."""

    @abstractmethod
    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (a sim clock advances the simulation to ``t``)."""

    @property
    def realtime(self) -> bool:
        return True

    def overran(self, deadline: float) -> bool:
        """Whether the cycle due at ``deadline`` (s) ended late. A clock that also keeps pace with the
        wall clock (:class:`PacedClock`) counts a cycle late on the wall clock too."""
        return self.now() > deadline


class WallClock(Clock):
    """Monotonic wall clock; ``sleep_until`` sleeps, then spins the last 0.3 ms for accuracy."""

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        while True:
            d = t - time.perf_counter()
            if d <= 0:
                return
            if d > 0.0006:
                time.sleep(d - 0.0003)


class PacedClock(Clock):
    """Wraps a sim-time clock so it also keeps pace with the wall clock (``sim://?realtime=1``, live
    input or the live view on sim://).

    A cycle late on the wall clock is an overrun (:meth:`overran`), as on real servos; after it
    the pace starts again from there (no catch-up burst)."""

    def __init__(self, inner: Clock):
        self.inner = inner
        self._anchor: tuple[float, float] | None = None     # (sim, wall) the pace counts from

    @property
    def realtime(self) -> bool:
        return True

    def now(self) -> float:
        return self.inner.now()

    def _wall(self, t: float) -> float:
        """The wall-clock time (perf_counter) of sim time ``t``; infinity before the first sleep (the
        pace starts there: nothing is late before it)."""
        s0, w0 = self._anchor or (t, math.inf)
        return w0 + (t - s0)

    def overran(self, deadline: float) -> bool:
        """The sim clock is past ``deadline``, or the wall clock is past its pace for it."""
        return self.inner.now() > deadline or time.perf_counter() > self._wall(deadline)

    def sleep_until(self, t: float) -> None:
        if self._anchor is None:
            self._anchor = (self.inner.now(), time.perf_counter())
        self.inner.sleep_until(t)
        wall_target = self._wall(t)
        if time.perf_counter() > wall_target:      # late: pace from here on
            self._anchor = (t, time.perf_counter())
            return
        while True:
            d = wall_target - time.perf_counter()
            if d <= 0:
                return
            time.sleep(d if d < 0.002 else d - 0.0005)


# --------------------------------------------------------------------------- the protocol

@dataclass(frozen=True)
class ServoState:
    """One read of every joint, base → payload.

    positions: rad (servo angle), velocities: rad/s, errors: Hardware Error
    Status bits per servo (0 = healthy), time: the bus clock in s when read.
    """

    positions: tuple[float, float, float]
    velocities: tuple[float, float, float]
    errors: tuple[int, int, int]
    time: float


class ServoBus(ABC):
    """A bus with the gimbal's three servos on it. Open it with :func:`open_bus`.

    All methods take and return joint-ordered values (base → payload). Use as
    a context manager: leaving it switches torque off and closes the port,
    whatever happened.
    """

    scheme: str = ""

    def __init__(self, config: GimbalConfig, **options: Any):
        self.config = config
        self.options = options
        self._is_open = False
        self._torque = False
        #: leave torque on when closing (``gimbalctl torque on``, stop action "hold")
        self.keep_torque_on_close = False
        j = config.joints
        # tick limits: inside the angle limits after rounding
        self._lo = tuple(x.min - LIMIT_TOL for x in j)
        self._hi = tuple(x.max + LIMIT_TOL for x in j)
        self._tick_lo = tuple(math.ceil(CENTER_TICK + x.min / RAD_PER_TICK - 1e-9) for x in j)
        self._tick_hi = tuple(math.floor(CENTER_TICK + x.max / RAD_PER_TICK + 1e-9) for x in j)

    # ----------------------------------------------------------- backend hooks
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _set_torque(self, on: bool) -> None: ...

    @abstractmethod
    def _write_goal_ticks(self, ticks: Sequence[int]) -> None: ...

    @abstractmethod
    def _read_raw(self) -> tuple[Sequence[int], Sequence[int], Sequence[int], float]:
        """(position ticks, velocity units, hardware error bits, time) for every joint."""

    @abstractmethod
    def _read_reg(self, servo_id: int, item: Item) -> int: ...

    @abstractmethod
    def _write_reg(self, servo_id: int, item: Item, value: int) -> None: ...

    @abstractmethod
    def _reboot(self, servo_id: int) -> None: ...

    def _configure(self) -> None:
        """Write the config's servo settings (torque is off). Default: nothing."""

    @property
    @abstractmethod
    def clock(self) -> Clock: ...

    # ----------------------------------------------------------- lifecycle
    @property
    def is_open(self) -> bool:
        return self._is_open

    def open(self) -> "ServoBus":
        """Open the port and check the servos are there. Idempotent."""
        if not self._is_open:
            self._open()
            self._is_open = True
        return self

    def close(self) -> None:
        """Switch torque off (best effort, unless ``keep_torque_on_close``) and close.

        Idempotent; never raises for a dead bus."""
        if not self._is_open:
            return
        try:
            if self._torque and not self.keep_torque_on_close:
                self.torque(False)
        except BusError:
            pass
        finally:
            self._is_open = False
            self._close()

    def __enter__(self) -> "ServoBus":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if not self._is_open:
            raise BusError(f"{self.scheme}:// bus is not open")

    # ----------------------------------------------------------- operations
    def configure(self) -> None:
        """Write operating mode, position limits and settings from the config. Torque must be off."""
        self._check_open()
        if self._torque:
            raise BusError("configure() needs torque off (EEPROM is locked while torque is on)")
        self._configure()

    def torque(self, on: bool) -> None:
        """Switch torque on or off on every joint."""
        self._check_open()
        self._set_torque(bool(on))
        self._torque = bool(on)

    @property
    def torque_enabled(self) -> bool:
        return self._torque

    def write_goals(self, q: Sequence[float]) -> None:
        """Goal positions (rad) for all joints in one transaction.

        Refuses (``LimitError``, nothing sent) any angle outside its joint
        limits or not finite: the last guard before the servos.
        """
        if not self._is_open:
            self._check_open()
        if len(q) != 3:
            raise InputError(f"write_goals: expected 3 joint angles, got {len(q)}")
        lo, hi, tlo, thi = self._lo, self._hi, self._tick_lo, self._tick_hi
        ticks = [0, 0, 0]
        for i in range(3):
            x = q[i]
            if not (lo[i] <= x <= hi[i]):      # also False for NaN
                j = self.config.joints[i]
                raise LimitError(f"goal for joint {j.name} = {math.degrees(x):.3f} deg is outside its "
                                 f"limits [{math.degrees(j.min):.3f}, {math.degrees(j.max):.3f}] deg; "
                                 "nothing was sent")
            t = int(round(CENTER_TICK + x * TICKS_PER_RAD))
            ticks[i] = tlo[i] if t < tlo[i] else thi[i] if t > thi[i] else t
        self._write_goal_ticks(ticks)

    def read_state(self) -> ServoState:
        """Positions, velocities and hardware error bits of all joints in one transaction."""
        if not self._is_open:
            self._check_open()
        pos, vel, err, t = self._read_raw()
        r, c, u = RAD_PER_TICK, CENTER_TICK, VELOCITY_UNIT
        return ServoState(((pos[0] - c) * r, (pos[1] - c) * r, (pos[2] - c) * r),
                          (vel[0] * u, vel[1] * u, vel[2] * u),
                          (int(err[0]), int(err[1]), int(err[2])), t)

    def read_register(self, joint: int | str, item: Item) -> int:
        """Read one control-table item (raw register units, signed as the item is) of one joint,
        e.g. ``bus.read_register("pitch", control_table.PRESENT_TEMPERATURE)``."""
        self._check_open()
        return self._read_reg(self._joint(joint).id, item)

    def write_register(self, joint: int | str, item: Item, value: int) -> None:
        """Write one control-table item (raw register units) of one joint."""
        self._check_open()
        self._write_reg(self._joint(joint).id, item, int(value))

    def reboot(self, joints: Sequence[int | str] | None = None) -> None:
        """Reboot servos (all by default): the only way to clear a latched hardware error."""
        self._check_open()
        for j in (joints if joints is not None else range(3)):
            self._reboot(self._joint(j).id)
        if joints is None or len({self._joint(j).id for j in joints}) == 3:
            self._torque = False    # a partial reboot leaves the others on: close() still switches them off

    def _joint(self, joint: int | str):  # -> JointConfig
        if isinstance(joint, str):
            return self.config.joint(joint)
        return self.config.joints[joint]


# --------------------------------------------------------------------------- registry

#: backends registered at run time (they take precedence over the installed entry points)
_REGISTERED: dict[str, str | Callable[..., ServoBus]] = {}


def register_backend(scheme: str, target: str | Callable[..., ServoBus]) -> None:
    """Register a backend class (or ``"module:Class"``, imported on first use) for a URL scheme."""
    _REGISTERED[scheme] = target


def backends() -> tuple[str, ...]:
    """The known URL schemes: the installed ``gimbalctl.buses`` entry points and registered ones."""
    return tuple(sorted({**entry_points(BUSES), **_REGISTERED}))


def parse_bus_url(url: str) -> tuple[str, str, dict[str, str]]:
    """``"dxl:///dev/ttyUSB0?baud=1000000"`` → ``("dxl", "/dev/ttyUSB0", {"baud": "1000000"})``."""
    parts = urlsplit(url)
    if not parts.scheme or "://" not in url:
        raise InputError(f"bus URL {url!r}: expected SCHEME://..., e.g. sim:// or dxl:///dev/ttyUSB0; "
                         f"known schemes: {', '.join(backends())}")
    return parts.scheme, parts.netloc + parts.path, dict(parse_qsl(parts.query))


#: The environment variable naming the default bus (between ``--bus``/``bus=`` and the config's).
BUS_ENV = "GIMBALCTL_BUS"


def default_bus(given: str | None, config: GimbalConfig, *, where: str = "--bus") -> str:
    """The bus URL to use: ``given`` (``--bus``, ``connect(bus=...)``), else ``$GIMBALCTL_BUS``
    (unset or empty: skipped), else the config's ``[bus] url``. An empty ``given`` and a malformed
    ``$GIMBALCTL_BUS`` are refused naming where they came from."""
    if given is not None:
        if not given.strip():
            raise InputError(f"{where}: empty URL; expected e.g. sim:// or dxl:///dev/ttyUSB0?baud=4000000")
        return given
    env = os.environ.get(BUS_ENV, "").strip()
    if env:
        try:
            parse_bus_url(env)
        except InputError as e:
            raise InputError(f"{BUS_ENV}={env!r} (environment): {e}") from None
        return env
    return config.bus.url


def open_bus(url: str, config: GimbalConfig, **options: Any) -> ServoBus:
    """Create the backend for ``url`` and open it. Unknown schemes name the known ones."""
    scheme, path, query = parse_bus_url(url)
    target: Any = _REGISTERED.get(scheme)
    if target is None:
        installed = entry_points(BUSES).get(scheme)
        if installed is None:
            raise InputError(f"bus URL {url!r}: unknown scheme {scheme!r}; known: {', '.join(backends())}")
        target = installed.load()
    elif isinstance(target, str):
        mod, _, cls = target.partition(":")
        target = getattr(importlib.import_module(mod), cls)
    for key in ("config", "path"):          # the arguments every backend takes, never URL options
        if key in query:
            raise InputError(f"bus URL {url!r}: {key!r} is not an option of the bus; the config is given "
                             "separately (--config NAME, or config= in gimbalctl.connect)")
    bus: ServoBus = target(config, path=path, **{**query, **options})
    return bus.open()


def pop_float(options: dict[str, Any], key: str, default: float | None, scheme: str,
              lo: float = -math.inf, hi: float = math.inf) -> float | None:
    """Remove and return a numeric URL/keyword option (None stays None); errors name it and the range."""
    v = options.pop(key, default)
    if v is None:
        return None
    rng = "" if (lo, hi) == (-math.inf, math.inf) else f" in {lo:g}..{hi:g}"
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{scheme}:// option {key}={v!r}: expected a number{rng}") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise InputError(f"{scheme}:// option {key}={x:g}: expected a finite number{rng}")
    return x


def pop_bool(options: dict[str, Any], key: str, default: bool, scheme: str) -> bool:
    """Remove and return a boolean URL/keyword option: 1/0, true/false, yes/no, on/off."""
    v = options.pop(key, default)
    if isinstance(v, bool):
        return v
    s = str(v).strip().lower()
    if s in ("1", "true", "yes", "on"):
        return True
    if s in ("0", "false", "no", "off"):
        return False
    raise InputError(f"{scheme}:// option {key}={v!r}: expected 1 or 0 (true/false)")

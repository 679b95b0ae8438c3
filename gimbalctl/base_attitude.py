"""Base attitude sources: where ``R_EB(t)``, the mount's earth-frame attitude, comes from.

Every source (a base-motion file, JSON lines on stdin/UDP, the simulated base's IMU, MAVLink's
``AUTOPILOT_STATE_FOR_GIMBAL_DEVICE``) hands the controller the same :class:`BaseSample`, in the
project's frames (E NWU, B FLU; see :mod:`gimbalctl.frames`: other conventions are converted by
the source, at its boundary). The controller asks :meth:`BaseSource.latest` once a cycle; it
never blocks.
"""
from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class BaseSample:
    """One base attitude.

    ``t``: when the attitude was true, in seconds on the controller's clock (a source that knows
    its latency subtracts it); ``q_EB``: unit quaternion (w, x, y, z), base FLU in earth NWU;
    ``w_B``: the base's angular velocity in B, rad/s, or None when the source has none.
    """
    t: float
    q_EB: Quat
    w_B: Vec3 | None = None


class BaseSource(ABC):
    """A base attitude stream; :meth:`latest` is called from the control loop."""

    @abstractmethod
    def latest(self) -> BaseSample | None:
        """The newest sample, or None before the first one. Never blocks."""

    def close(self) -> None:
        """Release what the source holds (threads, sockets); idempotent."""


class PushedBase(BaseSource):
    """A source fed from another thread (a reader of UDP, stdin or MAVLink calls :meth:`push`)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: BaseSample | None = None
        self.count = 0

    def push(self, sample: BaseSample) -> None:
        """Make ``sample`` the newest (an older ``t`` than the present newest is dropped)."""
        with self._lock:
            if self._latest is None or sample.t >= self._latest.t:
                self._latest = sample
                self.count += 1

    def latest(self) -> BaseSample | None:
        with self._lock:
            return self._latest

"""What moves the gimbal for the device: the session's live control (vehicle-frame targets) or its
stabilised pointing (earth-frame targets, from the autopilot's attitude), one at a time, each in its
own thread. Both take a new target at once (it is read by the control loop's next cycle) and stop
braking; the device switches from the first to the second once a target needs the earth frame.
"""
from __future__ import annotations

import math
import threading
from typing import Any, Callable

__all__ = ["LiveMotion", "EarthMotion"]

Quat = tuple[float, float, float, float]


class LiveMotion:
    """Vehicle-frame targets on :meth:`gimbalctl.api.Session.live`: ``set(q_BP)``."""

    kind = "live"

    def __init__(self, session: Any, timeout: float):
        self.h = session.live(timeout=timeout)

    @property
    def running(self) -> bool:
        return self.h.running

    def set(self, q_BP: Quat) -> None:
        self.h.set(q_BP, "mavlink")

    def stop(self) -> Any:
        """Brake, hold; the live run's Move (raises the loop's error)."""
        return self.h.stop()

    def abort(self, exc: BaseException) -> None:
        """Stop because of ``exc`` raised in the device's thread (Ctrl-C becomes Interrupted)."""
        self.h.__exit__(type(exc), exc, None)


class EarthMotion:
    """Targets on :meth:`gimbalctl.api.Session.stabilise` with the autopilot's attitude as the base:
    each cycle ``frame()`` says ``earth`` or ``base`` and ``target(t)`` gives the orientation in it, so
    a lock that loses the vehicle's attitude falls back to the vehicle frame without a restart.
    ``modes`` (:class:`~gimbalctl.stabilise_modes.Modes`, updated in place by the device) say which
    axes are locked and which follow the vehicle."""

    kind = "earth"

    def __init__(self, session: Any, base: Any, target: Callable[[float], Quat], frame: Callable[[], str],
                 options: Any, modes: Any = None):
        self._halt = threading.Event()
        self.move: Any = None
        self.error: BaseException | None = None

        def body() -> None:
            try:
                self.move = session.stabilise(target=target, base=base, options=options, duration=math.inf,
                                              frame=frame, halted=self._halt.is_set, modes=modes)
            except BaseException as e:     # noqa: BLE001 - handed to the device
                self.error = e

        self._thread = threading.Thread(target=body, name="gimbalctl-mavlink-earth", daemon=False)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def set(self, q: Quat) -> None:
        """Nothing to hand over: the loop calls the device's ``target`` every cycle."""

    def stop(self) -> Any:
        from ..signals import DeferSignals

        self._halt.set()
        with DeferSignals():
            self._thread.join()
        if self.error is not None:
            raise self.error
        return self.move

    def abort(self, exc: BaseException) -> None:
        """Brake and stop because of ``exc``; Ctrl-C/SIGTERM become :class:`~gimbalctl.plan.Interrupted`
        carrying the run's move (as live control does)."""
        import dataclasses

        from ..plan import Interrupted
        from ..signals import DeferSignals, Terminated

        self._halt.set()
        with DeferSignals():
            self._thread.join()
        if isinstance(exc, KeyboardInterrupt) and not isinstance(exc, Interrupted) and self.move is not None:
            how = "terminated" if isinstance(exc, Terminated) else "interrupt"
            self.move.result.stopped_by = how
            raise Interrupted(dataclasses.replace(self.move, stopped_by=how)) from None

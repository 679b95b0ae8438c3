"""Live control of a session from the caller's own loop, thread or coroutine: :class:`LiveHandle`
(made by :meth:`gimbalctl.api.Session.live`). Conventions: :mod:`gimbalctl.api`."""
from __future__ import annotations

import math
import threading
from typing import Any, Callable, Sequence

from .controller import RunResult
from .tracking import LiveTarget, track
from .errors import InputError
from .plan import Interrupted, Move, Quat, State, _target
from .so3._checks import unpack_quat

__all__ = ["LiveHandle", "check_live"]


def check_live(timeout: float, max_time: float) -> None:
    """The options of live control: ``timeout`` 0.01 to 60 s, ``max_time`` positive (``math.inf``: none)."""
    if not (0.01 <= timeout <= 60):
        raise InputError(f"--timeout: expected 0.01 to 60 s, got {timeout}")
    if not max_time > 0:
        raise InputError(f"--max-time: expected a positive number of seconds, got {max_time}")


class LiveHandle:
    """Live control of a session: the control loop runs in a background thread; this handle, used from
    the caller's own loop, thread or coroutine, gives it targets. Made by :meth:`Session.live`.

    * :meth:`set` (a quaternion), :meth:`set_euler`, :meth:`look_at`: a new target, followed within the
      limits. Reachability is judged as the target arrives: an unreachable one raises
      ``UnreachableError`` here and the last good target stays. They return at once (a solve, µs).
    * A target older than the session's ``timeout`` brakes the gimbal to a stop; it holds there.
    * :meth:`read` — the state measured at the loop's latest cycle (no bus access from this thread).
    * :meth:`end` — no more targets: the loop reaches the last one, holds it ``settle_s`` and ends;
      :meth:`wait` blocks until the loop ends (also ``max_time``) and returns its :class:`Move`.
    * :meth:`stop` — brake now and return the :class:`Move`; leaving the ``with`` block does this.

    Leaving the block through an exception stops the loop (braking) before the exception goes on, so
    the session's stop action and the recording's flush follow as for any move; Ctrl-C (or SIGTERM)
    there raises :class:`Interrupted` carrying the live run's move. A bus fault in the loop switches
    torque off at once; the next call of the handle raises it.

    Signals: Python runs signal handlers in the main thread only. When the handle is made in the main
    thread it makes SIGTERM raise there (as Ctrl-C does) while the loop runs, so ``kill`` stops the
    gimbal safely as Ctrl-C does; the waits for the loop to brake hold a second Ctrl-C until it is done.
    When it is made in another thread, no handler is touched: Ctrl-C and SIGTERM reach the main thread
    only, and it is that thread's code which must end the block (or call :meth:`stop`). If the thread
    that made the handle ends without stopping it, the loop notices, brakes and stops by itself.
    """

    def __init__(self, session: Any, timeout: float, max_time: float,
                 on_unreachable: Callable[[Exception, str], None] | None):
        self._session, self._ctl = session, session._ctl
        self.timeout, self.max_time = timeout, max_time
        self._on_unreachable = on_unreachable
        #: what the loop follows (the readers of :mod:`gimbalctl.live` feed it directly)
        self.target = LiveTarget(accept=lambda q: session.gimbal.solve_quat(q))
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: RunResult | None = None
        self._error: BaseException | None = None
        self._restore: Callable[[], bool] = lambda: True
        self.move: Move | None = None

    # ----------------------------------------------------------- context
    def __enter__(self) -> "LiveHandle":
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is None:
            self.stop()
            return
        self.target.stop()
        self._join()
        if self._result is not None and self.move is None:
            res = self._result
            if isinstance(exc, KeyboardInterrupt) and not isinstance(exc, Interrupted):
                from .signals import Terminated
                res.stopped_by = "terminated" if isinstance(exc, Terminated) else "interrupt"
                rec = self._ctl.recorder
                if rec is not None:
                    rec.note(f"stopped: {'SIGTERM' if res.stopped_by == 'terminated' else 'interrupted'}")
                self._release()
                self._session._moved("live", res, "")       # raises Interrupted(move)
            res.stopped_by = "error"
            res.fault = f"{type(exc).__name__}: {exc}"
        self._release()
        # any other exception goes on (the loop is stopped and braked; the session's stop action follows)

    # ----------------------------------------------------------- targets
    def set(self, quat: Sequence[float], where: str = "") -> None:
        """A new target orientation, ``(w, x, y, z)`` in the base frame; ``where`` names it in messages."""
        self._check_running()
        w, x, y, z, n2 = unpack_quat(quat)        # scalar: a caller's loop (MAVLink's, 50 Hz) pays µs, not numpy's
        n = math.sqrt(n2)
        self.target.set((w / n, x / n, y / n, z / n), where)

    def set_euler(self, angles: Sequence[float], seq: str, *, degrees: bool = False) -> None:
        """A new target from Euler angles (scipy's letters: ``"ZYX"`` intrinsic, ``"zyx"`` extrinsic)."""
        self.set(_target(None, angles, seq, degrees, None, self.commanded))

    def look_at(self, direction: Sequence[float]) -> None:
        """A new target pointing the optical (x) axis along ``direction`` (base frame), the roll kept
        nearest the present command."""
        self.set(_target(None, None, None, False, direction, self.commanded))

    def end(self) -> None:
        """No more targets: the loop reaches the last one, holds it ``settle_s`` and ends (:meth:`wait`)."""
        self.target.close()

    # ----------------------------------------------------------- state
    @property
    def running(self) -> bool:
        return not self._done.is_set()

    @property
    def received(self) -> int:
        """How many targets were accepted."""
        return self.target.received

    @property
    def commanded(self) -> Quat:
        """The orientation of the joints commanded last (the follower's, without the lead)."""
        return self._session.gimbal.fk_quat_scalar(tuple(self._ctl.q_cmd))

    def read(self) -> State:
        """The state measured at the loop's latest cycle."""
        st = self._ctl.last_state
        if st is None:
            raise InputError("live: no state measured yet")
        return self._session._state(st)

    # ----------------------------------------------------------- ending
    def wait(self, timeout: float | None = None) -> Move | None:
        """Block until the loop ends (:meth:`end` and the last target reached, ``max_time``, a fault) and
        return its :class:`Move` (raise its error); None if ``timeout`` s passed first. Ctrl-C here
        interrupts the wait (leave the ``with`` block to stop the loop)."""
        import time

        limit = math.inf if timeout is None else time.monotonic() + timeout
        while not self._done.wait(min(0.1, max(limit - time.monotonic(), 0.0))):
            if time.monotonic() >= limit:
                return None
        return self._finish()

    def stop(self) -> Move:
        """Brake now, hold, and return the live run's :class:`Move` (raise its error). Idempotent."""
        self.target.stop()
        self._join()
        return self._finish()

    # ----------------------------------------------------------- internals
    def _start(self) -> None:
        from .signals import interrupt_on

        owner = threading.current_thread()
        self.target.owner = owner
        self._restore = interrupt_on()      # main thread: SIGTERM raises here while the loop runs
        ctl, clock = self._ctl, self._ctl.clock

        def body() -> None:
            try:
                with self._session._faults():
                    self._result = track(ctl, self.target, timeout=self.timeout, max_time=self.max_time,
                                         on_unreachable=self._on_unreachable)
            except BaseException as e:      # noqa: BLE001 - handed to the handle's user
                self._error = e
            finally:
                ctl.clock = clock               # track paces a sim clock for the run only
                self._done.set()

        self._thread = threading.Thread(target=body, name="gimbalctl-live", daemon=False)
        try:
            self._thread.start()
        except BaseException:
            self._release()
            raise

    def _join(self) -> None:
        """Wait for the loop to end, holding Ctrl-C/SIGTERM (main thread) until it has braked."""
        from .signals import DeferSignals

        if self._thread is None:
            return
        with DeferSignals():
            self._done.wait()
            self._thread.join()

    def _release(self) -> None:
        if self._restore():
            self._restore = lambda: True
        if self._session._live is self:
            self._session._live = None

    def _finish(self) -> Move:
        self._release()
        if self._error is not None:
            raise self._error
        if self.move is None:
            assert self._result is not None
            self.move = self._session._moved("live", self._result, "")
        return self.move

    def _check_running(self) -> None:
        if self._done.is_set():
            if self._error is not None:
                raise self._error
            raise InputError("live: the control loop has ended; start another with session.live()")

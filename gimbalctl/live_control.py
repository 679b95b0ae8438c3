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

__all__ = ["LiveHandle", "check_live", "RATE_MARGIN"]

#: rad: how far an integrated rate target may run ahead of where the camera is headed (plus the lead)
RATE_MARGIN = math.radians(1.0)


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

    Stabilised (``session.live(base=…)``): the loop is :func:`gimbalctl.stabilise.run_stabilised`. Targets
    are earth-frame (E, NWU) by default — ``set(q, frame="base")`` gives one relative to the mount — and
    are held until replaced (they do not go stale; a stale *base attitude* holds the gimbal, see
    :mod:`gimbalctl.stabilise`); before the first, level with the base's heading. :meth:`set_modes`
    switches per-axis lock/follow while it runs; :attr:`stats` counts locked/saturated/stale cycles and
    the earth-frame error; after :meth:`end` the last target is held for ``settle_s`` of stabilised
    cycles, then the loop ends (braking).

    Signals: Python runs signal handlers in the main thread only. When the handle is made in the main
    thread it makes SIGTERM raise there (as Ctrl-C does) while the loop runs, so ``kill`` stops the
    gimbal safely as Ctrl-C does; the waits for the loop to brake hold a second Ctrl-C until it is done.
    When it is made in another thread, no handler is touched: Ctrl-C and SIGTERM reach the main thread
    only, and it is that thread's code which must end the block (or call :meth:`stop`). If the thread
    that made the handle ends without stopping it, the loop notices, brakes and stops by itself.
    """

    def __init__(self, session: Any, timeout: float, max_time: float,
                 on_unreachable: Callable[[Exception, str], None] | None, base: Any = None,
                 options: Any = None, modes: Any = None, say: Callable[[str], None] | None = None):
        self._session, self._ctl = session, session._ctl
        self._say = say
        self.timeout, self.max_time = timeout, max_time
        self._on_unreachable = on_unreachable
        #: the base attitude source of a stabilised handle (None: targets in the base frame, as track)
        self.base = base
        self._options, self._modes = options, modes
        self._frame = "earth"
        self._rate: tuple[tuple[float, float, float], str, float] | None = None   # (ω, frame, wall time)
        self._anchor: tuple[Quat, float, tuple[float, float, float], str] | None = None
        self._t_rate = -math.inf
        self._stab: Any = None
        self.rates_received = 0
        #: what a stabilised loop counted (a :class:`gimbalctl.stabilise.StabiliseStats`), else None
        self.stats: Any = None
        if base is not None:
            from .stabilise import StabiliseStats
            self.stats = StabiliseStats()
        #: what the loop follows (the readers of :mod:`gimbalctl.live` feed it directly)
        self.target = LiveTarget(accept=None if base is not None else (lambda q: session.gimbal.solve_quat(q)))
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
    def set(self, quat: Sequence[float], where: str = "", *, frame: str | None = None) -> None:
        """A new target orientation ``(w, x, y, z)``; ``where`` names it in messages. ``frame``: ``base``
        (relative to the mount; the default without a base source) or ``earth`` (the default of a
        stabilised handle)."""
        self._check_running()
        fr = self._check_frame(frame)
        w, x, y, z, n2 = unpack_quat(quat)        # scalar: a caller's loop (MAVLink's, 50 Hz) pays µs, not numpy's
        n = math.sqrt(n2)
        q = (w / n, x / n, y / n, z / n)
        if fr == "base" and self.base is not None:
            self._session.gimbal.solve_quat(q)        # reachability, as without a base
        self.target.set(q, where)
        self._frame = fr
        self._rate = self._anchor = None

    def set_rate(self, rate: Sequence[float], *, frame: str = "earth", degrees: bool = False) -> None:
        """An angular-rate target (a stabilised handle): turn at ``rate`` (rad/s, deg/s with ``degrees``)
        about the axes of ``frame`` (``earth``: E's; ``base``: the mount's), from where the camera
        points. Integrated within the limits: while the gimbal saturates (a joint limit, its speed) the
        target waits where the camera is, it never runs ahead. A rate not renewed within the
        handle's ``timeout`` stops the turn (the camera holds where it got to)."""
        from .base_sources import parse_rate_target
        self._check_running()
        if self.base is None:
            raise InputError("live: rate targets need a stabilised handle (session.live(base=...))")
        r = parse_rate_target({"rate": [float(x) for x in rate], "frame": frame, "degrees": bool(degrees)})
        import time
        self._rate = (r.rate, r.frame, time.perf_counter())  # type: ignore[assignment]
        self._frame = "earth"
        self.rates_received += 1

    def _rate_target(self, t: float, q_abs: Quat | None) -> Quat | None:
        """The integrated earth target at loop time ``t`` (s) of the present rate target, or ``q_abs``."""
        import time
        from .so3 import _kernels as K

        r, stab = self._rate, self._stab
        if r is None or stab is None:
            return q_abs
        w, fr, t_wall = r
        if time.perf_counter() - t_wall > self.timeout:
            w = (0.0, 0.0, 0.0)                     # stale: stop turning where it got to

        def achieved() -> Quat:
            # where the camera is headed: the command without its servo-lag lead
            lim, L = stab.limiter, stab.lead
            q = (lim.q[0] - L * lim.v[0], lim.q[1] - L * lim.v[1], lim.q[2] - L * lim.v[2])
            return K.hamilton(stab.q_EB, self._session.gimbal.fk_quat_scalar(q))

        def at(anchor: tuple[Quat, float, tuple[float, float, float], str], tt: float) -> Quat:
            q0, t0, w0, f0 = anchor
            h = max(tt - t0, 0.0)
            if f0 == "base":                          # the mount's axes, in E now
                w0 = K.rotate(stab.q_EB, w0)
            return K.hamilton(K.exp_quat(w0[0] * h, w0[1] * h, w0[2] * h), q0)

        a = self._anchor
        if a is None:
            a = (achieved(), t, w, fr)
        elif (w, fr) != (a[2], a[3]):
            a = (at(a, t), t, w, fr)                  # a new rate: from where the target is now
        elif t > self._t_rate:
            # within the limits: never further ahead of where the camera is headed than the lead and a
            # margin (at a joint limit, or beyond the joints' speed, the target waits: no windup)
            q, here = at(a, t), achieved()
            rw, rx, ry, rz = K.hamilton((here[0], -here[1], -here[2], -here[3]), q)
            if rw < 0:
                rw, rx, ry, rz = -rw, -rx, -ry, -rz
            d = K.quat_angle(rw, rx, ry, rz)
            room = RATE_MARGIN + math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * stab.lead
            if d > room:            # back along the way from the camera, to ``room`` from it
                k = K.log_coeff(rw, math.sqrt(rx * rx + ry * ry + rz * rz)) * room / d
                a = (K.hamilton(here, K.exp_quat(rx * k, ry * k, rz * k)), t, w, fr)
        self._t_rate = max(self._t_rate, t)
        self._anchor = a
        return at(a, t)

    def set_euler(self, angles: Sequence[float], seq: str, *, degrees: bool = False,
                  frame: str | None = None) -> None:
        """A new target from Euler angles (scipy's letters: ``"ZYX"`` intrinsic, ``"zyx"`` extrinsic),
        in ``frame`` as :meth:`set`."""
        self.set(_target(None, angles, seq, degrees, None, self.commanded), frame=frame)

    def look_at(self, direction: Sequence[float]) -> None:
        """A new target pointing the optical (x) axis along ``direction`` (base frame), the roll kept
        nearest the present command."""
        self.set(_target(None, None, None, False, direction, self.commanded), frame="base")

    def set_modes(self, modes: Any) -> None:
        """Per-axis lock/follow of a stabilised handle (a :class:`gimbalctl.stabilise_modes.Modes`), from
        the loop's next cycle."""
        from .stabilise_modes import Modes
        if self.base is None:
            raise InputError("live: modes need a stabilised handle (session.live(base=...))")
        if not isinstance(modes, Modes):
            raise InputError(f"live: set_modes expects a Modes, got {type(modes).__name__}")
        self._modes.update(modes)

    def _check_frame(self, frame: str | None) -> str:
        fr = frame or ("earth" if self.base is not None else "base")
        if fr not in ("earth", "base"):
            raise InputError(f"live: frame must be 'earth' or 'base', got {frame!r}")
        if fr == "earth" and self.base is None:
            raise InputError("live: an earth-frame target needs a base attitude source: session.live(base=...)")
        return fr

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

    def earth_quat(self) -> Quat:
        """A stabilised handle's payload orientation in the earth frame at the loop's latest cycle,
        ``(w, x, y, z)``: the base attitude it used · fk(measured joints) (an estimate, as on hardware)."""
        from .so3 import _kernels as K
        st, stab = self._ctl.last_state, self._stab
        if st is None or stab is None:
            raise InputError("live: no stabilised cycle yet (earth_quat needs session.live(base=...))")
        return K.hamilton(stab.q_EB, self._session.gimbal.fk_quat_scalar(st.positions))  # type: ignore[return-value]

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
                    if self.base is not None:
                        self._result = self._stabilised(ctl)
                    else:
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

    def _stabilised(self, ctl: Any) -> RunResult:
        """The stabilised loop (in the loop's thread), paced to the wall clock as :func:`track` is."""
        from .bus import PacedClock
        from .stabilise import run_stabilised

        if not ctl.clock.realtime:
            ctl.clock = PacedClock(ctl.clock)
        tg, st = self.target, self.stats
        settle = max(1, int(ctl.opt.settle_s * ctl.rate))
        after_end: list[int] = []

        def halted() -> bool:
            # end of input: hold the last target on for the settle time (cycles on target), then end
            if tg.halted:
                return True
            if tg.closed:
                n = st.locked + st.saturated
                if not after_end:
                    after_end.append(n)
                return n - after_end[0] >= settle
            return False

        def on_stab(stab: Any) -> None:
            self._stab = stab

        return run_stabilised(ctl, self.base, lambda t: self._rate_target(t, tg.get()[0]), options=self._options,
                              max_time=self.max_time, frame=lambda: self._frame, halted=halted,
                              modes=self._modes, stats=st, say=self._say, on_stabiliser=on_stab)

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

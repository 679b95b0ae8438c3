"""Live view: a Foxglove WebSocket server fed by a publisher thread that never slows the control loop.

``--view`` on a moving command starts :class:`LiveView` (loopback, port 8765 by default). It takes the
place of a recorder in the loop: :meth:`LiveView.record` only keeps the cycle in a latest-value slot
(a few hundred ns, no lock, no encoding, no I/O). A publisher thread wakes ``publish_hz`` times a second
and, when a client is subscribed, encodes the latest cycle for the channels of :mod:`gimbalctl.channels`
and hands it to the SDK's server, whose per-client queues drop the oldest message when a client is slow.
Cycles between two wake-ups are dropped, never queued: the loop cannot be held up by the view.

The scene (/gimbal/scene) goes out once a second and as soon as a client subscribes, so a client that
connects late sees the gimbal at once. Notes (how the run stopped) go to /gimbal/log through a bounded queue.

Foxglove connects with "Open connection → Foxglove WebSocket → ws://127.0.0.1:8765". The SDK server
(foxglove-sdk 0.30) speaks the subprotocol ``foxglove.sdk.v1``.
"""
from __future__ import annotations

import collections
import ipaddress
import sys
import threading
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Callable, Mapping, Sequence

from .channels import CycleEncoder, log_message, open_channels, require, scene_update
from .config import GimbalConfig
from .errors import InputError

__all__ = ["ViewOptions", "view_settings", "LiveView", "PUBLISH_HZ", "DEFAULT_PORT"]

DEFAULT_PORT = 8765
PUBLISH_HZ = 30.0          # frames a second sent to clients; the loop's other cycles are dropped
SCENE_PERIOD_S = 1.0       # the scene is re-sent this often (and at once to a new subscriber)
_LOOPBACK = ("localhost",)


@dataclass(frozen=True)
class ViewOptions:
    """Where the live view listens; ``wait``: hold the run until a client subscribes."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    wait: bool = False
    publish_hz: float = PUBLISH_HZ


def _is_loopback(host: str) -> bool:
    if host in _LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def view_settings(host: str, port: int, allow_remote: bool, wait: bool = False) -> ViewOptions:
    """Checked view options, and the foxglove-sdk package present (InputError otherwise, naming the
    ``view`` extra): called before anything moves."""
    if not (0 <= port <= 65535):
        raise InputError(f"--view-port: expected 0 (any free port) to 65535, got {port}")
    if not host or not host.strip():
        raise InputError("--view-host: empty host; expected e.g. 127.0.0.1")
    if not _is_loopback(host) and not allow_remote:
        raise InputError(f"--view-host: {host} is not loopback; pass --view-allow-remote to serve the view "
                         "there (anyone who reaches it sees the gimbal's state)")
    require(("foxglove",), "--view")
    return ViewOptions(host=host, port=port, wait=wait)


def _listener(fg: ModuleType, on_subscribe: Callable[[], None]) -> Any:
    """A foxglove ServerListener that reports subscriptions (its callbacks run on the server's thread)."""

    class Listener(fg.websocket.ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:  # noqa: ARG002
            on_subscribe()

    return Listener()


class LiveView:
    """The Foxglove WebSocket server of one run, behind the Recorder interface (``record``, ``note``,
    ``close``). ``rate_hz``: the control rate (commanded velocities); ``meta`` goes on the state channel.

    Counters: ``rows`` cycles offered, ``published`` frames sent, ``subscriptions`` seen.
    """

    def __init__(self, config: GimbalConfig, options: ViewOptions, *, rate_hz: float,
                 meta: Mapping[str, str] | None = None, camera: bool = False):
        (fg,) = require(("foxglove",), "--view")
        self.options = options
        self.rows = 0
        self.published = 0
        self.subscriptions = 0
        self._fg = fg
        self._config = config
        self._enc = CycleEncoder(config, rate_hz)
        self._ctx = fg.Context()
        self._ch = open_channels(fg, self._ctx, config, {"source": "live", **(meta or {})})
        self.camera_channel: Any = None       # /gimbal/camera (--view-camera): made before the server starts
        if camera:
            from .camera_feed import camera_channel
            self.camera_channel = camera_channel(fg, self._ctx)
        self._slot: tuple | None = None
        #: trajectory time → the file's time (set by the session for each plan): /gimbal/state's src_t_s
        self.source_time: Callable[[float], float] | None = None
        self._prev: Sequence[float] | None = None
        self._anchor: int | None = None
        self._notes: collections.deque[tuple[int, str]] = collections.deque(maxlen=64)
        self._subscribed = threading.Event()
        self._resend_scene = threading.Event()
        self._stop = threading.Event()
        self._closed = False
        try:
            self._server = fg.start_server(name="gimbalctl", host=options.host, port=options.port,
                                           context=self._ctx, server_listener=_listener(fg, self._subscribe))
        except Exception as e:          # the SDK raises its own error type when it cannot bind
            raise InputError(f"--view: cannot listen on {options.host}:{options.port}: {e}") from None
        self.port: int = self._server.port
        self._thread = threading.Thread(target=self._run, name="gimbalctl-view", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.options.host}]" if ":" in self.options.host else self.options.host
        return f"ws://{host}:{self.port}"

    def _subscribe(self) -> None:
        self.subscriptions += 1
        self._resend_scene.set()
        self._subscribed.set()

    def wait_for_client(self, timeout: float | None = None) -> bool:
        """Block until a client subscribes to a channel (Ctrl-C interrupts); False after ``timeout`` s."""
        end = None if timeout is None else time.monotonic() + timeout
        while not self._subscribed.wait(0.1):
            if end is not None and time.monotonic() >= end:
                return False
        return True

    # ----------------------------------------------------------- the loop's side: O(1), never blocks
    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        """Offer one cycle (the Recorder signature): kept in the latest-value slot, nothing else."""
        if self._anchor is None:
            self._anchor = time.time_ns() - int(t * 1e9)
        self._slot = (self.rows, t, traj_t, target, cmd, self._prev, meas, vel, err, cycle_s, overrun, fault,
                      self.source_time)
        self._prev = cmd
        self.rows += 1

    def note(self, text: str) -> None:
        """A note for /gimbal/log (bounded queue: the oldest goes when it is full)."""
        self._notes.append((time.time_ns(), text))

    # ----------------------------------------------------------- the publisher thread
    def _run(self) -> None:
        period = 1.0 / self.options.publish_hz
        last: tuple | None = None
        next_scene = 0.0
        scene: tuple[int, bytes] | None = None
        try:
            while True:
                stopping = self._stop.wait(period)
                now = time.monotonic()
                if self._resend_scene.is_set() or now >= next_scene:
                    self._resend_scene.clear()
                    next_scene = now + SCENE_PERIOD_S
                    if self._ch.scene.has_sinks():
                        if scene is None:       # built once: the entities are locked to their frames
                            ns = self._anchor if self._anchor is not None else time.time_ns()
                            scene = (ns, scene_update(self._fg, self._config, ns))
                        self._ch.scene.log(scene[1], log_time=scene[0])
                frame = self._slot
                if frame is not None and frame is not last:
                    last = frame
                    self._publish(frame)
                while self._notes:
                    ns, text = self._notes.popleft()
                    self._ch.log.log(log_message(self._fg, ns, text, warning=text.startswith("stopped")),
                                     log_time=ns)
                if stopping:
                    return
        except Exception as e:      # never let the view take the run down: say so once and stop publishing
            print(f"gimbalctl: warning: live view stopped: {type(e).__name__}: {e}", file=sys.stderr)

    def _publish(self, frame: tuple) -> None:
        ch = self._ch
        if not ch.subscribed():
            return
        (n, t, traj_t, target, cmd, prev, meas, vel, err, cycle_s, overrun, fault, source_time) = frame
        ns = (self._anchor or 0) + int(t * 1e9)
        enc = self._enc
        src = None if traj_t is None else traj_t if source_time is None else source_time(traj_t)
        ch.state.log(enc.state(n, t, traj_t, target, cmd, prev, meas, vel, err, cycle_s, overrun, fault, src),
                     log_time=ns)
        ch.tf.log(enc.tf(ns, meas, target), log_time=ns)
        ch.target.log(enc.target(ns, target), log_time=ns)
        self.published += 1

    @property
    def context(self) -> Any:
        """The foxglove Context its channels are in (the camera feed adds /gimbal/camera to it)."""
        return self._ctx

    def close(self) -> None:
        """Publish the last cycle, stop the thread and the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._server.stop()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

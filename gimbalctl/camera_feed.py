"""The payload camera of a ``sim://`` run, rendered offscreen and published on /gimbal/camera (``--view-camera``).

``--view-camera [HZ]`` (5 Hz by default, sim:// only) adds a :class:`CameraFeed` to the run's sinks. It
renders the MJCF's ``payload_cam`` with the renderer of ``gimbalctl render`` (MuJoCo's offscreen
``Renderer``, ``MUJOCO_GL=egl`` headless) and publishes ``foxglove.RawImage`` (``rgb8``, frame
``camera``) on the live view (``--view``) and into an MCAP recording (``--record run.mcap``).

Keeping it off the hot path: rendering needs the sim's model and state, but not its ``MjData``. The loop
thread (the :meth:`CameraFeed.record` call of the Recorder interface) only compares the cycle's time with
the next frame's, and once per frame copies ``qpos`` (a few joints) into a latest-value slot — measured
in ``tests/test_camera_feed.py``: a few µs per rendered frame, one float compare on the other cycles.
A camera thread owns its own ``MjData`` and GL context: it puts the snapshot in, runs ``mj_forward``,
renders, encodes and logs. A frame still rendering when the next is due makes the loop's snapshot
replace the one waiting (latest-value): frames are skipped, never queued (``skipped`` counts them).
A sim:// run with the camera keeps to real time (as with ``--view``), so HZ is frames per wall second.
"""
from __future__ import annotations

import copy
import math
import os
import sys
import threading
import time
from typing import Any, Sequence

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")     # headless: must be set before mujoco is imported

from .errors import GimbalError, InputError

__all__ = ["CAMERA", "CAMERA_NAME", "DEFAULT_HZ", "MAX_HZ", "DEFAULT_SIZE", "camera_settings", "camera_channel",
           "CameraFeed"]

CAMERA = "/gimbal/camera"
CAMERA_NAME = "payload_cam"        # the MJCF camera on the payload
DEFAULT_HZ = 5.0
MAX_HZ = 30.0
DEFAULT_SIZE = (320, 240)


def camera_settings(hz: float | None, url: str, *, view: bool, record: str | None) -> float | None:
    """Checked ``--view-camera`` rate (None: off). Refused (InputError, before anything moves) on a bus
    other than sim://, at a rate outside (0, MAX_HZ], or with nowhere to publish (no --view, no .mcap)."""
    if hz is None:
        return None
    if not (math.isfinite(hz) and 0 < hz <= MAX_HZ):
        raise InputError(f"--view-camera: expected a rate above 0 and at most {MAX_HZ:g} Hz, got {hz:g}")
    if not url.startswith("sim:"):
        raise InputError(f"--view-camera: the camera image is rendered by the simulator; bus {url} is not "
                         "sim:// (a real camera publishes its own stream)")
    if not view and not (record and record.lower().endswith(".mcap")):
        raise InputError("--view-camera: publishes on the live view or into an MCAP recording: "
                         "add --view or --record FILE.mcap")
    return float(hz)


def camera_channel(fg: Any, context: Any) -> Any:
    """The /gimbal/camera channel (foxglove.RawImage, protobuf) in ``context``. A live view's is made
    before its server starts (a channel added while a client connects may not be advertised to it)."""
    return fg.Channel(CAMERA, schema=fg.messages.RawImage.get_schema(), message_encoding="protobuf",
                      context=context)


class CameraFeed:
    """Renders ``payload_cam`` of ``world`` at ``hz`` (run time) onto ``channels`` (see :func:`camera_channel`).

    The Recorder interface (``record``, ``note``, ``close``); counters ``rendered``, ``skipped``,
    ``snapshots``, and ``snapshot_ns`` (total loop-thread time spent taking snapshots)."""

    def __init__(self, world: Any, channels: Sequence[Any], *, hz: float = DEFAULT_HZ,
                 size: tuple[int, int] = DEFAULT_SIZE):
        import mujoco
        from .channels import require

        (fg,) = require(("foxglove",), "--view-camera")
        model = world.model
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME) < 0:
            raise InputError(f"--view-camera: the sim's model has no camera {CAMERA_NAME!r}")
        self._fg, self._mj, self._model, self._qpos = fg, mujoco, model, world.data.qpos
        self.period = 1.0 / hz
        self.width, self.height = size
        self.rendered = self.skipped = self.snapshots = 0
        self.snapshot_ns = 0
        self._channels = list(channels)
        self._next = -math.inf
        self._anchor: int | None = None
        self._slot: tuple[int, Any] | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="gimbalctl-camera", daemon=True)
        self._thread.start()
        self._ready.wait(30.0)          # the GL context is made in the thread: fail here, before moving
        if self._error is not None:
            self._stop.set()
            raise GimbalError(f"--view-camera: offscreen rendering failed ({self._error}); on a headless "
                              "machine set MUJOCO_GL=egl (or osmesa) before starting gimbalctl") from None

    # ----------------------------------------------------------- the loop's side
    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        """Every cycle: a compare; once a frame, a copy of ``qpos`` into the slot (the camera thread renders)."""
        if t < self._next:
            return
        t0 = time.perf_counter_ns()
        if self._anchor is None:
            self._anchor = time.time_ns() - int(t * 1e9)
        self._next = t + self.period if t - self._next > self.period else self._next + self.period
        if self._slot is not None:
            self.skipped += 1           # the previous one was not rendered yet: replaced, not queued
        self._slot = (self._anchor + int(t * 1e9), self._qpos.copy())
        self._wake.set()
        self.snapshots += 1
        self.snapshot_ns += time.perf_counter_ns() - t0

    def note(self, text: str) -> None:
        pass

    # ----------------------------------------------------------- the camera thread
    def _run(self) -> None:
        mj, fg = self._mj, self._fg
        try:
            # its own copy of the model: no multisampling, and no shadows or reflections (below), which
            # cost about 120 ms a frame on a software GL (llvmpipe) against about 8 ms without
            model = copy.copy(self._model)
            model.vis.quality.offsamples = 0
            data = mj.MjData(model)
            renderer = mj.Renderer(model, self.height, self.width)
            for flag in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION):
                renderer.scene.flags[flag] = False
        except Exception as e:      # noqa: BLE001 - reported by __init__
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        try:
            while True:
                self._wake.wait(0.1)
                self._wake.clear()
                frame, self._slot = self._slot, None
                if frame is not None:
                    ns, qpos = frame
                    data.qpos[:] = qpos
                    mj.mj_forward(model, data)
                    renderer.update_scene(data, camera=CAMERA_NAME)
                    img = renderer.render()
                    msg = fg.messages.RawImage(
                        timestamp=fg.messages.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000),
                        frame_id="camera", width=self.width, height=self.height, encoding="rgb8",
                        step=3 * self.width, data=img.tobytes()).encode()
                    for ch in self._channels:
                        ch.log(msg, log_time=ns)
                    self.rendered += 1
                elif self._stop.is_set():
                    return
        except Exception as e:      # never take the run down: say so once and stop rendering
            print(f"gimbalctl: warning: camera feed stopped: {type(e).__name__}: {e}", file=sys.stderr)
        finally:
            renderer.close()

    def close(self) -> None:
        """Render the frame waiting (if any), stop the thread; idempotent. Close it before the sinks it
        publishes to."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=10.0)

    def __enter__(self) -> "CameraFeed":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

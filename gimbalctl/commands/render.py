"""``gimbalctl render TRAJ -o out.mp4|out.png``: pictures of the simulated gimbal following a trajectory.

The trajectory is sampled at the control rate, decomposed into joint angles
(:meth:`gimbalctl.kinematics.Gimbal.solve_path_quat`) and streamed as goals to
the simulated servos (``sim://``, sim time: the firmware's lag, speed cap and
gravity sag are in the picture). Frames are rendered offscreen
(``MUJOCO_GL=egl`` by default when there is no display):

* ``.mp4`` — a video at ``--fps`` through imageio-ffmpeg (the ``video`` extra);
* ``.png`` — a contact sheet of ``--frames`` frames spread over the trajectory
  (``--frames 1``: a single frame at the end, or at ``--at T`` seconds).

``--viewer`` opens MuJoCo's interactive viewer and plays the trajectory in
real time, where there is a display.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")     # headless: must be set before mujoco is imported

import numpy as np

from .options import add_config_option, add_file_options, check_outputs, file_reading, say_reading
from ..errors import GimbalError, InputError
from ..kinematics import check_path, load_gimbal
from ..sources import check_rate, sample_and_solve


def register(sub: Any) -> None:
    """``render``."""
    p = sub.add_parser(
        "render", help="render the simulated gimbal following a trajectory (MP4 or PNG)",
        description="Stream a trajectory to the simulated gimbal (sim://, sim time) and render it "
                    "offscreen: out.mp4 (needs the 'video' extra: imageio, imageio-ffmpeg) or "
                    "out.png (a contact sheet, or one frame with --frames 1 / --at T). "
                    "--viewer opens MuJoCo's interactive viewer instead (needs a display).")
    p.add_argument("trajectory", metavar="TRAJ", help="trajectory file (.csv, .tum/.txt, .json)")
    p.add_argument("-o", "--output", metavar="OUT", default=None, help="output file: .mp4 or .png")
    add_config_option(p)
    p.add_argument("--viewer", action="store_true", help="open MuJoCo's interactive viewer (needs a display)")
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (default 30)")
    p.add_argument("--frames", type=int, default=9, help="PNG: frames in the contact sheet (default 9)")
    p.add_argument("--at", type=float, default=None, metavar="T",
                   help="PNG: one frame at T seconds from the start")
    p.add_argument("--size", default="640x480", metavar="WxH", help="frame size in pixels (default 640x480)")
    p.add_argument("--camera", default="overview",
                   help="MJCF camera: overview (default), payload_cam (the camera's view) or free")
    add_file_options(p)
    p.set_defaults(func=cmd_render)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if not (16 <= w <= 1280 and 16 <= h <= 960):
        raise InputError(f"--size {text!r}: width must be 16..1280 and height 16..960 pixels "
                         "(the models' offscreen buffer)")
    return w, h


def _plan(args: argparse.Namespace) -> tuple[Any, np.ndarray, np.ndarray]:
    """(config, sample times from 0 s, joint goals (N, 3) rad) at the config's control rate."""
    from ..trajectory import read_trajectory

    cfg, gimbal = load_gimbal(args.config)
    check_outputs({"-o": args.output}, {"the trajectory": args.trajectory, "the config": cfg.source})
    traj = read_trajectory(args.trajectory, **file_reading(args))
    say_reading(traj, args.trajectory)
    t, J = sample_and_solve(gimbal, traj, check_rate(traj, cfg.bus.rate_hz), args.trajectory, args.winding)
    rep = check_path(gimbal, t, J)
    if not rep.ok:      # render shows it anyway (that is what it is for), but says what check would
        from .kinematics import _violations_text
        print(f"render: warning: {args.trajectory} is NOT playable as it is on {cfg.name} (play refuses it; "
              f"gimbalctl check for the report); rendered as solved, the servos fall behind where:\n"
              + _violations_text(rep), file=sys.stderr)
    return cfg, t - t[0], J


class _Player:
    """Streams joint goals to a fresh sim:// bus; the gimbal starts at rest on the first pose."""

    def __init__(self, cfg: Any, times: np.ndarray, joints: np.ndarray, realtime: bool = False):
        from ..bus import open_bus
        self.bus = open_bus(f"sim://?realtime={int(realtime)}", cfg)
        self.world = self.bus.world  # type: ignore[attr-defined]
        self.world.set_joint_positions(joints[0])
        self.bus.configure()
        self.bus.write_goals(joints[0].tolist())
        self.bus.torque(True)
        self.times, self.joints = times, joints
        self.i = 0
        self.period = float(times[1] - times[0]) if len(times) > 1 else 0.005

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def run_to(self, t: float) -> None:
        """Write every goal due up to ``t`` (s) and advance the sim to ``t``."""
        clock = self.bus.clock
        while self.i < len(self.times) and self.times[self.i] <= t + 1e-12:
            clock.sleep_until(float(self.times[self.i]))
            self.bus.write_goals(self.joints[self.i].tolist())
            self.i += 1
        clock.sleep_until(t)

    def close(self) -> None:
        self.bus.close()


def _renderer(model: Any, w: int, h: int) -> Any:
    import mujoco
    try:
        return mujoco.Renderer(model, h, w)
    except Exception as e:  # the GL backend is chosen when mujoco is imported
        raise GimbalError(f"offscreen rendering failed ({e}); on a headless machine set MUJOCO_GL=egl "
                          "(or osmesa) before starting gimbalctl") from None


def _camera(model: Any, name: str) -> Any:
    import mujoco
    if name == "free":
        return -1
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise InputError(f"--camera {name!r}: the model has cameras {', '.join(names)} (or free)")
    return name


def cmd_render(args: argparse.Namespace) -> int:
    """Render to ``-o`` (.mp4 or .png), or play in MuJoCo's viewer with ``--viewer``."""
    if args.viewer:
        return _run_viewer(args)
    if not args.output:
        raise InputError("render: give -o out.mp4 or -o out.png (or --viewer)")
    out = Path(args.output)
    kind = out.suffix.lower()
    if kind not in (".mp4", ".png"):
        raise InputError(f"-o {args.output}: expected a .mp4 or .png file name")
    w, h = _size(args.size)
    if kind == ".mp4":
        if not (math.isfinite(args.fps) and 1 <= args.fps <= 240):
            raise InputError(f"--fps {args.fps}: expected 1..240")
        try:
            import imageio.v2 as imageio  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise GimbalError("MP4 output needs imageio and imageio-ffmpeg: install the 'video' extra "
                              "(.venv/bin/pip install -e '.[video]'), or render a .png") from None
    else:
        if args.frames < 1 or args.frames > 100:
            raise InputError(f"--frames {args.frames}: expected 1..100")
        try:
            import matplotlib.image  # noqa: F401
        except ImportError:
            raise GimbalError("PNG output needs matplotlib: install the 'plot' extra "
                              "(.venv/bin/pip install -e '.[plot]')") from None
    cfg, times, joints = _plan(args)
    if args.at is not None and not (0 <= args.at <= times[-1] + 1e-9):
        raise InputError(f"--at {args.at}: the trajectory lasts {times[-1]:.3f} s")
    player = _Player(cfg, times, joints)
    try:
        renderer = _renderer(player.world.model, w, h)
        camera = _camera(player.world.model, args.camera)
        try:
            if kind == ".mp4":
                n = _write_mp4(out, player, renderer, camera, float(args.fps))
                print(f"{args.trajectory}: {n} frames at {args.fps:g} fps, {player.duration:.2f} s → {out}")
            else:
                n = _write_png(out, player, renderer, camera, args.frames, args.at)
                print(f"{args.trajectory}: {n} frame(s) → {out}")
        finally:
            renderer.close()
    finally:
        player.close()
    return 0


def _frame(player: _Player, renderer: Any, camera: Any) -> np.ndarray:
    renderer.update_scene(player.world.data, camera=camera)
    return renderer.render()


def _write_mp4(out: Path, player: _Player, renderer: Any, camera: Any, fps: float) -> int:
    import imageio.v2 as imageio
    n = int(math.floor(player.duration * fps + 1e-9)) + 1
    try:
        writer = imageio.get_writer(str(out), fps=fps, codec="libx264", quality=7, macro_block_size=8)
    except OSError as e:
        raise InputError(f"{out}: cannot write: {e}") from None
    try:
        for k in range(n):
            player.run_to(k / fps)
            writer.append_data(_frame(player, renderer, camera))
    finally:
        writer.close()
    return n


def _write_png(out: Path, player: _Player, renderer: Any, camera: Any, frames: int, at: float | None) -> int:
    """One frame, or a contact sheet of ``frames`` frames; each labelled with its trajectory time."""
    if at is not None or frames == 1:
        t1 = player.duration if at is None else at
        player.run_to(t1)
        shots, times = [_frame(player, renderer, camera).copy()], [t1]
    else:
        shots, times = [], []
        for k in range(frames):
            tk = player.duration * k / (frames - 1)
            player.run_to(tk)
            shots.append(_frame(player, renderer, camera).copy())
            times.append(tk)
    cols = math.ceil(math.sqrt(len(shots)))
    rows = math.ceil(len(shots) / cols)
    h, w, _ = shots[0].shape
    gap = 4 if len(shots) > 1 else 0
    sheet = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, np.uint8)
    corners = []
    for k, img in enumerate(shots):
        r, c = divmod(k, cols)
        sheet[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w] = img
        corners.append((c * (w + gap), r * (h + gap)))
    _save_labelled(out, sheet, [(x + 6, y + 6, f"t = {tk:.2f} s") for (x, y), tk in zip(corners, times)])
    return len(shots)


def _save_labelled(out: Path, image: np.ndarray, labels: list[tuple[int, int, str]]) -> None:
    """``image`` (H, W, 3 uint8) as a PNG of the same size with text ``labels`` (x, y from top left, px)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    hpx, wpx = image.shape[:2]
    fig = Figure(figsize=(wpx / 100, hpx / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(image, interpolation="nearest")
    ax.set_axis_off()
    for x, y, text in labels:
        ax.text(x, y, text, color="white", fontsize=9, va="top", ha="left", family="monospace",
                bbox={"facecolor": "black", "alpha": 0.55, "pad": 2, "edgecolor": "none"})
    try:
        fig.savefig(str(out), dpi=100)
    except OSError as e:
        raise InputError(f"{out}: cannot write: {e.strerror or e}") from None


def _run_viewer(args: argparse.Namespace) -> int:
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise GimbalError("--viewer needs a display, and there is none (DISPLAY is not set); "
                          "render a file instead (-o out.mp4 or -o out.png), or run under xvfb-run")
    import mujoco.viewer
    cfg, times, joints = _plan(args)
    player = _Player(cfg, times, joints, realtime=True)
    try:
        try:
            viewer = mujoco.viewer.launch_passive(player.world.model, player.world.data)
        except Exception as e:
            raise GimbalError(f"cannot open MuJoCo's viewer: {e}") from None
        with viewer:
            t = 0.0
            while viewer.is_running() and t <= player.duration:
                t += 1 / 60
                player.run_to(t)
                viewer.sync()
            print(f"{args.trajectory}: played {player.duration:.2f} s; close the viewer window to exit",
                  file=sys.stderr)
            while viewer.is_running():
                player.bus.clock.sleep_until(player.bus.clock.now() + 1 / 30)
                viewer.sync()
    finally:
        player.close()
    return 0

"""A scripted shoot with the Python API, notebook style: point, wait for the camera, sweep, read the pose.

Runs on the simulated gimbal by default; pass ``--bus dxl:///dev/ttyUSB0?baud=4000000`` for real servos.
Every cell below works the same in a notebook: leave the ``with`` block (or call ``g.close()``) and the
gimbal stops safely (the config's stop action), whatever happened inside.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import gimbalctl

ap = argparse.ArgumentParser(description=__doc__)
ap.add_argument("--bus", default="sim://")
ap.add_argument("--config", default="yaw-pitch-roll")
ap.add_argument("--out", default=".", help="folder for the recording")
args = ap.parse_args()

shots = []
with gimbalctl.connect(bus=args.bus, config=args.config, record=Path(args.out) / "shoot.csv") as g:
    # 1. look at a point ahead, 45° down
    g.point(look_at=(1.0, 0.0, -1.0))
    shots.append(g.read())                          # "take a picture": here, the pose it was taken at

    # 2. a slow pan sweep across the scene, at a constant tilt, one picture per stop
    for yaw in (-40, -20, 0, 20, 40):
        move = g.point(euler=(yaw, 30, 0), seq="ZYX", degrees=True, max_speed_deg=45)
        shots.append(g.read())
        print(f"yaw {yaw:+4d}°: reached {shots[-1].euler_deg[0]:+7.2f}° in {move.duration:.2f} s, "
              f"tracking error RMS {move.rms_error_deg:.2f}°")

    # 3. straight down (the gimbal-lock pose of a yaw-pitch-roll gimbal), then home
    g.point(euler=(0, 90, 0), seq="ZYX", degrees=True)
    shots.append(g.read())
    g.home()

worst = max(abs(s.euler_deg[1] - 30) for s in shots[1:6])
print(f"sweep done: {len(shots)} shots, tilt held within {worst:.2f}° during the sweep; "
      f"nadir shot at pitch {shots[-1].euler_deg[1]:.2f}°; recording {Path(args.out) / 'shoot.csv'}")
assert worst < 1.0 and math.isclose(shots[-1].euler_deg[1], 90, abs_tol=1.0)

"""Writes the shipped base-motion files ``trajectories/base-*.csv`` (seeded: the same files every run).

* ``base-multirotor.csv`` — a multirotor in gusty hover and slow manoeuvres: roll/pitch ±15° of
  band-limited (0.2–3 Hz) motion, yaw drifting and turning; body-rate RMS ~30 °/s, angular
  acceleration ~700 °/s² at the 99th percentile.
* ``base-vehicle.csv`` — a ground vehicle's yaw sweep: turns at up to 60 °/s with body roll and
  pitch on the road surface.
* ``base-walk.csv`` — a handheld gimbal carried at a walk: 2 Hz step bob in pitch, 1 Hz sway in roll,
  yaw wander and an 8 Hz hand tremor.

The figures printed (and written into each file's header) are the spline's, as ``sim://?base=``
plays it. Run: ``.venv/bin/python trajectories/make_base_motions.py``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gimbalctl import so3
from gimbalctl.trajectory import Trajectory

HERE = Path(__file__).resolve().parent
RATE = 100.0        # keyframes per second


def _band(rng: np.random.Generator, t: np.ndarray, f_lo: float, f_hi: float, n: int, rms_rate: float
          ) -> np.ndarray:
    """A sum of ``n`` sines with frequencies in ``[f_lo, f_hi]`` Hz (random phases), scaled so its
    derivative has RMS ``rms_rate`` (units/s); amplitudes fall as 1/f (smoother at the top)."""
    f = np.exp(rng.uniform(math.log(f_lo), math.log(f_hi), n))
    a = 1.0 / f
    ph = rng.uniform(0, 2 * math.pi, n)
    x = (a[:, None] * np.sin(2 * math.pi * f[:, None] * t[None, :] + ph[:, None])).sum(axis=0)
    dx = (a[:, None] * 2 * math.pi * f[:, None] * np.cos(2 * math.pi * f[:, None] * t[None, :] + ph[:, None])).sum(0)
    return x * rms_rate / float(np.sqrt(np.mean(dx ** 2)))


def _ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before t0, 1 after t1, smooth (quintic) in between."""
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def multirotor(duration: float = 30.0, seed: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration + 1e-9, 1 / RATE)
    fade = _ramp(t, 0.0, 1.0) * (1 - _ramp(t, duration - 1.0, duration))
    roll = _band(rng, t, 0.25, 6.0, 14, 19.0) * fade
    pitch = _band(rng, t, 0.25, 6.0, 14, 17.0) * fade
    yaw = (_band(rng, t, 0.05, 1.2, 8, 8.0) + 70 * _ramp(t, 8, 11) - 110 * _ramp(t, 18, 22)) * fade
    return np.column_stack([t, yaw, pitch, roll])


def vehicle(duration: float = 30.0, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration + 1e-9, 1 / RATE)
    yaw = 90 * _ramp(t, 2, 4.6) - 180 * _ramp(t, 8, 12.5) + 120 * _ramp(t, 15, 18.5) + 60 * _ramp(t, 22, 25)
    yaw_rate = np.gradient(yaw, t)
    roll = -0.06 * yaw_rate + _band(rng, t, 1.0, 6.0, 10, 4.0)          # body roll in turns + road
    pitch = 1.5 * np.sin(2 * math.pi * 0.1 * t) + _band(rng, t, 1.0, 8.0, 10, 5.0)
    fade = _ramp(t, 0.0, 1.0) * (1 - _ramp(t, duration - 1.0, duration))
    return np.column_stack([t, yaw, pitch * fade, roll * fade])


def walk(duration: float = 30.0, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration + 1e-9, 1 / RATE)
    fade = _ramp(t, 0.0, 1.5) * (1 - _ramp(t, duration - 1.5, duration))
    step = 2.0 + 0.05 * np.sin(2 * math.pi * 0.07 * t)                  # steps per second
    phase = 2 * math.pi * np.cumsum(step) / RATE
    pitch = (3.0 * np.sin(phase) + 0.4 * np.sin(2 * phase + 0.4)) * fade
    roll = (4.0 * np.sin(0.5 * phase + 0.3)) * fade
    tremor = _band(rng, t, 6.0, 10.0, 6, 6.0)
    yaw = (_band(rng, t, 0.05, 0.6, 6, 6.0) + 0.3 * tremor) * fade
    return np.column_stack([t, yaw, pitch + 0.2 * tremor * fade, roll + 0.2 * tremor * fade])


def figures(rows: np.ndarray) -> tuple[float, float, float]:
    """(body-rate RMS °/s, angular acceleration p99 °/s², max rate °/s) of the spline through ``rows``."""
    tr = Trajectory.from_euler(rows[:, 0], rows[:, 1:], "ZYX", degrees=True)
    sp = tr.spline()
    ts = np.arange(tr.start, tr.end, 0.001)
    w = np.degrees(np.linalg.norm(sp.angular_velocity(ts), axis=1))
    a = np.degrees(np.linalg.norm(sp.angular_acceleration(ts), axis=1))
    return float(np.sqrt(np.mean(w ** 2))), float(np.percentile(a, 99)), float(w.max())


def write(name: str, rows: np.ndarray, about: str) -> None:
    rms, p99, wmax = figures(rows)
    lines = [f"# {name}: {about}",
             f"# base attitude q_EB (base FLU in earth NWU) as ZYX Euler angles; body rate RMS {rms:.1f} deg/s "
             f"(max {wmax:.0f}), angular acceleration p99 {p99:.0f} deg/s^2",
             "# written by trajectories/make_base_motions.py (seeded)", "# euler: ZYX",
             "t,yaw_deg,pitch_deg,roll_deg"]
    lines += [f"{r[0]:.2f},{r[1]:.4f},{r[2]:.4f},{r[3]:.4f}" for r in rows]
    (HERE / name).write_text("\n".join(lines) + "\n")
    print(f"{name}: {len(rows)} keyframes, rate RMS {rms:.1f} deg/s, max {wmax:.0f} deg/s, "
          f"accel p99 {p99:.0f} deg/s^2")


def main() -> None:
    write("base-multirotor.csv", multirotor(), "a multirotor in gusty hover with two slow turns")
    write("base-vehicle.csv", vehicle(), "a ground vehicle's yaw sweep (turns up to ~60 deg/s) on a rough road")
    write("base-walk.csv", walk(), "a handheld gimbal carried at a walk (2 Hz step bob, sway, tremor)")


if __name__ == "__main__":
    so3.check_seq("ZYX")
    main()

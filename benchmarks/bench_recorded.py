"""Fidelity of recorded camera motion played by gimbalctl: exact + --retime, --follow, --smooth.

Generates recorded-style motions — a smooth handheld camera path (pan, tilt, a little roll and hand
sway) sampled at 100 Hz with motion-capture jitter, a few duplicated stamps and a gap — writes them as
a EuRoC ground-truth CSV, reads them as ``play`` would (``--duplicates drop --max-gap 1 --gaps bridge``,
``--relative heading``) and plans the playback on the default config (no bus: the goals the controller
would write) with ``--retime`` (the path kept, the clock stretched) or ``--follow`` (the clock kept, the
path followed within the limits). For each way of playing it prints:

* duration change: the played duration against the recording's;
* path deviation: the played orientation against the recording at the *source time* it plays (what
  smoothing costs), RMS and max, degrees — against the recorded samples and against the true path;
* clock deviation: the played orientation against the recording at the *same time* from the start
  (less the constant lead an ease-in adds) — what retiming costs: a stretched clock drifts away from
  the source's timeline.

Goal (issue 11): a 100 Hz mocap-like handheld recording plays at ≤ +5 % duration with ≤ 0.5° RMS
deviation (exact + retime: +77 % on the issue's recording). Also times the fit on 100,000 samples
beside scipy's RotationSpline (the exact interpolation a user would reach for), medians of repeats.

    .venv/bin/python benchmarks/bench_recorded.py [--seconds 30] [--repeats 5] [--seeds 3]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time

import numpy as np
from scipy.spatial.transform import Rotation, RotationSpline

from gimbalctl import so3
from gimbalctl.controller import ControllerOptions, playback_for
from gimbalctl.errors import InfeasibleError
from gimbalctl.interpolate import Spline, quat_exp
from gimbalctl.interpolate.smooth import deviation, fit
from gimbalctl.kinematics import load_gimbal
from gimbalctl.plan import plan_play
from gimbalctl.trajectory import Trajectory, read_trajectory, write_trajectory
from gimbalctl.trajectory.clean import Cleaning
from gimbalctl.trajectory.recorded import Preparation

RATE = 100.0
JITTER_DEG = 0.05      # per axis, white: a good optical motion-capture system's orientation noise


def handheld(seconds: float, seed: int, rate: float = RATE) -> tuple[np.ndarray, np.ndarray]:
    """A smooth handheld camera path: slow pans and tilts (a few tenths of a Hz) plus hand sway; starts
    and ends moving. Times from 1.4e9 s (epoch-like), quaternions (w, x, y, z) in a mocap world."""
    g = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    yaw = np.radians(50) * np.sin(2 * np.pi * 0.07 * t + g.uniform(0, 6)) + np.radians(20) * np.sin(2 * np.pi * 0.19 * t)
    pitch = np.radians(25) + np.radians(12) * np.sin(2 * np.pi * 0.11 * t + g.uniform(0, 6))
    roll = np.radians(3) * np.sin(2 * np.pi * 0.3 * t)
    sway = np.radians(0.4) * np.sin(2 * np.pi * 1.3 * t[:, None] + g.uniform(0, 6, 3))
    q = so3.euler_to_quat(np.column_stack([yaw, pitch, roll]), "ZYX")
    q = so3.quat_multiply(q, quat_exp(sway))
    q = so3.quat_multiply(so3.euler_to_quat(np.array([g.uniform(-3, 3), 0, 0]), "ZYX"), q)   # room heading
    return 1.4e9 + t, q


def recorded(t: np.ndarray, q: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The path as a mocap system records it: jitter, 3 duplicated stamps, a 2 s gap."""
    g = np.random.default_rng(seed + 100)
    qn = so3.quat_multiply(q, quat_exp(g.normal(scale=math.radians(JITTER_DEG), size=(len(t), 3))))
    n = len(t)
    gap = (t > t[0] + 0.6 * (t[-1] - t[0])) & (t < t[0] + 0.6 * (t[-1] - t[0]) + 2.0)
    keep = ~gap
    tt, qq = list(t[keep]), list(qn[keep])
    for i in sorted(g.choice(np.arange(10, len(tt) - 10), 3, replace=False))[::-1]:
        tt.insert(i + 1, tt[i])
        qq.insert(i + 1, qq[i])
    return np.array(tt), np.array(qq)


def _euroc(path: str, t: np.ndarray, q: np.ndarray) -> None:
    with open(path, "w") as f:
        f.write("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n")
        for ti, qi in zip(t, q):
            f.write(f"{int(round(ti * 1e9))},0,0,0,{float(qi[0])!r},{float(qi[1])!r},{float(qi[2])!r},{float(qi[3])!r}\n")


def fidelity(gimbal, cfg, path: str, truth: tuple[np.ndarray, np.ndarray], smooth_deg: float | None,
             gaps: list[tuple[float, float]], follow: bool = False) -> dict:
    clean = Cleaning(duplicates="drop", max_gap=1.0, gaps="bridge")
    prep = Preparation(relative="heading", smooth=None if smooth_deg is None else math.radians(smooth_deg))
    t0 = time.perf_counter()
    traj = read_trajectory(path, clean=clean, prepare=prep)
    exact = read_trajectory(path, clean=clean, prepare=Preparation(relative="heading"))
    pb = playback_for(cfg, ControllerOptions())
    try:
        plan = plan_play(gimbal, traj, pb, retime=not follow, follow=follow)
    except InfeasibleError as e:
        return {"error": str(e).splitlines()[0]}
    wall = time.perf_counter() - t0
    src = plan.source
    tp = np.arange(0.0, src.duration, 0.005)
    played = src.orientations(tp)
    src_t = np.array([plan.source_time(x) for x in tp])            # the file's time of each played pose
    ref = exact.spline()                                             # the recording (through its samples)
    t_start = exact.start
    path_dev = np.degrees(deviation(played, ref.orientation(t_start + src_t)))
    # the clock: the pose played at t against the recording's at t − lead, lead the (constant) time an
    # ease-in adds before the recording's pace is reached (a run-up, not a drift)
    clock = getattr(traj, "clock", None)
    lead = 0.0
    if clock is not None:
        k = int(np.searchsorted(clock[1], 0.5 * exact.duration))
        lead = float(clock[0][k] - clock[1][k])
    clock_dev = np.degrees(deviation(played, ref.orientation(t_start + np.clip(tp - lead, 0.0, exact.duration))))
    tt, tq = truth
    tq = so3.quat_multiply(np.array([math.cos(-_h(tq[0]) / 2), 0, 0, math.sin(-_h(tq[0]) / 2)]), tq)
    inside = np.ones(len(src_t), bool)          # the truth is compared where there were samples (not the gap)
    for a, b in gaps:
        inside &= ~((src_t > a) & (src_t < b))
    true_dev = np.degrees(deviation(played[inside], Spline(tt - tt[0], tq).orientation(src_t[inside])))
    return {"knots": len(traj), "duration": src.duration, "source": exact.duration,
            "change": 100.0 * (src.duration - exact.duration) / exact.duration,
            "path_rms": float(np.sqrt(np.mean(path_dev ** 2))), "path_max": float(path_dev.max()),
            "true_rms": float(np.sqrt(np.mean(true_dev ** 2))),
            "clock_rms": float(np.sqrt(np.mean(clock_dev ** 2))), "clock_max": float(clock_dev.max()),
            "plan_s": wall, "note": plan.note.splitlines()[-1] if plan.note else "played as is"}


def _h(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg, gimbal = load_gimbal(None)
    print(f"config {cfg.name}; {args.seconds:g} s handheld at {RATE:g} Hz, jitter {JITTER_DEG}° per axis, "
          "3 duplicate stamps, a 2 s gap (--duplicates drop --max-gap 1 --gaps bridge --relative heading)")
    print(f"{'mode':<22}{'seed':>5}{'knots':>7}{'duration':>10}{'change':>9}{'path RMS':>10}{'max':>7}"
          f"{'vs true':>9}{'clock RMS':>11}{'max':>8}{'plan s':>8}")
    modes = (("exact + --retime", None, False), ("exact + --follow", None, True), ("--smooth 0.2", 0.2, False),
             ("--smooth 0.3", 0.3, False), ("--smooth 0.5", 0.5, False), ("--smooth 0.3 --follow", 0.3, True))
    summary: dict[str, list[dict]] = {m: [] for m, _, _ in modes}
    with tempfile.TemporaryDirectory() as d:
        for seed in range(args.seeds):
            truth = handheld(args.seconds, seed)
            t, q = recorded(*truth, seed)
            path = os.path.join(d, f"gt{seed}.csv")
            _euroc(path, t, q)
            dt = np.diff(t)
            gaps = [(float(t[i] - t[0]), float(t[i + 1] - t[0])) for i in np.flatnonzero(dt > 0.5)]
            for name, tol, fol in modes:
                r = fidelity(gimbal, cfg, path, truth, tol, gaps, fol)
                summary[name].append(r)
                if "error" in r:
                    print(f"{name:<22}{seed:>5}  {r['error']}")
                    continue
                print(f"{name:<22}{seed:>5}{r['knots']:>7}{r['duration']:>9.2f}s{r['change']:>+8.1f}%"
                      f"{r['path_rms']:>9.3f}°{r['path_max']:>6.2f}°{r['true_rms']:>8.3f}°"
                      f"{r['clock_rms']:>10.2f}°{r['clock_max']:>7.1f}°{r['plan_s']:>8.2f}")
    print("medians over seeds:")
    for name, rs in summary.items():
        ok = [r for r in rs if "error" not in r]
        if not ok:
            continue
        ch = statistics.median(r["change"] for r in ok)
        rms = statistics.median(r["path_rms"] for r in ok)
        crms = statistics.median(r["clock_rms"] for r in ok)
        goal = "meets" if ch <= 5.0 and rms <= 0.5 and crms <= 0.5 else "misses"
        print(f"  {name:<20} duration {ch:+.1f} %, path RMS {rms:.3f}°, clock RMS {crms:.3f}° "
              f"→ {goal} the goal (≤ +5 %, ≤ 0.5° RMS)")

    # the fit's speed on 100,000 samples, beside scipy's exact RotationSpline on the same samples
    n = 100_000
    tt = np.arange(n) / RATE
    g = np.random.default_rng(7)
    qn = so3.quat_multiply(handheld(n / RATE, 7)[1], quat_exp(g.normal(scale=math.radians(JITTER_DEG), size=(n, 3))))
    fit_s = median_time(lambda: fit(tt, qn, math.radians(0.3)), args.repeats)
    f = fit(tt, qn, math.radians(0.3))
    rot = Rotation.from_quat(qn, scalar_first=True)
    peer_s = median_time(lambda: RotationSpline(tt, rot), args.repeats)
    print(f"fit of {n:,} samples within 0.3°: median {fit_s:.3f} s ({len(f.times)} knots, max deviation "
          f"{math.degrees(f.max_deviation):.3f}°); scipy RotationSpline (exact) {peer_s:.3f} s; "
          f"ratio {fit_s / peer_s:.2f}× (goal: fit ≤ 1 s)")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

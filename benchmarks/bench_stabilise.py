"""Stabilised pointing on a moving base: the payload's true earth-frame error, and the loop's cost.

1. Error (sim://?base=FILE: the base driven physically, its IMU at 200 Hz with 5 ms latency): holding
   a level horizon and the start heading (all axes locked) on the shipped base motions
   (``trajectories/base-multirotor.csv``, ``base-vehicle.csv``, ``base-walk.csv``), the payload's
   *true* earth-frame error (the simulator's payload sensor) RMS / p99 / max, side by side:

   * gimbalctl: the base predicted over the IMU's latency and the servo lag (feedforward), the small
     integral on the measured joints, the limiter;
   * naive follower: joints from the newest base attitude as it is (no prediction, no lead);
   * unstabilised camera: rigidly mounted at the start pose (the base's own motion).

   Also gimbalctl with a noisy IMU (0.03° attitude, 0.3 °/s gyro noise). Goal on the multirotor:
   ≤ 0.5° RMS, ≤ 3° max (moonshot 0.3° RMS). The first second (the motions fade in) is skipped.
2. Loop cost per cycle without bus I/O (a null bus, the base from a file source): the stabilised loop
   (prediction, two solves, the lead, the limiter, the earth estimate, the recording's columns)
   beside the loop people write: scipy's ``R_EB⁻¹·R_EP`` then ``as_euler`` per cycle, stateless, no
   limits. Goal ≤ 60 µs per cycle. Medians of repeats, with the load average.
3. 1 kHz on the emulator (``gimbalctl emulate``, ``dxl://<pty>``, the wall clock): the stabilised loop
   (base from the multirotor file) beside plain playback (lock-pass), achieved rate and overruns.

Run: ``.venv/bin/python benchmarks/bench_stabilise.py`` (about 70 s).
"""
from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from gimbalctl.base_sources import FileBase
from gimbalctl.bus import open_bus, rad_to_ticks
from gimbalctl.config import default_config_path, load_config
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.kinematics import Gimbal
from gimbalctl.stabilise import StabiliseOptions, StabiliseStats, heading_of, level_with_heading, run_stabilised
from gimbalctl.telemetry import EARTH_COLUMNS, Recorder
from gimbalctl.trajectory import read_trajectory

from bench_loop import NullBus  # noqa: E402  (this folder: the loop benchmark's bus without I/O)

REPO = Path(__file__).resolve().parent.parent
CFG = load_config(default_config_path())
MOTIONS = ("base-multirotor.csv", "base-vehicle.csv", "base-walk.csv")
SKIP_S = 1.0


def _figures(e: np.ndarray) -> tuple[float, float, float]:
    return float(np.sqrt(np.mean(e ** 2))), float(np.percentile(e, 99)), float(e.max())


def stabilised(motion: str, feedforward: bool = True, noise: bool = False) -> np.ndarray:
    """The true earth-frame error (deg) per stabilised cycle of a sim:// run over the whole motion."""
    path = REPO / "trajectories" / motion
    url = f"sim://?base={path}&imu_rate=200&imu_latency=0.005"
    if noise:
        url += f"&imu_noise={math.radians(0.03)}&gyro_noise={math.radians(0.3)}&imu_seed=1"
    g = Gimbal.from_config(CFG)
    with open_bus(url, CFG) as bus:
        ctl = Controller(bus, g, ControllerOptions(lead="auto" if feedforward else "off", stop="hold"))
        st = StabiliseStats()
        opt = StabiliseOptions(feedforward=feedforward, integral=3.0 if feedforward else 0.0)
        run_stabilised(ctl, bus.base_source(), options=opt,
                       max_time=read_trajectory(path).duration, stats=st)
    return np.array(st.earth_errors[int(SKIP_S * ctl.rate):])


def unstabilised(motion: str) -> np.ndarray:
    """The earth-frame error (deg) of a camera fixed to the base at the start pose, vs the level start heading."""
    tr = read_trajectory(REPO / "trajectories" / motion)
    sp = tr.spline()
    ts = np.arange(tr.start + SKIP_S, tr.end, 0.005)
    q = sp.orientation(ts)
    q0 = tuple(float(x) for x in sp.orientation(tr.start))
    target = level_with_heading(heading_of(q0))
    e = [2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(target, qi)))))) for qi in q]   # camera = base
    return np.array(e)


def loop_cost(seconds: float = 6.0) -> float:
    """µs per cycle of the stabilised loop at 1 kHz on the null bus (base from the multirotor file)."""
    g = Gimbal.from_config(CFG)
    bus = NullBus(CFG).open()
    rec = Recorder(None, CFG.joint_names, extra=EARTH_COLUMNS)
    ctl = Controller(bus, g, ControllerOptions(rate_hz=1000, settle_s=0, stop="hold"), rec)
    src = FileBase.from_file(REPO / "trajectories" / "base-multirotor.csv", bus.clock)
    t0 = time.perf_counter()
    res = run_stabilised(ctl, src, max_time=seconds)
    return (time.perf_counter() - t0) / res.cycles * 1e6


def naive_cost(n: int = 6000) -> float:
    """scipy per cycle: q_BP = R_EB⁻¹·R_EP, as_euler, ticks (stateless, no limits, no prediction)."""
    from scipy.spatial.transform import Rotation

    tr = read_trajectory(REPO / "trajectories" / "base-multirotor.csv")
    f = tr.spline().orientation_scalar
    target = Rotation.identity()
    bus = NullBus(CFG).open()
    t0 = time.perf_counter()
    for k in range(n):
        q = f(tr.start + k * 0.001)
        e = (Rotation.from_quat(q, scalar_first=True).inv() * target).as_euler("ZYX")
        bus._write_goal_ticks([rad_to_ticks(float(x)) for x in e])
        bus._read_raw()
    return (time.perf_counter() - t0) / n * 1e6


def emulator_rates(seconds: float = 4.0) -> tuple[tuple[float, float], tuple[float, float]]:
    """(Hz, overrun %) at 1 kHz on the emulator: the stabilised loop, then plain playback."""
    import subprocess
    import sys

    import gimbalctl

    exe = str(Path(sys.executable).parent / "gimbalctl")
    emu = subprocess.Popen([exe, "emulate"], stdout=subprocess.PIPE, text=True)
    try:
        port = emu.stdout.readline().strip()     # type: ignore[union-attr]
        with gimbalctl.connect(f"dxl://{port}", CFG, rate_hz=1000, stop="hold") as g:
            src = FileBase.from_file(REPO / "trajectories" / "base-multirotor.csv", g.controller.clock)
            a = g.stabilise(base=src, duration=seconds)
            b = g.play(REPO / "trajectories" / "lock-pass.csv")
        return ((a.cycles / a.duration, 100.0 * a.overruns / a.cycles),
                (b.cycles / b.duration, 100.0 * b.overruns / b.cycles))
    finally:
        emu.terminate()
        emu.wait()


def main() -> None:
    print(f"load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n1. true earth-frame error, level horizon + start heading, all axes locked "
          "(sim://, IMU 200 Hz, 5 ms latency); deg RMS / p99 / max")
    print(f"{'base motion':<22}{'gimbalctl':>24}{'gimbalctl, noisy IMU':>24}{'naive follower':>24}"
          f"{'unstabilised':>24}")
    for m in MOTIONS:
        cols = [_figures(stabilised(m)), _figures(stabilised(m, noise=True)),
                _figures(stabilised(m, feedforward=False)), _figures(unstabilised(m))]
        print(f"{m:<22}" + "".join(f"{a:7.2f} /{b:6.2f} /{c:6.2f}  " for a, b, c in cols))
    print("   goal on base-multirotor: ≤ 0.5° RMS, ≤ 3° max (moonshot 0.3° RMS)")

    print("\n2. loop cost per cycle without bus I/O (null bus, 1 kHz, base from a file), µs, median of 5")
    ours, peer = [], []
    for _ in range(5):
        ours.append(loop_cost())
        peer.append(naive_cost())
    mo, mp = statistics.median(ours), statistics.median(peer)
    print(f"   gimbalctl stabilised loop {mo:6.1f} µs (goal ≤ 60); scipy R_EB⁻¹·R_EP + as_euler {mp:6.1f} µs; "
          f"ratio {mo / mp:.2f}×")
    print(f"\n3. 1 kHz on the emulator (load {os.getloadavg()[0]:.2f})")
    (ha, oa), (hb, ob) = emulator_rates()
    print(f"   stabilised loop {ha:6.0f} Hz, {oa:4.1f} % overruns; plain playback {hb:6.0f} Hz, {ob:4.1f} % overruns; "
          f"rate ratio {ha / hb:.2f}")
    print(f"load average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

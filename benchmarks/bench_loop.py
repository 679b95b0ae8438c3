"""The control loop's own cost per cycle (bus calls excluded), and the rate it reaches on the emulator.

1. Loop cost: gimbalctl's Controller playing a trajectory (spline evaluation,
   continuity-aware decomposition with the lead's two extra solves, limit
   clamp, tick conversion, fault check, tracking error, recording) on a bus
   whose hooks do nothing, beside the loop people write today: scipy's
   ``Rotation.from_quat(q).as_euler(seq)`` per cycle plus the same tick
   conversion (stateless, no limits, no continuity). Target: ≤ 50 µs per cycle.
2. Rate on the emulator: ``gimbalctl emulate`` in another process, the
   Controller on ``dxl://<pty>`` asking for 1 kHz: achieved rate, overruns,
   median and p99 cycle time.

3. Tracking: a 30°, 1 Hz sine per axis on sim://, the naive loop (no lead) vs the lead.

Run: ``.venv/bin/python benchmarks/bench_loop.py`` (about 30 s). Medians of repeats.
"""
from __future__ import annotations

import math
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

import warnings

import numpy as np

from gimbalctl import so3
from gimbalctl.bus import Clock, ServoBus, open_bus, rad_to_ticks
from gimbalctl.sources import SplineSource
from gimbalctl.config import default_config_path, load_config
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.kinematics import Gimbal
from gimbalctl.telemetry import Recorder
from gimbalctl.trajectory import read_trajectory

REPO = Path(__file__).resolve().parent.parent
CFG = load_config(default_config_path())


class FreeClock(Clock):
    """Time advances only when slept: the loop runs flat out."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)

    @property
    def realtime(self) -> bool:
        return False


class NullBus(ServoBus):
    """A bus whose hooks cost nothing: reads echo the last goal."""

    scheme = "null"

    def __init__(self, config):
        super().__init__(config)
        self._ticks = [2048, 2048, 2048]
        self._clock = FreeClock()

    def _open(self): pass
    def _close(self): pass
    def _set_torque(self, on): pass
    def _write_goal_ticks(self, ticks): self._ticks = list(ticks)
    def _read_raw(self): return self._ticks, (0, 0, 0), (0, 0, 0), self._clock.t
    def _read_reg(self, i, a, s): return 0
    def _write_reg(self, i, a, s, v): pass
    def _reboot(self, i): pass

    @property
    def clock(self):
        return self._clock


def loop_cost(record: bool) -> float:
    traj = read_trajectory(REPO / "trajectories" / "lock-pass.csv")
    g = Gimbal.from_config(CFG)
    bus = NullBus(CFG).open()
    rec = Recorder("/tmp/bench_loop_rec.csv" if record else None, CFG.joint_names)
    ctl = Controller(bus, g, ControllerOptions(rate_hz=1000, settle_s=0), rec)
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    t0 = time.perf_counter()
    res = ctl.run(src)
    wall = time.perf_counter() - t0
    return wall / res.cycles * 1e6


def naive_cost(n: int = 8500) -> float:
    """scipy per cycle: what a hand-written loop does (stateless as_euler, ticks, no limits/continuity)."""
    from scipy.spatial.transform import Rotation

    traj = read_trajectory(REPO / "trajectories" / "lock-pass.csv")
    f = traj.spline("rest").orientation_scalar
    bus = NullBus(CFG).open()
    t0 = time.perf_counter()
    for k in range(n):
        q = f(traj.start + k * 0.001)
        e = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX")
        ticks = [rad_to_ticks(float(x)) for x in e]
        bus._write_goal_ticks(ticks)
        bus._read_raw()
    return (time.perf_counter() - t0) / n * 1e6


def emulator_rate(seconds: float = 5.0, rate: float = 1000.0) -> dict[str, float]:
    exe = str(Path(sys.executable).parent / "gimbalctl")
    emu = subprocess.Popen([exe, "emulate"], stdout=subprocess.PIPE, text=True)
    try:
        port = emu.stdout.readline().strip()
        cycles: list[float] = []

        class Src:
            duration = seconds

            def target(self, t):
                return so3.scalar.euler_to_quat((0.3 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.0), "ZYX")

        g = Gimbal.from_config(CFG)
        with open_bus(f"dxl://{port}", CFG) as bus:
            ctl = Controller(bus, g, ControllerOptions(rate_hz=rate, settle_s=0))
            orig = ctl._cycle

            def timed(*a, **k):
                t = time.perf_counter()
                r = orig(*a, **k)
                cycles.append(time.perf_counter() - t)
                return r
            ctl._cycle = timed
            res = ctl.run(Src())
        c = np.array(cycles[100:]) * 1e6
        return {"rate": res.cycles / res.duration, "overruns": res.overruns, "cycles": res.cycles,
                "p50": float(np.median(c)), "p99": float(np.percentile(c, 99))}
    finally:
        emu.terminate()
        emu.wait(5)


def tracking(rate: float = 200.0) -> list[tuple[str, float, float, float, float]]:
    """RMS/max orientation error on a 30°, 1 Hz sine per joint axis, naive (no lead) vs the lead, sim://."""
    g = Gimbal.from_config(CFG)
    out = []
    for axis, name in enumerate(("yaw", "pitch", "roll")):

        class Sine:
            duration = 5.0

            def target(self, t, axis=axis):
                a = [0.0, 0.0, 0.0]
                a[axis] = math.radians(30) * math.sin(2 * math.pi * t)
                return so3.scalar.euler_to_quat(tuple(a), "ZYX")

        r = {}
        for lead in ("off", "auto"):
            with open_bus("sim://", CFG) as bus:
                r[lead] = Controller(bus, g, ControllerOptions(rate_hz=rate, lead=lead, settle_s=0)).run(Sine())
        out.append((name, r["off"].rms_error_deg, r["off"].max_error_deg, r["auto"].rms_error_deg,
                    r["auto"].max_error_deg))
    return out


def main() -> None:
    warnings.filterwarnings("ignore", message="Gimbal lock detected")
    print("gimbalctl control-loop benchmark (medians of 5 runs)")
    ours = statistics.median(loop_cost(False) for _ in range(5))
    ours_rec = statistics.median(loop_cost(True) for _ in range(5))
    peer = statistics.median(naive_cost() for _ in range(5))
    print(f"  loop cost per cycle, no bus I/O:   gimbalctl {ours:6.1f} µs   (with recording {ours_rec:6.1f} µs)"
          f"   target ≤ 50 µs")
    print(f"  naive scipy loop (stateless as_euler, no limits/continuity/lead): {peer:6.1f} µs"
          f"   ratio gimbalctl/naive = {ours / peer:.2f}")
    print("  tracking a 30°, 1 Hz sine on sim:// (faithful P-only XM430 firmware), goals at 200 Hz:")
    for name, a, b, c, d in tracking():
        print(f"    {name:5s}: naive loop RMS {a:5.2f}° (max {b:5.2f}°)  →  with lead RMS {c:4.2f}° (max {d:4.2f}°)"
              f"   ratio {a / c:4.1f}×")
    print("  on the emulator (separate process, no wire timing), 1 kHz asked:")
    r = emulator_rate()
    print(f"    achieved {r['rate']:.0f} Hz over {r['cycles']:.0f} cycles, {r['overruns']:.0f} overruns; "
          f"cycle (write + read + loop) median {r['p50']:.0f} µs, p99 {r['p99']:.0f} µs")


if __name__ == "__main__":
    main()

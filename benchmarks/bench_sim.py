"""Real-time factor of the simulated gimbal (sim/), printed as medians.

A 60 s trajectory (three joints, smooth multi-sine within the default config's limits),
physics and firmware ticked every 1 ms, host goals written at 200 Hz (the goals are
computed before the clock starts: the figures are the simulator's cost, not the host's):

* ``mujoco in-engine``  — bare MuJoCo with <position>-style actuators, ctrl written at
  200 Hz and ``mj_step(nstep=5)``: the ceiling for any firmware model on this machine;
* ``world fast``        — World's default path (firmware law mapped onto the actuator,
  stepped in C between events), goals written as Goal Position registers;
* ``world per-step``    — the same with the firmware ticked in Python every step;
* ``sim:// bus``        — SimBus end to end: write_goals + read_state + clock.sleep_until
  every 5 ms (what the controller does).

Run: ``.venv/bin/python benchmarks/bench_sim.py [--seconds 60] [--repeats 3]``.
The machine is shared and noisy: figures are medians of ``--repeats`` interleaved rounds, both
against the wall clock and against this process's CPU time (``time.process_time``,
what an idle machine would show), plus each case's ratio to the in-engine ceiling.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from gimbalctl.bus import open_bus, rad_to_ticks  # noqa: E402
from gimbalctl.config import default_config_path, load_config  # noqa: E402
from gimbalctl_sim.world import World, mjcf_path  # noqa: E402

RATE = 200.0


def goals(t: float) -> tuple[float, float, float]:
    """Joint goals (rad) at time t: a smooth multi-sine inside the default limits."""
    return (1.5 * math.sin(0.5 * t) + 0.3 * math.sin(2.1 * t),
            0.6 * math.sin(0.8 * t + 0.3) + 0.4,
            0.5 * math.sin(1.3 * t + 1.0))


def run_engine(cfg, seconds: float) -> float:
    m = mujoco.MjModel.from_xml_path(str(mjcf_path(cfg)))
    d = mujoco.MjData(m)
    n = int(seconds * RATE)
    k = int(round(1.0 / RATE / m.opt.timestep))
    plan = [goals(i / RATE) for i in range(n)]        # the host's goals, computed beforehand
    act = d.act
    t0, c0 = time.perf_counter(), time.process_time()
    for g in plan:
        act[0], act[1], act[2] = g
        mujoco.mj_step(m, d, nstep=k)
    return seconds / (time.perf_counter() - t0), seconds / (time.process_time() - c0)


def run_world(cfg, seconds: float, fast: bool) -> float:
    w = World.from_config(cfg, fast=fast)
    for fw in w.servos:
        fw.write_value(64, 1)
    n = int(seconds * RATE)
    s0, s1, s2 = w.servos
    plan = [(i / RATE, (i + 1) / RATE, *(rad_to_ticks(q) for q in goals(i / RATE))) for i in range(n)]
    t0, c0 = time.perf_counter(), time.process_time()
    for t, t_next, g0, g1, g2 in plan:
        s0.note_instruction(t)
        s0.write_value(116, g0)             # Goal Position register writes, as a Sync Write does
        s1.note_instruction(t)
        s1.write_value(116, g1)
        s2.note_instruction(t)
        s2.write_value(116, g2)
        w.advance_to(t_next)
    return seconds / (time.perf_counter() - t0), seconds / (time.process_time() - c0)


def run_bus(cfg, seconds: float) -> float:
    bus = open_bus("sim://", cfg)
    try:
        bus.configure()
        bus.torque(True)
        clock = bus.clock
        n = int(seconds * RATE)
        plan = [(goals(i / RATE), (i + 1) / RATE) for i in range(n)]
        t0, c0 = time.perf_counter(), time.process_time()
        for g, t_next in plan:
            bus.write_goals(g)
            bus.read_state()
            clock.sleep_until(t_next)
        return seconds / (time.perf_counter() - t0), seconds / (time.process_time() - c0)
    finally:
        bus.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--config", default=str(default_config_path()))
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    cases = [("mujoco in-engine", lambda: run_engine(cfg, a.seconds)),
             ("world fast", lambda: run_world(cfg, a.seconds, True)),
             ("world per-step", lambda: run_world(cfg, a.seconds, False)),
             ("sim:// bus", lambda: run_bus(cfg, a.seconds))]
    print(f"{a.seconds:g} s trajectory, 1 ms physics/firmware step, host writes at {RATE:g} Hz, "
          f"median of {a.repeats} ({cfg.name})")
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in cases}
    for _ in range(a.repeats):            # interleaved rounds: load drift hits every case alike
        for name, fn in cases:
            runs[name].append(fn())
    res = {name: (statistics.median(r[0] for r in rs), statistics.median(r[1] for r in rs))
           for name, rs in runs.items()}
    base = res["mujoco in-engine"][1]
    print(f"  {'case':18s} {'wall':>8s} {'cpu':>8s}   ratio to in-engine (cpu)")
    for name, (wall, cpu) in res.items():
        print(f"  {name:18s} {wall:7.1f}x {cpu:7.1f}x   {cpu / base:.2f}")
    fast_wall, fast_cpu = res["world fast"]
    print(f"  target >= 200x real time (world fast): wall {'met' if fast_wall >= 200 else 'NOT met'}, "
          f"cpu {'met' if fast_cpu >= 200 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

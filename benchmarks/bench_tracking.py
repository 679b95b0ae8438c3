"""Tracking on gimbals that are not the model: naive, datasheet lead, identified model, + correction.

For the nominal simulated gimbal and three mismatched ones (sim:// variants, gimbalctl_sim.variants):
a 1 kg payload (×5) whose centre of mass sits 5 cm forward and 2 cm up (off the pitch and roll axes),
3× joint friction, and the servos' position P gain halved (the register still reads the default):

1. ``gimbalctl identify`` on that gimbal (sim time): the identified lag T against the simulator's
   truth (damping/kp from its own parameters), inertia and friction terms, the fit quality;
2. two trajectories, each played four ways — naive (``--lead off``), ``--lead auto`` (the XM430
   datasheet lag), ``--servo-model`` (the identified model), and ``--servo-model --correction on``:
   a 30°, 1 Hz sine on all three axes at once (5 s, a controller source) and ``trajectories/lock-pass.csv`` (through gimbal
   lock). Metric: RMS of the recording's ``err_deg`` (orientation error, all joints together) over
   the trajectory's cycles. Goals: ≤ 0.8° on every mismatched variant after identify, ≤ 0.6° nominal.

Run: ``.venv/bin/python benchmarks/bench_tracking.py`` (about 15 s). Deterministic (sim time): the
figures do not depend on the machine's load; the wall times do.
"""
from __future__ import annotations

import csv
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

import gimbalctl
from gimbalctl import so3
from gimbalctl.bus import open_bus
from gimbalctl.control_table import POSITION_P_GAIN, PWM_MAX, TICKS_PER_REV
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.identify import Excitation, identify
from gimbalctl.kinematics import load_gimbal
from gimbalctl.telemetry import open_recorder

REPO = Path(__file__).resolve().parent.parent
VARIANTS = {
    "nominal": "",
    "payload x5, CoM off axis": "payload_mass=1.0&payload_com=0.05,0,0.02",
    "friction x3": "friction_scale=3",
    "P gain halved": "p_gain_scale=0.5",
}
METHODS = ("naive", "lead auto", "identified", "identified+corr")


class Sine:
    """The 30°, 1 Hz sine on all three axes at once (ZYX Euler yaw = pitch = roll = 30°·sin 2πt), 5 s: a
    controller source (as a file its spline's joint accelerations would exceed the limits at the turns
    of pitch and roll, so ``play`` would refuse it; the controller runs it from rest with its run-up)."""

    duration = 5.0

    def target(self, t: float):
        a = math.radians(30.0) * math.sin(2 * math.pi * t)
        return so3.scalar.euler_to_quat((a, a, a), "ZYX")


def run_sine(url: str, cfg, gimbal, rec: Path, **opt) -> None:
    """The sine on ``url`` with controller options ``opt``, recorded to ``rec`` (CSV)."""
    with open_bus(url, cfg) as bus:
        recorder = open_recorder(rec, cfg, rate_hz=cfg.bus.rate_hz)
        Controller(bus, gimbal, ControllerOptions(**opt), recorder).run(Sine())


def run_file(url: str, cfg, path: Path, rec: Path, **opt) -> None:
    """``gimbalctl play path`` on ``url`` through the API (the file is checked, as play checks it)."""
    with gimbalctl.connect(url, cfg, record=rec, **opt) as g:
        g.play(str(path))


def truth_T(bus) -> list[float]:
    """The simulator's lag T = (back-EMF + mechanical damping)/kp per joint, from its own parameters."""
    w = bus.world
    out = []
    for i, fw in enumerate(w.servos):
        kp = fw.stall_torque / PWM_MAX * fw.reg(POSITION_P_GAIN.name) / fw.physics["p_divisor"] \
            * TICKS_PER_REV / (2 * math.pi)
        mech = w.model.dof_damping[i] - (fw.back_emf_damping if fw.torque_enabled else 0.0)
        out.append((fw.back_emf_damping + mech) / kp)
    return out


def recorded_rms(path: Path) -> float:
    """RMS (deg) of the recording's err_deg over the trajectory's cycles (traj_t_s set)."""
    errs = []
    with open(path) as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        for r in rows:
            if r["traj_t_s"]:
                errs.append(float(r["err_deg"]))
    return math.sqrt(sum(e * e for e in errs) / len(errs))


def main() -> int:
    cfg, gimbal = load_gimbal(None)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores); "
          f"gimbalctl {gimbalctl.__version__}, MuJoCo {mujoco.__version__}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_tracking_"))
    lock = REPO / "trajectories" / "lock-pass.csv"
    trajs = {"sine 30°/1 Hz, 3 axes": lambda url, rec, **kw: run_sine(url, cfg, gimbal, rec, **kw),
             "lock-pass": lambda url, rec, **kw: run_file(url, cfg, lock, rec, **kw)}
    table: dict[str, dict[str, list[float]]] = {}
    print("\nidentify (per joint: chirp 0.3-6 Hz + slow triangle, 15 s of motion, sim time):")
    print(f"  {'variant':26s} {'T id/truth ms (yaw pitch roll)':40s} {'M ms²':>18s} {'c deg':>16s} {'fit %':>6s} "
          f"{'wall s':>6s}")
    for name, q in VARIANTS.items():
        url = "sim://?" + q
        with open_bus(url, cfg) as bus:
            truth = truth_T(bus)
            t0 = time.perf_counter()
            model, _ = identify(Controller(bus, gimbal, ControllerOptions(lead="off", settle_s=0)), [0, 1, 2],
                                Excitation())
            wall = time.perf_counter() - t0
        ts = " ".join(f"{j.time_constant * 1e3:.1f}/{t * 1e3:.1f}" for j, t in zip(model.joints, truth))
        dev = max(abs(j.time_constant / t - 1) for j, t in zip(model.joints, truth))
        print(f"  {name:26s} {ts + f' ({100 * dev:.1f} %)':40s} "
              f"{' '.join(f'{j.inertia * 1e6:.0f}' for j in model.joints):>18s} "
              f"{' '.join(f'{math.degrees(j.friction):.2f}' for j in model.joints):>16s} "
              f"{min(100 * (j.fit or 0) for j in model.joints):6.1f} {wall:6.2f}")
        for tname, run in trajs.items():
            row = []
            for method in METHODS:
                rec = tmp / "rec.csv"
                kw = dict(lead="off") if method == "naive" else {}
                if method.startswith("identified"):
                    kw.update(servo_model=model, correction=method.endswith("corr"))
                run(url, rec, **kw)
                row.append(recorded_rms(rec))
            table.setdefault(tname, {})[name] = row
    for tname, rows in table.items():
        print(f"\n{tname}: RMS orientation error (recording's err_deg over the trajectory), deg")
        print(f"  {'variant':26s} " + " ".join(f"{m:>16s}" for m in METHODS))
        for name, row in rows.items():
            print(f"  {name:26s} " + " ".join(f"{x:16.2f}" for x in row))
    worst_mis = max(max(rows[n][2], rows[n][3]) for rows in table.values() for n in VARIANTS if n != "nominal")
    worst_mis_corr = max(rows[n][3] for rows in table.values() for n in VARIANTS if n != "nominal")
    nominal_best = max(min(rows["nominal"][2:]) for rows in table.values())
    print(f"\ngoals: mismatched after identify ≤ 0.8°: identified {'met' if worst_mis <= 0.8 else 'NOT met'} "
          f"(worst of identified / +corr {worst_mis:.2f}°), with correction "
          f"{'met' if worst_mis_corr <= 0.8 else 'NOT met'} ({worst_mis_corr:.2f}°); "
          f"nominal ≤ 0.6°: {'met' if nominal_best <= 0.6 else 'NOT met'} ({nominal_best:.2f}°)")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

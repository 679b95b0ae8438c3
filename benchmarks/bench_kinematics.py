"""Kinematics benchmarks: gimbalctl beside scipy's ``as_euler`` in the same run.

1. ``solve_path`` throughput on a 60 s path sampled at 1 kHz (target ≥ 5 M samples/s);
2. single-step latency of ``solve_quat`` / ``solve`` (target ≤ 3 µs);
3. joint step / orientation step on paths exactly through gimbal lock, all 24 sequences
   (ours must stay ≤ 1 + 1e-9; scipy's as_euler jumps);
4. retiming of a 60°/s path passing δ = 5°, 1°, 0.1° from the lock (300°/s joints).

Medians of repeated runs (the machine is shared and noisy). Run:
``.venv/bin/python benchmarks/bench_kinematics.py [--quick]``.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from gimbalctl import so3  # noqa: E402
from gimbalctl.kinematics import Gimbal, check_path, retime  # noqa: E402

D = math.pi / 180
CONFIG = Path(__file__).resolve().parent.parent / "configs" / "yaw-pitch-roll.toml"


def median_time(f, repeat: int, number: int = 1) -> float:
    return interleaved({"f": (f, number)}, repeat)["f"]


def interleaved(funcs: dict, repeat: int) -> dict:
    """Median seconds per call of each ``name: (f, number)``, timed round-robin so that every
    function sees the same machine load."""
    ts: dict = {k: [] for k in funcs}
    for _ in range(repeat):
        for k, (f, number) in funcs.items():
            t0 = time.perf_counter()
            for _ in range(number):
                f()
            ts[k].append((time.perf_counter() - t0) / number)
    return {k: statistics.median(v) for k, v in ts.items()}


def survey_path(n: int) -> np.ndarray:
    """60 s of a survey camera: yaw sweeping ±200°, pitch nodding through nadir, roll small."""
    t = np.linspace(0.0, 60.0, n)
    yaw = 200 * D * np.sin(2 * math.pi * t / 40)
    pitch = 60 * D + 45 * D * np.sin(2 * math.pi * t / 13)
    roll = 10 * D * np.sin(2 * math.pi * t / 7)
    return np.stack([yaw, pitch, roll], axis=1)


def bench_throughput(repeat: int) -> None:
    g = Gimbal.from_config(CONFIG)
    n = 60 * 1000 + 1
    ang = survey_path(n)
    R = so3.euler_to_matrix(ang, "ZYX")
    Q = so3.euler_to_quat(ang, "ZYX")
    rot = Rotation.from_matrix(R)
    J = g.solve_path(R)
    err = float(so3.geodesic_distance(g.fk(J), R).max())
    near = int((g.singularity_distance(J) < 2e-3).sum())
    m = interleaved({
        "ours": (lambda: g.solve_path(R), 1),
        "ours_nv": (lambda: g.solve_path(R, validate=False), 1),
        "quat": (lambda: g.solve_path_quat(Q), 1),
        "sc": (lambda: Rotation.from_matrix(R).as_euler("ZYX"), 1),
        "sc_obj": (lambda: rot.as_euler("ZYX"), 1),
    }, repeat)
    t_ours, t_ours_nv, t_quat, t_sc, t_sc_obj = (m[k] for k in ("ours", "ours_nv", "quat", "sc", "sc_obj"))
    print(f"== solve_path: 60 s at 1 kHz ({n} samples, {near} within 2e-3 rad of lock), "
          f"median of {repeat}, timed round-robin")
    print(f"  gimbalctl solve_path (matrices, validated)  {t_ours * 1e3:7.2f} ms  {n / t_ours / 1e6:6.2f} M/s")
    print(f"  gimbalctl solve_path (validate=False)       {t_ours_nv * 1e3:7.2f} ms  {n / t_ours_nv / 1e6:6.2f} M/s")
    print(f"  gimbalctl solve_path_quat                   {t_quat * 1e3:7.2f} ms  {n / t_quat / 1e6:6.2f} M/s")
    print(f"  scipy from_matrix(R).as_euler               {t_sc * 1e3:7.2f} ms  {n / t_sc / 1e6:6.2f} M/s")
    print(f"  scipy rot.as_euler (existing object)        {t_sc_obj * 1e3:7.2f} ms  {n / t_sc_obj / 1e6:6.2f} M/s")
    print(f"  ratio scipy from_matrix / gimbalctl solve_path: {t_sc / t_ours:.2f}; "
          f"scipy as_euler / solve_path_quat: {t_sc_obj / t_quat:.2f}  (target ≥ 5 M/s)")
    print(f"  max |fk(solve(R)) − R| = {err:.2e} rad")


def bench_latency(repeat: int) -> None:
    g = Gimbal.from_config(CONFIG)
    ang = [0.3, 0.4, 0.1]
    q = tuple(so3.euler_to_quat(ang, "ZYX").tolist())
    Rm = so3.euler_to_matrix(ang, "ZYX")
    prev = (0.29, 0.41, 0.1)
    rot = Rotation.from_quat(q, scalar_first=True)
    qn = tuple(so3.euler_to_quat([0.3, math.pi / 2 - 1e-4, 0.1], "ZYX").tolist())
    num = 20000
    rows = [
        ("gimbalctl solve_quat(q, previous)", lambda: g.solve_quat(q, prev), num),
        ("gimbalctl solve_quat near lock (δ = 1e-4)", lambda: g.solve_quat(qn, prev), num),
        ("gimbalctl solve(R, previous) (validated)", lambda: g.solve(Rm, prev), num // 4),
        ("gimbalctl solve(R, previous, validate=False)", lambda: g.solve(Rm, prev, validate=False), num // 4),
        ("gimbalctl so3.scalar.quat_to_euler (stateless)", lambda: so3.scalar.quat_to_euler(q, "ZYX"), num),
        ("scipy rot.as_euler (existing object)", lambda: rot.as_euler("ZYX"), num // 4),
        ("scipy from_quat(q).as_euler", lambda: Rotation.from_quat(q, scalar_first=True).as_euler("ZYX"),
         num // 4),
    ]
    print(f"== single step, median of {repeat} rounds × n calls, timed round-robin")
    res = interleaved({name: (f, n) for name, f, n in rows}, repeat)
    for name, _, _ in rows:
        print(f"  {name:<48} {res[name] * 1e6:6.2f} µs")
    ours = res["gimbalctl solve_quat(q, previous)"]
    print(f"  ratio scipy from_quat(q).as_euler / solve_quat: "
          f"{res['scipy from_quat(q).as_euler'] / ours:.2f}; scipy as_euler (object) / solve_quat: "
          f"{res['scipy rot.as_euler (existing object)'] / ours:.2f}  (target ≤ 3 µs)")


def bench_crossing() -> None:
    print("== joint step / orientation step on paths exactly through gimbal lock")
    print("   (outer angles at random headings, middle angle sweeping through the lock with a sample "
          "on it; scipy's output unwrapped)")
    rng = np.random.default_rng(7)
    worst_ours, sc_all = 0.0, []
    lines = []
    for seq in so3.SEQUENCES:
        s = seq.upper()
        locks = (0.0, math.pi) if s[0] == s[2] else (math.pi / 2, -math.pi / 2)
        ours_seq, sc_seq = 0.0, []
        for lock in locks:
            for step_deg in (1.0, 0.1, 0.01):
                step = step_deg * D
                k = np.arange(-40, 41)
                a, c = rng.uniform(-math.pi, math.pi, 2)
                ang = np.stack([np.full(k.size, a), lock + step * k, np.full(k.size, c)], 1)
                R = so3.euler_to_matrix(ang, seq)
                g = Gimbal.from_sequence(seq)
                J = g.solve_path(R)
                ostep = so3.geodesic_distance(R[1:], R[:-1])
                ours_seq = max(ours_seq, float((np.abs(np.diff(J, axis=0)).max(axis=1) / ostep).max()))
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    e = Rotation.from_matrix(R).as_euler(seq)
                sc = np.abs(np.diff(np.unwrap(e, axis=0), axis=0)).max(axis=1) / ostep
                sc_seq.append(float(sc.max()))
        worst_ours = max(worst_ours, ours_seq)
        sc_all += sc_seq
        lines.append(f"  {seq}: gimbalctl {ours_seq:.12f}   scipy {min(sc_seq):8.0f} .. {max(sc_seq):8.0f}")
    print("\n".join(lines))
    print(f"  all 24 sequences: gimbalctl worst ratio {worst_ours:.12f} (bound 1 + 1e-9); "
          f"scipy {min(sc_all):.0f} .. {max(sc_all):.0f}")


def bench_retime() -> None:
    print("== retiming a 60°/s path passing δ from the lock (ZYX, joints 300°/s; roll ±270°)")
    for amax in (math.inf, 3000.0):
        g = Gimbal.from_sequence("ZYX", limits_deg=[(-540, 540), (-45, 135), (-270, 270)],
                                 max_velocity_deg_s=[300] * 3,
                                 max_acceleration_deg_s2=None if math.isinf(amax) else [amax] * 3)
        for delta_deg in (5.0, 1.0, 0.1):
            d = delta_deg * D
            span, speed = 60 * D, 60 * D
            T = span / speed

            def orient(tau, d=d):
                ang = span * (np.asarray(tau, float) / T - 0.5)
                return so3.matrix_to_quat(so3.axis_rotation(0, d) @ so3.axis_rotation(1, math.pi / 2 + ang))

            rate = 1000.0
            t = np.arange(int(T * rate) + 1) / rate
            rep = check_path(g, t, g.solve_path_quat(orient(t)))
            t0 = time.perf_counter()
            r = retime(g, orient, T, rate)
            el = time.perf_counter() - t0
            k = rep.keyholes[0]
            acc = "no acceleration limit" if math.isinf(amax) else f"{amax:.0f}°/s²"
            print(f"  δ = {delta_deg:4.1f}° ({acc}): check_path δ {math.degrees(k.delta):.3f}°, needs "
                  f"{math.degrees(k.predicted_speed):6.0f}°/s (60/sin δ = {60 / math.sin(d):6.0f}), "
                  f"sampled {math.degrees(k.peak_speed):6.0f}°/s; retimed {T:.3f} s → {r.duration:.3f} s, "
                  f"+{100 * r.time_added / T:5.1f} %, feasible at {rate:.0f} Hz: {r.report.ok}  "
                  f"({el * 1e3:.0f} ms)")
    print("  (reference, time-optimal with velocity limits only: +14 %, +38 %, +53 %)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    repeat = 5 if args.quick else 15
    bench_throughput(repeat)
    bench_latency(repeat)
    bench_crossing()
    bench_retime()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Spline evaluation speed of gimbalctl.interpolate beside scipy's Slerp and RotationSpline.

Everything is timed in the same run on the same keyframes and sample times; medians of
several repeats (the machine is shared and noisy), then ratios. Targets (issue 3):
throughput >= 2x RotationSpline, <= 5 us per single sample. Also: construction time, and
the 179-degree-step case where scipy's RotationSpline stops iterating unconverged.

    .venv/bin/python benchmarks/bench_interpolate.py [--samples 1000000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import numpy as np
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from gimbalctl import so3
from gimbalctl.interpolate import Spline


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def chain(steps: np.ndarray, g: np.random.Generator) -> np.ndarray:
    q = [np.array([1.0, 0, 0, 0])]
    ax = g.normal(size=(len(steps), 3))
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    for a, v in zip(steps, ax):
        q.append(so3.quat_multiply(q[-1], so3.rotvec_to_quat(v * a)))
    return np.array(q)


def knot_jump(fn, tk: np.ndarray) -> float:
    left = fn(np.nextafter(tk, -np.inf))
    at = fn(tk)
    return float((np.linalg.norm(left - at, axis=1) / np.linalg.norm(at, axis=1)).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keyframes", type=int, default=101)
    args = ap.parse_args()
    g = np.random.default_rng(3)
    K = args.keyframes
    times = np.arange(K) * 0.1
    q = chain(np.radians(g.uniform(5, 90, K - 1)), g)
    rot = Rotation.from_quat(q, scalar_first=True)

    ours = Spline(times, q)
    slerp = Slerp(times, rot)
    rspline = RotationSpline(times, rot)
    t = np.sort(g.uniform(times[0], times[-1], args.samples))

    print(f"# {K} keyframes, {args.samples} samples, median of {args.repeats} repeats")
    print("## throughput (orientation at all samples)")
    r_ours = median_time(lambda: ours.orientation(t), args.repeats)
    r_slerp = median_time(lambda: slerp(t).as_quat(), args.repeats)
    r_rs = median_time(lambda: rspline(t).as_quat(), args.repeats)
    for name, s in (("gimbalctl Spline.orientation", r_ours), ("scipy Slerp", r_slerp),
                    ("scipy RotationSpline", r_rs)):
        print(f"{name:34s} {s * 1e3:8.1f} ms  {args.samples / s / 1e6:6.2f} M samples/s")
    print(f"ratio vs RotationSpline: {r_rs / r_ours:5.2f}x   vs Slerp: {r_slerp / r_ours:5.2f}x  (target >= 2x)")

    print("## throughput (angular velocity)")
    w_ours = median_time(lambda: ours.angular_velocity(t), args.repeats)
    w_rs = median_time(lambda: rspline(t, 1), args.repeats)
    a_ours = median_time(lambda: ours.angular_acceleration(t), args.repeats)
    a_rs = median_time(lambda: rspline(t, 2), args.repeats)
    print(f"{'gimbalctl angular_velocity':34s} {w_ours * 1e3:8.1f} ms   scipy order=1 {w_rs * 1e3:8.1f} ms"
          f"   ratio {w_rs / w_ours:5.2f}x")
    print(f"{'gimbalctl angular_acceleration':34s} {a_ours * 1e3:8.1f} ms   scipy order=2 {a_rs * 1e3:8.1f} ms"
          f"   ratio {a_rs / a_ours:5.2f}x")

    print("## single-sample latency (one time per call)")
    ts_list = [float(x) for x in g.uniform(times[0], times[-1], 20000)]

    def per_call(fn, xs, repeats=args.repeats) -> float:
        return median_time(lambda: [fn(x) for x in xs], repeats) / len(xs)

    l_scalar = per_call(ours.orientation_scalar, ts_list)
    l_vec = per_call(lambda x: ours.orientation(x), ts_list[:2000])
    l_slerp = per_call(lambda x: slerp(x).as_quat(), ts_list[:2000])
    l_rs = per_call(lambda x: rspline(x).as_quat(), ts_list[:2000])
    print(f"{'gimbalctl orientation_scalar':34s} {l_scalar * 1e6:8.2f} us  (target <= 5 us)")
    print(f"{'gimbalctl orientation (numpy)':34s} {l_vec * 1e6:8.2f} us")
    print(f"{'scipy Slerp':34s} {l_slerp * 1e6:8.2f} us")
    print(f"{'scipy RotationSpline':34s} {l_rs * 1e6:8.2f} us")
    print(f"ratio RotationSpline / orientation_scalar: {l_rs / l_scalar:5.1f}x   "
          f"Slerp / orientation_scalar: {l_slerp / l_scalar:5.1f}x")

    print("## construction")
    c_ours = median_time(lambda: Spline(times, q), args.repeats)
    c_rs = median_time(lambda: RotationSpline(times, rot), args.repeats)
    inc = Spline(times[:2], q[:2])

    def build_incrementally() -> None:
        s = Spline(times[:2], q[:2])
        for k in range(2, K):
            s.append(times[k], q[k])

    c_app = median_time(build_incrementally, args.repeats) / (K - 2)
    del inc
    print(f"gimbalctl Spline {c_ours * 1e3:7.2f} ms   scipy RotationSpline {c_rs * 1e3:7.2f} ms   "
          f"ratio {c_rs / c_ours:5.1f}x   gimbalctl append {c_app * 1e6:6.1f} us/keyframe")

    print("## 179-degree steps between keyframes")
    q179 = chain(np.full(12, math.radians(179)), g)
    t179 = np.arange(13) * 1.0
    ours179 = Spline(t179, q179)
    rot179 = Rotation.from_quat(q179, scalar_first=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rs179 = RotationSpline(t179, rot179)
    tk = t179[1:-1]
    key_ours = float(so3.quat_distance(ours179.orientation(t179), q179).max())
    key_rs = float(so3.quat_distance(rs179(t179).as_quat(scalar_first=True), q179).max())
    print(f"scipy RotationSpline warnings: {len(caught)} (it stops iterating silently)")
    print(f"keyframe error (rad):   gimbalctl {key_ours:.1e}   scipy RotationSpline {key_rs:.1e}")
    jw_o, ja_o = knot_jump(ours179.angular_velocity, tk), knot_jump(ours179.angular_acceleration, tk)
    jw_s = knot_jump(lambda x: rs179(x, 1), tk)
    ja_s = knot_jump(lambda x: rs179(x, 2), tk)
    print(f"relative jump at knots, angular velocity:     gimbalctl {jw_o:.1e}   RotationSpline {jw_s:.1e}")
    print(f"relative jump at knots, angular acceleration: gimbalctl {ja_o:.1e}   RotationSpline {ja_s:.1e}")
    print(f"start at rest? |omega(t0)|: gimbalctl {np.linalg.norm(ours179.angular_velocity(t179[0])):.1e} rad/s"
          f"   RotationSpline {np.linalg.norm(rs179(t179[0], 1)):.2f} rad/s")
    for deg in (60, 100, 120, 150, 170):
        qd = chain(np.full(12, math.radians(deg)), np.random.default_rng(deg))
        rs = RotationSpline(t179, Rotation.from_quat(qd, scalar_first=True))
        o = Spline(t179, qd)
        print(f"  {deg:3d} deg steps: alpha knot jump gimbalctl {knot_jump(o.angular_acceleration, tk):.1e}"
              f"   RotationSpline {knot_jump(lambda x: rs(x, 2), tk):.1e}")


if __name__ == "__main__":
    main()

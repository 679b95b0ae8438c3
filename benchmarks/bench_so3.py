"""gimbalctl.so3 against scipy.spatial.transform.Rotation, in one run.

    .venv/bin/python benchmarks/bench_so3.py [--n 1000000] [--repeats 5]

For every function: throughput on N rotations (M rotations/s) and the latency
of one call on one rotation (µs), beside scipy's equivalent doing the same
job, with the ratio (> 1 means gimbalctl is faster). Each figure is the
median of several repeats, ours and scipy's interleaved so that machine noise
hits both. What each scipy side does is written next to it:

* "obj"    — a method on an existing ``Rotation`` built beforehand from the same
             data (scipy's internal state is a unit quaternion, so e.g.
             ``r.as_euler`` starts from what ``quat_to_euler`` gets).
* "arrays" — from plain arrays to plain arrays, construction included
             (e.g. ``Rotation.from_matrix(R).as_euler(seq)``, which validates R
             like ``matrix_to_euler`` does).

Targets of issue 2 checked at the end:
* vectorized Euler decomposition ≥ 1.0× scipy ``as_euler`` throughput;
* ``scalar.quat_to_euler`` ≤ 1/3 of the time of ``Rotation.from_quat(q).as_euler(seq)``.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import timeit
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import scipy
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from gimbalctl import so3  # noqa: E402

Fn = Callable[[], object]


def median_time(f: Fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def paired_bulk(ours: Fn, peer: Fn, repeats: int) -> tuple[float, float]:
    """Median seconds of one bulk call each, runs interleaved (no separate warm-up:
    the median drops a slow first run)."""
    to, tp = [], []
    for _ in range(repeats):
        to.append(median_time(ours, 1))
        tp.append(median_time(peer, 1))
    return statistics.median(to), statistics.median(tp)


def loop_size(f: Fn, budget: float = 0.005) -> int:
    """Calls per timing loop so that one loop takes about ``budget`` seconds."""
    t1 = timeit.timeit(f, number=20) / 20
    return max(1, int(budget / max(t1, 1e-9)))


def paired_latency(ours: Fn, peer: Fn, repeats: int) -> tuple[float, float]:
    """Median seconds per call, loops of ours and scipy's interleaved."""
    no, np_ = loop_size(ours), loop_size(peer)
    to, tp = [], []
    for _ in range(2 * repeats + 1):
        to.append(timeit.timeit(ours, number=no) / no)
        tp.append(timeit.timeit(peer, number=np_) / np_)
    return statistics.median(to), statistics.median(tp)


class Table:
    def __init__(self) -> None:
        self.rows: dict[str, tuple[float, float]] = {}
        print(f"{'function':42s} {'scipy equivalent':52s} {'ours':>10s} {'scipy':>10s} {'ratio':>7s}")

    def bulk(self, name: str, peer_desc: str, n: int, ours: Fn, peer: Fn, repeats: int) -> float:
        to, tp = paired_bulk(ours, peer, repeats)
        ratio = tp / to
        self.rows[name] = (to, tp)
        print(f"{name:42s} {peer_desc:52s} {n / to / 1e6:7.2f}M/s {n / tp / 1e6:7.2f}M/s {ratio:6.2f}×",
              flush=True)
        return ratio

    def latency(self, name: str, peer_desc: str, ours: Fn, peer: Fn, repeats: int) -> float:
        to, tp = paired_latency(ours, peer, repeats)
        ratio = tp / to
        self.rows[name] = (to, tp)
        print(f"{name:42s} {peer_desc:52s} {to * 1e6:8.2f}µs {tp * 1e6:8.2f}µs {ratio:6.2f}×", flush=True)
        return ratio


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000, help="rotations per bulk call (default 10⁶)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="repeats per bulk figure, 5 for the target rows; medians (default 3)")
    args = ap.parse_args(argv)
    n, rep = args.n, args.repeats
    rep_t = max(rep, 5)
    warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
    t_start = time.perf_counter()

    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q2 = rng.normal(size=(n, 4))
    q2 /= np.linalg.norm(q2, axis=-1, keepdims=True)
    qs = q * rng.uniform(0.5, 2.0, size=(n, 1))       # not normalised
    r, r2 = Rotation.from_quat(q, scalar_first=True), Rotation.from_quat(q2, scalar_first=True)
    R, R2 = r.as_matrix(), r2.as_matrix()
    rv = r.as_rotvec()
    v = rng.normal(size=(n, 3))
    seqs = ("ZYX", "ZYZ")
    ang = {s: r.as_euler(s) for s in seqs}
    sf = dict(scalar_first=True)

    print(f"gimbalctl.so3 vs scipy {scipy.__version__} (numpy {np.__version__}), "
          f"N = {n:,} rotations, median of {rep}; ratio = scipy time / our time (> 1: we are faster)\n")
    print(f"Throughput, N = {n:,}")
    t = Table()
    res: dict[str, float] = {}
    for s in seqs:
        res[f"q2e_obj_{s}"] = t.bulk(f"quat_to_euler(q, {s!r})", f"obj: r.as_euler({s!r})", n,
                                     lambda s=s: so3.quat_to_euler(q, s), lambda s=s: r.as_euler(s), rep_t)
        res[f"q2e_arr_{s}"] = t.bulk(f"quat_to_euler(q, {s!r})", f"arrays: from_quat(q).as_euler({s!r})", n,
                                     lambda s=s: so3.quat_to_euler(q, s),
                                     lambda s=s: Rotation.from_quat(q, **sf).as_euler(s), rep)
        res[f"m2e_{s}"] = t.bulk(f"matrix_to_euler(R, {s!r})", f"arrays: from_matrix(R).as_euler({s!r})", n,
                                 lambda s=s: so3.matrix_to_euler(R, s),
                                 lambda s=s: Rotation.from_matrix(R).as_euler(s), rep_t)
    s = "ZYX"
    t.bulk(f"euler_to_matrix(a, {s!r})", f"arrays: from_euler({s!r}, a).as_matrix()", n,
           lambda: so3.euler_to_matrix(ang[s], s), lambda: Rotation.from_euler(s, ang[s]).as_matrix(), rep)
    t.bulk(f"euler_to_quat(a, {s!r})", f"arrays: from_euler({s!r}, a).as_quat()", n,
           lambda: so3.euler_to_quat(ang[s], s), lambda: Rotation.from_euler(s, ang[s]).as_quat(**sf), rep)
    t.bulk("matrix_to_euler(R, 'ZYX', validate=False)", "arrays: from_matrix(R, assume_valid=True).as_euler", n,
           lambda: so3.matrix_to_euler(R, "ZYX", validate=False),
           lambda: Rotation.from_matrix(R, assume_valid=True).as_euler("ZYX"), rep)
    t.bulk("quat_to_matrix(q)", "obj: r.as_matrix()", n, lambda: so3.quat_to_matrix(q), r.as_matrix, rep)
    t.bulk("quat_to_matrix(q)", "arrays: from_quat(q).as_matrix()", n,
           lambda: so3.quat_to_matrix(q), lambda: Rotation.from_quat(q, **sf).as_matrix(), rep)
    t.bulk("matrix_to_quat(R)", "arrays: from_matrix(R).as_quat()", n,
           lambda: so3.matrix_to_quat(R), lambda: Rotation.from_matrix(R).as_quat(**sf), rep)
    t.bulk("matrix_to_quat(R, validate=False)", "arrays: from_matrix(R, assume_valid=True).as_quat", n,
           lambda: so3.matrix_to_quat(R, validate=False),
           lambda: Rotation.from_matrix(R, assume_valid=True).as_quat(**sf), rep)
    t.bulk("quat_multiply(a, b)", "obj: ra * rb", n, lambda: so3.quat_multiply(q, q2), lambda: r * r2, rep)
    t.bulk("quat_conjugate(q)", "obj: r.inv()", n, lambda: so3.quat_conjugate(q), r.inv, rep)
    t.bulk("quat_normalize(q)", "arrays: from_quat(q).as_quat()", n,
           lambda: so3.quat_normalize(qs), lambda: Rotation.from_quat(qs, **sf).as_quat(**sf), rep)
    t.bulk("rotvec_to_matrix(r)", "arrays: from_rotvec(r).as_matrix()", n,
           lambda: so3.rotvec_to_matrix(rv), lambda: Rotation.from_rotvec(rv).as_matrix(), rep)
    t.bulk("rotvec_to_quat(r)", "arrays: from_rotvec(r).as_quat()", n,
           lambda: so3.rotvec_to_quat(rv), lambda: Rotation.from_rotvec(rv).as_quat(**sf), rep)
    t.bulk("matrix_to_rotvec(R)", "arrays: from_matrix(R).as_rotvec()", n,
           lambda: so3.matrix_to_rotvec(R), lambda: Rotation.from_matrix(R).as_rotvec(), rep)
    t.bulk("quat_to_rotvec(q)", "obj: r.as_rotvec()", n, lambda: so3.quat_to_rotvec(q), r.as_rotvec, rep)
    t.bulk("geodesic_distance(Ra, Rb)", "obj: (ra.inv() * rb).magnitude()", n,
           lambda: so3.geodesic_distance(R, R2), lambda: (r.inv() * r2).magnitude(), rep)
    t.bulk("compose(Ra, Rb)", "obj: (ra * rb).as_matrix()", n,
           lambda: so3.compose(R, R2), lambda: (r * r2).as_matrix(), rep)
    t.bulk("inverse(R)", "obj: r.inv().as_matrix()", n, lambda: so3.inverse(R), lambda: r.inv().as_matrix(), rep)
    t.bulk("apply(R, v)", "obj: r.apply(v)", n, lambda: so3.apply(R, v), lambda: r.apply(v), rep)
    # scipy's object was validated when it was built; these skip our check too
    t.bulk("inverse(R, validate=False)", "obj: r.inv().as_matrix()", n,
           lambda: so3.inverse(R, validate=False), lambda: r.inv().as_matrix(), rep)
    t.bulk("apply(R, v, validate=False)", "obj: r.apply(v)", n,
           lambda: so3.apply(R, v, validate=False), lambda: r.apply(v), rep)

    print("\nSingle-call latency, one rotation")
    q1, q21 = q[0].copy(), q2[0].copy()
    R1, R21, a1, rv1, v1 = R[0].copy(), R2[0].copy(), ang["ZYX"][0].copy(), rv[0].copy(), v[0].copy()
    r1, r21 = Rotation.from_quat(q1, **sf), Rotation.from_quat(q21, **sf)
    tq, tR, ta = tuple(q1.tolist()), tuple(map(tuple, R1.tolist())), tuple(a1.tolist())
    tq2 = tuple(q21.tolist())
    L = Table()
    for s in seqs:
        res[f"sc_{s}"] = L.latency(f"scalar.quat_to_euler(q, {s!r})", f"arrays: from_quat(q).as_euler({s!r})",
                                   lambda s=s: so3.scalar.quat_to_euler(tq, s),
                                   lambda s=s: Rotation.from_quat(q1, **sf).as_euler(s), rep)
    L.latency("scalar.quat_to_euler(q, 'ZYX')", "obj: r.as_euler('ZYX')",
              lambda: so3.scalar.quat_to_euler(tq, "ZYX"), lambda: r1.as_euler("ZYX"), rep)
    L.latency("scalar.matrix_to_euler(R, 'ZYX')", "arrays: from_matrix(R).as_euler('ZYX')",
              lambda: so3.scalar.matrix_to_euler(tR, "ZYX"), lambda: Rotation.from_matrix(R1).as_euler("ZYX"), rep)
    L.latency("scalar.quat_to_matrix(q)", "arrays: from_quat(q).as_matrix()",
              lambda: so3.scalar.quat_to_matrix(tq), lambda: Rotation.from_quat(q1, **sf).as_matrix(), rep)
    L.latency("scalar.matrix_to_quat(R)", "arrays: from_matrix(R).as_quat()",
              lambda: so3.scalar.matrix_to_quat(tR), lambda: Rotation.from_matrix(R1).as_quat(**sf), rep)
    L.latency("scalar.euler_to_quat(a, 'ZYX')", "arrays: from_euler('ZYX', a).as_quat()",
              lambda: so3.scalar.euler_to_quat(ta, "ZYX"), lambda: Rotation.from_euler("ZYX", a1).as_quat(**sf), rep)
    L.latency("scalar.quat_multiply(a, b)", "obj: ra * rb",
              lambda: so3.scalar.quat_multiply(tq, tq2), lambda: r1 * r21, rep)
    L.latency("quat_to_euler(q, 'ZYX')  [array fn]", "obj: r.as_euler('ZYX')",
              lambda: so3.quat_to_euler(q1, "ZYX"), lambda: r1.as_euler("ZYX"), rep)
    L.latency("matrix_to_euler(R, 'ZYX')  [array fn]", "arrays: from_matrix(R).as_euler('ZYX')",
              lambda: so3.matrix_to_euler(R1, "ZYX"), lambda: Rotation.from_matrix(R1).as_euler("ZYX"), rep)
    L.latency("euler_to_matrix(a, 'ZYX')", "arrays: from_euler('ZYX', a).as_matrix()",
              lambda: so3.euler_to_matrix(a1, "ZYX"), lambda: Rotation.from_euler("ZYX", a1).as_matrix(), rep)
    L.latency("quat_to_matrix(q)", "arrays: from_quat(q).as_matrix()",
              lambda: so3.quat_to_matrix(q1), lambda: Rotation.from_quat(q1, **sf).as_matrix(), rep)
    L.latency("matrix_to_quat(R)", "arrays: from_matrix(R).as_quat()",
              lambda: so3.matrix_to_quat(R1), lambda: Rotation.from_matrix(R1).as_quat(**sf), rep)
    L.latency("rotvec_to_matrix(r)", "arrays: from_rotvec(r).as_matrix()",
              lambda: so3.rotvec_to_matrix(rv1), lambda: Rotation.from_rotvec(rv1).as_matrix(), rep)
    L.latency("matrix_to_rotvec(R)", "arrays: from_matrix(R).as_rotvec()",
              lambda: so3.matrix_to_rotvec(R1), lambda: Rotation.from_matrix(R1).as_rotvec(), rep)
    L.latency("quat_multiply(a, b)", "obj: ra * rb", lambda: so3.quat_multiply(q1, q21), lambda: r1 * r21, rep)
    L.latency("geodesic_distance(Ra, Rb)", "obj: (ra.inv() * rb).magnitude()",
              lambda: so3.geodesic_distance(R1, R21), lambda: (r1.inv() * r21).magnitude(), rep)
    L.latency("apply(R, v)", "obj: r.apply(v)", lambda: so3.apply(R1, v1), lambda: r1.apply(v1), rep)

    ok = True
    print("\nTargets (issue 2)")
    for s in seqs:
        for key, what in ((f"q2e_obj_{s}", f"quat_to_euler vs r.as_euler({s!r})"),
                          (f"m2e_{s}", f"matrix_to_euler vs from_matrix(R).as_euler({s!r})")):
            good = res[key] >= 1.0
            ok &= good
            print(f"  vectorized {what:52s} {res[key]:5.2f}× (target ≥ 1.0×)  {'met' if good else 'MISSED'}")
        frac = 1.0 / res[f"sc_{s}"]
        good = frac <= 1 / 3
        ok &= good
        print(f"  scalar.quat_to_euler vs from_quat(q).as_euler({s!r}):   "
              f"{frac:5.3f} of scipy's time (target ≤ 0.333)  {'met' if good else 'MISSED'}")
    print(f"\ntotal benchmark time {time.perf_counter() - t_start:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

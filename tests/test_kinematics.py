"""Kinematics: forward kinematics, the nearest-solution decomposition, lock, limits, retiming.

scipy is a test-only oracle here (and the counter-example at gimbal lock).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gimbalctl import so3
from gimbalctl.config import load_config
from gimbalctl.errors import InfeasibleError, InputError, UnreachableError
from gimbalctl.kinematics import (FREE_TOL, NEAR_LOCK, Gimbal, check_path, find_jumps, retime)

from pathlib import Path

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

D = math.pi / 180.0
INTRINSIC = [s for s in so3.SEQUENCES if s.isupper()]
ALL_SEQ = list(so3.SEQUENCES)


def geo(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    return so3.geodesic_distance(Ra, Rb)


def lock_values(seq: str) -> tuple[float, float]:
    s = seq.upper()
    return (0.0, math.pi) if s[0] == s[2] else (math.pi / 2, -math.pi / 2)


def brute_force(g: Gimbal, R: np.ndarray, prev: np.ndarray, kmax: int = 4) -> tuple[float, np.ndarray | None]:
    """Nearest solution by enumeration: both branches × 2π repetitions, inside the limits."""
    e = so3.matrix_to_euler(R, g.sequence)
    mid_b = -e[1] if g.symmetric else math.pi - e[1]
    branches = [e, np.array([e[0] + math.pi, mid_b, e[2] + math.pi])]
    best, arg = math.inf, None
    ks = np.arange(-kmax, kmax + 1) * 2 * math.pi
    s = np.array(g.directions, dtype=float)
    z = np.array(g.zeros)
    for th in branches:
        cands = [z[n] + s[n] * (th[n] + ks) for n in range(3)]
        cands = [c[(c >= g.lower[n]) & (c <= g.upper[n])] for n, c in enumerate(cands)]
        if any(len(c) == 0 for c in cands):
            continue
        q = np.array([c[np.argmin(np.abs(c - prev[n]))] for n, c in enumerate(cands)])
        d = float(np.sum((q - prev) ** 2))
        if d < best:
            best, arg = d, q
    return best, arg


# --------------------------------------------------------------------------- forward kinematics

@pytest.mark.parametrize("seq", INTRINSIC)
def test_fk_is_the_intrinsic_euler_product_with_direction_and_zero(seq):
    rng = np.random.default_rng(1)
    dirs = tuple(int(x) for x in rng.choice([-1, 1], 3))
    offs = rng.uniform(-40, 40, 3)
    g = Gimbal.from_sequence(seq, directions=dirs, offsets_deg=offs)
    q = rng.uniform(-4, 4, (50, 3))
    theta = (q - offs * D) * np.array(dirs)
    R = g.fk(q)
    assert np.abs(R - so3.euler_to_matrix(theta, seq)).max() < 1e-14
    assert np.abs(R - Rotation.from_euler(seq, theta).as_matrix()).max() < 1e-14
    assert so3.quat_distance(g.fk_quat(q), so3.matrix_to_quat(R)).max() < 1e-14
    Qs = np.array([g.fk_quat_scalar(tuple(x)) for x in q])
    assert so3.quat_distance(Qs, so3.matrix_to_quat(R)).max() < 1e-14


def test_extrinsic_sequence_is_the_reversed_gimbal():
    g = Gimbal.from_sequence("xyz")
    assert g.sequence == "ZYX"
    rng = np.random.default_rng(2)
    a = rng.uniform([-3, -1.4, -3], [3, 1.4, 3], (20, 3))
    R = Rotation.from_euler("xyz", a).as_matrix()
    for Rm, ang in zip(R, a):   # extrinsic (a, b, c) are the joint angles (c, b, a)
        q = g.solve(Rm, ang[::-1] + 0.01)
        assert np.abs(q - ang[::-1]).max() < 1e-12


def test_jacobian_matches_finite_differences():
    g = Gimbal.from_sequence("ZYX", directions=(1, -1, 1), offsets_deg=(5, 10, -3))
    q = np.array([0.3, 0.7, -0.4])
    J = g.jacobian(q)
    h = 1e-6
    for n in range(3):
        dq = np.zeros(3)
        dq[n] = h
        w = so3.matrix_to_rotvec(g.fk(q + dq) @ g.fk(q - dq).T) / (2 * h)
        assert np.abs(w - J[:, n]).max() < 1e-8


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("seq", ALL_SEQ)
def test_round_trip_exact_everywhere(seq):
    rng = np.random.default_rng(3)
    g = Gimbal.from_sequence(seq, directions=(1, -1, -1), offsets_deg=(12, -7, 33))
    R = Rotation.random(300, random_state=4).as_matrix()
    # add exact and near-lock orientations
    lk = lock_values(seq)[0]
    eps = np.array([0.0, 1e-15, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3, 3e-3])
    ang = np.stack([rng.uniform(-3, 3, eps.size), lk + eps, rng.uniform(-3, 3, eps.size)], 1)
    R = np.concatenate([R, so3.euler_to_matrix(ang, g.sequence)])
    J = g.solve_path(R)
    assert geo(g.fk(J), R).max() <= 1e-12
    prev = g.rest
    for Rm, j in zip(R[::7], J[::7]):
        q = g.solve(Rm, prev)
        assert geo(g.fk(q), Rm) <= 1e-12
        qq = g.solve_quat(tuple(so3.matrix_to_quat(Rm)), prev)
        assert geo(g.fk(qq), Rm) <= 1e-12
        prev = q


# --------------------------------------------------------------------------- the acceptance: crossing lock

def _crossing_path(seq: str, rng: np.random.Generator, lock: float, n: int, step: float) -> np.ndarray:
    """Euler angles (n, 3) in ``seq``: outer angles fixed at random headings, the middle one
    sweeping through ``lock`` with a sample exactly on it."""
    k = np.arange(n) - rng.integers(n // 4, 3 * n // 4)
    mid = lock + step * k
    a, c = rng.uniform(-math.pi, math.pi, 2)
    return np.stack([np.full(n, a), mid, np.full(n, c)], axis=1)


@pytest.mark.parametrize("seq", ALL_SEQ)
def test_crossing_the_singularity_never_jumps(seq):
    """Largest joint step ≤ (1 + 1e-9) × orientation step + 1e-12 rad, on paths exactly through
    the lock, both locks, random headings, limits that allow passing; scipy jumps on them."""
    rng = np.random.default_rng(ALL_SEQ.index(seq))
    worst_scipy = math.inf
    for lock in lock_values(seq):
        for step in (1e-2, 1e-3, 1e-4):
            ang = _crossing_path(seq, rng, lock, 201, step)
            R = so3.euler_to_matrix(ang, seq)
            # joint limits: middle joint around the lock, outer multi-turn or unlimited
            dirs = tuple(int(x) for x in rng.choice([-1, 1], 3))
            offs = rng.uniform(-20, 20, 3)
            centre = offs[1] + dirs[1] * math.degrees(lock)   # servo angle of the lock
            g = Gimbal.from_sequence(seq, limits_deg=[(-540, 540), (centre - 100, centre + 100),
                                                      (-400, 400)], directions=dirs, offsets_deg=offs)
            J = g.solve_path(R)
            ostep = geo(R[1:], R[:-1])
            jstep = np.abs(np.diff(J, axis=0)).max(axis=1)
            assert np.all(jstep <= (1 + 1e-9) * ostep + 1e-12), (lock, step, (jstep / ostep).max())
            assert geo(g.fk(J), R).max() <= 1e-12
            assert np.all(J >= g.limits[0]) and np.all(J <= g.limits[1])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sc = Rotation.from_matrix(R).as_euler(seq)
            sc_step = np.abs(np.diff(np.unwrap(sc, axis=0), axis=0)).max(axis=1)
            worst_scipy = min(worst_scipy, float((sc_step / ostep).max()))
    assert worst_scipy > 100   # the peer's jump: the same paths are not trivial


def test_lock_keeps_the_free_combination():
    """At lock, a yaw of the camera about the lock axis moves yaw and roll half each (ZYX at
    pitch +90°: S = yaw − roll is determined, F = yaw + roll stays)."""
    g = Gimbal.from_sequence("ZYX")
    prev = np.array([0.3, math.pi / 2, -0.2])
    R = so3.axis_rotation(2, 0.1) @ g.fk(prev)
    q = g.solve(R, prev)
    assert np.allclose(q, [0.35, math.pi / 2, -0.25], atol=1e-12)
    assert q[0] + q[2] == pytest.approx(prev[0] + prev[2], abs=1e-14)
    # scipy zeroes the third angle instead
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert Rotation.from_matrix(R).as_euler("ZYX")[2] == 0.0


def test_near_lock_hold_stays_within_free_tolerance():
    g = Gimbal.from_sequence("ZYX")
    rng = np.random.default_rng(5)
    for d in (0.0, 1e-14, 1e-10, 1e-6, 1e-4, NEAR_LOCK / 2):
        prev = np.array([rng.uniform(-3, 3), math.pi / 2 - d, rng.uniform(-3, 3)])
        target = prev + np.array([0.0, 0.0, 0.0])
        q = g.solve(g.fk(target), prev + np.array([0.4, 0.0, 0.4]))  # F differs by 0.8 rad
        assert geo(g.fk(q), g.fk(target)) <= FREE_TOL * 2 + 1e-15
        if d < 1e-13:   # inside the window: F held at the previous value
            assert q[0] + q[2] == pytest.approx(prev[0] + prev[2] + 0.8, abs=1e-9)


# --------------------------------------------------------------------------- limits and unwrapping

def test_unwrap_short_way_unless_a_limit_blocks_it():
    g = Gimbal.from_sequence("ZYX", limits_deg=[(-170, 170), (-90, 90), (-90, 90)])
    R = so3.axis_rotation(2, -160 * D)
    q = g.solve(R, [160 * D, 0, 0])
    assert q[0] == pytest.approx(-160 * D, abs=1e-12)          # the long way: 200° is blocked
    g2 = Gimbal.from_sequence("ZYX", limits_deg=[(-540, 540), (-90, 90), (-90, 90)])
    assert g2.solve(R, [160 * D, 0, 0])[0] == pytest.approx(200 * D, abs=1e-12)   # short way
    assert g2.solve(R, [530 * D, 0, 0])[0] == pytest.approx(200 * D, abs=1e-12)   # 560° blocked
    assert g2.solve(R, [-530 * D, 0, 0])[0] == pytest.approx(-520 * D, abs=1e-12)


def test_other_branch_when_the_first_is_blocked():
    g = Gimbal.from_sequence("ZYX", limits_deg=[(-180, 180), (-45, 135), (-180, 180)])
    R = so3.euler_to_matrix([0.2, -60 * D, 0.3], "ZYX")   # pitch −60° is blocked, 240°… too
    with pytest.raises(UnreachableError) as ei:
        g.solve(R)
    assert ei.value.joint == "y1" and "y1" in str(ei.value)
    R = so3.euler_to_matrix([-0.2, 70 * D, -0.3], "ZYX")
    q = g.solve(R, [3.0, 110 * D, 3.0])                   # nearest is the other branch
    assert np.allclose(q, [math.pi - 0.2, 110 * D, math.pi - 0.3], atol=1e-12)
    q = g.solve(R, [0.0, 80 * D, 0.0])
    assert np.allclose(q, [-0.2, 70 * D, -0.3], atol=1e-12)


def test_unreachable_names_the_blocking_joint_never_clips():
    g = Gimbal.from_config(CONFIGS / "yaw-pitch-roll.toml")
    R = so3.euler_to_matrix([0.0, 0.0, 120 * D], "ZYX")     # roll 120° > 90°; other branch pitch 180°
    with pytest.raises(UnreachableError) as ei:
        g.solve(R)
    assert ei.value.joint == "roll"
    assert "roll" in str(ei.value) and "90.00°" in str(ei.value)
    path = so3.euler_to_matrix(np.stack([np.zeros(50), np.zeros(50), np.linspace(0, 120, 50) * D], 1), "ZYX")
    with pytest.raises(UnreachableError) as ei:
        g.solve_path(path)
    assert ei.value.joint == "roll" and ei.value.index == int(np.argmax(np.linspace(0, 120, 50) > 90))


def test_bad_input_is_refused_with_a_clear_message():
    g = Gimbal.from_sequence("ZYX")
    with pytest.raises(InputError, match="rotation"):
        g.solve(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="quaternion"):
        g.solve_quat((math.nan, 0, 0, 0))
    with pytest.raises(InputError, match="quaternion"):
        g.solve_quat((0.0, 0, 0, 0))
    with pytest.raises(InputError, match="sample 2"):
        g.solve_path_quat([[1, 0, 0, 0]] * 2 + [[0, 0, 0, 0]])
    with pytest.raises(InputError, match="sample 1"):
        g.solve_path(np.stack([np.eye(3), 2 * np.eye(3)]))
    with pytest.raises(InputError, match="previous"):
        g.solve(np.eye(3), [0.0, math.inf, 0.0])
    for bad in ((0.0, math.nan, 0.0), (math.inf, 0.0, 0.0), (1.0, 2.0)):
        with pytest.raises(InputError, match="previous"):
            g.solve_quat((1.0, 0.0, 0.0, 0.0), bad)
    with pytest.raises(InputError, match="seq"):
        Gimbal.from_sequence("ZZX")
    with pytest.raises(InputError, match="min"):
        Gimbal.from_sequence("ZYX", limits_deg=[(10, -10), (-90, 90), (-90, 90)])


# --------------------------------------------------------------------------- property tests

@st.composite
def gimbals(draw: st.DrawFn) -> Gimbal:
    seq = draw(st.sampled_from(INTRINSIC))
    dirs = tuple(draw(st.sampled_from([-1, 1])) for _ in range(3))
    offs = [draw(st.floats(-30, 30)) for _ in range(3)]
    kind = draw(st.sampled_from(["pm170", "multi", "narrow", "none"]))
    if kind == "none":
        lim = None
    else:
        lim = []
        for n in range(3):
            if kind == "pm170":
                lim.append((-170.0, 170.0))
            elif kind == "multi":
                w = draw(st.floats(200, 900))
                c = draw(st.floats(-100, 100))
                lim.append((c - w, c + w))
            else:
                lo = draw(st.floats(-179, 100))
                lim.append((lo, lo + draw(st.floats(60, 300))))
    return Gimbal.from_sequence(seq, limits_deg=lim, directions=dirs, offsets_deg=offs)


def _inside(g: Gimbal, q: np.ndarray) -> bool:
    return bool(np.all(q >= np.array(g.lower)) and np.all(q <= np.array(g.upper)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(g=gimbals(), seed=st.integers(0, 2**32 - 1))
def test_solve_is_the_nearest_solution_inside_the_limits(g, seed):
    rng = np.random.default_rng(seed)
    prev = np.array([rng.uniform(max(lo, -20), min(hi, 20)) for lo, hi in zip(g.lower, g.upper)])
    R = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
    e = so3.matrix_to_euler(R, g.sequence)
    delta = math.pi / 2 - abs(e[1]) if not g.symmetric else min(e[1], math.pi - e[1])
    best, arg = brute_force(g, R, prev)
    if arg is None:
        if delta > NEAR_LOCK:   # near the lock the outer joints may trade: a superset is reachable
            with pytest.raises(UnreachableError) as ei:
                g.solve(R, prev)
            assert ei.value.joint in g.names
        return
    q = g.solve(R, prev)
    assert _inside(g, q)
    assert geo(g.fk(q), R) <= 1e-12
    assert float(np.sum((q - prev) ** 2)) <= best + 1e-9


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(g=gimbals(), seed=st.integers(0, 2**32 - 1), step=st.sampled_from([0.02, 0.2, 1.0]))
def test_random_streams_stay_inside_and_path_equals_steps(g, seed, step):
    """Random walks on SO(3), incl. yaw wrapping past ±180° (a constant yaw drift) with ±170°
    limits: every output inside the limits, exact, equal to one-by-one solving."""
    rng = np.random.default_rng(seed)
    n = 150
    drift = so3.axis_rotation(g.axes[0], 0.05)
    R = [g.fk(np.array(g.rest))]
    for _ in range(n - 1):
        kick = so3.rotvec_to_matrix(rng.normal(0, step / math.sqrt(3), 3))
        R.append(drift @ R[-1] @ kick)
    R = np.array(R)
    seq_out, err = [], None
    prev = None
    try:
        for i, Rm in enumerate(R):
            prev = g.solve(Rm, prev)
            seq_out.append(prev)
    except UnreachableError as e:
        err = (i, e.joint)
    if err is None:
        J = g.solve_path(R)
        assert np.abs(J - np.array(seq_out)).max() <= 1e-9
        assert geo(g.fk(J), R).max() <= 1e-12
        assert _inside(g, J)
    else:
        with pytest.raises(UnreachableError) as ei:
            g.solve_path(R)
        assert (ei.value.index, ei.value.joint) == err
        if seq_out:
            assert _inside(g, np.array(seq_out))


def test_yaw_wrapping_past_180_with_170_limits():
    """A camera yawing round and round: with ±170° limits it goes the long way round (and the
    others compensate on the other branch) or is refused, never clipped or outside the limits."""
    g = Gimbal.from_sequence("ZYX", limits_deg=[(-170, 170), (-100, 100), (-100, 100)])
    yaw = np.linspace(0, 3 * math.pi, 400)
    R = so3.euler_to_matrix(np.stack([yaw, np.full_like(yaw, 0.3), np.full_like(yaw, 0.1)], 1), "ZYX")
    with pytest.raises(UnreachableError) as ei:
        g.solve_path(R)
    assert ei.value.joint in ("z0", "y1", "x2") and yaw[ei.value.index] > 170 * D
    # multi-turn yaw: follows continuously up to its limit
    g2 = Gimbal.from_sequence("ZYX", limits_deg=[(-540, 540), (-100, 100), (-100, 100)])
    J = g2.solve_path(R)
    assert np.abs(J[:, 0] - yaw).max() < 1e-12


# --------------------------------------------------------------------------- feasibility, retiming

def _passing(delta: float, speed: float = 60 * D, span: float = 60 * D):
    """A rest-to-rest pitch sweep through nadir (ZYX), tilted by delta about the base x axis."""
    T = span / speed * 1.875   # quintic: peak speed 1.875 × mean

    def orient(tau: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(tau, float) / T, 0, 1)
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
        R = so3.axis_rotation(0, delta) @ so3.axis_rotation(1, math.pi / 2 + span * (s - 0.5))
        return so3.matrix_to_quat(R)
    return orient, T


def _wide_roll_gimbal() -> Gimbal:
    return Gimbal.from_sequence("ZYX", limits_deg=[(-540, 540), (-45, 135), (-270, 270)],
                                names=("yaw", "pitch", "roll"), max_velocity_deg_s=[300] * 3,
                                max_acceleration_deg_s2=[3000] * 3)


def test_check_path_reports_keyhole_and_excess():
    g = _wide_roll_gimbal()
    orient, T = _passing(1 * D)
    t = np.arange(int(T * 200) + 1) / 200
    J = g.solve_path_quat(orient(t))
    rep = check_path(g, t, J)
    assert not rep.ok
    assert len(rep.keyholes) == 1
    k = rep.keyholes[0]
    assert abs(k.delta - 1 * D) < 0.2 * D and abs(k.time - T / 2) < 0.02
    assert not k.feasible and k.peak_speed > 300 * D
    kinds = {(v.joint, v.kind) for v in rep.violations}
    assert ("yaw", "velocity") in kinds and ("roll", "velocity") in kinds
    assert ("pitch", "velocity") not in kinds
    for v in rep.violations:
        assert T / 2 - 0.2 < v.time < T / 2 + 0.2 and v.ratio > 1
    # the same sweep straight through the lock is fine
    orient0, _ = _passing(0.0)
    J0 = g.solve_path_quat(orient0(t))
    rep0 = check_path(g, t, J0)
    assert rep0.ok and rep0.keyholes and rep0.keyholes[0].peak_speed < 1e-9
    d = rep.to_dict()
    assert d["verdict"] == "infeasible" and d["keyholes"][0]["delta_deg"] == pytest.approx(
        math.degrees(k.delta))


def test_retime_a_path_missing_the_singularity_by_one_degree():
    g = _wide_roll_gimbal()
    orient, T = _passing(1 * D)
    rate = 200.0
    r = retime(g, orient, T, rate)
    assert r.time_added > 0 and r.duration == pytest.approx(T + r.time_added)
    assert r.time_added == pytest.approx(r.times[-1] - T)
    # independent check at the sampled rate
    t, J = r.times, r.joints
    assert np.allclose(np.diff(t[:-1]), 1 / rate)
    v = np.diff(J, axis=0) / np.diff(t)[:, None]
    a = np.diff(v, axis=0) / np.diff(0.5 * (t[1:] + t[:-1]))[:, None]
    assert np.all(np.abs(v) <= g.max_velocity * (1 + 1e-9))
    assert np.all(np.abs(a) <= g.max_acceleration * (1 + 1e-9))
    # the path is the same, only slower: τ increases from 0 to T, orientations match
    assert np.all(np.diff(r.tau) > 0) and r.tau[0] == 0 and r.tau[-1] == T
    assert so3.quat_distance(g.fk_quat(J), orient(r.tau)).max() < 1e-12
    # the original playing speed is kept away from the keyhole (local slow-down)
    assert np.diff(r.tau)[:5].mean() * rate == pytest.approx(1.0, abs=1e-6)


def test_retime_refuses_a_jump_forced_by_limits():
    g = Gimbal.from_config(CONFIGS / "yaw-pitch-roll.toml")   # roll ±90°: cannot swing 180°
    orient, T = _passing(1 * D)
    with pytest.raises(InfeasibleError, match="jumps"):
        retime(g, orient, T, 200.0)


def test_from_config_matches_the_config():
    cfg = load_config(CONFIGS / "yaw-roll-pitch.toml")
    g = Gimbal.from_config(cfg)
    assert g.sequence == "ZXY" and g.names == ("yaw", "roll", "pitch")
    assert g.lower[0] == pytest.approx(-170 * D) and g.max_velocity[1] == pytest.approx(240 * D)
    assert Gimbal.from_config(CONFIGS / "yaw-roll-pitch.toml").sequence == "ZXY"
    for name in ("yaw-pitch-roll", "yaw-pitch-roll-xl430", "yaw-roll-pitch"):
        c = load_config(CONFIGS / f"{name}.toml")
        gg = Gimbal.from_config(c)
        for o in c.orientations.values():
            if o.quat is not None:   # every named orientation is reachable
                q = gg.solve_quat(o.quat)
                assert so3.quat_distance(gg.fk_quat(q), o.quat) < 1e-12


def test_at_lock_a_limit_moves_the_free_combination_the_least():
    """Yaw limited to ±10°: at lock the held F would put yaw at 17.5°; the nearest solution on
    the lock family inside the box has yaw at its limit and roll making up the rest."""
    g = Gimbal.from_sequence("ZYX", limits_deg=[(-10, 10), (-45, 135), (-90, 90)])
    R = so3.euler_to_matrix([30 * D, math.pi / 2, 0.0], "ZYX")      # S = yaw − roll = 30°
    q = g.solve(R, [5 * D, math.pi / 2, 0.0])
    assert np.allclose(q, [10 * D, math.pi / 2, -20 * D], atol=1e-12)
    assert geo(g.fk(q), R) <= 1e-12


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(g=gimbals(), seed=st.integers(0, 2**32 - 1))
def test_exact_lock_nearest_on_the_whole_family(g, seed):
    """At exact lock no member of the solution family (sampled densely) inside the limits is
    nearer the previous state than the solver's answer."""
    rng = np.random.default_rng(seed)
    lock = lock_values(g.sequence)[int(rng.integers(2))]
    th = np.array([rng.uniform(-4, 4), lock, rng.uniform(-4, 4)])
    qt = np.array(g.zeros) + np.array(g.directions) * th
    R = g.fk(qt)
    prev = np.array([rng.uniform(max(lo, -8), min(hi, 8)) for lo, hi in zip(g.lower, g.upper)])
    # the family: θ0 free, θ2 from S = θ0 + σθ2; middle joint at the lock (2π repetitions)
    u = so3.axis_rotation(g.axes[1], lock) @ np.eye(3)[g.axes[2]]
    sigma = 1 if u[g.axes[0]] > 0 else -1
    S = th[0] + sigma * th[2]
    s, z = np.array(g.directions, float), np.array(g.zeros)
    lo_t = np.where(s > 0, np.array(g.lower) - z, z - np.array(g.upper))
    hi_t = np.where(s > 0, np.array(g.upper) - z, z - np.array(g.lower))
    lo0, hi0 = max(lo_t[0], -12.0), min(hi_t[0], 12.0)
    t0 = np.linspace(lo0, hi0, 4001)
    best = math.inf
    for m in range(-5, 6):
        t2 = sigma * (S + 2 * math.pi * m - t0)
        ok = (t2 >= lo_t[2]) & (t2 <= hi_t[2])
        for k1 in range(-2, 3):
            t1 = lock + 2 * math.pi * k1
            if not lo_t[1] <= t1 <= hi_t[1]:
                continue
            qs = z + s * np.stack([t0, np.full_like(t0, t1), t2], 1)
            d = np.sum((qs - prev) ** 2, axis=1)[ok]
            if d.size:
                best = min(best, float(d.min()))
    try:
        q = g.solve(R, prev)
    except UnreachableError:
        assert best == math.inf
        return
    assert _inside(g, q) and geo(g.fk(q), R) <= 1e-12
    assert float(np.sum((q - prev) ** 2)) <= best + 1e-6


@pytest.mark.parametrize("delta_deg", [5.0, 1.0, 0.1])
def test_keyhole_speed_is_path_speed_over_sin_delta(delta_deg):
    """The continuous closest approach and the outer-joint speed it needs, whatever the rate."""
    g = _wide_roll_gimbal()
    d = delta_deg * D

    def orient(tau):   # constant 60°/s pitch sweep beside nadir
        ang = 60 * D * (np.asarray(tau, float) - 0.5)
        return so3.matrix_to_quat(so3.axis_rotation(0, d) @ so3.axis_rotation(1, math.pi / 2 + ang))
    for rate in (200.0, 1000.0):
        t = np.arange(int(rate) + 1) / rate
        k = check_path(g, t, g.solve_path_quat(orient(t))).keyholes[0]
        assert k.delta == pytest.approx(d, rel=0.03)
        assert k.time == pytest.approx(0.5, abs=1e-3)
        assert k.predicted_speed == pytest.approx(60 * D / math.sin(d), rel=0.05)
        assert k.joint == "yaw/roll"


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(g=gimbals(), seed=st.integers(0, 2**32 - 1),
       miss=st.sampled_from([0.0, 1e-13, 1e-9, 1e-5, 1e-3, 1e-2]))
def test_paths_near_the_lock_equal_steps(g, seed, miss):
    """solve_path (vectorised, with sequential steps near the lock and at limits) gives what
    solve_quat gives sample by sample, on paths through or just beside the lock."""
    rng = np.random.default_rng(seed)
    lock = lock_values(g.sequence)[int(rng.integers(2))]
    n = 120
    mid = lock + np.linspace(-0.05, 0.05, n) + 0.01 * rng.normal()
    side = np.linspace(-0.05, 0.05, n) * rng.uniform(-2, 2)
    ang = np.stack([rng.uniform(-3, 3) + side, mid, np.full(n, rng.uniform(-3, 3))], 1)
    R = so3.axis_rotation((g.axes[0] + 1) % 3, miss) @ so3.euler_to_matrix(ang, g.sequence)
    Q = so3.matrix_to_quat(R)
    q0 = tuple(rng.uniform(max(lo, -5), min(hi, 5)) for lo, hi in zip(g.lower, g.upper))
    seq_out, err = [], None
    prev = q0
    try:
        for i, q in enumerate(Q):
            prev = g.solve_quat(tuple(q.tolist()), prev)
            seq_out.append(prev)
    except UnreachableError:
        err = i
    if err is None:
        J = g.solve_path_quat(Q, q0)
        assert np.abs(J - np.array(seq_out)).max() <= 1e-9
        assert so3.quat_distance(g.fk_quat(J), Q).max() <= 1e-12
        assert _inside(g, J)
    else:
        with pytest.raises(UnreachableError) as ei:
            g.solve_path_quat(Q, q0)
        assert ei.value.index == err


def test_jumps_forced_by_limits_are_reported():
    """Passing 5° beside nadir needs a 180° roll swing; with roll limited to ±90° the solution
    has to change branch: a discontinuity, found both from the samples and by bisection."""
    g = Gimbal.from_config(CONFIGS / "yaw-pitch-roll.toml")
    orient, T = _passing(5 * D)
    t = np.arange(int(T * 200) + 1) / 200
    J = g.solve_path_quat(orient(t))
    rep = check_path(g, t, J)
    assert not rep.ok and rep.jumps
    j = rep.jumps[0]
    assert abs(j.step) > math.radians(90) and j.orientation_step < math.radians(2)
    found = find_jumps(g, orient, t, J)
    assert found and abs(found[0].t_from - j.t_from) <= 1 / 200 + 1e-9
    assert found[0].orientation_step < 1e-6          # bisected down to the discontinuity
    assert "discontinuity" in rep.summary() and rep.to_dict()["jumps"]
    # the same pass with roll free to swing has no jump
    gw = _wide_roll_gimbal()
    Jw = gw.solve_path_quat(orient(t))
    assert not check_path(gw, t, Jw).jumps and not find_jumps(gw, orient, t, Jw)

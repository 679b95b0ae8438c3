"""The Python API (gimbalctl.connect) on sim:// and on the emulator: moves, state, checks, recording,
callbacks, and the stop action on every way out of the ``with`` block."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

import gimbalctl
from gimbalctl import so3
from gimbalctl.api import Cycle, Interrupted, Move, State
from gimbalctl.errors import InfeasibleError, InputError, UnreachableError
from gimbalctl.telemetry import read_recording
from gimbalctl_sim import emulator

from conftest import CONFIGS, REPO, TRAJECTORIES

LOCK_PASS = str(TRAJECTORIES / "lock-pass.csv")


def _torque(bus) -> list[bool]:
    """Each simulated servo's torque, read from the firmware behind the bus (also after close)."""
    return [bool(fw.torque_enabled) for fw in bus.world.servos]


def test_point_read_play_home_check_on_sim(tmp_path):
    rec = tmp_path / "s.csv"
    with gimbalctl.connect(bus="sim://", config="yaw-pitch-roll", record=rec) as g:
        m = g.point(euler=(30, 60, 0), seq="ZYX", degrees=True)
        assert isinstance(m, Move) and m.ok and m.cycles > 10
        want = so3.euler_to_quat(np.radians([30, 60, 0]), "ZYX")
        assert so3.quat_distance(m.reached.quat, want) < math.radians(0.5)
        st = g.read()
        assert isinstance(st, State) and st.sequence == "ZYX"
        assert st.euler_deg == pytest.approx((30, 60, 0), abs=0.5)
        assert _torque(g.bus) == [True, True, True]            # holds between moves
        rep = g.check(LOCK_PASS)
        assert rep.ok and rep.to_dict()["verdict"]
        p = g.play(LOCK_PASS, rate_scale=2)
        assert p.ok and p.rms_error_deg < 1.0
        h = g.home()
        assert h.ok and max(abs(x) for x in h.reached.joints_deg) < 1.0
        j = g.point(joints=(10, 20, 0), degrees=True)
        assert j.reached.joints_deg == pytest.approx((10, 20, 0), abs=0.5)
        total = m.cycles + p.cycles + h.cycles + j.cycles
    assert _torque(g.bus) == [False, False, False]             # the config's stop action: torque_off
    r = read_recording(rec)
    assert len(r) == total                                     # one recording for the whole session
    assert (np.diff(r["t_s"]) > 0).all()                       # one time base across the moves


def test_point_forms_and_bad_arguments():
    with gimbalctl.connect() as g:
        g.point(quat=(0.9659258, 0, 0.2588190, 0), duration=0.5)
        assert so3.quat_distance(g.read().quat, (0.9659258, 0, 0.2588190, 0)) < math.radians(0.5)
        g.point(look_at=(1, 1, -1))
        with pytest.raises(InputError, match="exactly one"):
            g.point(quat=(1, 0, 0, 0), euler=(0, 0, 0), seq="ZYX")
        with pytest.raises(InputError, match="seq="):
            g.point(euler=(0, 0, 0))
        with pytest.raises(InputError, match="--duration"):
            g.point(quat=(1, 0, 0, 0), duration=0)
        with pytest.raises(UnreachableError, match="pitch"):
            g.point(euler=(0, -80, 0), seq="ZYX", degrees=True)       # pitch limit −45°
        with pytest.raises(InputError, match="outside its limits"):
            g.point(joints=(0, 0, 150), degrees=True)
        st = g.read()
    assert max(abs(x) for x in st.velocities) < 1.0                   # refused moves did not move


def test_infeasible_play_is_refused_unless_retimed(tmp_path):
    fast = tmp_path / "fast.csv"
    fast.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n0.3,170,0,0\n")
    with gimbalctl.connect() as g:
        with pytest.raises(InfeasibleError, match="--retime") as e:
            g.play(fast)
        assert not e.value.report.ok
        assert g.read().joints == pytest.approx((0, 0, 0), abs=1e-3)     # nothing moved
        m = g.play(fast, retime=True)
        assert m.ok and "retimed" in m.note
        assert g.read().joints_deg[0] == pytest.approx(170, abs=1.0)


def test_exception_inside_with_runs_the_stop_action_and_flushes(tmp_path):
    rec = tmp_path / "e.csv"
    with pytest.raises(RuntimeError, match="user code"):
        with gimbalctl.connect(record=rec) as g:
            g.point(euler=(20, 10, 0), seq="ZYX", degrees=True)
            raise RuntimeError("user code failed")
    assert _torque(g.bus) == [False, False, False]
    assert len(read_recording(rec)) > 10


def test_keyboard_interrupt_inside_with_block(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with gimbalctl.connect(stop="hold") as g:
            g.point(euler=(20, 10, 0), seq="ZYX", degrees=True)
            raise KeyboardInterrupt
    assert _torque(g.bus) == [True, True, True]           # stop="hold": the pose stays held
    assert g.bus.keep_torque_on_close


def test_ctrl_c_during_a_move_brakes_and_raises_interrupted(tmp_path):
    """Ctrl-C lands in the loop (here: from the per-cycle callback, at a known cycle): the move brakes
    within the limits, Interrupted carries its result, and leaving the block parks the gimbal."""
    n = [0]

    def on_cycle(c: Cycle) -> None:
        n[0] += 1
        if n[0] == 150:
            raise KeyboardInterrupt

    rec = tmp_path / "i.csv"
    with pytest.raises(Interrupted) as e:
        with gimbalctl.connect(stop="park", on_cycle=on_cycle, record=rec) as g:
            g.play(LOCK_PASS)
    mv = e.value.move
    assert e.value.signal == "interrupt" and mv.stopped_by == "interrupt" and mv.cycles >= 150
    assert _torque(g.bus) == [False, False, False]
    r = read_recording(rec)
    assert r["cmd_pitch_deg"][-1] == pytest.approx(90.0, abs=1e-6)         # the park pose [0, 90, 0]
    assert "stopped: interrupted" in rec.read_text()


def test_on_cycle_sees_every_cycle():
    seen: list[Cycle] = []
    with gimbalctl.connect(on_cycle=seen.append) as g:
        m = g.point(euler=(10, 0, 0), seq="ZYX", degrees=True)
    assert len(seen) >= m.cycles and all(isinstance(c, Cycle) for c in seen)
    assert all(b.t > a.t for a, b in zip(seen, seen[1:]))


def test_park_then_move_again_and_closed_session():
    with gimbalctl.connect() as g:
        p = g.park()
        assert p.ok and g.read().joints_deg[1] == pytest.approx(90, abs=1.0)
        assert _torque(g.bus) == [False, False, False]
        g.point(euler=(0, 30, 0), seq="ZYX", degrees=True)      # torque comes on again
        assert _torque(g.bus) == [True, True, True]
    with pytest.raises(InputError, match="closed"):
        g.point(quat=(1, 0, 0, 0))


def test_bad_connect_options_raise_before_the_bus_opens(tmp_path):
    with pytest.raises(InputError, match="stop"):
        gimbalctl.connect(stop="fly")
    with pytest.raises(InputError, match="unknown scheme"):
        gimbalctl.connect(bus="can://x")
    with pytest.raises(InputError, match="no such config"):
        gimbalctl.connect(config=tmp_path / "nope.toml")


def test_on_the_emulator(tmp_path, config):
    """The same calls over dxl:// against the Protocol 2.0 emulator (wall-clock paced)."""
    with emulator.Emulator(config) as emu:
        url = f"dxl://{emu.port}?baud=4000000"
        with pytest.raises(RuntimeError):
            with gimbalctl.connect(bus=url, config=config) as g:
                m = g.point(euler=(-20, 15, 0), seq="ZYX", degrees=True, duration=0.5)
                assert m.ok
                assert g.read().euler_deg == pytest.approx((-20, 15, 0), abs=1.5)
                raise RuntimeError("stop here")
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert torque == [0, 0, 0]


def test_import_does_not_load_mujoco():
    code = ("import sys, gimbalctl, gimbalctl.api; "
            "assert 'mujoco' not in sys.modules and 'gimbalctl_sim' not in sys.modules, 'loaded'; "
            "gimbalctl.connect; print('ok')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "ok" in p.stdout, p.stderr


def test_example_script_runs(tmp_path):
    p = subprocess.run([sys.executable, str(REPO / "examples" / "scripted_shoot.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "sweep done" in p.stdout and (tmp_path / "shoot.csv").exists()


# --------------------------------------------------------------------------- live control (non-blocking)

class _Watch:
    """An ``on_cycle`` that lets a test wait (on an event, never a sleep) until a cycle meets a condition."""

    def __init__(self) -> None:
        self.n = 0
        self._cond = None
        self._ev = threading.Event()

    def __call__(self, c: Cycle) -> None:
        self.n += 1
        cond = self._cond
        if cond is not None and cond(c):
            self._ev.set()

    def wait_for(self, cond, timeout: float = 60.0) -> None:
        self._ev.clear()
        self._cond = cond
        try:
            assert self._ev.wait(timeout), "the loop never met the condition"
        finally:
            self._cond = None


def _near(g, quat, tol_deg: float):
    """A condition: the measured orientation within ``tol_deg`` of ``quat``, the joints at rest."""
    fk = g.gimbal.fk_quat_scalar
    return lambda c: (so3.quat_distance(fk(c.measured), quat) < math.radians(tol_deg)
                      and max(abs(v) for v in c.velocities) < 0.05)


def _ezyx(*deg):
    return tuple(so3.euler_to_quat(np.radians(deg), "ZYX"))


def test_live_handle_follows_targets_on_sim(tmp_path):
    w = _Watch()
    with gimbalctl.connect(on_cycle=w, record=tmp_path / "l.csv") as g:
        with g.live(timeout=5) as h:
            assert isinstance(h, gimbalctl.LiveHandle) and h.running
            h.set(_ezyx(30, 20, 0))
            w.wait_for(_near(g, _ezyx(30, 20, 0), 0.5))
            h.set_euler((-20, 10, 0), "ZYX", degrees=True)
            w.wait_for(_near(g, _ezyx(-20, 10, 0), 0.5))
            assert h.read().euler_deg == pytest.approx((-20, 10, 0), abs=1.0)
            h.look_at((1, 0, -1))                                   # 45° down
            w.wait_for(lambda c: abs(c.measured[1] - math.radians(45)) < math.radians(0.5)
                       and max(abs(v) for v in c.velocities) < 0.05)
            with pytest.raises(UnreachableError):
                h.set_euler((0, -80, 0), "ZYX", degrees=True)       # pitch limit −45°: refused on arrival
            with pytest.raises(InputError, match="live control is running"):
                g.point(quat=(1, 0, 0, 0))                          # one user of the bus at a time
            m = h.stop()
            assert m.ok and m.what == "live" and h.received == 3 and not h.running
            assert not h._thread.is_alive()
            assert m.reached.joints_deg[1] == pytest.approx(45, abs=1.0)
        assert h.move is m
        assert g.point(euler=(0, 0, 0), seq="ZYX", degrees=True).ok      # the session goes on
    assert _torque(g.bus) == [False, False, False]
    assert len(read_recording(tmp_path / "l.csv")) == w.n


def test_live_stale_target_brakes_and_holds():
    """A target not renewed within the timeout: the gimbal brakes to a stop short of it and holds
    (the loop keeps running); a fresh target moves it again."""
    w = _Watch()
    with gimbalctl.connect(on_cycle=w, stop="hold") as g, g.live(timeout=0.1) as h:
        h.set_euler((170, 0, 0), "ZYX", degrees=True)
        w.wait_for(lambda c: c.commanded[0] > math.radians(2))                     # it moves ...
        w.wait_for(lambda c: c.commanded[0] > math.radians(2) and max(abs(v) for v in c.velocities) < 0.01)
        assert h.running                                                          # ... stops, holds
        yaw = h.read().joints_deg[0]
        assert 2 < yaw < 120                                                      # far short of 170°
        h.set_euler((yaw + 10, 0, 0), "ZYX", degrees=True)
        w.wait_for(lambda c: c.commanded[0] > math.radians(yaw + 5))
        m = h.stop()
    assert m.ok and _torque(g.bus) == [True, True, True]                           # stop="hold"


def test_live_exception_in_the_users_thread_stops_the_loop(tmp_path):
    rec = tmp_path / "x.csv"
    w = _Watch()
    with pytest.raises(RuntimeError, match="user loop"):
        with gimbalctl.connect(record=rec, on_cycle=w) as g, g.live(timeout=5) as h:
            h.set_euler((60, 0, 0), "ZYX", degrees=True)
            w.wait_for(lambda c: c.commanded[0] > math.radians(5))                 # moving
            raise RuntimeError("user loop failed")
    assert not h.running and not h._thread.is_alive()                             # the loop ended
    assert _torque(g.bus) == [False, False, False]                                # the stop action
    r = read_recording(rec)
    assert len(r) == w.n and abs(r["cmd_yaw_deg"][-1] - r["cmd_yaw_deg"][-2]) < 1e-6   # braked to rest
    with pytest.raises(InputError, match="ended"):
        h.set((1, 0, 0, 0))


def test_live_ctrl_c_and_sigterm_in_the_users_thread(tmp_path):
    """Ctrl-C in the block raises Interrupted with the live move; SIGTERM (main thread: the handle
    makes it raise there) does the same as "terminated"."""
    w = _Watch()
    with pytest.raises(Interrupted) as e:
        with gimbalctl.connect(stop="hold", on_cycle=w) as g, g.live(timeout=5) as h:
            h.set_euler((40, 0, 0), "ZYX", degrees=True)
            w.wait_for(lambda c: c.commanded[0] > math.radians(5))
            raise KeyboardInterrupt
    assert e.value.signal == "interrupt" and e.value.move.what == "live" and not h._thread.is_alive()
    assert _torque(g.bus) == [True, True, True]

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as e:
        with gimbalctl.connect(on_cycle=w) as g, g.live(timeout=5) as h:
            h.set_euler((40, 0, 0), "ZYX", degrees=True)
            w.wait_for(lambda c: c.commanded[0] > math.radians(5))
            os.kill(os.getpid(), signal.SIGTERM)
            h.wait(timeout=30)                          # the handler raises here, in the main thread
            pytest.fail("SIGTERM did not arrive")
    assert e.value.signal == "terminated" and not h._thread.is_alive()
    assert _torque(g.bus) == [False, False, False]
    assert signal.getsignal(signal.SIGTERM) is before                   # the handler is put back


def test_live_stops_by_itself_when_its_thread_ends():
    """A handle made in a worker thread that ends without stopping it: the loop brakes and ends."""
    with gimbalctl.connect() as g:
        made = []
        t = threading.Thread(target=lambda: made.append(g.live(timeout=5)))
        t.start()
        t.join()
        m = made[0].wait(timeout=60)
        assert m is not None and m.ok and not made[0].running


def test_live_end_of_input_reaches_the_last_target():
    with gimbalctl.connect() as g, g.live(timeout=30) as h:
        h.set_euler((25, -10, 0), "ZYX", degrees=True)
        h.end()
        m = h.wait(timeout=60)
        assert m is not None and m.ok
        assert m.reached.euler_deg == pytest.approx((25, -10, 0), abs=0.5)


def test_live_on_the_emulator(config):
    w = _Watch()
    with emulator.Emulator(config) as emu:
        url = f"dxl://{emu.port}?baud=4000000"
        with pytest.raises(RuntimeError):
            with gimbalctl.connect(bus=url, config=config, on_cycle=w) as g, g.live(timeout=5) as h:
                h.set_euler((-20, 15, 0), "ZYX", degrees=True)
                w.wait_for(_near(g, _ezyx(-20, 15, 0), 1.5))
                assert h.read().euler_deg == pytest.approx((-20, 15, 0), abs=1.5)
                raise RuntimeError("stop here")
        assert not h._thread.is_alive()
        with emu.lock:
            torque = [fw.regs[64] for fw in emu.world.servos]
    assert torque == [0, 0, 0]


def test_live_asyncio_example_runs(tmp_path):
    p = subprocess.run([sys.executable, str(REPO / "examples" / "live_asyncio.py"), "--seconds", "1.5"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "live done:" in p.stdout and "stopped by end" in p.stdout


def test_closing_the_session_stops_a_live_loop_left_running():
    with gimbalctl.connect() as g:
        h = g.live(timeout=5)                       # no with block for the handle
        h.set_euler((30, 0, 0), "ZYX", degrees=True)
    assert not h.running and not h._thread.is_alive() and h.move is not None
    assert _torque(g.bus) == [False, False, False]


def test_health_reads_temperature_voltage_and_errors(config):
    """g.health() on sim:// and over the emulator: the registers gimbalctl status prints, as data."""
    from gimbalctl.api import ServoHealth

    with gimbalctl.connect() as g:
        h = g.health()
    assert [x.joint for x in h] == [j.name for j in config.joints]
    assert all(isinstance(x, ServoHealth) and 10 <= x.temperature_c <= 80 and 5.0 <= x.voltage_v <= 20.0
               and x.hardware_error == 0 and x.errors == () for x in h)
    with emulator.Emulator(config, faults="hwerror:id=2:bits=0x20:at=0") as emu:
        with gimbalctl.connect(bus=f"dxl://{emu.port}?baud=4000000", config=config) as g:
            h = g.health()
    assert h[1].hardware_error == 0x20 and h[1].errors == ("overload",) and h[0].hardware_error == 0
    assert h[0].model == "XM430-W350"

"""The control loop at real-time priority (``--realtime``, ``connect(realtime=)``, ``[bus]
realtime_priority``): taken only while the loop runs on a clock that keeps to real time, given
back on every exit path, refused with a clear error (before anything opens) where not allowed."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

import gimbalctl
from gimbalctl import realtime
from gimbalctl.config import load_config, resolve_config
from gimbalctl.errors import ConfigError, InputError

from conftest import GIMBALCTL


def _may_take_fifo() -> bool:
    try:
        realtime.check_priority(5)
        return True
    except InputError:
        return False


needs_fifo = pytest.mark.skipif(not _may_take_fifo(), reason="this process may not take SCHED_FIFO")


@pytest.mark.parametrize("bad", [0, 100, -1, True, "50", 2.5])
def test_priority_out_of_range_is_refused(bad):
    with pytest.raises(InputError, match="priority 1..99"):
        realtime.check_priority(bad)


def test_permission_denied_names_the_fix_and_changes_nothing(monkeypatch):
    before = realtime.current()

    def denied(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", denied)
    with pytest.raises(InputError) as e:
        realtime.check_priority(50, "--realtime")
    msg = str(e.value)
    assert "--realtime 50" in msg and "permission denied" in msg
    assert "CAP_SYS_NICE" in msg and "rtprio" in msg
    monkeypatch.undo()
    assert realtime.current() == before


def test_connect_refuses_before_anything_moves_or_records(monkeypatch, tmp_path):
    """Not allowed → InputError from connect (the bus opened, nothing moved), no recording file made."""
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: (_ for _ in ()).throw(PermissionError(1, "no")))
    rec = tmp_path / "run.csv"
    with pytest.raises(InputError, match="realtime 30"):
        gimbalctl.connect("sim://?realtime=1", record=rec, realtime=30)
    assert not rec.exists()


def _config(tmp_path, priority: int):
    """The default config with ``[bus] realtime_priority`` (its model: the shipped one of that name)."""
    text = resolve_config("yaw-pitch-roll").read_text()
    path = tmp_path / f"rt{priority}.toml"
    path.write_text(text.replace("[bus]", f"[bus]\nrealtime_priority = {priority}", 1))
    return load_config(path)


def test_config_key_is_checked(tmp_path):
    with pytest.raises(ConfigError, match="realtime_priority"):
        _config(tmp_path, 120)
    assert _config(tmp_path, 20).bus.realtime_priority == 20


def _policies_during_a_move(**connect):
    seen: list[tuple[int, int]] = []
    with gimbalctl.connect(on_cycle=lambda c: seen.append(realtime.current()), **connect) as g:
        g.point(euler=(5, 0, 0), seq="ZYX", degrees=True, duration=0.2)
        after = realtime.current()
    return seen, after


@needs_fifo
def test_loop_runs_at_the_priority_and_gives_it_back():
    before = realtime.current()
    seen, after = _policies_during_a_move(bus="sim://?realtime=1", realtime=12)
    assert seen and set(seen) == {(os.SCHED_FIFO, 12)}
    assert after == before and realtime.current() == before


@needs_fifo
def test_config_priority_applies_and_zero_overrides_it(tmp_path):
    cfg = _config(tmp_path, 7)
    seen, _ = _policies_during_a_move(bus="sim://?realtime=1", config=cfg)
    assert set(seen) == {(os.SCHED_FIFO, 7)}
    seen, _ = _policies_during_a_move(bus="sim://?realtime=1", config=cfg, realtime=0)
    assert os.SCHED_FIFO not in {p for p, _ in seen}


@needs_fifo
def test_given_back_when_the_loop_raises():
    before = realtime.current()

    def boom(cycle):
        raise RuntimeError("a callback bug")

    with pytest.raises(RuntimeError, match="callback bug"):
        with gimbalctl.connect("sim://?realtime=1", realtime=9, on_cycle=boom) as g:
            g.point(euler=(5, 0, 0), seq="ZYX", degrees=True, duration=0.2)
    assert realtime.current() == before


def test_not_applied_on_a_sim_run_as_fast_as_it_can():
    said: list[str] = []
    seen: list[tuple[int, int]] = []
    with gimbalctl.connect("sim://", realtime=12, say=said.append,
                           on_cycle=lambda c: seen.append(realtime.current())) as g:
        g.point(euler=(5, 0, 0), seq="ZYX", degrees=True, duration=0.2)
        g.point(euler=(0, 0, 0), seq="ZYX", degrees=True, duration=0.2)
    assert seen and os.SCHED_FIFO not in {p for p, _ in seen}
    notes = [s for s in said if "real-time priority 12: not applied" in s]
    assert len(notes) == 1                  # said once per session, not once per move


@needs_fifo
def test_cli_says_and_records_the_priority(tmp_path):
    rec = tmp_path / "run.csv"
    r = subprocess.run([GIMBALCTL, "point", "--euler", "ZYX:5,0,0", "--degrees", "--duration", "0.2",
                        "--bus", "sim://?realtime=1", "--realtime", "40", "--record", str(rec)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "loop at real-time priority 40 (SCHED_FIFO)" in r.stderr
    assert "# loop at real-time priority 40 (SCHED_FIFO)" in rec.read_text()


@pytest.mark.parametrize("value", ["100", "x", "-3"])
def test_cli_bad_priority_exits_2(value):
    r = subprocess.run([GIMBALCTL, "point", "--euler", "ZYX:5,0,0", "--degrees", "--realtime", value],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--realtime" in r.stderr and "1..99" in r.stderr


def _unprivileged() -> list[str]:
    """A command prefix that runs a child without the right to take real-time priority."""
    if os.geteuid() != 0:
        return [] if not _may_take_fifo() else pytest.skip("this user may take SCHED_FIFO")
    setpriv = shutil.which("setpriv")          # util-linux: drop CAP_SYS_NICE for the child
    if setpriv is None:
        pytest.skip("root without setpriv: cannot drop CAP_SYS_NICE")
    return [setpriv, "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"]


def test_cli_refused_when_not_allowed(tmp_path):
    """As a process that may not raise its priority: exit 2, one line naming the fix, no recording made."""
    rec = tmp_path / "run.csv"
    r = subprocess.run(_unprivileged() + [GIMBALCTL, "point", "--euler", "ZYX:5,0,0", "--degrees",
                                          "--bus", "sim://?realtime=1", "--realtime", "50", "--record", str(rec)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "--realtime 50" in r.stderr and "CAP_SYS_NICE" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not rec.exists()


def test_cli_unprivileged_where_it_does_not_apply(tmp_path):
    """Where no paced loop runs, the priority is neither taken nor asked for: a sim:// run as fast as
    it can (said once), a check, and `torque off` with a config that asks for it all work unprivileged."""
    pre = _unprivileged()
    r = subprocess.run(pre + [GIMBALCTL, "point", "--euler", "ZYX:5,0,0", "--degrees", "--duration", "0.2",
                              "--realtime", "50"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("real-time priority 50: not applied") == 1
    r = subprocess.run(pre + [GIMBALCTL, "play", "trajectories/lock-pass.csv", "--check-only", "--realtime", "50"],
                       capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 0, r.stderr
    cfg = _config(tmp_path, 50)
    r = subprocess.run(pre + [GIMBALCTL, "torque", "off", "--bus", "sim://?realtime=1", "--config", cfg.source],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(pre + [GIMBALCTL, "point", "--euler", "ZYX:5,0,0", "--degrees", "--bus", "sim://?realtime=1",
                              "--config", cfg.source], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "bus.realtime_priority 50" in r.stderr and "CAP_SYS_NICE" in r.stderr

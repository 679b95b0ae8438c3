"""Issue 16 part A, through ``main(argv)``: hints that name the option of the command at hand, one
spelling of how a file is read in every command, honest reports."""
from __future__ import annotations

from pathlib import Path

import pytest

from gimbalctl.cli import main

from conftest import TRAJECTORIES

LOCK = str(TRAJECTORIES / "lock-pass.csv")


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _euler_file(tmp: Path, seq: bool = True) -> str:
    f = tmp / "e.csv"
    f.write_text(("# euler: ZYX\n" if seq else "") + "t,e1,e2,e3\n0,0,0,0\n2,30,20,0\n")
    return str(f)


# --------------------------------------------------------------------------- 1: one spelling, hints

@pytest.mark.parametrize("cmd", [["check"], ["solve", "-o", "j.csv"], ["play", "--check-only"], ["info"],
                                 ["convert", "-", "--out-euler", "ZYX"]])
def test_unit_hint_names_in_units_in_every_command(tmp_path, capsys, cmd):
    f = _euler_file(tmp_path)
    argv = [cmd[0], f, *cmd[1:]]
    rc, _, err = run(capsys, *argv)
    assert rc == 2 and "--in-units deg" in err and "(--degrees)" not in err
    rc, _, err = run(capsys, *argv, "--in-units", "deg")
    assert rc == 0, err


@pytest.mark.parametrize("cmd", [["check"], ["solve", "-o", "j.csv"], ["play", "--check-only"], ["info"],
                                 ["convert", "-"]])
def test_sequence_hint_names_in_euler_in_every_command(tmp_path, capsys, cmd):
    f = _euler_file(tmp_path, seq=False)
    argv = [cmd[0], f, *cmd[1:], "--in-units", "deg"]
    rc, _, err = run(capsys, *argv)
    assert rc == 2 and "--in-euler ZYX" in err and "pass euler (--euler)" not in err
    rc, _, err = run(capsys, *argv, "--in-euler", "ZYX")
    assert rc == 0, err


def test_old_spellings_still_work(tmp_path, capsys):
    f = _euler_file(tmp_path, seq=False)
    assert main(["check", f, "--euler", "ZYX", "--degrees"]) == 0
    assert main(["info", f, "--euler", "ZYX", "--units", "deg"]) == 0
    out = tmp_path / "o.csv"
    assert main(["convert", LOCK, str(out), "--euler", "ZYX", "--degrees"]) == 0     # output options
    assert out.read_text().startswith("# euler: ZYX\nt,yaw_deg")
    capsys.readouterr()


def test_convert_output_options_are_named_output(tmp_path, capsys):
    out = tmp_path / "o.csv"
    rc, _, err = run(capsys, "convert", LOCK, str(out), "--out-euler", "ZYX", "--out-units", "deg")
    assert rc == 0 and "Euler ZYX deg" in err
    rc, _, err = run(capsys, "convert", LOCK, str(tmp_path / "x.tum"), "--out-rotvec")
    assert rc == 2 and "drop --out-euler/--out-rotvec" in err and "drop --euler" not in err
    rc, _, err = run(capsys, "convert", LOCK, str(tmp_path / "x.json"), "--out-rotvec", "--out-units", "deg")
    assert rc == 2 and "drop --out-units deg" in err


# --------------------------------------------------------------------------- 2: --rate is not a speed

def test_play_rate_2_points_at_rate_scale(capsys):
    rc, _, err = run(capsys, "play", LOCK, "--rate", "2")
    assert rc == 2 and "--rate-scale 2" in err and "control rate" in err


def test_control_rate_spelling(capsys):
    rc, out, _ = run(capsys, "play", LOCK, "--check-only", "--control-rate", "100")
    assert rc == 0 and "at 100 Hz" in out
    assert main(["check", LOCK, "--control-rate", "100"]) == 0     # check samples denser where needed
    capsys.readouterr()


# --------------------------------------------------------------------------- 3: radians that look like degrees

def test_point_radians_that_look_like_degrees_say_so(capsys):
    rc, _, err = run(capsys, "point", "--euler", "ZYX:30,60,0")
    assert rc == 2 and "out of reach" in err and "look like degrees: add --degrees" in err


def test_point_reachable_radians_that_look_like_degrees_warn(capsys):
    rc, _, err = run(capsys, "point", "--euler", "ZYX:30,0,0", "--duration", "0.2")
    assert rc == 0 and "warning: --euler ZYX:30,0,0 is read as radians" in err
    rc, _, err = run(capsys, "point", "--euler", "ZYX:0.5,0.2,0", "--duration", "0.2")
    assert rc == 0 and "look like degrees" not in err
    rc, _, err = run(capsys, "point", "--euler", "ZYX:30,20,0", "--degrees", "--duration", "0.2")
    assert rc == 0 and "look like degrees" not in err


# --------------------------------------------------------------------------- 4: an implausible --lead

def test_implausible_lead_warns(capsys):
    rc, _, err = run(capsys, "point", "--euler", "ZYX:10,0,0", "--degrees", "--duration", "0.2", "--lead", "0.5")
    assert rc == 0 and "warning: --lead 0.5 s is 11× the lead" in err and "--lead auto" in err
    for lead in ("0.05", "auto", "off", "0"):
        rc, _, err = run(capsys, "point", "--euler", "ZYX:10,0,0", "--degrees", "--duration", "0.2", "--lead", lead)
        assert rc == 0 and "warning" not in err, (lead, err)


# --------------------------------------------------------------------------- 7: "not playable" has its own exit code

def test_not_playable_exits_3_and_bad_input_2(tmp_path, capsys):
    fast = tmp_path / "fast.csv"
    fast.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0.2,0,0,0,1\n")          # 180° of yaw in 0.2 s
    assert main(["check", str(fast)]) == 3
    assert main(["play", str(fast), "--check-only"]) == 3
    assert "NOT playable" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "absent.csv")]) == 2
    with pytest.raises(SystemExit) as e:
        main(["check", LOCK, "--winding", "sideways"])                   # a usage error
    assert e.value.code == 2
    capsys.readouterr()


# --------------------------------------------------------------------------- 5: a fault keeps the run's report

def test_fault_keeps_summary_recording_plot_and_says_how_to_clear(tmp_path, capsys, fast_thread_switch):
    import threading
    import time

    from gimbalctl.config import load_config
    from gimbalctl.telemetry import fault_marks, read_recording

    from conftest import CONFIGS

    emulator = pytest.importorskip("gimbalctl_sim.emulator")
    pytest.importorskip("matplotlib")
    cfg = load_config(CONFIGS / "yaw-pitch-roll.toml")
    traj = tmp_path / "t.csv"
    traj.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,0\n1.5,30,20,0\n")
    rec, png = tmp_path / "f.csv", tmp_path / "f.png"
    done = threading.Event()

    def inject(emu):        # once torque is on and the run is moving (as tests/test_fault_matrix.py)
        start = None
        while not done.is_set():
            with emu.lock:
                on = all(int(fw.regs[64]) for fw in emu.world.servos)
                packets = int(emu.stats["packets"])
            if start is None and on:
                start = packets
            if start is not None and packets >= start + 100:
                emu.inject("hwerror:id=2:bits=0x20")
                return
            time.sleep(0.002)

    with emulator.Emulator(cfg, seed=1) as emu:
        th = threading.Thread(target=inject, args=(emu,), daemon=True)
        th.start()
        bus = f"dxl://{emu.port}?timeout_ms=50"
        try:
            rc = main(["play", str(traj), "--bus", bus, "--record", str(rec), "--plot", str(png)])
        finally:
            done.set()
            th.join()
    out, err = capsys.readouterr()
    assert rc == 1
    assert f"play {traj}: fault after" in out and "tracking error RMS" in out
    assert f"recording: {rec}" in out and f"plot: {png}" in out and png.stat().st_size > 10_000
    assert err.startswith("gimbalctl: error:") and "overload" in err
    assert f"to clear it: gimbalctl reboot --joint pitch --bus '{bus}'" in err
    import shutil; shutil.copy(png, "/tmp/cli16a_fault.png")
    marks = fault_marks(read_recording(rec))
    assert marks and "overload" in marks[0][1].lower()


# --------------------------------------------------------------------------- 8: install hints, render's check

def test_install_hints_name_this_checkout(monkeypatch, tmp_path, capsys):
    import builtins

    real = builtins.__import__

    def no_matplotlib(name, *a, **k):
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    rc, _, err = run(capsys, "play", LOCK, "--plot", str(tmp_path / "p.png"))
    assert rc == 2 and ".venv/bin/pip install -e '.[plot]'" in err and "gimbalctl[" not in err


def test_render_says_what_check_would(tmp_path, capsys):
    pytest.importorskip("mujoco")
    fast = tmp_path / "fast.csv"
    fast.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n0.3,0,0,0,1\n")
    rc, _, err = run(capsys, "render", str(fast), "-o", str(tmp_path / "r.png"), "--frames", "1", "--size", "64x48")
    assert "NOT playable" in err and "gimbalctl check" in err and "velocity" in err


# --------------------------------------------------------------------------- 6: the pose reached and what then

def test_point_home_print_pose_reached_and_the_stop_action(capsys):
    rc, out, _ = run(capsys, "point", "--euler", "ZYX:30,20,0", "--degrees")
    line = out.splitlines()[0]
    assert rc == 0 and line.startswith("point: end after") and "reached ZYX 29." in line
    assert "then torque off (joints free: an unbalanced payload sinks; --stop hold keeps it)" in line
    rc, out, _ = run(capsys, "home", "--stop", "hold")
    assert rc == 0 and "reached ZYX" in out and "then holding (torque on)" in out


def test_park_prints_the_summary_of_every_move(capsys):
    rc, out, _ = run(capsys, "park")
    assert rc == 0 and out.startswith("park: end after") and "cycles, 0 overruns" in out and "then torque off" in out


# --------------------------------------------------------------------------- 9: numbers at their precision

def test_check_json_has_no_float_noise(capsys):
    assert main(["check", LOCK, "--json"]) == 0
    out = capsys.readouterr().out
    assert "99999999" not in out and "00000001" not in out
    assert '"velocity_limit_deg_s": 240.0' in out


def test_check_unreachable_at_the_first_sample_prints_no_zero_ranges(tmp_path, capsys):
    """An unreachable first sample used to print all-zero joint ranges, as if the path went nowhere."""
    f = tmp_path / "u.csv"
    f.write_text("# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0,232\n2,0,0,0\n")
    assert main(["check", str(f)]) == 3
    out = capsys.readouterr().out
    assert "joint ranges: none" in out and "0.00 ..     0.00 deg" not in out
    assert "-128.00°" in out and "232" not in out.split("unreachable:")[1].split("\n")[0]   # one angle, wrapped

"""Fixes from a new-user trial, each through the CLI: ``--relative heading`` at gimbal lock, keyhole
times of a path that starts at the lock, the ``--ease`` hint with ``--smooth``, the option a bad
``--relative-to`` quaternion names, and ``plot``'s velocity limits and legends."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from gimbalctl.cli import main
from gimbalctl.errors import InputError
from gimbalctl.targets import parse_quat

ROOT = Path(__file__).resolve().parent.parent
HEADING = re.compile(r"first heading \((-?[\d.]+) deg\) removed")


def _poses(path: Path, *rows: tuple[float, float, float, float]) -> Path:
    """A ZYX Euler CSV (degrees) of ``rows`` (t, yaw, pitch, roll)."""
    lines = ["# euler: ZYX", "t,yaw_deg,pitch_deg,roll_deg"] + [",".join(f"{v:g}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _solve(path: Path, capsys) -> tuple[int, str, np.ndarray]:
    """``solve PATH --relative heading -o -``: exit code, stderr, the joints (deg) of the first sample."""
    code = main(["solve", str(path), "--relative", "heading", "-o", "-"])
    out, err = capsys.readouterr()
    rows = [ln for ln in out.splitlines() if ln and ln[0].isdigit()]
    joints = np.array([float(x) for x in rows[0].split(",")[1:]]) if rows else np.full(3, np.nan)
    return code, err, joints


# ----------------------------------------------------------------------- 1. --relative heading at lock

@pytest.mark.parametrize("yaw", [40.0, -30.0])
@pytest.mark.parametrize("pitch", [60.0, 89.9, 89.9999, 90.0])
def test_relative_heading_removes_the_yaw_up_to_nadir(tmp_path, capsys, yaw, pitch):
    p = _poses(tmp_path / "h.csv", (0, yaw, pitch, 0), (1, yaw, pitch, 0))
    code, err, j = _solve(p, capsys)
    assert code == 0, err
    assert float(HEADING.search(err).group(1)) == pytest.approx(yaw, abs=0.005)
    assert j[1] == pytest.approx(pitch, abs=1e-6)
    assert j[0] - j[2] == pytest.approx(0.0, abs=1e-5)     # at the lock only yaw − roll is fixed: 0
    if pitch < 90:
        assert j[0] == pytest.approx(0.0, abs=1e-3) and j[2] == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize("pitch", [-60.0, -89.9, -89.9999, -90.0])
def test_relative_heading_removes_the_yaw_up_to_zenith(tmp_path, capsys, pitch):
    # straight up is out of this config's pitch range: the heading note comes before the refusal
    p = _poses(tmp_path / "h.csv", (0, 40, pitch, 0), (1, 40, pitch, 0))
    _, err, _ = _solve(p, capsys)
    assert float(HEADING.search(err).group(1)) == pytest.approx(40.0, abs=0.005)


@pytest.mark.parametrize("pitch, removed", [(90.0, 20.0), (-90.0, 60.0)])
def test_a_rolled_pose_exactly_at_the_lock_loses_its_image_tops_heading(tmp_path, capsys, pitch, removed):
    # yaw 40, roll 20 at the lock is the pose yaw 40 ∓ 20, roll 0: its image top points there
    p = _poses(tmp_path / "h.csv", (0, 40, pitch, 20), (1, 40, pitch, 20))
    code, err, j = _solve(p, capsys)
    assert float(HEADING.search(err).group(1)) == pytest.approx(removed, abs=0.005)
    if pitch > 0:
        assert code == 0 and j[1] == pytest.approx(90.0, abs=1e-6)
        assert j[0] - j[2] == pytest.approx(0.0, abs=1e-5)   # straight down, image top forward


@pytest.mark.parametrize("cmd", ["check", "play"])
def test_a_first_pose_within_a_tenth_of_a_degree_of_the_lock_says_its_heading_is_ill_defined(tmp_path, capsys, cmd):
    near = _poses(tmp_path / "near.csv", (0, 40, 89.95, 20), (1, 40, 89.95, 20))
    assert main([cmd, str(near), "--relative", "heading"]) == 0
    text = "".join(capsys.readouterr())
    said = [ln for ln in text.splitlines() if "heading ill-defined" in ln]
    assert len(said) == 1 and "straight down" in said[0] and "image top's 20." in said[0]
    far = _poses(tmp_path / "far.csv", (0, 40, 89.8, 20), (1, 40, 89.8, 20))
    assert main([cmd, str(far), "--relative", "heading"]) == 0
    assert "ill-defined" not in "".join(capsys.readouterr())


# ----------------------------------------------------------------------- 2. keyhole times ≥ 0

@pytest.mark.parametrize("rows", [
    [(0, 0, 90, 0), (2, 0, 90, 0), (3.5, 0, 60, 60)],
    [(0, 0, 90, 0), (1, 0, 90, 0), (2, 30, 60, 0)],
    [(0, 10, 90, 10), (2, 0, 70, 0)],
])
def test_a_path_that_starts_at_the_lock_has_its_keyhole_at_a_time_from_the_first_sample(tmp_path, capsys, rows):
    p = _poses(tmp_path / "lock.csv", *rows)
    assert main(["check", str(p), "--json"]) == 0
    keys = json.loads(capsys.readouterr().out)["keyholes"]
    assert keys and all(k["at_s"] >= 0 and k["from_s"] >= 0 for k in keys)
    assert keys[0]["at_s"] == pytest.approx(0.0, abs=1e-9)
    main(["check", str(p)])
    assert "keyhole at 0.000 s" in capsys.readouterr().out


# ----------------------------------------------------------------------- 3. --smooth and the --ease hint

def test_smooth_eases_the_cut_end_and_gives_no_ease_hint(capsys):
    walk = str(ROOT / "trajectories" / "base-walk.csv")
    main(["check", walk, "--smooth", "0.3", "--duration", "12"])
    out, err = capsys.readouterr()
    eased = [ln for ln in err.splitlines() if "eased:" in ln]
    assert len(eased) == 1 and "ends moving" in eased[0] and "slows to rest over the last" in eased[0]
    assert "--ease" not in out                              # the end is eased: nothing to suggest


def test_a_cut_end_that_is_not_eased_says_so_and_names_ease(capsys):
    walk = str(ROOT / "trajectories" / "base-walk.csv")
    main(["check", walk, "--duration", "12"])
    out, err = capsys.readouterr()
    assert "eased:" not in err
    assert "hint: the recording ends moving: --ease S" in out and "the cut at 12 s is not eased" in out


# ----------------------------------------------------------------------- 4. --relative-to's name

def test_the_quaternion_parser_names_the_option_it_reads():
    with pytest.raises(InputError, match=r"^--relative-to: expected 4 comma-separated numbers"):
        parse_quat("1,0,0", "--relative-to")
    with pytest.raises(InputError, match=r"^--relative-to: quaternion norm 2"):
        parse_quat("2,0,0,0", "--relative-to")
    with pytest.raises(InputError, match=r"^--quat: "):
        parse_quat("1,0,0")


def test_a_bad_relative_to_quaternion_names_relative_to(tmp_path, capsys):
    p = _poses(tmp_path / "h.csv", (0, 0, 10, 0), (1, 0, 20, 0))
    assert main(["check", str(p), "--relative", "first", "--relative-to", "1,0,0"]) == 2
    err = capsys.readouterr().err
    assert "--relative-to: expected 4 comma-separated numbers" in err and "--quat" not in err


# ----------------------------------------------------------------------- 5. plot: limits and legends

@pytest.fixture
def recording(tmp_path, capsys) -> Path:
    """A sim:// recording of a 2 s pitch move (the recording names its config, yaw-pitch-roll)."""
    p = _poses(tmp_path / "tilt.csv", (0, 0, 0, 0), (1, 0, 30, 0), (2, 0, 60, 0), (3, 20, 60, 0))
    rec = tmp_path / "rec.csv"
    assert main(["play", str(p), "--record", str(rec)]) == 0
    capsys.readouterr()
    return rec


@pytest.fixture
def figures(monkeypatch) -> list:
    """The matplotlib figures ``plot`` saves."""
    from matplotlib.figure import Figure

    saved: list = []
    real = Figure.savefig

    def keep(self, *a, **k):
        real(self, *a, **k)
        saved.append(self)
    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def _limit_lines(ax) -> list:
    return [ln for ln in ax.get_lines() if ln.get_linestyle() not in ("-", "None")
            and len(set(np.asarray(ln.get_ydata(), dtype=float).tolist())) == 1]


def test_plot_draws_each_joints_velocity_limit_from_the_recordings_config(recording, tmp_path, capsys, figures):
    from matplotlib.colors import to_rgba

    assert main(["plot", str(recording), "-o", str(tmp_path / "p.png")]) == 0
    ax = figures[-1].axes[2]
    lines = _limit_lines(ax)
    solid = {ln.get_label(): ln.get_color() for ln in ax.get_lines() if ln.get_linestyle() == "-"}
    for name in ("yaw", "pitch", "roll"):
        mine = [ln for ln in lines if to_rgba(ln.get_color()) == to_rgba(solid[name])]
        assert sorted(float(ln.get_ydata()[0]) for ln in mine) == pytest.approx([-240.0, 240.0])     # ± the config's 240°/s
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"yaw limit ±240°/s", "pitch limit ±240°/s", "roll limit ±240°/s"} <= set(labels)
    assert ax.get_ylim()[1] > 240.0 and "limits (dashed" in ax.get_title()


def test_plot_says_when_the_velocity_limits_are_not_known(recording, tmp_path, capsys, figures):
    text = recording.read_text().replace("# config: yaw-pitch-roll", "# config: my-own-rig")
    other = tmp_path / "other.csv"
    other.write_text(text)
    assert main(["plot", str(other), "-o", str(tmp_path / "p.png")]) == 0
    ax = figures[-1].axes[2]
    assert not _limit_lines(ax) and "limits unknown" in ax.get_title() and "my-own-rig" in ax.get_title()
    assert main(["plot", str(other), "-o", str(tmp_path / "q.png"), "--config", "yaw-pitch-roll"]) == 0
    assert len(_limit_lines(figures[-1].axes[2])) == 6


def test_plot_legends_hide_no_data(recording, tmp_path, capsys, figures):
    assert main(["plot", str(recording), "-o", str(tmp_path / "p.png")]) == 0
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = figures[-1]
    canvas = FigureCanvasAgg(fig)          # the figure as saved, drawn again (plot closed its own canvas)
    canvas.draw()
    renderer = canvas.get_renderer()
    for ax in (fig.axes[0], fig.axes[2]):
        box = ax.get_legend().get_window_extent(renderer)
        for ln in ax.get_lines():
            xy = ax.transData.transform(np.column_stack([ln.get_xdata(), ln.get_ydata()]).astype(float))
            inside = ((xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1))
            assert not inside.any(), f"the legend hides {ln.get_label()}"

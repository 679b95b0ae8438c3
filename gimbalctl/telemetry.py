"""Recording of control runs (CSV; MCAP in :mod:`gimbalctl.mcap_log`) and plots of recordings.

A recording is a CSV file whose leading ``#`` lines say what each column
holds and in which unit, followed by one header line and one row per control
cycle. It is flushed every ``flush_every`` rows and always on close, so a run
that fails still leaves every cycle it completed on disk. Text written into
it (header values, notes, joint names, fault messages) is escaped
(:func:`gimbalctl.files.escape_line`: a newline becomes ``\\n``), so no value
can add a line; the reader unescapes it.

Columns (joint names come from the config, e.g. ``yaw``)::

    t_s                     time since the run began, s (bus clock: sim time on sim://, wall clock otherwise)
    traj_t_s                trajectory (source) time of the cycle, s — retimed or eased when the header's
                            ``timing``/``ease`` say so; empty outside the trajectory
                            (smooth start, settling, braking, parking)
    src_t_s                 the file's time of the pose played, s from the file's first sample (what
                            ``traj_t_s`` is before retiming and easing); empty outside the trajectory
    target_qw..target_qz    commanded orientation, unit quaternion (w, x, y, z), base frame
    cmd_<joint>_deg         goal position sent to the servo, deg (servo angle, 0 = centre tick)
    meas_<joint>_deg        present position read back, deg
    vel_<joint>_deg_s       present velocity read back, deg/s
    err_deg                 orientation error: angle between target and fk(measured joints), deg
    cycle_us                time spent in this cycle (solve + write + read + record), µs
    overrun                 1 if the cycle missed its deadline
    fault                   empty, or the fault that ended the run

A stabilised run (:mod:`gimbalctl.stabilise`) adds :data:`EARTH_COLUMNS` (empty outside it; in an MCAP
recording: :data:`gimbalctl.mcap_log.EXTRA` messages)::

    earth_qw..earth_qz      the payload's earth-frame orientation (sim://: true, from physics;
                            otherwise estimated: base attitude · fk(measured joints))
    target_earth_qw..qz     the earth-frame target
    base_qw..base_qz        the base attitude q_EB the controller used (latency-compensated)
    earth_err_deg           angle between earth_q* and target_earth_q*, deg
    stab_state              0 locked, 1 saturated (a joint at its speed/acceleration/angle limit),
                            2 base attitude stale (holding), 3 no base attitude yet
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from .errors import InputError, RecordingError, TrajectoryError
from .recording import Recording
from .files import MAX_RECORDING_BYTES, decode_utf8, escape_line, iter_lines, read_user_bytes, unescape_line

if TYPE_CHECKING:
    from .config import GimbalConfig
    from .kinematics import Gimbal
    from .mcap_log import McapRecorder

__all__ = ["Recorder", "read_recording", "Recording", "plot_recording", "recording_limits", "open_recorder", "Tee", "EARTH_COLUMNS"]

DEG = 180.0 / math.pi

#: The columns a stabilised run adds (see the module docstring).
EARTH_COLUMNS = ("earth_qw", "earth_qx", "earth_qy", "earth_qz", "target_earth_qw", "target_earth_qx",
                 "target_earth_qy", "target_earth_qz", "base_qw", "base_qx", "base_qy", "base_qz",
                 "earth_err_deg", "stab_state")


class Recorder:
    """Writes one CSV row per control cycle. Use as a context manager (closing flushes)."""

    def __init__(self, path: str | Path | None, joint_names: Sequence[str], *, meta: dict[str, str] | None = None,
                 flush_every: int = 200, extra: Sequence[str] = ()):
        self.path = Path(path) if path is not None else None
        self.joint_names = tuple(joint_names)
        self.extra = tuple(extra)          # more columns, after fault: values from set_extra
        self._extra_row: list[str] = [""] * len(self.extra)
        self.rows = 0
        self._flush_every = flush_every
        #: trajectory time → the file's time from its first sample (set by the session for each plan)
        self.source_time: Callable[[float], float] | None = None
        self._file: IO[str] | None = None
        if self.path is not None:
            try:
                self._file = open(self.path, "w", newline="", encoding="utf-8")
            except OSError as e:
                raise InputError(f"{self.path}: cannot write recording: {e.strerror}") from None
            self._writer = csv.writer(self._file, lineterminator="\n")
            self._file.write("# gimbalctl recording\n")
            for k, v in (meta or {}).items():
                key = escape_line(str(k)).replace(":", "\\x3a")    # the first ':' ends the key
                self._file.write(f"# {key}: {escape_line(str(v))}\n")
            self._file.write("# units: t_s, traj_t_s, src_t_s s; target_q* unit quaternion w,x,y,z (base frame); *_deg degrees "
                             "(servo angle, 0 = centre tick 2048); vel_*_deg_s deg/s; err_deg degrees between "
                             "target and fk(measured); cycle_us microseconds; overrun 0/1; fault text"
                             + ("; earth_q*, target_earth_q*, base_q* unit quaternions w,x,y,z (earth frame E, "
                                "NWU); earth_err_deg degrees; stab_state 0 locked, 1 saturated, 2 base stale, "
                                "3 no base yet" if self.extra else "") + "\n")
            self._writer.writerow(self.header())
            self._file.flush()

    def header(self) -> list[str]:
        j = [escape_line(n) for n in self.joint_names]
        return (["t_s", "traj_t_s", "src_t_s", "target_qw", "target_qx", "target_qy", "target_qz"]
                + [f"cmd_{n}_deg" for n in j] + [f"meas_{n}_deg" for n in j]
                + [f"vel_{n}_deg_s" for n in j] + ["err_deg", "cycle_us", "overrun", "fault"] + list(self.extra))

    def set_extra(self, values: Sequence[float]) -> None:
        """The values of the extra columns for the next row (then empty again); degrees as given."""
        if self.extra and self._file is not None:
            self._extra_row = [f"{x:.9g}" for x in values]

    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        """One cycle. Angles in radians (written in degrees), times in seconds. A failed write raises
        :class:`~gimbalctl.errors.RecordingError` once; the recorder then writes nothing more."""
        self.rows += 1
        if self._file is None:
            return
        try:
            self._write_row(t, target, cmd, meas, vel, err, cycle_s, overrun, fault, traj_t)
        except OSError as e:
            self._failed(e)

    def _write_row(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
                   vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str,
                   traj_t: float | None) -> None:
        assert self._file is not None
        self._writer.writerow(
            [f"{t:.6f}"] + (["", ""] if traj_t is None else
                            [f"{traj_t:.6f}", f"{traj_t if self.source_time is None else self.source_time(traj_t):.6f}"])
            + [f"{x:.9f}" for x in target]
            + [f"{x * DEG:.5f}" for x in cmd] + [f"{x * DEG:.5f}" for x in meas]
            + [f"{x * DEG:.4f}" for x in vel] + [f"{err * DEG:.5f}", f"{cycle_s * 1e6:.1f}",
                                                  "1" if overrun else "0", escape_line(fault)] + self._extra_row)
        if self.extra:
            self._extra_row = [""] * len(self.extra)
        if self.rows % self._flush_every == 0:
            self._file.flush()

    def note(self, text: str) -> None:
        """A comment line (e.g. the fault that stopped the run)."""
        if self._file is not None:
            try:
                self._file.write(f"# {escape_line(text)}\n")
                self._file.flush()
            except OSError as e:
                self._failed(e)

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            try:
                self._file.flush()
            except OSError as e:
                self._failed(e)
            finally:
                if self._file is not None:
                    self._file.close()

    def _failed(self, e: OSError) -> None:
        """Stop writing after a failed write and say so, once, as a runtime fault."""
        f, self._file = self._file, None
        try:
            if f is not None:
                f.close()
        except OSError:
            pass                    # the buffered rows that failed are lost; those before are in the file
        raise RecordingError(f"recording {self.path}: write failed after {self.rows} rows "
                             f"({e.strerror or e}); the run stopped, the rows before are kept") from e

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recorder(path: str | Path, config: "GimbalConfig", *, rate_hz: float, meta: dict[str, str] | None = None,
                  options: dict[str, object] | None = None, extra: Sequence[str] = ()) -> "Recorder | McapRecorder":
    """The recorder the suffix asks for: ``.mcap`` → :class:`~gimbalctl.mcap_log.McapRecorder` (needs the
    ``view`` extra; ``options`` go into its metadata), anything else → CSV :class:`Recorder` (with the
    ``extra`` columns, e.g. :data:`EARTH_COLUMNS`)."""
    if Path(path).suffix.lower() == ".mcap":
        from .mcap_log import McapRecorder
        return McapRecorder(path, config, rate_hz=rate_hz, meta=meta, options=options, extra=extra)
    return Recorder(path, config.joint_names, meta=meta, extra=extra)


class Tee:
    """Several recorders (e.g. a file and the live view) behind the one Recorder interface."""

    def __init__(self, *sinks: object):
        self.sinks = [s for s in sinks if s is not None]
        self.rows = 0

    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        self.rows += 1
        for s in self.sinks:
            s.record(t, target, cmd, meas, vel, err, cycle_s, overrun, fault, traj_t)  # type: ignore[attr-defined]

    def note(self, text: str) -> None:
        for s in self.sinks:
            s.note(text)  # type: ignore[attr-defined]

    def set_extra(self, values: Sequence[float]) -> None:
        for s in self.sinks:
            f = getattr(s, "set_extra", None)
            if f is not None:
                f(values)

    def close(self) -> None:
        for s in self.sinks:
            s.close()  # type: ignore[attr-defined]

    def __enter__(self) -> "Tee":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :class:`Recorder`. Malformed lines raise TrajectoryError(file, line).

    Only a regular file of at most :data:`~gimbalctl.files.MAX_RECORDING_BYTES` bytes is read.
    """
    p = Path(path)

    def error(message: str, *, line: int | None = None) -> TrajectoryError:
        return TrajectoryError(message if line else f"cannot read recording: {message}", file=str(p), line=line)

    data = read_user_bytes(str(p), what="recording", limit=MAX_RECORDING_BYTES, error=error)
    if data[:8] == b"\x89MCAP0\r\n":      # an MCAP recording (gimbalctl.mcap_log), whatever its name
        from .channels import require
        from .mcap_log import read_mcap
        require(("mcap",), f"{p}: reading an MCAP recording")
        return read_mcap(data, str(p))
    text = decode_utf8(data, what="recording", error=error)
    meta: dict[str, str] = {}
    header: list[str] | None = None
    rows: list[list[float]] = []
    faults: list[str] = []
    fault_times: list[float] = []
    for lineno, line in enumerate(iter_lines(text), start=1):
        if not line.strip():
            continue
        if line.startswith("#"):
            k, sep, v = line[1:].strip().partition(":")
            if sep:
                meta[unescape_line(k.strip())] = unescape_line(v.strip())
            continue
        try:
            cells = next(csv.reader([line]))
        except csv.Error as e:
            raise TrajectoryError(f"malformed CSV: {e}", file=str(p), line=lineno) from None
        if header is None:
            header = cells
            if "t_s" not in header or "err_deg" not in header:
                raise TrajectoryError("not a gimbalctl recording (expected a header with t_s and err_deg)",
                                      file=str(p), line=lineno)
            continue
        if len(cells) != len(header):
            raise TrajectoryError(f"expected {len(header)} columns, got {len(cells)}", file=str(p), line=lineno)
        try:
            rows.append([0.0 if h == "fault" else float(c) if c != "" else math.nan
                         for c, h in zip(cells, header)])
        except ValueError:
            raise TrajectoryError("non-numeric value", file=str(p), line=lineno) from None
        f = cells[header.index("fault")] if "fault" in header else ""
        if f:
            faults.append(unescape_line(f))
            fault_times.append(rows[-1][header.index("t_s")])
    if header is None:
        raise TrajectoryError("empty recording", file=str(p), line=1)
    a = np.array(rows, dtype=float).reshape(-1, len(header))
    return Recording({h: a[:, i] for i, h in enumerate(header) if h != "fault"}, meta, faults, fault_times)


def fault_marks(rec: Recording) -> list[tuple[float, str]]:
    """Where a plot marks the faults of ``rec``: (t_s, text) at the first cycle of each distinct fault
    in the fault column, and at the last cycle the ``# stopped:`` note of a run that a fault ended
    (unless the fault column said it there already)."""
    marks: list[tuple[float, str]] = []
    seen: set[str] = set()
    for t, f in zip(rec.fault_times, rec.faults):
        if f not in seen:
            seen.add(f)
            marks.append((float(t), f))
    stopped = rec.meta.get("stopped", "")
    said = bool(marks) and marks[-1][0] >= float(rec["t_s"][-1]) - 0.05 if len(rec) else True
    if stopped and stopped not in ("interrupted", "SIGTERM") and not said:
        marks.append((float(rec["t_s"][-1]), f"stopped: {stopped}"))
    return marks[:6]


def stateless_joints(rec: Recording, gimbal: "Gimbal") -> tuple[np.ndarray, np.ndarray] | None:
    """``(t_s, joints rad (N, 3))``: what a stateless Euler decomposition (each target on its own, as
    scipy's ``as_euler``) would command for the recording's targets; None without valid targets."""
    from . import so3

    tq = np.column_stack([rec[c] for c in ("target_qw", "target_qx", "target_qy", "target_qz")])
    ok = np.isfinite(tq).all(axis=1) & (np.abs(np.linalg.norm(tq, axis=1) - 1.0) < 1e-3)
    if not ok.any():
        return None
    theta = so3.quat_to_euler(tq[ok], gimbal.sequence)
    return rec["t_s"][ok], theta * np.asarray(gimbal.directions) + np.asarray(gimbal.zeros)  # joint = s·θ + z


def stateless_jump(rec: Recording, gimbal: "Gimbal") -> tuple[float, float, float] | None:
    """Where the stateless joints first differ from the commanded ones by more than 90° — the jump the
    continuous decomposition avoided: ``(t_s, difference deg, stateless angle deg)``, or None."""
    st = stateless_joints(rec, gimbal)
    if st is None:
        return None
    tt, q = st
    cmd = np.column_stack([np.interp(tt, rec["t_s"], rec[f"cmd_{n}_deg"]) for n in rec.joint_names])
    d = np.abs(np.degrees(q) - cmd).max(axis=1)
    if not (d > 90.0).any():
        return None
    k = int(np.argmax(d > 90.0))
    return float(tt[k]), float(d[k]), float(np.degrees(q[k]).max())


def _lock_overlay(ax: object, rec: Recording, names: Sequence[str], colors: Sequence[str], gimbal: "Gimbal") -> None:
    """Shade the gimbal-lock passages of the commanded joints and draw the stateless decomposition."""
    t = rec["t_s"]
    cmd = np.radians(np.column_stack([rec[f"cmd_{n}_deg"] for n in names]))
    near = np.degrees(gimbal.singularity_distance(cmd)) < LOCK_BAND_DEG
    from .kinematics.feasibility import true_runs

    for a, b in true_runs(near):                  # [a, b)
        ax.axvspan(t[a], t[b - 1], color="gold", alpha=0.35, zorder=0)   # type: ignore[attr-defined]
        ax.annotate(f"gimbal lock ±{LOCK_BAND_DEG:g}° (axes 1 and 3 align)", xy=(t[a], 1.0),  # type: ignore[attr-defined]
                    xycoords=("data", "axes fraction"), xytext=(2, -10), textcoords="offset points",
                    fontsize=7.5, color="darkgoldenrod")
    st = stateless_joints(rec, gimbal)
    if st is None:
        return
    tt, q = st
    for i, c in enumerate(colors):
        ax.plot(tt, np.degrees(q[:, i]), color=c, lw=0.7, alpha=0.5)   # type: ignore[attr-defined]
    ax.plot([], [], color="0.5", lw=0.7, label="thin: stateless Euler (scipy's as_euler)")  # type: ignore[attr-defined]
    jump = stateless_jump(rec, gimbal)
    if jump is not None:
        tk, dk, top = jump
        ax.annotate(f"stateless: a {dk:.0f}° jump at {tk:.2f} s\n(gimbalctl's joints stay continuous)",  # type: ignore[attr-defined]
                    xy=(tk, top), xytext=(0.52, 0.66), textcoords="axes fraction",
                    fontsize=7.5, color="0.25", arrowprops={"arrowstyle": "->", "color": "0.4", "lw": 0.8})


def _earth_overlay(ax: Any, rec: Recording) -> None:
    """A stabilised run's earth-frame error (payload vs earth target) on the error panel, its
    saturated and stale cycles marked (``stab_state``)."""
    t, ee = rec["t_s"], rec["earth_err_deg"]
    ok = np.isfinite(ee)
    if not ok.any():
        return
    state = rec["stab_state"] if "stab_state" in rec.columns else np.zeros_like(ee)
    run = ok & ((state == 0) | (state == 1))
    ax.plot(t[ok], ee[ok], color="tab:purple", lw=1.0, label="earth-frame error (payload vs earth target)")
    for code, color, what in ((1, "orange", "saturated"), (2, "crimson", "base attitude stale: holding")):
        m = state == code
        if m.any():
            ax.plot(t[m], ee[m], ".", ms=2.5, color=color, label=what)
    rms = float(np.sqrt(np.mean(ee[run] ** 2))) if run.any() else float("nan")
    ax.set_title(f"earth-frame error: RMS {rms:.2f}°, max {np.max(ee[run], initial=0):.2f}° "
                 f"(tracking error in the base frame: red)", fontsize=9)
    ax.legend(fontsize=7, loc="upper right", framealpha=0.9)


def recording_limits(rec: Recording) -> tuple[list[float] | None, str]:
    """The joint velocity limits (deg/s) of the config a recording names in its header (``config``:
    a shipped config of that name with the recording's joints), and where they come from; or None
    and why they are not known."""
    from .config import CONFIG_DIR, load_config
    from .errors import GimbalError

    name = rec.meta.get("config", "").strip()
    if not name:
        return None, "the recording names no config (plot --config C gives them)"
    for path in sorted(CONFIG_DIR.glob("*.toml")):
        try:
            cfg = load_config(path)
        except (GimbalError, OSError):
            continue
        if cfg.name == name and list(cfg.joint_names) == list(rec.joint_names):
            return [math.degrees(j.max_velocity) for j in cfg.joints], f"config {name}, named by the recording"
    return None, f"the recording's config {name!r} is not a shipped one (plot --config C gives them)"


LOCK_BAND_DEG = 5.0     # the plot shades where the commanded joints are this close to gimbal lock


def plot_recording(rec: Recording, out: str | Path, *, limits_deg_s: Sequence[float] | None = None,
                   title: str | None = None, gimbal: "Gimbal | None" = None) -> Path:
    """Commanded vs measured joints, orientation error, joint velocities vs limits → PNG (headless).

    ``limits_deg_s`` (per joint, ± dashed in its colour): None takes them from the config the recording
    names (:func:`recording_limits`); the velocity panel's title says when they are not known.

    With ``gimbal`` (the recording's), the joint panel also shades the passages within
    :data:`LOCK_BAND_DEG` of gimbal lock and shows, thin and grey, what a stateless Euler decomposition
    of the same targets would have commanded (``so3.quat_to_euler``, the numbers scipy's ``as_euler``
    gives): the jump at the lock that the continuous decomposition avoids."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("plotting needs matplotlib: .venv/bin/pip install -e '.[plot]'") from None
    t = rec["t_s"]
    names = rec.joint_names
    fig, axes = plt.subplots(3, 1, figsize=(10.5, 9), sharex=True)
    colors = ["tab:blue", "tab:orange", "tab:green"]
    for n, c in zip(names, colors):
        axes[0].plot(t, rec[f"cmd_{n}_deg"], color=c, lw=1.2, ls="--", label=f"{n} commanded")
        axes[0].plot(t, rec[f"meas_{n}_deg"], color=c, lw=1.0, label=f"{n} measured")
    if gimbal is not None and len(t) and len(names) == 3:
        _lock_overlay(axes[0], rec, names, colors, gimbal)
    axes[0].set_ylabel("joint angle [deg]")
    axes[1].plot(t, rec["err_deg"], color="tab:red", lw=1.0)
    e = rec["err_deg"]
    if "traj_t_s" in rec.columns and np.isfinite(rec["traj_t_s"]).any():
        e = e[np.isfinite(rec["traj_t_s"])]     # the trajectory part, as play's summary counts it
        span = rec["t_s"][np.isfinite(rec["traj_t_s"])]
        axes[1].axvspan(span.min(), span.max(), color="0.93", zorder=0)
        axes[1].annotate("trajectory part (grey)", xy=(span.min(), 1.0), xycoords=("data", "axes fraction"),
                         xytext=(3, -10), textcoords="offset points", fontsize=7.5, color="0.4")
    rms = float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")
    axes[1].set_ylabel("orientation error [deg]")
    axes[1].set_title(f"tracking error over the trajectory: RMS {rms:.2f}°, max {np.max(e, initial=0):.2f}°",
                      fontsize=9)
    if "earth_err_deg" in rec.columns:
        _earth_overlay(axes[1], rec)
    why = ""
    if limits_deg_s is None:
        limits_deg_s, why = recording_limits(rec)
    vmax_data = 0.0
    for i, (n, c) in enumerate(zip(names, colors)):
        v = rec[f"vel_{n}_deg_s"]
        axes[2].plot(t, v, color=c, lw=1.0, label=n)
        vmax_data = max(vmax_data, float(np.nanmax(np.abs(v), initial=0.0)))
    top = max(1.25 * vmax_data, 1.0)
    if limits_deg_s is not None:
        lims = [float(x) for x in limits_deg_s]
        top = max(top, 1.12 * max(lims, default=0.0))      # the limits in view: velocities against them
        period = 4.0 * len(lims)                           # equal limits: their dashes alternate, all seen
        for i, (lim, c) in enumerate(zip(lims, colors)):
            for sgn in (1, -1):
                axes[2].axhline(sgn * lim, color=c, lw=1.0, ls=(4.0 * i, (4.0, period - 4.0)),
                                label=f"{names[i]} limit ±{lim:g}°/s" if sgn > 0 else None)
        axes[2].set_title("joint velocities (solid) against their limits (dashed"
                          + (f"; {why})" if why else ")"), fontsize=9)
    else:
        axes[2].set_title(f"joint velocities; limits unknown: {why}", fontsize=9)
    axes[2].set_ylim(-top, top)
    axes[2].set_ylabel("joint velocity [deg/s]")
    axes[2].set_xlabel("time since the run began [s]")
    # legends beside the panels, where they hide nothing
    axes[0].legend(ncol=1, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), framealpha=0.9)
    axes[2].legend(ncol=1, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for k, (tf, text) in enumerate(fault_marks(rec)):
        for ax in axes:
            ax.axvline(tf, color="crimson", lw=1.2, ls="-", zorder=5)
        short = text if len(text) <= 70 else text[:67] + "…"
        axes[1].annotate(f"fault at {tf:.2f} s: {short}", xy=(tf, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(4, -12 - 11 * k), textcoords="offset points", fontsize=7.5, color="crimson",
                         ha="left" if tf < t[-1] * 0.6 else "right", va="top")
    fig.suptitle(title or rec.meta.get("trajectory", "gimbalctl recording"), fontsize=11)
    fig.tight_layout()
    out = Path(out)
    try:
        fig.savefig(out, dpi=90, bbox_inches="tight")   # the legends beside the panels included
    except OSError as e:
        raise InputError(f"{out}: cannot write plot: {e.strerror}") from None
    finally:
        plt.close(fig)
    return out

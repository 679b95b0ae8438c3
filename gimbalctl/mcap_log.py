"""MCAP recordings: every control cycle on the channels of :mod:`gimbalctl.channels`, and reading them back.

``--record run.mcap`` picks :class:`McapRecorder` (the same interface as the CSV
:class:`~gimbalctl.telemetry.Recorder`); Foxglove, the ``mcap`` tools and ``ros2 bag info`` open the file.
Each cycle writes one /gimbal/state, one /tf and one /gimbal/target message in the control loop (about as
much time as a CSV row: see ``benchmarks/bench_loop.py``); the scene goes once, at the first cycle.

Metadata records: ``gimbalctl`` (version, config name, trajectory or command, bus, joints, control rate),
``config`` (name, path and the TOML text), ``options`` (the command's options), and one ``note`` per note
(``text``: e.g. "stopped: interrupted"), also published as a /gimbal/log message.

:func:`read_mcap` turns a file back into a :class:`~gimbalctl.recording.Recording` with the CSV's column
names (``gimbalctl plot run.mcap``), using the ``mcap`` package's reader; a file cut short (the process was
killed) gives the cycles it holds.
"""
from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import __version__
from .channels import (STATE, STATE_MSG, STATE_SCHEMA_NAME, CycleEncoder, decode_state,
                       log_message, open_channels, require, scene_update)
from .config import GimbalConfig
from .errors import InputError, TrajectoryError
from .recording import Recording

__all__ = ["McapRecorder", "read_mcap", "MCAP_MAGIC", "CHUNK_BYTES", "MAX_CYCLES", "EXTRA"]

#: a stabilised run's extra columns (:data:`gimbalctl.telemetry.EARTH_COLUMNS`): one JSON message per
#: cycle that has them, ``{"cycle": n, "<column>": value, …}``
EXTRA = "/gimbal/earth"

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: uncompressed chunk size: zstd of a chunk this size takes a few 100 µs in the loop, once a second at 200 Hz
CHUNK_BYTES = 128 * 1024
#: the most cycles read back (about 14 h at 200 Hz): a small file cannot unpack into an endless one
MAX_CYCLES = 10_000_000
_MAX_RECORD = 64 * 1024 * 1024


class McapRecorder:
    """Writes every control cycle to an MCAP file. Use as a context manager (closing writes the summary).

    ``meta``: recording facts (config, trajectory/command, bus); ``options``: the command's options;
    ``rate_hz``: the control rate (commanded velocities). Angles in radians, times in seconds.
    """

    def __init__(self, path: str | Path, config: GimbalConfig, *, rate_hz: float,
                 meta: Mapping[str, str] | None = None, options: Mapping[str, object] | None = None,
                 extra: Sequence[str] = ()):
        fg, _ = require(("foxglove", "mcap"), f"{path}: an MCAP recording")
        self.path = Path(path)
        self.joint_names = config.joint_names
        self.rows = 0
        self._fg = fg
        self._config = config
        self._ctx = fg.Context()
        self._ch = open_channels(fg, self._ctx, config, {"source": "mcap"})
        opts = fg.mcap.MCAPWriteOptions(chunk_size=CHUNK_BYTES, compression_threads=0)
        try:
            self._writer: Any = fg.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx,
                                             writer_options=opts)
        except Exception as e:      # the SDK raises its own error types for I/O failures
            raise InputError(f"{self.path}: cannot write recording: {e}") from None
        self._enc = CycleEncoder(config, rate_hz)
        self.extra = tuple(extra)
        self._extra_row: Sequence[float] | None = None
        self._extra_ch = None if not self.extra else fg.Channel(
            EXTRA, schema={"type": "object", "properties": {"cycle": {"type": "integer"},
                                                            **{c: {"type": "number"} for c in self.extra}}},
            context=self._ctx)
        self._anchor: int | None = None
        self._prev: Sequence[float] | None = None
        info = {"version": __version__, "joints": ",".join(config.joint_names), "rate_hz": f"{rate_hz:g}",
                "sequence": config.sequence, **{str(k): str(v) for k, v in (meta or {}).items()}}
        self._writer.write_metadata("gimbalctl", info)
        self._writer.write_metadata("config", {"name": config.name, "path": str(config.source or ""),
                                               "toml": _config_text(config)})
        if options:
            self._writer.write_metadata("options", {str(k): str(v) for k, v in options.items()})

    def record(self, t: float, target: Sequence[float], cmd: Sequence[float], meas: Sequence[float],
               vel: Sequence[float], err: float, cycle_s: float, overrun: bool, fault: str = "",
               traj_t: float | None = None) -> None:
        """One cycle (the :class:`~gimbalctl.telemetry.Recorder` signature)."""
        if self._anchor is None:
            self._anchor = time.time_ns() - int(t * 1e9)
            self._ch.scene.log(scene_update(self._fg, self._config, self._anchor), log_time=self._anchor)
        ns = self._anchor + int(t * 1e9)
        enc, ch = self._enc, self._ch
        ch.state.log(enc.state(self.rows, t, traj_t, target, cmd, self._prev, meas, vel, err, cycle_s, overrun,
                               fault), log_time=ns)
        ch.tf.log(enc.tf(ns, meas, target), log_time=ns)
        ch.target.log(enc.target(ns, target), log_time=ns)
        if self._extra_row is not None and self._extra_ch is not None:
            self._extra_ch.log({"cycle": self.rows, **dict(zip(self.extra, map(float, self._extra_row)))},
                               log_time=ns)
            self._extra_row = None
        self._prev = cmd
        self.rows += 1

    def set_extra(self, values: Sequence[float]) -> None:
        """The extra columns' values for the next cycle (a /gimbal/earth message)."""
        self._extra_row = values

    def note(self, text: str) -> None:
        """A note (e.g. how the run stopped): a ``note`` metadata record and a /gimbal/log message."""
        if self._writer is None:
            return
        ns = time.time_ns()
        self._writer.write_metadata("note", {"text": text})
        self._ch.log.log(log_message(self._fg, ns, text, warning=text.startswith("stopped")), log_time=ns)

    @property
    def context(self) -> Any:
        """The foxglove Context its channels are in (the camera feed adds /gimbal/camera to it)."""
        return self._ctx

    def close(self) -> None:
        """Finish the file (summary, indexes); idempotent."""
        if self._writer is not None:
            w, self._writer = self._writer, None
            w.close()

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _config_text(config: GimbalConfig) -> str:
    if not config.source:
        return ""
    try:
        return Path(config.source).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""


# --------------------------------------------------------------------------- reading

def read_mcap(data: bytes, name: str) -> Recording:
    """The /gimbal/state messages of an MCAP file's bytes as a Recording with the CSV's columns (degrees);
    ``meta``: the ``gimbalctl`` metadata plus each note's "key: value". ``name`` names the file in errors."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    def error(msg: str) -> TrajectoryError:
        return TrajectoryError(f"cannot read recording: {msg}", file=name)

    schemas: dict[int, Schema] = {}
    state_ids: set[int] = set()
    extra_ids: set[int] = set()
    extra: list[dict[str, Any]] = []
    joints: list[str] | None = None
    meta: dict[str, str] = {}
    rows: list[dict[str, Any]] = []
    reader = StreamReader(io.BytesIO(data), record_size_limit=_MAX_RECORD)
    try:
        for rec in reader.records:
            if isinstance(rec, Message):
                if rec.channel_id in state_ids:
                    if len(rows) >= MAX_CYCLES:
                        raise error(f"more than {MAX_CYCLES} cycles, the most a recording may have")
                    rows.append(decode_state(rec.data))
                elif rec.channel_id in extra_ids and len(extra) < MAX_CYCLES:
                    extra.append(json.loads(rec.data))
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and rec.topic == STATE:
                s = schemas.get(rec.schema_id)
                if s is None or s.name != STATE_SCHEMA_NAME or s.data.decode("utf-8", "replace") != STATE_MSG:
                    raise error(f"{STATE} has another schema than this gimbalctl's {STATE_SCHEMA_NAME}")
                state_ids.add(rec.id)
                joints = rec.metadata.get("joints", "").split(",")
            elif isinstance(rec, Channel) and rec.topic == EXTRA:
                extra_ids.add(rec.id)
            elif isinstance(rec, Metadata):
                if rec.name == "gimbalctl":
                    meta.update(rec.metadata)
                elif rec.name == "note":
                    k, sep, v = rec.metadata.get("text", "").partition(":")
                    if sep:
                        meta[k.strip()] = v.strip()
    except EndOfFile:
        pass        # cut short (the process was killed): keep the cycles read
    except TrajectoryError:
        raise
    except (McapError, ValueError, KeyError, IndexError, OverflowError, MemoryError) as e:
        raise error(f"not a valid MCAP file ({type(e).__name__}: {e})") from None
    if joints is None:
        raise error(f"no {STATE} channel: not a gimbalctl recording")
    if len(joints) != 3:
        raise error(f"{STATE}: expected three joint names in the channel metadata, got {joints!r}")
    cols = _columns(rows, joints)
    try:
        _extra_columns(cols, extra, len(rows))
    except (TypeError, ValueError, KeyError, AttributeError) as e:
        raise error(f"{EXTRA}: malformed message ({type(e).__name__}: {e})") from None
    return Recording(cols, meta, [r["fault"] for r in rows if r["fault"]])


def _extra_columns(cols: dict[str, np.ndarray], extra: list[dict[str, Any]], n: int) -> None:
    """The /gimbal/earth messages as columns (NaN on cycles without one)."""
    for m in extra:
        k = int(m["cycle"])
        if not 0 <= k < n:
            continue
        for name, v in m.items():
            if name != "cycle":
                cols.setdefault(name, np.full(n, np.nan))[k] = float(v)


def _columns(rows: list[dict[str, Any]], joints: Sequence[str]) -> dict[str, np.ndarray]:
    """STATE_FIELDS → the CSV's column names (and the extra per-joint columns MCAP carries)."""
    n = len(rows)
    cols: dict[str, np.ndarray] = {}

    def col(field: str) -> np.ndarray:
        return np.fromiter((r[field] for r in rows), dtype=float, count=n)

    def per_joint(field: str) -> np.ndarray:
        return np.array([r[field] for r in rows], dtype=float).reshape(n, -1)

    cols["t_s"], cols["traj_t_s"] = col("t_s"), col("traj_t_s")
    q = per_joint("target_q")
    for i, c in enumerate("wxyz"):
        cols[f"target_q{c}"] = q[:, i]
    for field, fmt in (("cmd_deg", "cmd_{}_deg"), ("meas_deg", "meas_{}_deg"), ("vel_deg_s", "vel_{}_deg_s"),
                       ("cmd_vel_deg_s", "cmd_vel_{}_deg_s"), ("margin_deg", "margin_{}_deg"),
                       ("speed_margin_deg_s", "speed_margin_{}_deg_s")):
        a = per_joint(field)
        for i, j in enumerate(joints):
            cols[fmt.format(j)] = a[:, i]
    cols["err_deg"], cols["cycle_us"], cols["overrun"] = col("err_deg"), col("cycle_us"), col("overrun")
    return cols

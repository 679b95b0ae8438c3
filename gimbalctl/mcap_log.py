"""MCAP recordings: every control cycle on the channels of :mod:`gimbalctl.channels`, and reading them back.

``--record run.mcap`` picks :class:`McapRecorder` (the same interface as the CSV
:class:`~gimbalctl.telemetry.Recorder`); Foxglove, the ``mcap`` tools and ``ros2 bag info`` open the file.
Each cycle writes one /gimbal/state, one /tf and one /gimbal/target message in the control loop (about as
much time as a CSV row: see ``benchmarks/bench_loop.py``); the scene goes once, at the first cycle.
/gimbal/state carries ``src_t_s`` as the CSV does: the file's time of the pose played (the session sets
:attr:`McapRecorder.source_time` for each plan), beside the played, possibly retimed or eased ``traj_t_s``.

A failed write (a full disk, a removed drive) raises :class:`~gimbalctl.errors.RecordingError` from the
cycle that finds it, as the CSV recorder does: the SDK writes through a file object of this module that
keeps the error (the SDK itself only logs it). The file is then cut after its last whole record and
finished (a data end and a footer without a summary), so the ``mcap`` reader opens the cycles written
before; the error says when that was not possible.

Metadata records: ``gimbalctl`` (version, config name, trajectory or command, bus, joints, control rate),
``config`` (name, path and the TOML text), ``options`` (the command's options), and one ``note`` per note
(``text``: e.g. "stopped: interrupted"), also published as a /gimbal/log message.

:func:`read_mcap` turns a file back into a :class:`~gimbalctl.recording.Recording` with the CSV's column
names (``gimbalctl plot run.mcap``), using the ``mcap`` package's reader; a file cut short (the process was
killed, or a write failed) gives the cycles it holds, and one made before ``src_t_s`` existed reads back
without that column.
"""
from __future__ import annotations

import io
import json
import logging
import os
import struct
import time
from pathlib import Path
from typing import Any, BinaryIO, Callable, Mapping, Sequence

import numpy as np

from . import __version__
from .channels import (STATE, STATE_FIELDS, STATE_LAYOUTS, STATE_SCHEMA_NAME, CycleEncoder, decode_state,
                       log_message, open_channels, require, scene_update)
from .config import GimbalConfig
from .errors import InputError, RecordingError, TrajectoryError
from .recording import Recording

__all__ = ["McapRecorder", "read_mcap", "finish_cut", "MCAP_MAGIC", "CHUNK_BYTES", "MAX_CYCLES", "EXTRA"]

#: a stabilised run's extra columns (:data:`gimbalctl.telemetry.EARTH_COLUMNS`): one JSON message per
#: cycle that has them, ``{"cycle": n, "<column>": value, …}``
EXTRA = "/gimbal/earth"

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: uncompressed chunk size: zstd of a chunk this size takes a few 100 µs in the loop, once a second at 200 Hz
CHUNK_BYTES = 128 * 1024
#: the most cycles read back (about 14 h at 200 Hz): a small file cannot unpack into an endless one
MAX_CYCLES = 10_000_000
_MAX_RECORD = 64 * 1024 * 1024
# MCAP record opcodes and the records that finish a data section without a summary (crc 0: not computed)
_CHUNK, _DATA_END, _FOOTER = 0x06, 0x0F, 0x02
_TAIL = struct.pack("<BQI", _DATA_END, 4, 0) + struct.pack("<BQQQI", _FOOTER, 20, 0, 0, 0) + MCAP_MAGIC
_SDK_LOGGER = "foxglove.log_sink_set"     # where the SDK logs a message it could not write


def _open_file(path: Path) -> BinaryIO:
    """The recording's file, unbuffered: each write of the SDK reaches the OS (and fails) at once."""
    return open(path, "wb", buffering=0)


class _Output(io.RawIOBase):
    """The file object the SDK writes the recording to: keeps the first failure in ``error`` (the SDK
    only logs it) for the control loop to raise, whichever thread's message (e.g. the camera's) hit it."""

    def __init__(self, f: BinaryIO):
        super().__init__()
        self.file = f
        self.error: OSError | None = None
        logging.getLogger(_SDK_LOGGER).addFilter(self._quiet)

    def _quiet(self, record: logging.LogRecord) -> bool:
        """Drop the SDK's log lines about this file's failure (with a traceback): RecordingError says it."""
        return self.error is None or "McapError" not in record.getMessage()

    def _guard(self, op: Callable[..., Any], *args: Any) -> Any:
        try:
            return op(*args)
        except OSError as e:
            if self.error is None:
                self.error = e
            raise

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b: Any) -> int:  # type: ignore[override]
        return self._guard(self.file.write, b)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._guard(self.file.seek, offset, whence)

    def tell(self) -> int:
        return self._guard(self.file.tell)

    def flush(self) -> None:
        if not self.file.closed:
            self._guard(self.file.flush)

    def close(self) -> None:
        """The SDK's close: the file stays open (the recorder may have to finish it); :meth:`release`."""
        super().close()

    def release(self) -> None:
        """Close the file."""
        logging.getLogger(_SDK_LOGGER).removeFilter(self._quiet)
        try:
            self.file.close()
        finally:
            super().close()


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
        #: trajectory time → the file's time from its first sample (set by the session for each plan)
        self.source_time: Callable[[float], float] | None = None
        opts = fg.mcap.MCAPWriteOptions(chunk_size=CHUNK_BYTES, compression_threads=0)
        try:
            self._out = _Output(_open_file(self.path))
        except OSError as e:
            raise InputError(f"{self.path}: cannot write recording: {e.strerror or e}") from None
        self._writer: Any = None
        self._pending: RecordingError | None = None     # a failure found outside a cycle, raised at the next
        try:
            self._writer = fg.open_mcap(self._out, context=self._ctx, writer_options=opts)
            self._start(config, rate_hz, meta, options)
        except Exception as e:      # the SDK raises its own error types (RuntimeError) for I/O failures
            if self._writer is not None:
                try:
                    self._writer.close()
                except Exception:   # noqa: BLE001 - the error below says what failed
                    pass
            self._out.release()
            why = self._out.error.strerror or self._out.error if self._out.error is not None else e
            raise InputError(f"{self.path}: cannot write recording: {why}") from None
        self._enc = CycleEncoder(config, rate_hz)
        self.extra = tuple(extra)
        self._extra_row: Sequence[float] | None = None
        self._extra_ch = None if not self.extra else fg.Channel(
            EXTRA, schema={"type": "object", "properties": {"cycle": {"type": "integer"},
                                                            **{c: {"type": "number"} for c in self.extra}}},
            context=self._ctx)
        self._anchor: int | None = None
        self._prev: Sequence[float] | None = None

    def _start(self, config: GimbalConfig, rate_hz: float, meta: Mapping[str, str] | None,
               options: Mapping[str, object] | None) -> None:
        """The metadata records written before the first cycle."""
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
        """One cycle (the :class:`~gimbalctl.telemetry.Recorder` signature). A failed write raises
        :class:`~gimbalctl.errors.RecordingError` once; the recorder then writes nothing more."""
        if self._writer is None:
            self.rows += 1
            if self._pending is not None:
                e, self._pending = self._pending, None
                raise e
            return
        if self._anchor is None:
            self._anchor = time.time_ns() - int(t * 1e9)
            self._ch.scene.log(scene_update(self._fg, self._config, self._anchor), log_time=self._anchor)
        ns = self._anchor + int(t * 1e9)
        enc, ch = self._enc, self._ch
        src = None if traj_t is None else traj_t if self.source_time is None else self.source_time(traj_t)
        ch.state.log(enc.state(self.rows, t, traj_t, target, cmd, self._prev, meas, vel, err, cycle_s, overrun,
                               fault, src), log_time=ns)
        ch.tf.log(enc.tf(ns, meas, target), log_time=ns)
        ch.target.log(enc.target(ns, target), log_time=ns)
        if self._extra_row is not None and self._extra_ch is not None:
            self._extra_ch.log({"cycle": self.rows, **dict(zip(self.extra, map(float, self._extra_row)))},
                               log_time=ns)
            self._extra_row = None
        self._prev = cmd
        self.rows += 1
        if self._out.error is not None:     # this cycle's write, or another thread's (the camera's), failed
            raise self._failed()

    def set_extra(self, values: Sequence[float]) -> None:
        """The extra columns' values for the next cycle (a /gimbal/earth message)."""
        self._extra_row = values

    def note(self, text: str) -> None:
        """A note (e.g. how the run stopped): a ``note`` metadata record and a /gimbal/log message. A failed
        write here is raised by the next :meth:`record` or :meth:`close` (a note is written while the run
        is stopping, which must go on)."""
        if self._writer is None:
            return
        ns = time.time_ns()
        try:
            self._writer.write_metadata("note", {"text": text})
            self._ch.log.log(log_message(self._fg, ns, text, warning=text.startswith("stopped")), log_time=ns)
        except RuntimeError as e:   # the SDK's error for a failed write (the file's own error is kept)
            if self._out.error is None:
                raise
        if self._out.error is not None:
            self._pending = self._failed()

    def _failed(self) -> RecordingError:
        """After a failed write: stop writing, make what the file holds a readable MCAP file (see
        :func:`finish_cut`) and return the RecordingError that says so."""
        w, self._writer = self._writer, None
        err = self._out.error
        try:
            w.close()               # detaches the file from the context; the failed writer raises
        except Exception:           # noqa: BLE001 - the write error is the one to report
            pass
        try:
            self._out.release()
        except OSError:
            pass
        try:
            end_ns = finish_cut(self.path)
            kept = ("no whole chunk of cycles had reached the file (it holds the metadata)" if end_ns is None
                    else "the cycles written before are kept" if self._anchor is None
                    else f"the cycles up to t_s = {max(end_ns - self._anchor, 0) / 1e9:.3f} s are kept")
            kept += " (a finished MCAP file without an index: gimbalctl plot and MCAP readers read it)"
        except OSError as e2:
            kept = (f"the file could not be finished ({e2.strerror or e2}): gimbalctl plot reads the whole "
                    "records it holds, other MCAP readers may refuse it (no footer)")
        why = (err.strerror or str(err)) if err is not None else "unknown error"
        e = RecordingError(f"recording {self.path}: write failed after {self.rows} cycles ({why}); "
                           f"the run stopped, {kept}")
        e.__cause__ = err
        return e

    @property
    def context(self) -> Any:
        """The foxglove Context its channels are in (the camera feed adds /gimbal/camera to it)."""
        return self._ctx

    def close(self) -> None:
        """Finish the file (summary, indexes); idempotent. Raises RecordingError when that write fails,
        or when a failure found by :meth:`note` was not raised yet."""
        if self._writer is not None:
            try:
                self._writer.close()
            except RuntimeError:
                if self._out.error is None:
                    raise
            if self._out.error is not None:
                self._pending = self._failed()
            else:
                self._writer = None
                self._out.release()
        if self._pending is not None:
            e, self._pending = self._pending, None
            raise e

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _whole_records(read: Callable[[int, int], bytes], size: int) -> tuple[int, int | None, bool]:
    """Walk an MCAP file's records (after its magic) by their headers, without reading their bodies: the
    offset after the last whole record before a data end or footer, the largest message end time of the
    chunks up to there (ns; None without a chunk), and whether the walk ended at a record cut short (one
    running past ``size``, e.g. the chunk the SDK was writing, whose length is still a placeholder) rather
    than at a data end, a footer or bytes that are no record. ``read(offset, n)``."""
    off, end_ns = len(MCAP_MAGIC), None
    while True:
        if off + 9 > size:
            return off, end_ns, off < size
        head = read(off, 25)
        op, n = head[0], struct.unpack_from("<Q", head, 1)[0]
        if not 0x01 <= op <= 0x0F or op in (_DATA_END, _FOOTER):
            return off, end_ns, False
        if n > size - off - 9:
            return off, end_ns, True
        if op == _CHUNK and n >= 16 and len(head) >= 25:
            t = struct.unpack_from("<Q", head, 17)[0]
            end_ns = t if end_ns is None else max(end_ns, t)
        off += 9 + n


def finish_cut(path: str | Path) -> int | None:
    """Make the MCAP file at ``path`` readable after a failed write: cut it after its last whole record and
    close its data section (a data end, a footer without a summary, the magic), which the ``mcap`` readers
    read from the start. Returns the last message time of the chunks kept (ns; None without one); raises
    OSError when the file cannot be cut or written (or nothing to keep reached it: not even the magic)."""
    fd = os.open(path, os.O_RDWR)
    try:
        size = os.fstat(fd).st_size
        if size < len(MCAP_MAGIC) or os.pread(fd, len(MCAP_MAGIC), 0) != MCAP_MAGIC:
            raise OSError("nothing readable reached the file")
        end, end_ns, _ = _whole_records(lambda o, n: os.pread(fd, n, o), size)
        os.ftruncate(fd, end)
        tail, pos = _TAIL, end
        while tail:
            k = os.pwrite(fd, tail, pos)
            tail, pos = tail[k:], pos + k
        return end_ns
    finally:
        os.close(fd)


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
    state_ids: dict[int, Sequence[tuple[str, str, int]]] = {}      # channel id → its GimbalState layout
    extra_ids: set[int] = set()
    extra: list[dict[str, Any]] = []
    joints: list[str] | None = None
    meta: dict[str, str] = {}
    rows: list[dict[str, Any]] = []
    layout: Sequence[tuple[str, str, int]] = ()
    m = len(MCAP_MAGIC)
    if data[:m] == MCAP_MAGIC and (len(data) < 2 * m or not data.endswith(MCAP_MAGIC)):
        # not finished (the process was killed): up to its last whole record (the chunk being written
        # when it stopped has a placeholder length)
        end, _, cut = _whole_records(lambda o, n: data[o:o + n], len(data))
        if cut:
            data = data[:end]
    reader = StreamReader(io.BytesIO(data), record_size_limit=_MAX_RECORD)
    try:
        for rec in reader.records:
            if isinstance(rec, Message):
                fields = state_ids.get(rec.channel_id)
                if fields is not None:
                    if len(rows) >= MAX_CYCLES:
                        raise error(f"more than {MAX_CYCLES} cycles, the most a recording may have")
                    rows.append(decode_state(rec.data, fields))
                elif rec.channel_id in extra_ids and len(extra) < MAX_CYCLES:
                    extra.append(json.loads(rec.data))
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and rec.topic == STATE:
                s = schemas.get(rec.schema_id)
                fields = None if s is None or s.name != STATE_SCHEMA_NAME else \
                    STATE_LAYOUTS.get(s.data.decode("utf-8", "replace"))
                if fields is None or (layout and fields != layout):
                    raise error(f"{STATE} has another schema than this gimbalctl's {STATE_SCHEMA_NAME}")
                state_ids[rec.id] = layout = fields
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
    if joints is None and "joints" in meta and "version" in meta:
        joints, layout = meta["joints"].split(","), STATE_FIELDS    # ours, cut before its first cycle
    if joints is None:
        raise error(f"no {STATE} channel: not a gimbalctl recording")
    if len(joints) != 3:
        raise error(f"{STATE}: expected three joint names in the channel metadata, got {joints!r}")
    cols = _columns(rows, joints, {f[0] for f in layout})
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


def _columns(rows: list[dict[str, Any]], joints: Sequence[str], fields: set[str]) -> dict[str, np.ndarray]:
    """STATE_FIELDS → the CSV's column names (and the extra per-joint columns MCAP carries); ``fields``: the
    layout's (``src_t_s`` only where the recording has it)."""
    n = len(rows)
    cols: dict[str, np.ndarray] = {}

    def col(field: str) -> np.ndarray:
        return np.fromiter((r[field] for r in rows), dtype=float, count=n)

    def per_joint(field: str) -> np.ndarray:
        return np.array([r[field] for r in rows], dtype=float).reshape(n, 4 if field == "target_q" else 3)

    cols["t_s"], cols["traj_t_s"] = col("t_s"), col("traj_t_s")
    if "src_t_s" in fields:
        cols["src_t_s"] = col("src_t_s")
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

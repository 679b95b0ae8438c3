"""The control loop's own cost per cycle (bus calls excluded), and the rate it reaches on the emulator.

1. Loop cost: gimbalctl's Controller playing a trajectory (spline evaluation,
   continuity-aware decomposition with the lead's two extra solves, limit
   clamp, tick conversion, fault check, tracking error, recording) on a bus
   whose hooks do nothing, beside the loop people write today: scipy's
   ``Rotation.from_quat(q).as_euler(seq)`` per cycle plus the same tick
   conversion (stateless, no limits, no continuity). Target: ≤ 50 µs per cycle.
2. Rate on the emulator: ``gimbalctl emulate`` in another process, the
   Controller on ``dxl://<pty>`` asking for 1 kHz: achieved rate, overruns,
   median and p99 cycle time.

3. Tracking: a 30°, 1 Hz sine per axis on sim://, the naive loop (no lead) vs the lead.
4. Live view and MCAP (needs gimbalctl[view]): the loop cost of item 1 with ``--view`` and no client
   (goal: within 5 µs of the bare loop), with one WebSocket client subscribed to every channel, with
   an MCAP recording vs a CSV one (and the longest MCAP cycle: a chunk compressed); a 1 kHz loop paced
   to the wall clock with a client (rate, overruns, frames published vs dropped); and the file size per
   hour at 200 Hz of both formats, from a sim:// run of lock-pass.

Run: ``.venv/bin/python benchmarks/bench_loop.py`` (about 45 s). Medians of repeats.
"""
from __future__ import annotations

import math
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

import warnings

import numpy as np

from gimbalctl import so3
from gimbalctl.bus import Clock, ServoBus, open_bus, rad_to_ticks
from gimbalctl.sources import SplineSource
from gimbalctl.config import default_config_path, load_config
from gimbalctl.controller import Controller, ControllerOptions
from gimbalctl.kinematics import Gimbal
from gimbalctl.telemetry import Recorder
from gimbalctl.trajectory import read_trajectory

REPO = Path(__file__).resolve().parent.parent
CFG = load_config(default_config_path())


class FreeClock(Clock):
    """Time advances only when slept: the loop runs flat out."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)

    @property
    def realtime(self) -> bool:
        return False


class NullBus(ServoBus):
    """A bus whose hooks cost nothing: reads echo the last goal."""

    scheme = "null"

    def __init__(self, config):
        super().__init__(config)
        self._ticks = [2048, 2048, 2048]
        self._clock = FreeClock()

    def _open(self): pass
    def _close(self): pass
    def _set_torque(self, on): pass
    def _write_goal_ticks(self, ticks): self._ticks = list(ticks)
    def _read_raw(self): return self._ticks, (0, 0, 0), (0, 0, 0), self._clock.t
    def _read_reg(self, i, a, s): return 0
    def _write_reg(self, i, a, s, v): pass
    def _reboot(self, i): pass

    @property
    def clock(self):
        return self._clock


def loop_cost(record: bool | object) -> float:
    """µs per cycle of lock-pass at 1 kHz on the null bus; ``record``: True (CSV), False, or a recorder."""
    traj = read_trajectory(REPO / "trajectories" / "lock-pass.csv")
    g = Gimbal.from_config(CFG)
    bus = NullBus(CFG).open()
    rec = record if not isinstance(record, bool) else \
        Recorder("/tmp/bench_loop_rec.csv" if record else None, CFG.joint_names)
    ctl = Controller(bus, g, ControllerOptions(rate_hz=1000, settle_s=0), rec)
    src = SplineSource(traj.spline("rest"), traj.start, traj.duration)
    t0 = time.perf_counter()
    res = ctl.run(src)
    wall = time.perf_counter() - t0
    return wall / res.cycles * 1e6


def naive_cost(n: int = 8500) -> float:
    """scipy per cycle: what a hand-written loop does (stateless as_euler, ticks, no limits/continuity)."""
    from scipy.spatial.transform import Rotation

    traj = read_trajectory(REPO / "trajectories" / "lock-pass.csv")
    f = traj.spline("rest").orientation_scalar
    bus = NullBus(CFG).open()
    t0 = time.perf_counter()
    for k in range(n):
        q = f(traj.start + k * 0.001)
        e = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX")
        ticks = [rad_to_ticks(float(x)) for x in e]
        bus._write_goal_ticks(ticks)
        bus._read_raw()
    return (time.perf_counter() - t0) / n * 1e6


def emulator_rate(seconds: float = 5.0, rate: float = 1000.0) -> dict[str, float]:
    exe = str(Path(sys.executable).parent / "gimbalctl")
    emu = subprocess.Popen([exe, "emulate"], stdout=subprocess.PIPE, text=True)
    try:
        port = emu.stdout.readline().strip()
        cycles: list[float] = []

        class Src:
            duration = seconds

            def target(self, t):
                return so3.scalar.euler_to_quat((0.3 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.0), "ZYX")

        g = Gimbal.from_config(CFG)
        with open_bus(f"dxl://{port}", CFG) as bus:
            ctl = Controller(bus, g, ControllerOptions(rate_hz=rate, settle_s=0))
            orig = ctl._cycle

            def timed(*a, **k):
                t = time.perf_counter()
                r = orig(*a, **k)
                cycles.append(time.perf_counter() - t)
                return r
            ctl._cycle = timed
            res = ctl.run(Src())
        c = np.array(cycles[100:]) * 1e6
        return {"rate": res.cycles / res.duration, "overruns": res.overruns, "cycles": res.cycles,
                "p50": float(np.median(c)), "p99": float(np.percentile(c, 99))}
    finally:
        emu.terminate()
        emu.wait(5)


def tracking(rate: float = 200.0) -> list[tuple[str, float, float, float, float]]:
    """RMS/max orientation error on a 30°, 1 Hz sine per joint axis, naive (no lead) vs the lead, sim://."""
    g = Gimbal.from_config(CFG)
    out = []
    for axis, name in enumerate(("yaw", "pitch", "roll")):

        class Sine:
            duration = 5.0

            def target(self, t, axis=axis):
                a = [0.0, 0.0, 0.0]
                a[axis] = math.radians(30) * math.sin(2 * math.pi * t)
                return so3.scalar.euler_to_quat(tuple(a), "ZYX")

        r = {}
        for lead in ("off", "auto"):
            with open_bus("sim://", CFG) as bus:
                r[lead] = Controller(bus, g, ControllerOptions(rate_hz=rate, lead=lead, settle_s=0)).run(Sine())
        out.append((name, r["off"].rms_error_deg, r["off"].max_error_deg, r["auto"].rms_error_deg,
                    r["auto"].max_error_deg))
    return out


class WallClock(Clock):
    """The null bus paced to the wall clock (as on hardware, without bus I/O)."""

    def now(self) -> float:
        return time.perf_counter()

    t = property(now)       # what NullBus stamps a read with

    def sleep_until(self, t: float) -> None:
        while True:
            d = t - time.perf_counter()
            if d <= 0:
                return
            time.sleep(d if d < 0.002 else d - 0.0005)

    @property
    def realtime(self) -> bool:
        return True


class ViewClient:
    """A Foxglove WebSocket client in its own thread, subscribed to every channel, counting messages."""

    def __init__(self, port: int):
        import threading
        self.port = port
        self.messages = 0
        self.subscribed = threading.Event()
        self.thread = threading.Thread(target=self._main, daemon=True)
        self.thread.start()
        if not self.subscribed.wait(10):
            raise RuntimeError("the view client did not subscribe")

    def _main(self) -> None:
        import asyncio
        import json

        import websockets

        async def run() -> None:
            async with websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"],
                                          max_size=None) as ws:
                chans: list[dict] = []
                while len(chans) < 5:
                    m = json.loads(await ws.recv())
                    if m.get("op") == "advertise":
                        chans += m["channels"]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i, "channelId": c["id"]} for i, c in enumerate(chans)]}))
                self.subscribed.set()
                try:
                    while True:
                        if isinstance(await ws.recv(), bytes):
                            self.messages += 1
                except websockets.ConnectionClosed:
                    pass

        asyncio.run(run())


def _view(client: bool):
    from gimbalctl.view import LiveView, ViewOptions

    v = LiveView(CFG, ViewOptions(port=0), rate_hz=1000)
    if client:
        ViewClient(v.port)
        v.wait_for_client(10)
    return v


def view_costs() -> dict[str, float]:
    """Loop cost (µs/cycle, medians of 7, interleaved so machine load hits every variant alike)."""
    from gimbalctl.mcap_log import McapRecorder

    variants = {"bare": lambda: False, "view, no client": lambda: _view(False),
                "view, one client": lambda: _view(True), "CSV recording": lambda: True,
                "MCAP recording": lambda: McapRecorder("/tmp/bench_loop_rec.mcap", CFG, rate_hz=1000)}
    runs: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(7):
        for k, make in variants.items():
            runs[k].append(loop_cost(make()))
    return {k: statistics.median(v) for k, v in runs.items()}


def mcap_spikes(n: int = 20000) -> tuple[float, float, float]:
    """McapRecorder.record alone: median, p99.9 and max µs (the max is a chunk being compressed)."""
    from gimbalctl.mcap_log import McapRecorder

    g = Gimbal.from_config(CFG)
    rec = McapRecorder("/tmp/bench_loop_rec.mcap", CFG, rate_hz=200)
    d = np.empty(n)
    for i in range(n):
        t = i * 0.005
        q = (0.5 * math.sin(t), 0.3 * math.cos(t), 0.1 * math.sin(3 * t))
        tgt = g.fk_quat_scalar(q)
        t0 = time.perf_counter()
        rec.record(t, tgt, q, q, (0.1, 0.2, 0.3), 0.001, 1e-5, False, "", t)
        d[i] = time.perf_counter() - t0
    rec.close()
    d *= 1e6
    return float(np.median(d)), float(np.percentile(d, 99.9)), float(d.max())


def paced_with_client(seconds: float = 3.0, rate: float = 1000.0) -> dict[str, float]:
    """A 1 kHz loop on the null bus paced to the wall clock, with and without a subscribed client."""
    out = {}
    for label, client in (("no view", None), ("view + client", True)):
        class Sine:
            duration = seconds

            def target(self, t):
                return so3.scalar.euler_to_quat((0.3 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.0), "ZYX")

        bus = NullBus(CFG).open()
        bus._clock = WallClock()
        view = _view(True) if client else None
        ctl = Controller(bus, Gimbal.from_config(CFG), ControllerOptions(rate_hz=rate, settle_s=0), view)
        res = ctl.run(Sine())
        out[label] = {"rate": res.cycles / res.duration, "overruns": res.overruns, "cycles": res.cycles,
                      "published": view.published if view else 0}
    return out


def file_sizes() -> dict[str, float]:
    """MB per hour at 200 Hz of CSV and MCAP, from a sim:// run of lock-pass at 200 Hz."""
    from gimbalctl.mcap_log import McapRecorder

    traj = read_trajectory(REPO / "trajectories" / "lock-pass.csv")
    out = {}
    for ext in ("csv", "mcap"):
        path = Path(f"/tmp/bench_loop_size.{ext}")
        rec = (McapRecorder(path, CFG, rate_hz=200) if ext == "mcap"
               else Recorder(path, CFG.joint_names, meta={"config": CFG.name}))
        with open_bus("sim://", CFG) as bus:
            res = Controller(bus, Gimbal.from_config(CFG), ControllerOptions(rate_hz=200), rec).run(
                SplineSource(traj.spline("rest"), traj.start, traj.duration))
        out[ext] = path.stat().st_size / res.cycles * 200 * 3600 / 1e6
    return out


def view_rows() -> None:
    try:
        import foxglove  # noqa: F401
        import websockets  # noqa: F401
    except ImportError:
        print("  live view / MCAP: skipped (pip install 'gimbalctl[view]' websockets)")
        return
    c = view_costs()
    b = c["bare"]
    print("  live view and MCAP (loop cost per cycle as in the first row, medians of 7 interleaved runs):")
    for k in ("view, no client", "view, one client", "CSV recording", "MCAP recording"):
        print(f"    {k:17s} {c[k]:6.1f} µs   ({c[k] - b:+5.1f} µs vs the bare loop's {b:.1f} µs)"
              + ("   goal ≤ +5 µs" if k == "view, no client" else ""))
    m50, m999, mmax = mcap_spikes()
    print(f"    MCAP record() alone: median {m50:.1f} µs, p99.9 {m999:.0f} µs, max {mmax:.0f} µs "
          f"(a {128} KiB chunk compressed in the loop about once a second at 200 Hz)")
    p = paced_with_client()
    a, v = p["no view"], p["view + client"]
    print(f"    1 kHz paced to the wall clock, 3 s: without view {a['rate']:.0f} Hz, {a['overruns']} overruns; "
          f"view + one client {v['rate']:.0f} Hz, {v['overruns']} overruns, {v['published']} frames published, "
          f"{v['cycles'] - v['published']} cycles dropped by the publisher")
    s = file_sizes()
    print(f"    file size per hour at 200 Hz: CSV {s['csv']:.0f} MB, MCAP {s['mcap']:.0f} MB "
          f"(state + /tf + target every cycle, zstd chunks)")


def main() -> None:
    warnings.filterwarnings("ignore", message="Gimbal lock detected")
    print("gimbalctl control-loop benchmark (medians of 5 runs)")
    ours = statistics.median(loop_cost(False) for _ in range(5))
    ours_rec = statistics.median(loop_cost(True) for _ in range(5))
    peer = statistics.median(naive_cost() for _ in range(5))
    print(f"  loop cost per cycle, no bus I/O:   gimbalctl {ours:6.1f} µs   (with recording {ours_rec:6.1f} µs)"
          f"   target ≤ 50 µs")
    print(f"  naive scipy loop (stateless as_euler, no limits/continuity/lead): {peer:6.1f} µs"
          f"   ratio gimbalctl/naive = {ours / peer:.2f}")
    print("  tracking a 30°, 1 Hz sine on sim:// (faithful P-only XM430 firmware), goals at 200 Hz:")
    for name, a, b, c, d in tracking():
        print(f"    {name:5s}: naive loop RMS {a:5.2f}° (max {b:5.2f}°)  →  with lead RMS {c:4.2f}° (max {d:4.2f}°)"
              f"   ratio {a / c:4.1f}×")
    view_rows()
    print("  on the emulator (separate process, no wire timing), 1 kHz asked:")
    r = emulator_rate()
    print(f"    achieved {r['rate']:.0f} Hz over {r['cycles']:.0f} cycles, {r['overruns']:.0f} overruns; "
          f"cycle (write + read + loop) median {r['p50']:.0f} µs, p99 {r['p99']:.0f} µs")


if __name__ == "__main__":
    main()

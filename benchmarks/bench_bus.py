"""The closed-loop bus cycle: gimbalctl's DynamixelBus beside a minimal raw dynamixel-sdk loop.

One cycle = one Sync Write of Goal Position to 3 servos + one Fast Sync Read of Present
Velocity + Present Position (8 bytes each). Both loops talk, in the same run and in
alternating rounds, to the same Protocol 2.0 emulator, which runs in its own process
(``gimbalctl emulate``) so that it does not share the GIL with the measured loop.

Printed: per-cycle medians and p99 (µs), rates (1/median), the ratio gimbalctl/SDK
(target ≥ 0.9), CPU time per cycle (the SDK busy-polls), a paced 1 kHz run (target p99
cycle ≤ 1 ms, no overruns), the rate with 4 Mbps wire timing against the wire limit
(90 bytes per cycle = 4.4 kHz), and the two ways of scanning ids 0–252.

    .venv/bin/python benchmarks/bench_bus.py [--cycles 2000] [--rounds 5] [--seconds 5]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import dynamixel_sdk as sdk  # noqa: E402

from gimbalctl.dxl import scan as dxl  # noqa: E402
from gimbalctl import control_table as ct  # noqa: E402
from gimbalctl.bus import WallClock, open_bus  # noqa: E402
from gimbalctl.config import load_config, resolve_config  # noqa: E402

BAUD = 4_000_000
WIRE_BYTES = 29 + 17 + 44          # sync write + fast sync read instruction + its reply (3 × 8 bytes)


def start_emulator(*extra: str) -> tuple[subprocess.Popen, str]:
    """``gimbalctl emulate`` in its own process; returns it and its pty path (first stdout line)."""
    p = subprocess.Popen([sys.executable, "-m", "gimbalctl.cli", "emulate", *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = p.stdout.readline().strip()
    if not line.startswith("/dev/"):
        p.kill()
        raise SystemExit(f"gimbalctl emulate did not print a pty path: {line!r} {p.stderr.read()}")
    return p, line


def stop(p: subprocess.Popen) -> None:
    p.terminate()
    try:
        p.wait(timeout=5)
    except subprocess.TimeoutExpired:
        p.kill()


class RawSDK:
    """The minimal loop a dynamixel-sdk user writes: GroupSyncWrite + GroupSyncRead.fastSyncRead."""

    def __init__(self, pty: str, ids: tuple[int, ...]):
        sdk.port_handler.LATENCY_TIMER = 16     # the SDK's default: its timeouts only matter on a miss
        self.port = sdk.PortHandler(pty)
        assert self.port.openPort() and self.port.setBaudRate(BAUD)
        self.ph = sdk.PacketHandler(2.0)
        self.ids = ids
        self.gsw = sdk.GroupSyncWrite(self.port, self.ph, ct.GOAL_POSITION.address, 4)
        self.gsr = sdk.GroupSyncRead(self.port, self.ph, ct.PRESENT_VELOCITY.address, 8)
        for i in ids:
            self.gsw.addParam(i, [0, 8, 0, 0])
            self.gsr.addParam(i)

    def cycle(self, ticks: list[int]) -> tuple[list[int], list[int]]:
        for i, t in zip(self.ids, ticks):
            self.gsw.changeParam(i, [t & 0xFF, (t >> 8) & 0xFF, (t >> 16) & 0xFF, (t >> 24) & 0xFF])
        r = self.gsw.txPacket()
        if r != sdk.COMM_SUCCESS:
            raise RuntimeError(self.ph.getTxRxResult(r))
        r = self.gsr.fastSyncRead()
        if r != sdk.COMM_SUCCESS:
            raise RuntimeError(self.ph.getTxRxResult(r))
        pos = [self.gsr.getData(i, ct.PRESENT_POSITION.address, 4) for i in self.ids]
        vel = [self.gsr.getData(i, ct.PRESENT_VELOCITY.address, 4) for i in self.ids]
        return pos, vel

    def close(self) -> None:
        self.port.closePort()


def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(p / 100 * len(s)))]


def time_cycles(fn, n: int) -> tuple[list[float], float, int]:
    """Per-cycle wall times (s) of ``n`` calls of ``fn(k)``, CPU seconds per cycle, failed cycles."""
    out = []
    failed = 0
    c0 = time.process_time()
    for k in range(n):
        t = time.perf_counter()
        try:
            fn(k)
        except (RuntimeError, OSError):       # SDK "no status packet" / gimbalctl BusError
            failed += 1
        out.append(time.perf_counter() - t)
    return out, (time.process_time() - c0) / n, failed


def row(name: str, ts: list[float], cpu: float, failed: int) -> str:
    med = statistics.median(ts)
    return (f"  {name:<24} median {med * 1e6:7.1f} µs  p99 {pct(ts, 99) * 1e6:7.1f} µs  "
            f"rate {1 / med:6.0f} Hz  cpu/cycle {cpu * 1e6:6.1f} µs  failed {failed}")


def compare(pty: str, config, cycles: int, rounds: int, label: str) -> tuple[float, float]:
    """Alternating rounds of both loops; returns (gimbalctl median, SDK median) in s."""
    bus = open_bus(f"dxl://{pty}?baud={BAUD}", config)      # configures (RDT 0) and arms nothing harmful
    ids = bus.config.ids
    raw = RawSDK(pty, ids)
    home = list(bus.initial_positions)
    q_home = [(t - 2048) * 2 * math.pi / 4096 for t in home]

    def ours(k: int) -> None:
        d = (k & 1) * 2 * math.pi / 4096
        bus.write_goals([q_home[0] + d, q_home[1] + d, q_home[2] + d])
        bus.read_state()

    def theirs(k: int) -> None:
        d = k & 1
        raw.cycle([home[0] + d, home[1] + d, home[2] + d])

    g_all: list[float] = []
    s_all: list[float] = []
    g_cpu: list[float] = []
    s_cpu: list[float] = []
    g_fail = s_fail = 0
    time_cycles(ours, 200)
    time_cycles(theirs, 200)            # warm-up
    for _ in range(rounds):
        ts, c, f = time_cycles(theirs, cycles)
        s_all += ts
        s_cpu.append(c)
        s_fail += f
        ts, c, f = time_cycles(ours, cycles)
        g_all += ts
        g_cpu.append(c)
        g_fail += f
    raw.close()
    bus.close()
    print(f"{label}: {rounds} alternating rounds × {cycles} cycles each")
    print(row("raw dynamixel-sdk", s_all, statistics.median(s_cpu), s_fail))
    print(row("gimbalctl DynamixelBus", g_all, statistics.median(g_cpu), g_fail))
    gm, sm = statistics.median(g_all), statistics.median(s_all)
    print(f"  ratio gimbalctl/SDK rate     {sm / gm:.2f}×  (target ≥ 0.9)   "
          f"p99 ratio {pct(s_all, 99) / pct(g_all, 99):.2f}×")
    return gm, sm


def paced(pty: str, config, hz: float, seconds: float, rounds: int = 5) -> None:
    """A sustained paced loop (the bus's WallClock) with torque on, streaming a slow sine on
    every joint; ``rounds`` runs of ``seconds / rounds`` each, so that one burst of load from
    elsewhere on the machine shows as one bad round rather than as the whole figure."""
    clock = WallClock()
    with open_bus(f"dxl://{pty}?baud={BAUD}", config) as bus:
        q0 = [(t - 2048) * 2 * math.pi / 4096 for t in bus.initial_positions]
        q0 = [min(max(q, j.min + 0.1), j.max - 0.1) for q, j in zip(q0, config.joints)]
        bus.write_goals(q0)
        bus.torque(True)
        dt = 1.0 / hz
        n = int(seconds * hz / rounds)
        print(f"paced {hz:.0f} Hz, torque on, streaming: {rounds} rounds × {n} cycles "
              f"(target: 1 kHz sustained, p99 cycle ≤ 1000 µs)")
        p99s, rates, all_cyc, all_late, failed = [], [], [], 0, 0
        for r in range(rounds):
            cyc, late = [], 0
            t0 = clock.now()
            deadline = t0 + dt
            for k in range(n):
                t = clock.now()
                a = 0.05 * math.sin(2 * math.pi * 0.5 * (t - t0))
                bus.write_goals([q0[0] + a, q0[1] + a, q0[2] + a])
                try:
                    st = bus.read_state()
                except OSError:                 # BusTimeoutError: counted, the loop goes on
                    failed += 1
                    st = None
                done = clock.now()
                cyc.append(done - t)
                if st is not None and any(st.errors):
                    raise SystemExit(f"hardware error during the paced run: {st.errors}")
                if done > deadline:
                    late += 1
                    deadline = done + dt
                else:
                    clock.sleep_until(deadline)
                    deadline += dt
            total = clock.now() - t0
            rates.append(n / total)
            p99s.append(pct(cyc, 99))
            all_cyc += cyc
            all_late += late
            print(f"  round {r + 1}: {n / total:5.0f} Hz achieved  cycle median {statistics.median(cyc) * 1e6:4.0f} µs"
                  f"  p99 {pct(cyc, 99) * 1e6:5.0f} µs  max {max(cyc) * 1e6:6.0f} µs  overruns {late}")
    print(f"  median of rounds: {statistics.median(rates):.0f} Hz, p99 {statistics.median(p99s) * 1e6:.0f} µs; "
          f"all {len(all_cyc)} cycles: p99 {pct(all_cyc, 99) * 1e6:.0f} µs, p99.9 {pct(all_cyc, 99.9) * 1e6:.0f} µs, "
          f"overruns {all_late} ({100 * all_late / len(all_cyc):.1f} %), failed reads {failed}")


def scans(pty: str) -> None:
    ids = list(range(253))
    for method in ("ping", "broadcast"):
        t = time.perf_counter()
        found = dxl.scan(pty, [1_000_000], ids, method=method)
        dt = time.perf_counter() - t
        print(f"  scan ids 0-252 by {method:<9}: {dt:.2f} s, found {[f.id for f in found]}")
    t = time.perf_counter()
    found = dxl.scan(pty, [1_000_000], list(range(0, 21)), method="ping")
    print(f"  scan ids 0-20  by ping     : {time.perf_counter() - t:.2f} s, found {[f.id for f in found]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000, help="cycles per round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the paced 1 kHz run")
    ap.add_argument("--config", default=None)
    a = ap.parse_args()
    config = load_config(resolve_config(a.config))
    print(f"bench_bus: {config.name}, ids {config.ids}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}, dynamixel-sdk {getattr(sdk, '__version__', '4.1.0')}")

    emu, pty = start_emulator("--config", str(resolve_config(a.config)))
    try:
        compare(pty, config, a.cycles, a.rounds, "no wire timing (emulator in its own process)")
        paced(pty, config, 1000.0, a.seconds)
        print("scan (no wire timing):")
        scans(pty)
    finally:
        stop(emu)

    emu, pty = start_emulator("--config", str(resolve_config(a.config)), "--wire-timing", "--baud", str(BAUD))
    try:
        gm, sm = compare(pty, config, max(200, a.cycles // 4), a.rounds, "4 Mbps wire timing")
        limit = BAUD / (10 * WIRE_BYTES)
        print(f"  wire limit for {WIRE_BYTES} bytes at 4 Mbps: {limit:.0f} Hz; gimbalctl reaches "
              f"{1 / gm:.0f} Hz = {1 / gm / limit:.0%} of it, the SDK {1 / sm:.0f} Hz = {1 / sm / limit:.0%}")
    finally:
        stop(emu)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The closed-loop bus cycle: gimbalctl's DynamixelBus beside a minimal raw dynamixel-sdk loop.

One cycle = one Sync Write of Goal Position to 3 servos + one Fast Sync Read of Present
Velocity + Present Position (8 bytes each). Both loops talk, in the same run, to the same
Protocol 2.0 emulator, which runs in its own process (so that it does not share the GIL
with the measured loop), in interleaved rounds: SDK, gimbalctl, SDK, gimbalctl, …

The machine this runs on may be shared and noisy, so every figure is a median, and the
comparison is a ratio taken per pair of adjacent rounds (the two loops saw the same load):
printed are the median of those ratios and their spread (min, quartiles, max). The load
average (``/proc/loadavg``) is printed at the start and at the end.

Printed:

* per loop: median and p99 cycle (µs), rate (1/median), CPU time per cycle (the SDK spins
  on the port; gimbalctl blocks, after a short bounded spin when the reply is due soon);
* the rate ratio gimbalctl/SDK (goal ≥ 1.0) and the CPU ratio (goal ≤ 0.6), per round;
* the emulator's own service time per request (so that a limit of the emulator is not
  taken for one of the bus) and, with wire timing, how late its replies went out;
* system calls per cycle of each loop, counted by ``strace -c`` attached to this process
  for a separate batch of cycles (strace slows syscalls, so the SDK spins fewer times
  under it than without), and gimbalctl's own count of its port calls (untraced);
* a paced 1 kHz run (goal ≥ 995 Hz, p99 ≤ 1 ms, overruns < 1 %);
* the cycle with 4 Mbps wire timing against the wire limit (90 bytes per cycle = 4.4 kHz);
* the two ways of scanning ids 0–252.

    .venv/bin/python benchmarks/bench_bus.py [--cycles 1000] [--rounds 10] [--seconds 5]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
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


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


# --------------------------------------------------------------------------- the emulator process

def serve_emulator(a: argparse.Namespace) -> int:
    """``--serve-emulator``: the emulator in this process; the pty path on the first line of
    stdout, then one command per stdin line: ``stats`` (a JSON line of its service times),
    ``reset`` (forget them); end of input stops it."""
    from gimbalctl_sim.emulator import Emulator
    config = load_config(resolve_config(a.config))
    emu = Emulator(config, wire_timing=a.wire_timing, baud=BAUD if a.wire_timing else None)
    emu.start()
    print(emu.port, flush=True)
    try:
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "stats":
                print(json.dumps({"service": emu.service.summary(), "stats": emu.stats}), flush=True)
            elif cmd == "reset":
                emu.service.reset()
                print("ok", flush=True)
    finally:
        emu.stop()
    return 0


class EmulatorProcess:
    """The emulator serving from its own process (this script with ``--serve-emulator``)."""

    def __init__(self, config_path: str | None, wire_timing: bool):
        cmd = [sys.executable, __file__, "--serve-emulator"]
        if config_path:
            cmd += ["--config", config_path]
        if wire_timing:
            cmd.append("--wire-timing")
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO)
        line = self.p.stdout.readline().strip()
        if not line.startswith("/dev/"):
            self.p.kill()
            raise SystemExit(f"the emulator did not print a pty path: {line!r}")
        self.pty = line

    def _ask(self, cmd: str) -> str:
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()
        return self.p.stdout.readline()

    def reset(self) -> None:
        self._ask("reset")

    def stats(self) -> dict:
        return json.loads(self._ask("stats"))

    def stop(self) -> None:
        try:
            self.p.stdin.close()
            self.p.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            self.p.kill()
            self.p.wait()


# --------------------------------------------------------------------------- the two loops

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


def open_dxl(pty: str, config):
    """``dxl://pty`` (configures RDT 0); a start-up that meets a burst of load is tried again."""
    for attempt in range(3):
        try:
            return open_bus(f"dxl://{pty}?baud={BAUD}", config)
        except OSError as e:
            if attempt == 2:
                raise
            print(f"  (opening the bus: {e}; again)")
            time.sleep(0.5)


def loops(bus, raw: RawSDK):
    """The two cycle functions ``f(k)``: the same goals (home ± 1 tick) through each."""
    home = list(bus.initial_positions)
    q_home = [(t - 2048) * 2 * math.pi / 4096 for t in home]

    def ours(k: int) -> None:
        d = (k & 1) * 2 * math.pi / 4096
        bus.write_goals([q_home[0] + d, q_home[1] + d, q_home[2] + d])
        bus.read_state()

    def theirs(k: int) -> None:
        d = k & 1
        raw.cycle([home[0] + d, home[1] + d, home[2] + d])

    return ours, theirs


# --------------------------------------------------------------------------- measuring

def pct(xs: list[float], p: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(p / 100 * len(s)))]


def spread(xs: list[float]) -> str:
    """``median (min, q1–q3, max)`` of per-round ratios."""
    if len(xs) < 2:
        return f"{xs[0]:.2f}×"
    q = statistics.quantiles(xs, n=4)
    return f"{statistics.median(xs):.2f}×  (min {min(xs):.2f}, quartiles {q[0]:.2f}–{q[2]:.2f}, max {max(xs):.2f})"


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


def print_service(emu: EmulatorProcess, cycle_s: float) -> dict:
    """The emulator's service times since its last reset; returns them."""
    st = emu.stats()["service"]
    parts = []
    for name in ("SYNC_WRITE", "FAST_SYNC_READ", "advance", "wire_late"):
        s = st.get(name)
        if s:
            parts.append(f"{name} {s['median_us']:.1f} µs (p99 {s['p99_us']:.0f})")
    per_cycle = sum(st.get(n, {}).get("median_us", 0.0) for n in ("SYNC_WRITE", "FAST_SYNC_READ"))
    print(f"  emulator service time, medians: {'; '.join(parts)}")
    print(f"  emulator busy per cycle ≈ {per_cycle:.0f} µs of a {cycle_s * 1e6:.0f} µs cycle "
          f"(its ceiling alone: {1e6 / per_cycle:.0f} Hz)" if per_cycle else "")
    return st


def compare(emu: EmulatorProcess, config, cycles: int, rounds: int, label: str) -> tuple[float, float]:
    """Interleaved rounds of both loops (SDK, gimbalctl, SDK, …); returns the pooled medians (s)."""
    bus = open_dxl(emu.pty, config)
    raw = RawSDK(emu.pty, bus.config.ids)
    ours, theirs = loops(bus, raw)
    g_all: list[float] = []
    s_all: list[float] = []
    g_cpu: list[float] = []
    s_cpu: list[float] = []
    ratios: list[float] = []
    cpu_ratios: list[float] = []
    g_fail = s_fail = 0
    time_cycles(ours, 200)
    time_cycles(theirs, 200)            # warm-up
    emu.reset()
    io0 = getattr(bus.port, "io_calls", None)
    for _ in range(rounds):
        ts, c, f = time_cycles(theirs, cycles)
        s_all += ts
        s_cpu.append(c)
        s_fail += f
        sm = statistics.median(ts)
        ts, c, f = time_cycles(ours, cycles)
        g_all += ts
        g_cpu.append(c)
        g_fail += f
        ratios.append(sm / statistics.median(ts))
        cpu_ratios.append(g_cpu[-1] / s_cpu[-1])
    io1 = getattr(bus.port, "io_calls", None)
    print(f"{label}: {rounds} interleaved rounds × {cycles} cycles each (SDK, gimbalctl, SDK, …)")
    print(row("raw dynamixel-sdk", s_all, statistics.median(s_cpu), s_fail))
    print(row("gimbalctl DynamixelBus", g_all, statistics.median(g_cpu), g_fail))
    print(f"  rate ratio gimbalctl/SDK per round: {spread(ratios)}")
    print(f"    rounds: {' '.join(f'{r:.2f}' for r in ratios)}")
    print(f"  cpu ratio gimbalctl/SDK per round:  {spread(cpu_ratios)}   "
          f"p99 ratio (pooled) {pct(s_all, 99) / pct(g_all, 99):.2f}×")
    if io0 is not None:
        print(f"  gimbalctl port calls per cycle (its own count, untraced): "
              f"{(io1 - io0) / (rounds * cycles):.2f}")
    gm, sm = statistics.median(g_all), statistics.median(s_all)
    print_service(emu, gm)
    raw.close()
    bus.close()
    return gm, sm


_STRACE_LINE = re.compile(r"^\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)\s+(?:(\d+)\s+)?(\w+)\s*$")


def strace_counts(fn, n: int) -> dict[str, int] | None:
    """System calls made by ``n`` calls of ``fn(k)`` in this process, by name (strace -c -p)."""
    exe = shutil.which("strace")
    if exe is None:
        return None
    p = subprocess.Popen([exe, "-c", "-p", str(os.getpid())], stderr=subprocess.PIPE, text=True)
    line = p.stderr.readline()
    if "attached" not in line:
        p.kill()
        return None
    for k in range(n):
        fn(k)
    p.send_signal(2)
    out = p.stderr.read()
    p.wait()
    counts = {}
    for ln in out.splitlines():
        m = _STRACE_LINE.match(ln)
        if m and m.group(3) != "total":
            counts[m.group(3)] = int(m.group(1))
    return counts


def syscalls(emu: EmulatorProcess, config, n: int = 500) -> None:
    """Per-cycle system calls of both loops (strace attached for ``n`` cycles of each)."""
    bus = open_dxl(emu.pty, config)
    raw = RawSDK(emu.pty, bus.config.ids)
    ours, theirs = loops(bus, raw)
    try:
        base = strace_counts(lambda k: None, 0)
        if base is None:
            print("system calls per cycle: strace is not available (apt-get install strace)")
            return
        print(f"system calls per cycle (strace -c attached to this process for {n} cycles of each; "
              "under strace the SDK spins fewer times than untraced):")
        for name, fn in (("raw dynamixel-sdk", theirs), ("gimbalctl DynamixelBus", ours)):
            fn(0)
            c = strace_counts(fn, n) or {}
            per = {k: (v - base.get(k, 0)) / n for k, v in c.items()}
            per = {k: v for k, v in per.items() if v >= 0.005}
            total = sum(per.values())
            detail = ", ".join(f"{k} {v:.2f}" for k, v in sorted(per.items(), key=lambda kv: -kv[1]))
            print(f"  {name:<24} {total:6.2f} per cycle: {detail}")
    finally:
        raw.close()
        bus.close()


def paced(pty: str, config, hz: float, seconds: float, rounds: int = 5) -> None:
    """A sustained paced loop (the bus's WallClock) with torque on, streaming a slow sine on
    every joint; ``rounds`` runs of ``seconds / rounds`` each, so that one burst of load from
    elsewhere on the machine shows as one bad round rather than as the whole figure."""
    clock = WallClock()
    with open_dxl(pty, config) as bus:
        q0 = [(t - 2048) * 2 * math.pi / 4096 for t in bus.initial_positions]
        q0 = [min(max(q, j.min + 0.1), j.max - 0.1) for q, j in zip(q0, config.joints)]
        bus.write_goals(q0)
        bus.torque(True)
        dt = 1.0 / hz
        n = int(seconds * hz / rounds)
        print(f"paced {hz:.0f} Hz, torque on, streaming: {rounds} rounds × {n} cycles "
              f"(goal: ≥ 995 Hz, p99 cycle ≤ 1000 µs, overruns < 1 %); load average {loadavg()}")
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
    print(f"  achievable on this machine now: {1 / statistics.median(all_cyc):.0f} Hz unpaced (1/median cycle), "
          f"{1 / pct(all_cyc, 99):.0f} Hz with 99 % of cycles inside the period (1/p99)")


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
    ap.add_argument("--cycles", type=int, default=1000, help="cycles per round and loop")
    ap.add_argument("--rounds", type=int, default=10, help="rounds per loop (interleaved)")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the paced 1 kHz run")
    ap.add_argument("--config", default=None)
    ap.add_argument("--no-scan", action="store_true", help="skip the scans")
    ap.add_argument("--no-strace", action="store_true", help="skip the system call count")
    ap.add_argument("--serve-emulator", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--wire-timing", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.serve_emulator:
        return serve_emulator(a)
    config_path = str(resolve_config(a.config))
    config = load_config(config_path)
    t_start = time.perf_counter()
    print(f"bench_bus: {config.name}, ids {config.ids}, {os.cpu_count()} cores, "
          f"dynamixel-sdk {getattr(sdk, '__version__', '4.1.0')}, python {sys.version.split()[0]}")
    print(f"load average at start: {loadavg()}")

    emu = EmulatorProcess(config_path, wire_timing=False)
    try:
        compare(emu, config, a.cycles, a.rounds, "no wire timing (emulator in its own process)")
        paced(emu.pty, config, 1000.0, a.seconds)
        if not a.no_strace:
            syscalls(emu, config)
        if not a.no_scan:
            print("scan (no wire timing):")
            scans(emu.pty)
    finally:
        emu.stop()

    emu = EmulatorProcess(config_path, wire_timing=True)
    try:
        gm, sm = compare(emu, config, max(200, a.cycles // 2), a.rounds, "4 Mbps wire timing")
        limit = BAUD / (10 * WIRE_BYTES)
        wire = WIRE_BYTES * 10 / BAUD
        print(f"  wire limit for {WIRE_BYTES} bytes at 4 Mbps: {limit:.0f} Hz ({wire * 1e6:.0f} µs); gimbalctl "
              f"reaches {1 / gm:.0f} Hz = {1 / gm / limit:.0%} of it, the SDK {1 / sm:.0f} Hz = {1 / sm / limit:.0%}")
        st = emu.stats()["service"]
        late = st.get("wire_late", {}).get("median_us", 0.0)
        busy = sum(st.get(n, {}).get("median_us", 0.0) for n in ("SYNC_WRITE",))
        print(f"  where a gimbalctl cycle of {gm * 1e6:.0f} µs goes: wire {wire * 1e6:.0f} µs, the emulator's "
              f"reply later than the wire model by {late:.0f} µs (median: its sleep overshoot), sync write "
              f"service {busy:.0f} µs, the rest {max(0.0, gm * 1e6 - wire * 1e6 - late):.0f} µs: host "
              f"(client, pty hand-offs and wake-ups)")
    finally:
        emu.stop()
    print(f"load average at end: {loadavg()}  ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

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
* what a wake-up costs on this machine (a byte to another process and back, blocking vs
  spinning) and, per round, the CPU time the hypervisor stole (``/proc/stat``): the two things
  outside the project that move these figures from one machine (or boot) to the next;
* a paced 1 kHz run (goal ≥ 995 Hz, p99 ≤ 1 ms, overruns < 1 %), then the same with both loops
  at real-time priority (``--realtime 50``; the emulator, standing in for servos that do not
  share the host's CPU, at 60), and both again with the machine loaded by one spinning process
  per core (skip with ``--no-rt`` / ``--no-load``; real-time priority needs root or CAP_SYS_NICE);
* the cycle with 4 Mbps wire timing against the wire limit (90 bytes per cycle = 4.4 kHz);
* the two ways of scanning ids 0–252.

    .venv/bin/python benchmarks/bench_bus.py [--cycles 500] [--rounds 20] [--seconds 5] [--no-rt] [--no-load]
"""
from __future__ import annotations

import argparse
import contextlib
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


def steal_ticks() -> int:
    """CPU time the hypervisor gave to others while this VM wanted it (``/proc/stat`` steal, in
    USER_HZ ticks, 10 ms each): a round with steal was stalled from outside the machine."""
    try:
        return int(Path("/proc/stat").read_text().split("\n", 1)[0].split()[8])
    except (OSError, IndexError, ValueError):
        return 0


def wakeup_round_trip(n: int = 2000) -> tuple[float, float]:
    """Median round trip (s) of one byte to a child process and back over pipes, the parent
    blocking in read(), then spinning on a non-blocking read: what a wake-up costs on this
    machine (on a VM whose idle vCPUs halt, blocking pays for waking one)."""
    out = []
    for spin in (False, True):
        a_r, a_w = os.pipe()
        b_r, b_w = os.pipe()
        pid = os.fork()
        if pid == 0:                       # the echo: blocks, as the emulator does
            try:
                while True:
                    d = os.read(a_r, 1)
                    if d in (b"q", b""):
                        break
                    os.write(b_w, d)
            finally:
                os._exit(0)
        os.set_blocking(b_r, not spin)
        ts = []
        try:
            for _ in range(n):
                t = time.perf_counter()
                os.write(a_w, b"x")
                while True:
                    try:
                        if os.read(b_r, 1):
                            break
                    except BlockingIOError:
                        pass
                ts.append(time.perf_counter() - t)
        finally:
            os.write(a_w, b"q")
            os.waitpid(pid, 0)
            for fd in (a_r, a_w, b_r, b_w):
                os.close(fd)
        out.append(statistics.median(ts))
    return out[0], out[1]


@contextlib.contextmanager
def fifo(pid: int, priority: int):
    """Every thread of process ``pid`` at SCHED_FIFO ``priority`` inside the block, normal after."""
    def policy(pol: int, prio: int) -> None:
        for tid in os.listdir(f"/proc/{pid}/task"):
            os.sched_setscheduler(int(tid), pol, os.sched_param(prio))
    policy(os.SCHED_FIFO, priority)
    try:
        yield
    finally:
        try:
            policy(os.SCHED_OTHER, 0)
        except OSError:            # the process ended
            pass


class Burners:
    """``n`` processes spinning at normal priority: a loaded machine, while inside."""

    def __init__(self, n: int):
        self.n = n
        self.ps: list[subprocess.Popen] = []

    def __enter__(self) -> "Burners":
        self.ps = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        time.sleep(0.3)
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.ps:
            p.kill()
            p.wait()


# --------------------------------------------------------------------------- the emulator process

def set_timer_slack(ns: int) -> bool:
    """prctl(PR_SET_TIMERSLACK) for this thread and the threads it starts (Linux): how much
    later than asked a sleep may end (default 50 µs). True if it took."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, ctypes.c_ulong(ns), 0, 0, 0) == 0      # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


def serve_emulator(a: argparse.Namespace) -> int:
    """``--serve-emulator``: the emulator in this process; the pty path on the first line of
    stdout, then one command per stdin line: ``stats`` (a JSON line of its service times),
    ``reset`` (forget them); end of input stops it."""
    from gimbalctl_sim.emulator import Emulator
    config = load_config(resolve_config(a.config))
    emu = Emulator(config, wire_timing=a.wire_timing, baud=BAUD if a.wire_timing else None,
                   usb_latency_ms=a.usb_latency_ms)
    if a.timer_slack_ns is not None:          # inherited by the serving thread started below
        set_timer_slack(a.timer_slack_ns)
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

    def __init__(self, config_path: str | None, wire_timing: bool, timer_slack_ns: int | None = None,
                 usb_latency_ms: float = 0.0):
        cmd = [sys.executable, __file__, "--serve-emulator", "--usb-latency-ms", str(usb_latency_ms)]
        if config_path:
            cmd += ["--config", config_path]
        if wire_timing:
            cmd.append("--wire-timing")
        if timer_slack_ns is not None:
            cmd += ["--timer-slack-ns", str(timer_slack_ns)]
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
            parts.append(f"{name} {s['median_us']:.1f} µs (p99 {s['p99_us']:.0f}, max {s.get('max_us', 0):.0f})")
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
    spun0 = getattr(bus._reader, "spun", None)
    steal0 = steal_ticks()
    for r in range(rounds):
        meds = {}
        for who in (("sdk", "ours") if r % 2 == 0 else ("ours", "sdk")):    # SDK first in every other round
            ts, c, f = time_cycles(theirs if who == "sdk" else ours, cycles)
            meds[who] = statistics.median(ts)
            if who == "sdk":
                s_all += ts
                s_cpu.append(c)
                s_fail += f
            else:
                g_all += ts
                g_cpu.append(c)
                g_fail += f
        ratios.append(meds["sdk"] / meds["ours"])
        cpu_ratios.append(g_cpu[-1] / s_cpu[-1])
    io1 = getattr(bus.port, "io_calls", None)
    print(f"{label}: {rounds} rounds × {cycles} cycles of each loop, interleaved "
          f"(SDK then gimbalctl, then gimbalctl then SDK, …); steal {steal_ticks() - steal0} ticks")
    print(row("raw dynamixel-sdk", s_all, statistics.median(s_cpu), s_fail))
    print(row("gimbalctl DynamixelBus", g_all, statistics.median(g_cpu), g_fail))
    print(f"  rate ratio gimbalctl/SDK per round: {spread(ratios)}")
    print(f"    rounds: {' '.join(f'{r:.2f}' for r in ratios)}")
    print(f"  cpu ratio gimbalctl/SDK per round:  {spread(cpu_ratios)}   "
          f"p99 ratio (pooled) {pct(s_all, 99) / pct(g_all, 99):.2f}×")
    if io0 is not None:
        rd = bus._reader
        est = (f"; reply latency estimate blocking {rd.latency * 1e6:.0f} µs"
               + (f", spinning {rd.latency_spin * 1e6:.0f} µs" if rd.latency_spin else "")
               + f"; spun first for {100 * (rd.spun - spun0) / (rounds * cycles):.1f} % of the replies"
               if getattr(rd, "latency", None) else "")
        print(f"  gimbalctl port calls per cycle (its own count, untraced): "
              f"{(io1 - io0) / (rounds * cycles):.2f}{est}")
    gm, sm = statistics.median(g_all), statistics.median(s_all)
    print_service(emu, gm)
    raw.close()
    bus.close()
    return gm, sm


_STRACE_LINE = re.compile(r"^\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)\s+(?:(\d+)\s+)?(\w+)\s*$")


def strace_counts(fn, n: int) -> tuple[dict[str, int], int] | None:
    """System calls made by ``n`` calls of ``fn(k)`` in this process, by name (strace -c -p),
    and how many of the calls failed."""
    exe = shutil.which("strace")
    if exe is None:
        return None
    p = subprocess.Popen([exe, "-c", "-p", str(os.getpid())], stderr=subprocess.PIPE, text=True)
    line = p.stderr.readline()
    if "attached" not in line:
        p.kill()
        return None
    failed = 0
    for k in range(n):
        try:
            fn(k)
        except (RuntimeError, OSError):       # e.g. the SDK's timeout when strace stalls it
            failed += 1
    p.send_signal(2)
    out = p.stderr.read()
    p.wait()
    counts = {}
    for ln in out.splitlines():
        m = _STRACE_LINE.match(ln)
        if m and m.group(3) != "total":
            counts[m.group(3)] = int(m.group(1))
    return counts, failed


def syscalls(emu: EmulatorProcess, config, n: int = 500) -> None:
    """Per-cycle system calls of both loops (strace attached for ``n`` cycles of each)."""
    bus = open_dxl(emu.pty, config)
    raw = RawSDK(emu.pty, bus.config.ids)
    ours, theirs = loops(bus, raw)
    try:
        b = strace_counts(lambda k: None, 0)
        if b is None:
            print("system calls per cycle: strace is not available (apt-get install strace)")
            return
        base = b[0]
        print(f"system calls per cycle (strace -c attached to this process for {n} cycles of each; "
              "under strace the SDK spins fewer times than untraced):")
        for name, fn in (("raw dynamixel-sdk", theirs), ("gimbalctl DynamixelBus", ours)):
            time_cycles(fn, 20)
            io0 = getattr(bus.port, "io_calls", 0)
            c, failed = strace_counts(fn, n) or ({}, 0)
            io = (getattr(bus.port, "io_calls", 0) - io0) / n
            per = {k: (v - base.get(k, 0)) / n for k, v in c.items()}
            per = {k: v for k, v in per.items() if v >= 0.005}
            total = sum(per.values())
            detail = ", ".join(f"{k} {v:.2f}" for k, v in sorted(per.items(), key=lambda kv: -kv[1]))
            own = f"; its own count {io:.2f}" if fn is ours and hasattr(bus.port, "io_calls") else ""
            print(f"  {name:<24} {total:6.2f} per cycle: {detail}{own}"
                  + (f"  ({failed} cycles failed)" if failed else ""))
    finally:
        raw.close()
        bus.close()


def paced(pty: str, config, hz: float, seconds: float, rounds: int = 5, priority: int | None = None,
          label: str = "", emu: "EmulatorProcess | None" = None) -> None:
    """A sustained paced loop (the bus's WallClock) with torque on, streaming a slow sine on
    every joint; ``rounds`` rounds of ``seconds / rounds`` each, so that one burst of load from
    elsewhere on the machine shows as one bad round rather than as the whole figure. The raw
    SDK loop runs the same pacing in alternate rounds (same goals, as ticks), so that what the
    machine allows at the moment is measured beside gimbalctl. ``priority``: both loops at
    SCHED_FIFO (gimbalctl's ``--realtime``, :func:`gimbalctl.realtime.loop_priority`)."""
    from gimbalctl.realtime import loop_priority
    clock = WallClock()
    with open_dxl(pty, config) as bus:
        raw = RawSDK(pty, bus.config.ids)
        if emu is not None:
            emu.reset()
        q0 = [(t - 2048) * 2 * math.pi / 4096 for t in bus.initial_positions]
        q0 = [min(max(q, j.min + 0.1), j.max - 0.1) for q, j in zip(q0, config.joints)]
        bus.write_goals(q0)
        bus.torque(True)
        dt = 1.0 / hz
        n = int(seconds * hz / rounds)
        tick = 4096 / (2 * math.pi)

        def ours(a: float) -> bool:
            bus.write_goals([q0[0] + a, q0[1] + a, q0[2] + a])
            st = bus.read_state()
            if any(st.errors):
                raise SystemExit(f"hardware error during the paced run: {st.errors}")
            return True

        def theirs(a: float) -> bool:
            raw.cycle([round(2048 + (q + a) * tick) for q in q0])
            return True

        print(f"paced {hz:.0f} Hz{label}, torque on, streaming: {rounds} rounds × {n} cycles of each loop, "
              f"alternating (goal for gimbalctl: ≥ 995 Hz, p99 cycle ≤ 1000 µs, overruns < 1 %); "
              f"load average {loadavg()}")
        stats: dict[str, dict[str, list]] = {w: {"rate": [], "p99": [], "cyc": [], "late": [0], "failed": [0],
                                                  "steal": []} for w in ("gimbalctl", "sdk")}
        for r in range(rounds):
            for who, fn in (("gimbalctl", ours), ("sdk", theirs)):
                cyc: list[float] = []
                steal0 = steal_ticks()
                with loop_priority(priority):
                    late, wall = _paced_round(clock, fn, n, dt, cyc, stats[who]["failed"])
                steal = steal_ticks() - steal0
                st = stats[who]
                st["rate"].append(n / wall)
                st["p99"].append(pct(cyc, 99))
                st["cyc"] += cyc
                st["late"][0] += late
                st["steal"].append(steal)
                print(f"  round {r + 1} {who:<9}: {n / wall:5.0f} Hz achieved  cycle median "
                      f"{statistics.median(cyc) * 1e6:4.0f} µs  p99 {pct(cyc, 99) * 1e6:5.0f} µs  "
                      f"max {max(cyc) * 1e6:6.0f} µs  overruns {late:3d}  steal {steal} ticks")
        raw.close()
    if emu is not None:
        svc = emu.stats()["service"]
        print("  the emulator's service in this run (both loops): " + "; ".join(
            f"{k} median {v['median_us']:.0f} µs, p99 {v['p99_us']:.0f}, max {v['max_us']:.0f}"
            for k, v in svc.items() if k in ("SYNC_WRITE", "FAST_SYNC_READ")))
    for who in ("gimbalctl", "sdk"):
        st = stats[who]
        cyc, late = st["cyc"], st["late"][0]
        clean = [r for r, k in zip(st["rate"], st["steal"]) if k == 0]
        print(f"  {who:<9} median of rounds: {statistics.median(st['rate']):.0f} Hz, p99 "
              f"{statistics.median(st['p99']) * 1e6:.0f} µs; all {len(cyc)} cycles: p99 {pct(cyc, 99) * 1e6:.0f} µs, "
              f"p99.9 {pct(cyc, 99.9) * 1e6:.0f} µs, overruns {late} ({100 * late / len(cyc):.1f} %), "
              f"failed reads {st['failed'][0]}; rounds without steal: {len(clean)}"
              + (f", their median {statistics.median(clean):.0f} Hz" if clean else ""))
        print(f"  {'':<9} achievable on this machine now: {1 / statistics.median(cyc):.0f} Hz unpaced "
              f"(1/median cycle), {1 / pct(cyc, 99):.0f} Hz with 99 % of cycles inside the period (1/p99)")


def _paced_round(clock, fn, n: int, dt: float, cyc: list[float], failed: list[int]) -> tuple[int, float]:
    """``n`` cycles of ``fn`` paced at ``dt`` as the controller paces (no catch-up after an
    overrun); appends each cycle's time to ``cyc``; returns the overruns and the wall time (s)."""
    late = 0
    t0 = clock.now()
    deadline = t0 + dt
    for k in range(n):
        t = clock.now()
        try:
            fn(0.05 * math.sin(2 * math.pi * 0.5 * (t - t0)))
        except (OSError, RuntimeError):     # a failed read: counted, the loop goes on
            failed[0] += 1
        done = clock.now()
        cyc.append(done - t)
        if done > deadline:
            late += 1
            deadline = done + dt
        else:
            clock.sleep_until(deadline)
            deadline += dt
    return late, clock.now() - t0


def scans(pty: str) -> None:
    ids = list(range(253))
    for method in ("ping", "broadcast"):
        t = time.perf_counter()
        found = dxl.scan(pty, [BAUD], ids, method=method)   # the servos answer at their own baud only
        dt = time.perf_counter() - t
        print(f"  scan ids 0-252 by {method:<9}: {dt:.2f} s, found {[f.id for f in found]}")
    t = time.perf_counter()
    found = dxl.scan(pty, [BAUD], list(range(0, 21)), method="ping")
    print(f"  scan ids 0-20  by ping     : {time.perf_counter() - t:.2f} s, found {[f.id for f in found]}")


def wire_run(config_path: str, config, a: argparse.Namespace, slack_ns: int | None, label: str,
             usb_ms: float = 0.0) -> None:
    """Both loops against the emulator with 4 Mbps wire timing (and, ``usb_ms``, a USB adapter's
    latency timer); the fraction of the wire limit each reaches, and where a gimbalctl cycle's time goes."""
    emu = EmulatorProcess(config_path, wire_timing=True, timer_slack_ns=slack_ns, usb_latency_ms=usb_ms)
    try:
        gm, sm = compare(emu, config, max(100, a.cycles // 2), a.rounds, label)
        limit = BAUD / (10 * WIRE_BYTES)
        wire = WIRE_BYTES * 10 / BAUD
        if usb_ms:
            model = 1 / (wire + usb_ms * 1e-3)
            print(f"  with the adapter's latency timer at {usb_ms:g} ms a cycle is at least the wire + the timer: "
                  f"{model:.0f} Hz; gimbalctl "
                  f"reaches {1 / gm:.0f} Hz = {1 / gm / model:.0%} of that, the SDK {1 / sm:.0f} Hz = "
                  f"{1 / sm / model:.0%}")
            return
        print(f"  wire limit for {WIRE_BYTES} bytes at 4 Mbps: {limit:.0f} Hz ({wire * 1e6:.0f} µs); gimbalctl "
              f"reaches {1 / gm:.0f} Hz = {1 / gm / limit:.0%} of it, the SDK {1 / sm:.0f} Hz = {1 / sm / limit:.0%}")
        st = emu.stats()["service"]
        late = st.get("wire_late", {}).get("median_us", 0.0)
        sw = st.get("SYNC_WRITE", {}).get("median_us", 0.0)
        fsr = st.get("FAST_SYNC_READ", {}).get("median_us", 0.0)
        rest = gm * 1e6 - wire * 1e6 - late
        print(f"  where a gimbalctl cycle of {gm * 1e6:.0f} µs goes (medians): the wire {wire * 1e6:.0f} µs; "
              f"the emulator's reply later than its wire model {late:.0f} µs (its sleep overshoot, or "
              f"service slower than the wire); the rest {max(0.0, rest):.0f} µs: hand-offs through the pty "
              f"and wake-ups of the emulator and the client, the client's own work, and the emulator's "
              f"service ({sw:.0f} µs sync write + {fsr:.0f} µs fast sync read) where it does not overlap "
              f"the modelled wire time. (No USB latency here: a pty has none; the last run models an adapter's.)")
    finally:
        emu.stop()


def rt_runs(emu: EmulatorProcess, config, a: argparse.Namespace) -> None:
    """The paced run at real-time priority (gimbalctl's ``--realtime 50``, the SDK loop given the
    same; the emulator, which stands in for servos that do not share the host's CPU, at 60), quiet,
    then with the machine loaded by one spinning process per core (at normal priority, both ways)."""
    from gimbalctl.realtime import check_priority
    from gimbalctl.errors import InputError
    try:
        check_priority(50)
    except InputError as e:
        print(f"paced at real-time priority: skipped ({e})")
        return
    with fifo(emu.p.pid, 60):
        paced(emu.pty, config, 1000.0, a.seconds, priority=50, emu=emu,
              label=" at real-time priority (both loops SCHED_FIFO 50, the emulator 60)")
    if a.no_load:
        return
    n = os.cpu_count() or 2
    with Burners(n):
        paced(emu.pty, config, 1000.0, a.seconds, emu=emu,
              label=f", loaded ({n} spinning processes), normal priority")
        with fifo(emu.p.pid, 60):
            paced(emu.pty, config, 1000.0, a.seconds, priority=50, emu=emu,
                  label=f", loaded ({n} spinning processes), real-time priority (loops 50, emulator 60)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=500, help="cycles per round and loop")
    ap.add_argument("--rounds", type=int, default=20, help="rounds (each: both loops, in turn)")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the paced 1 kHz run")
    ap.add_argument("--config", default=None)
    ap.add_argument("--no-scan", action="store_true", help="skip the scans")
    ap.add_argument("--no-strace", action="store_true", help="skip the system call count")
    ap.add_argument("--no-rt", action="store_true", help="skip the paced runs at real-time priority")
    ap.add_argument("--no-load", action="store_true", help="skip the paced runs on a loaded machine")
    ap.add_argument("--serve-emulator", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--wire-timing", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--timer-slack-ns", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--usb-latency-ms", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--no-precise", action="store_true",
                    help="skip the wire-timing run with the emulator's timer slack at 1 ns")
    a = ap.parse_args()
    if a.serve_emulator:
        return serve_emulator(a)
    config_path = str(resolve_config(a.config))
    config = load_config(config_path)
    t_start = time.perf_counter()
    print(f"bench_bus: {config.name}, ids {config.ids}, {os.cpu_count()} cores, "
          f"dynamixel-sdk {getattr(sdk, '__version__', '4.1.0')}, python {sys.version.split()[0]}")
    print(f"load average at start: {loadavg()}")

    block, spin = wakeup_round_trip()
    print(f"wake-up cost here: a byte to another process and back over pipes {block * 1e6:.1f} µs blocking, "
          f"{spin * 1e6:.1f} µs spinning (a loop that blocks pays the difference once per reply)")

    emu = EmulatorProcess(config_path, wire_timing=False)
    try:
        compare(emu, config, a.cycles, a.rounds, "no wire timing (emulator in its own process)")
        paced(emu.pty, config, 1000.0, a.seconds, emu=emu)
        if not a.no_rt:
            rt_runs(emu, config, a)
        if not a.no_strace:
            syscalls(emu, config)
        if not a.no_scan:
            print("scan (no wire timing):")
            scans(emu.pty)
    finally:
        emu.stop()

    wire_run(config_path, config, a, None, "4 Mbps wire timing")
    if not a.no_precise:
        wire_run(config_path, config, a, 1, "4 Mbps wire timing, the emulator's timer slack 1 ns (precise pacing)")
    wire_run(config_path, config, a, 1, "4 Mbps wire timing and a USB adapter with its latency timer at 1 ms "
             "(a U2D2/FTDI model; timer slack 1 ns)", usb_ms=1.0)
    print(f"load average at end: {loadavg()}  ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

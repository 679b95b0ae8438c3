"""Live control from asyncio: a coroutine streams targets to the gimbal while another watches it.

``session.live()`` runs the control loop in a background thread; its handle's ``set*`` calls return at
once (a solve, microseconds), so coroutines call them directly, no executor needed. A target older than
``timeout`` brakes the gimbal to a stop (here: if the producer stalls). Leaving the ``with`` blocks —
normally, through an exception, a cancelled task or Ctrl-C — brakes, then the config's stop action runs.

Keep blocking moves (``g.point``, ``g.play``) out of ``asyncio.to_thread``: outside the main thread a
Ctrl-C cannot reach the move; call them directly (they block the event loop while they run) or stream
them as live targets like this. Runs on the simulator by default (``--bus dxl://...`` for servos).
"""
from __future__ import annotations

import argparse
import asyncio
import math

import gimbalctl


async def circle(h: gimbalctl.LiveHandle, seconds: float, hz: float = 50.0) -> int:
    """A slow circle of the optical axis: yaw ±30°, pitch 20° ± 10°, ``hz`` targets a second."""
    loop = asyncio.get_running_loop()
    t0, n = loop.time(), 0
    while (t := loop.time() - t0) < seconds:
        w = 2 * math.pi * t / seconds
        h.set_euler((30 * math.sin(w), 20 + 10 * math.cos(w), 0), "ZYX", degrees=True)
        n += 1
        await asyncio.sleep(1 / hz)
    return n


async def watch(h: gimbalctl.LiveHandle, every: float = 0.25) -> None:
    """Print the measured orientation now and then (until cancelled)."""
    while True:
        await asyncio.sleep(every)
        yaw, pitch, _ = h.read().euler_deg
        print(f"  yaw {yaw:+6.1f}°  pitch {pitch:+6.1f}°")


async def main(args: argparse.Namespace) -> gimbalctl.Move:
    with gimbalctl.connect(bus=args.bus, config=args.config) as g:
        with g.live(timeout=0.3) as h:
            watcher = asyncio.create_task(watch(h))
            try:
                sent = await circle(h, args.seconds)
            finally:
                watcher.cancel()
            move = h.stop()                     # brake and hold; the session's stop action follows
        print(f"live done: {sent} targets sent, {h.received} accepted, {move.cycles} cycles, "
              f"tracking error RMS {move.rms_error_deg:.2f}°, stopped by {move.stopped_by}")
    return move


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bus", default="sim://")
    ap.add_argument("--config", default="yaw-pitch-roll")
    ap.add_argument("--seconds", type=float, default=4.0)
    m = asyncio.run(main(ap.parse_args()))
    assert m.ok

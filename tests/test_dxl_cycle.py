"""The prepared bus cycle of ``dxl://`` (gimbalctl.dxl.port): SyncWriter, GroupReader's checked
fast path, the input flush it skips, and the spin-or-block choice.

Byte-exactness is checked against the codec (gimbalctl.protocol2); replies come from a
scripted servo on a real pseudo-terminal, or from the emulator. No timing is asserted.
"""
from __future__ import annotations

import os
import random
import struct
import threading
import tty

import pytest

from gimbalctl import control_table as ct
from gimbalctl import protocol2 as p2
from gimbalctl.bus import open_bus
from gimbalctl.dxl import cycle as dxlcycle
from gimbalctl.dxl.cycle import GroupReader, SyncWriter
from gimbalctl.dxl.port import DynamixelPort
from gimbalctl.errors import BusTimeoutError, InputError, ProtocolError
from gimbalctl_sim.emulator import Emulator

IDS = (1, 2, 3)
ITEMS = (ct.PRESENT_VELOCITY, ct.PRESENT_POSITION)
TIMEOUT_MS = 2000           # generous: nothing here may time out unless it is meant to


# --------------------------------------------------------------------------- helpers

class Recorder:
    """Stands in for a DynamixelPort where only ``send`` is used."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, bool]] = []

    def send(self, packet, expects_reply=True) -> None:
        self.sent.append((bytes(packet), expects_reply))


class ScriptedServo:
    """The far end of a pty: answers each instruction packet with the next scripted reply
    (bytes, or a list of byte chunks written one after another; None: no answer)."""

    def __init__(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        self.master = master
        self.path = os.ttyname(slave)
        self._slave = slave
        self.replies: list = []
        self.requests: list[p2.Packet] = []
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        reader = p2.PacketReader()
        while not self._stop:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            for pkt in reader.feed(data):
                self.requests.append(pkt)
                if pkt.instruction == p2.Inst.SYNC_WRITE:
                    continue                  # never answered
                rep = self.replies.pop(0) if self.replies else None
                if rep is None:
                    continue
                for chunk in (rep if isinstance(rep, list) else [rep]):
                    os.write(self.master, chunk)

    def close(self) -> None:
        self._stop = True
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.fixture
def servo():
    s = ScriptedServo()
    yield s
    s.close()


@pytest.fixture
def port(servo):
    p = DynamixelPort(servo.path, 4_000_000, timeout_ms=TIMEOUT_MS, spin_us=0)
    p.open()
    yield p
    p.close()


def reply(segments=((0, 1, 10, 2048), (0, 2, -5, 1000), (0, 3, 0, 4095))) -> bytes:
    """A Fast Sync Read reply: (ERR, id, velocity, position) per servo."""
    return p2.fast_read_reply([(e, i, struct.pack("<ii", v, q)) for e, i, v, q in segments])


# --------------------------------------------------------------------------- CRC, two bytes a lookup

def test_crc_table_of_words_matches_the_codec():
    t = dxlcycle._crc_table16()
    rng = random.Random(17)
    for _ in range(2000):
        crc, a, b = rng.randrange(65536), rng.randrange(256), rng.randrange(256)
        assert t[crc ^ (a << 8 | b)] == p2.crc16(bytes((a, b)), crc)


# --------------------------------------------------------------------------- SyncWriter

@pytest.mark.parametrize("item", [ct.GOAL_POSITION, ct.GOAL_PWM, ct.LED, ct.PROFILE_VELOCITY])
@pytest.mark.parametrize("ids", [(1,), (1, 2), (1, 2, 3), (7, 9, 11, 200)])
def test_sync_writer_sends_what_the_codec_frames(item, ids):
    rec = Recorder()
    w = SyncWriter(rec, item, ids)
    rng = random.Random(item.address * 31 + len(ids))
    lo = -(1 << (8 * item.size - 1)) if item.signed else 0
    hi = (1 << (8 * item.size - (1 if item.signed else 0))) - 1
    cases = [[rng.randint(lo, hi) for _ in ids] for _ in range(200)]
    if item.size == 4 and item.signed:
        cases.append([-131073] * len(ids))         # FF FF FD FF: needs stuffing
        cases.append([0x00FDFFFF, 2048, -1, 5][:len(ids)])
    for values in cases:
        w.write(values)
        want = p2.instruction_packet(p2.BROADCAST_ID, p2.Inst.SYNC_WRITE, p2.sync_write_params(
            item.address, item.size, [(i, item.encode(v)) for i, v in zip(ids, values)]))
        assert rec.sent[-1] == (want, False), values
        pkt, _ = p2.read_packet(rec.sent[-1][0])
        assert pkt.instruction == p2.Inst.SYNC_WRITE


def test_sync_writer_refuses_a_value_that_does_not_fit():
    w = SyncWriter(Recorder(), ct.LED, IDS)
    with pytest.raises(InputError, match="LED"):
        w.write([0, 256, 0])


def test_stuffed_goal_goes_out_stuffed():
    rec = Recorder()
    SyncWriter(rec, ct.GOAL_POSITION, IDS).write([2048, -131073, 2048])
    assert b"\xff\xff\xfd\xfd\xff" in rec.sent[-1][0]


# --------------------------------------------------------------------------- GroupReader over a pty

def test_fast_read_values_and_segments(servo, port):
    r = GroupReader(port, ITEMS, IDS, fast=True)
    servo.replies = [reply(), reply(((0x80, 1, 1, 2), (0, 2, 3, 4), (0x84, 3, 0, 0)))]
    assert r.read_values(retries=0) == (0, 10, 2048, 0, -5, 1000, 0, 0, 4095)
    assert r.read(retries=0) == [(1, 0x80, struct.pack("<ii", 1, 2)), (2, 0, struct.pack("<ii", 3, 4)),
                                 (3, 0x84, bytes(8))]
    assert [q.instruction for q in servo.requests] == [p2.Inst.FAST_SYNC_READ] * 2


def test_a_clean_read_skips_the_next_flush_and_a_missing_reply_brings_it_back(servo, port):
    r = GroupReader(port, ITEMS, IDS, fast=True)
    w = SyncWriter(port, ct.GOAL_POSITION, IDS)
    servo.replies = [reply() for _ in range(5)]
    f0 = port.flushes
    r.read_values(retries=0)                      # first: the input is not known to be clean
    assert port.flushes == f0 + 1
    for _ in range(4):
        w.write([2048, 2048, 2048])               # a sync write leaves it clean
        i0 = port.io_calls
        assert r.read_values(retries=0)[2] == 2048
        assert port.io_calls - i0 == 3            # write, poll, readv: no flush
    assert port.flushes == f0 + 1
    # a reply with bytes after it: whatever they are, the next transaction flushes them
    servo.replies = [reply() + b"\xff\xff", reply()]
    r.read_values(retries=0)
    r.read_values(retries=0)
    assert port.flushes == f0 + 2
    # a missing reply: every transaction flushes for STALE_S afterwards
    servo.replies = [reply()[:20], None]          # a broken chain, then the ping naming servo 1
    port.timeout_ms = 50
    r2 = GroupReader(port, ITEMS, IDS, fast=True)
    with pytest.raises(BusTimeoutError):
        r2._transact(0, 0.0)
    port.timeout_ms = TIMEOUT_MS
    servo.replies = [reply(), reply()]
    f1 = port.flushes
    r.read_values(retries=0)
    r.read_values(retries=0)
    assert port.flushes == f1 + 2


def test_a_reply_in_pieces_or_after_garbage_is_read(servo, port):
    r = GroupReader(port, ITEMS, IDS, fast=True)
    good = reply()
    servo.replies = [[good[:5], good[5:30], good[30:]], b"\x00\x17\xff" + good]
    assert r.read_values(retries=0) == (0, 10, 2048, 0, -5, 1000, 0, 0, 4095)
    assert r.read_values(retries=0) == (0, 10, 2048, 0, -5, 1000, 0, 0, 4095)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_a_corrupt_segment_is_the_codecs_error(servo, port, k):
    bad = bytearray(reply())
    bad[8 + 12 * k + 11] ^= 0xFF                  # the segment's CRC (high byte)
    with pytest.raises(ProtocolError) as want:
        p2.parse_fast_read_reply(bytes(bad), [(i, 8) for i in IDS])
    r = GroupReader(port, ITEMS, IDS, fast=True)
    servo.replies = [bytes(bad)]
    with pytest.raises(ProtocolError) as got:
        r.read_values(retries=0)
    assert str(got.value) == str(want.value) and got.value.servo_id == IDS[k]


def test_a_wrong_id_or_length_is_the_codecs_error(servo, port):
    r = GroupReader(port, ITEMS, IDS, fast=True)
    swapped = reply(((0, 1, 0, 0), (0, 3, 0, 0), (0, 2, 0, 0)))
    servo.replies = [swapped]
    with pytest.raises(ProtocolError, match="segment 1 is from id 3"):
        r.read_values(retries=0)


def test_a_broken_chain_names_the_first_silent_servo(servo, port):
    port.timeout_ms = 50
    r = GroupReader(port, ITEMS, IDS, fast=True)
    full = reply()
    servo.replies = [full[:8 + 12], None, None, None]    # servo 2's segment never comes; pings unanswered
    with pytest.raises(BusTimeoutError) as ei:
        r.read_values(retries=0)
    assert ei.value.servo_id == 1                 # the ping (unanswered) names the first it tries
    assert "got 20 of 44 bytes; no data from servo 2" in str(ei.value)


def test_corrupt_then_good_is_retried(servo, port):
    bad = bytearray(reply())
    bad[-1] ^= 0x01
    r = GroupReader(port, ITEMS, IDS, fast=True)
    servo.replies = [bytes(bad), reply()]
    assert r.read_values(retries=1, budget=1.0)[2] == 2048
    assert [q.instruction for q in servo.requests] == [p2.Inst.FAST_SYNC_READ] * 2


# --------------------------------------------------------------------------- spin or block

def test_spin_only_when_due_soon_and_faster():
    class P:                                       # only what the constructor reads
        baud, return_delay_s, timeout_ms, latency_ms = 4_000_000, 0.0, 10.0, 1

        def reply_timeout(self, *a):
            return 0.01
    r = GroupReader(P(), ITEMS, IDS, fast=True)
    spin = 100e-6
    assert not r._choose_spin(spin)                # nothing known yet: block
    r._learn(False, 500e-6)
    assert not any(r._choose_spin(spin) for _ in range(100))    # not due soon: never tries
    r.latency = 80e-6
    assert r._choose_spin(spin)                    # due soon: tries spinning once
    r._learn(True, 60e-6)                          # and it was faster
    picks = [r._choose_spin(spin) for _ in range(64)]
    assert picks.count(False) == 4                 # spins, but blocks one read in 16
    r.latency_spin = 150e-6                        # spinning got slower than blocking (80 µs)
    every = r._every
    picks = [r._choose_spin(spin) for _ in range(every)]
    assert picks.count(True) == 1                  # one try in `every`
    r._learn(True, 200e-6)                         # the try lost: tries half as often
    assert r._every == 2 * every
    for _ in range(20):
        r._trying = True
        r._learn(True, 200e-6)
    assert r._every == 4096


# --------------------------------------------------------------------------- the bus cycle

def test_the_cycle_makes_four_system_calls_and_no_flush(config):
    with Emulator(config) as emu:
        with open_bus(f"dxl://{emu.port}?timeout_ms={TIMEOUT_MS}&spin_us=0", config) as bus:
            q = bus.read_state().positions
            bus.write_goals(q)
            bus.read_state()
            port = bus.port
            i0, f0, n = port.io_calls, port.flushes, 50
            for _ in range(n):
                bus.write_goals(q)
                bus.read_state()
            assert port.flushes == f0
            assert port.io_calls - i0 == 4 * n    # write, write, poll, readv


def test_spin_us_option_is_checked(config):
    from gimbalctl.dxl.bus import DynamixelBus
    with pytest.raises(InputError, match="spin_us"):
        DynamixelBus(config, path="/dev/null", spin_us="-1")
    assert DynamixelBus(config, path="/dev/null", spin_us="0").port.spin_s == 0.0


# --------------------------------------------------------------------------- the emulator's own time

def test_emulator_reports_its_service_time_per_instruction(config):
    with Emulator(config) as emu:
        with open_bus(f"dxl://{emu.port}?timeout_ms={TIMEOUT_MS}", config) as bus:
            emu.service.reset()
            q = bus.read_state().positions
            for _ in range(5):
                bus.write_goals(q)
                bus.read_state()
        s = emu.service.summary()
    assert s["SYNC_WRITE"]["n"] == 5 and s["FAST_SYNC_READ"]["n"] == 6
    assert all(0 <= v["median_us"] <= v["p99_us"] for v in s.values())
    assert "wire_late" not in s                   # no wire timing: nothing to be late against


def test_service_times_keep_the_latest_and_count_all():
    from gimbalctl_sim.emulator import ServiceTimes
    st = ServiceTimes(keep=4)
    for k in range(10):
        st.add("x", k * 1e-6)
    s = st.summary()["x"]
    assert s["n"] == 10 and s["median_us"] == pytest.approx(8.0) and s["p99_us"] == pytest.approx(9.0)
    st.reset()
    assert st.summary() == {}

"""Conformance of the Protocol 2.0 emulator, with the unmodified dynamixel-sdk as the client
over the pseudo-terminal (plus raw pyserial where the SDK cannot send what is needed)."""
from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import dynamixel_sdk as sdk
import pytest
import serial

from gimbalctl.config import load_config, resolve_config
from gimbalctl.errors import InputError, ProtocolError
from gimbalctl.protocol2 import (
    BACKUP_RESTORE_PARAMS, BACKUP_STORE_PARAMS, BROADCAST_ID, Err, Inst, PacketReader,
    instruction_packet, parse_fast_read_reply, read_packet, sync_read_params,
)
from gimbalctl_sim.emulator import Emulator, Fault, parse_faults
from gimbalctl_sim.world import World

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

COMM_SUCCESS = sdk.COMM_SUCCESS
SDK_LATENCY_MS = 60
SDK_TIMEOUT_S = (2 * SDK_LATENCY_MS + 2) / 1000
TORQUE, LED, SRL, REGISTERED, HW_ERR, WATCHDOG = 64, 65, 68, 69, 70, 98
GOAL, PRESENT_VEL, PRESENT_POS = 116, 128, 132
OP_MODE, RDT, HOMING = 11, 9, 20


def _world(config):
    return World.from_config(config)


@pytest.fixture(autouse=True)
def _sdk_client(fast_thread_switch, monkeypatch):
    # the SDK busy-polls in this thread while the emulator serves in another (fast_thread_switch);
    # its packet timeout is 2 × LATENCY_TIMER + 2 ms (its module constant, 16 → 34 ms):
    # 60 → 122 ms keeps a loaded test machine from turning slow replies into timeouts
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", SDK_LATENCY_MS)


@pytest.fixture
def emu(config):
    with Emulator(config, world=_world(config)) as e:
        yield e
    assert e.stats["internal_errors"] == 0, e.last_internal_error


class Client:
    """dynamixel-sdk on the emulator's pty; records every byte the SDK reads and every packet it sends."""

    def __init__(self, path: str, baud: int = 4_000_000):   # the default config's bus.baud: the
        # servos answer only at their own baud, which the emulator reads from the pty
        self.port = sdk.PortHandler(path)
        assert self.port.openPort()
        assert self.port.setBaudRate(baud)
        self.ph = sdk.PacketHandler(2.0)
        self.rx = bytearray()
        self.tx: list[bytes] = []
        read, write = self.port.readPort, self.port.writePort

        def recording_write(packet):
            self.tx.append(bytes(packet))
            return write(packet)
        self.port.writePort = recording_write

        def recording_read(length):
            data = read(length)
            self.rx += bytes(data)
            return data
        self.port.readPort = recording_read  # instance attribute: the SDK class is untouched

    def close(self) -> None:
        self.port.closePort()


@pytest.fixture
def client(emu):
    c = Client(emu.port)
    yield c
    c.close()


def raw_port(path: str) -> serial.Serial:
    return serial.Serial(path, 4_000_000, timeout=0.05)


def raw_reply(s: serial.Serial, wait: float = 0.3, packets: int | None = 1) -> bytes:
    """Bytes received within ``wait`` s; returns early once ``packets`` whole packets arrived
    (``None``: always wait the full time, e.g. to show that nothing comes)."""
    deadline = time.monotonic() + wait
    out = bytearray()
    while time.monotonic() < deadline:
        out += s.read(4096)
        if packets is not None and len(PacketReader().feed(bytes(out))) >= packets:
            break
    return bytes(out)


# ------------------------------------------------------------------ ping, read, write

def test_ping_each_servo_and_missing_id(emu, client):
    for j in emu.config.joints:
        model, res, err = client.ph.ping(client.port, j.id)
        assert (res, err) == (COMM_SUCCESS, 0)
        assert model == {"XM430-W350": 1020, "XL430-W250": 1060, "XM540-W270": 1120}[j.servo]
    _, res, _ = client.ph.ping(client.port, 42)
    assert res == sdk.COMM_RX_TIMEOUT


def test_broadcast_ping_every_servo_answers_in_turn(emu, client):
    found, res = client.ph.broadcastPing(client.port)
    assert res == COMM_SUCCESS
    assert sorted(found) == [1, 2, 3]
    assert all(v[0] == 1020 for v in found.values())
    _, fw_res, _ = client.ph.read1ByteTxRx(client.port, 1, 6)
    assert fw_res == COMM_SUCCESS
    assert found[1][1] == client.ph.read1ByteTxRx(client.port, 1, 6)[0]
    # the replies are separate status packets, in id order
    r = PacketReader()
    pkts = r.feed(bytes(client.rx[:3 * 14]))
    assert [p.id for p in pkts] == [1, 2, 3] and all(p.instruction == Inst.STATUS for p in pkts)


def test_read_write_round_trip_and_the_world_moves(emu, client):
    ph, port = client.ph, client.port
    pos0, res, err = ph.read4ByteTxRx(port, 2, PRESENT_POS)
    assert (res, err) == (COMM_SUCCESS, 0)
    goal = pos0 + 300
    assert ph.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    with emu.lock:
        assert emu.world.servos[1].read(TORQUE, 1) == (0, b"\x01")
    assert ph.write4ByteTxRx(port, 2, GOAL, goal) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 2, GOAL)[0] == goal
    deadline = time.monotonic() + 3.0
    pos = pos0
    while time.monotonic() < deadline and abs(pos - goal) > 20:
        time.sleep(0.05)
        pos = ph.read4ByteTxRx(port, 2, PRESENT_POS)[0]
    assert abs(pos - goal) <= 20, f"servo 2 at {pos}, goal {goal}: world not advanced to the wall clock"
    assert abs(ph.read4ByteTxRx(port, 1, PRESENT_POS)[0] - pos0) < 20   # others did not move


def test_write_to_broadcast_executes_without_reply(emu, client):
    assert client.ph.write1ByteTxRx(client.port, BROADCAST_ID, LED, 1)[0] == COMM_SUCCESS
    client.rx.clear()
    time.sleep(0.02)
    with emu.lock:
        assert [fw.read(LED, 1)[1] for fw in emu.world.servos] == [b"\x01"] * 3
    assert client.port.ser.in_waiting == 0


# ------------------------------------------------------------------ error cases

def test_eeprom_write_with_torque_on_is_access_error(client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 1, OP_MODE, 4) == (COMM_SUCCESS, 0)       # torque off: fine
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, OP_MODE, 3) == (COMM_SUCCESS, Err.ACCESS)
    assert ph.read1ByteTxRx(port, 1, OP_MODE)[0] == 4
    assert ph.getRxPacketError(Err.ACCESS)  # the SDK names it too


def test_out_of_range_goal_is_data_range_error(client):
    ph, port = client.ph, client.port
    # servo 3 in position mode (3): Goal Position must lie inside the position limits
    assert ph.read1ByteTxRx(port, 3, OP_MODE)[0] == 3
    hi = ph.read4ByteTxRx(port, 3, 48)[0]
    assert ph.write4ByteTxRx(port, 3, GOAL, hi + 1) == (COMM_SUCCESS, Err.DATA_RANGE)
    assert ph.write4ByteTxRx(port, 3, GOAL, hi) == (COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 3, GOAL)[0] == hi


def test_read_outside_table_and_write_read_only(client):
    ph, port = client.ph, client.port
    client.rx.clear()
    _, res, err = ph.readTxRx(client.port, 1, 250, 8)
    assert (res, err) == (COMM_SUCCESS, Err.ACCESS)
    pkt, _ = read_packet(bytes(client.rx))
    assert pkt.params == b"" and pkt.error == Err.ACCESS          # no data with the error
    assert ph.write4ByteTxRx(port, 1, PRESENT_POS, 5) == (COMM_SUCCESS, Err.ACCESS)


def test_bad_crc_gets_no_reply_and_stream_resyncs(emu):
    with raw_port(emu.port) as s:
        bad = bytearray(instruction_packet(1, Inst.PING))
        bad[-1] ^= 0x5A
        s.write(bytes(bad))
        assert raw_reply(s, 0.15, None) == b""
        s.write(b"\x00\xff" + bytes(bad) + instruction_packet(2, Inst.PING))   # garbage, bad, good
        pkt, _ = read_packet(raw_reply(s))
        assert pkt is not None and pkt.id == 2 and pkt.error == 0
    assert emu.stats["crc_errors"] == 2


def test_unknown_instruction_and_bad_lengths(emu):
    with raw_port(emu.port) as s:
        s.write(instruction_packet(1, 0x77))
        assert read_packet(raw_reply(s))[0].error == Err.INSTRUCTION
        s.write(instruction_packet(1, Inst.READ, b"\x84\x00"))
        assert read_packet(raw_reply(s))[0].error == Err.DATA_LENGTH


# ------------------------------------------------------------------ reg write, action, reset, reboot, clear

def test_reg_write_then_action(emu, client):
    ph, port = client.ph, client.port
    assert ph.regWriteTxRx(port, 2, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, REGISTERED)[0] == 1
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 0          # not yet
    assert ph.action(port, 2) == COMM_SUCCESS              # the SDK does not wait for a reply
    time.sleep(0.02)
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 1
    assert ph.read1ByteTxRx(port, 2, REGISTERED)[0] == 0
    # broadcast action runs every registered write, with no reply
    assert ph.regWriteTxRx(port, 1, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.regWriteTxRx(port, 3, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.action(port, BROADCAST_ID) == COMM_SUCCESS
    time.sleep(0.02)
    assert [ph.read1ByteTxRx(port, i, LED)[0] for i in (1, 2, 3)] == [1, 1, 1]
    # Action with nothing registered: Instruction Error
    with raw_port(emu.port) as s:
        s.write(instruction_packet(1, Inst.ACTION))
        assert read_packet(raw_reply(s))[0].error == Err.INSTRUCTION


def test_factory_reset_keeps_id_and_baud_with_option_2(client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 2, RDT, 0) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, LED, 1) == (COMM_SUCCESS, 0)
    baud = ph.read1ByteTxRx(port, 2, 8)[0]
    assert ph.factoryReset(port, 2, 0x02) == (COMM_SUCCESS, 0)
    time.sleep(0.02)
    assert ph.read1ByteTxRx(port, 2, RDT) == (250, COMM_SUCCESS, 0)    # back to the default
    assert ph.read1ByteTxRx(port, 2, 8)[0] == baud
    assert ph.read1ByteTxRx(port, 2, LED)[0] == 0
    # broadcast factory reset of everything (0xFF) is ignored
    assert ph.write1ByteTxRx(port, 3, RDT, 7) == (COMM_SUCCESS, 0)
    ph.factoryReset(port, BROADCAST_ID, 0xFF)
    time.sleep(0.02)
    assert ph.read1ByteTxRx(port, 3, RDT) == (7, COMM_SUCCESS, 0)


def test_reboot_clears_a_latched_hardware_error(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 3, TORQUE, 1) == (COMM_SUCCESS, 0)
    emu.inject("hwerror:id=3:bits=0x20")
    val, res, err = ph.read1ByteTxRx(port, 3, HW_ERR)
    assert (val, res) == (0x20, COMM_SUCCESS)
    assert err & Err.ALERT                                  # the Alert bit in every reply
    assert ph.read1ByteTxRx(port, 3, TORQUE)[0] == 0       # overload is in Shutdown: torque off
    assert ph.read1ByteTxRx(port, 1, HW_ERR) == (0, COMM_SUCCESS, 0)
    res, err = ph.reboot(port, 3)
    assert res == COMM_SUCCESS and err & Err.ALERT         # the status goes out before the reboot
    time.sleep(0.02)
    assert ph.read1ByteTxRx(port, 3, HW_ERR) == (0, COMM_SUCCESS, 0)


def test_clear_multiturn(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 1, OP_MODE, 4) == (COMM_SUCCESS, 0)      # extended position
    for i in (2, 3):                              # hold pitch and roll (gravity would swing yaw)
        assert ph.write1ByteTxRx(port, i, TORQUE, 1) == (COMM_SUCCESS, 0)
    with emu.lock:                                # turn the yaw shaft 1.25 turns by hand
        q = emu.world.joint_positions()
        q[0] = 1.25 * 2 * math.pi                 # inside the joint range (±540°)
        emu.world.set_joint_positions(q)
    time.sleep(0.05)
    before = struct.unpack("<i", struct.pack("<I", ph.read4ByteTxRx(port, 1, PRESENT_POS)[0]))[0]
    assert abs(before - (2048 + 1.25 * 4096)) <= 4                          # multi-turn count
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, 0)
    after = ph.read4ByteTxRx(port, 1, PRESENT_POS)[0]
    assert 0 <= after < 4096 and abs(after - before % 4096) <= 4            # back within one turn


# ------------------------------------------------------------------ group reads and writes

def test_sync_write_and_sync_read(client):
    ph, port = client.ph, client.port
    sw = sdk.GroupSyncWrite(port, ph, GOAL, 4)
    goals = {1: 1500, 2: 2100, 3: 2500}
    for i, g in goals.items():
        assert sw.addParam(i, list(struct.pack("<i", g)))
    assert sw.txPacket() == COMM_SUCCESS
    sr = sdk.GroupSyncRead(port, ph, GOAL, 4)
    for i in goals:
        sr.addParam(i)
    assert sr.txRxPacket() == COMM_SUCCESS
    assert {i: sr.getData(i, GOAL, 4) for i in goals} == goals
    # one status packet per servo, in list order
    pkts = PacketReader().feed(bytes(client.rx))
    assert [p.id for p in pkts[-3:]] == [1, 2, 3]


def _positions(emu) -> dict[int, int]:
    with emu.lock:
        return {fw.id: struct.unpack("<i", fw.read(PRESENT_POS, 4)[1])[0] for fw in emu.world.servos}


def test_fast_sync_read_of_position_and_velocity(emu, client):
    ph, port = client.ph, client.port
    sr = sdk.GroupSyncRead(port, ph, PRESENT_VEL, 8)
    for i in (1, 2, 3):
        sr.addParam(i)
    client.rx.clear()
    before = _positions(emu)          # with torque off the pitch joint falls: bracket the read
    assert sr.fastSyncRead() == COMM_SUCCESS
    after = _positions(emu)
    got = {i: sr.getData(i, PRESENT_POS, 4) for i in (1, 2, 3)}
    for i in (1, 2, 3):
        lo, hi = sorted((before[i], after[i]))
        assert lo - 2 <= struct.unpack("<i", struct.pack("<I", got[i]))[0] <= hi + 2, (i, got[i], before, after)
    segs = parse_fast_read_reply(bytes(client.rx), [(1, 8), (2, 8), (3, 8)])
    assert [(i, e) for i, e, _ in segs] == [(1, 0), (2, 0), (3, 0)]
    assert {i: struct.unpack("<I", d[4:])[0] for i, _, d in segs} == got     # what the SDK decoded
    assert {i: sr.getData(i, PRESENT_VEL, 4) for i in (1, 2, 3)} == \
        {i: struct.unpack("<I", d[:4])[0] for i, _, d in segs}


def test_fast_reads_need_firmware_45(emu, client):
    with emu.lock:
        emu.world.servos[2].firmware_version = 44
    sr = sdk.GroupSyncRead(client.port, client.ph, GOAL, 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    assert sr.fastSyncRead() != COMM_SUCCESS          # servo 3 does not know the instruction
    assert sr.txRxPacket() == COMM_SUCCESS            # plain sync read is fine
    assert sr.getData(3, GOAL, 4) == client.ph.read4ByteTxRx(client.port, 3, GOAL)[0]


def test_secondary_id_executes_without_answering(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 2, 12, 1) == (COMM_SUCCESS, 0)     # servo 2 follows id 1
    assert ph.write1ByteTxRx(port, 3, 12, 1) == (COMM_SUCCESS, 0)     # servo 3 too
    assert ph.write1ByteTxRx(port, 1, LED, 1) == (COMM_SUCCESS, 0)    # one reply: servo 1's
    assert [ph.read1ByteTxRx(port, i, LED)[0] for i in (1, 2, 3)] == [1, 1, 1]
    sw = sdk.GroupSyncWrite(port, ph, RDT, 1)
    sw.addParam(1, [40])
    assert sw.txPacket() == COMM_SUCCESS
    assert [ph.read1ByteTxRx(port, i, RDT)[0] for i in (1, 2, 3)] == [40, 40, 40]
    client.rx.clear()
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert len(PacketReader().feed(bytes(client.rx))) == 1


def test_garbage_on_the_line_then_service_resumes(emu):
    import random
    rng = random.Random(5)
    with raw_port(emu.port) as s:
        junk = bytes(rng.choice([0xFF, 0xFD, 0x00, 0x55, rng.randrange(256)]) for _ in range(3000))
        s.write(junk)
        raw_reply(s, 0.3, None)
        time.sleep(0.06)                                  # let a dangling partial packet expire
        s.write(instruction_packet(3, Inst.PING))
        pkt, _ = read_packet(raw_reply(s))
        assert pkt is not None and pkt.id == 3 and pkt.params[:2] == (1020).to_bytes(2, "little")


def test_changing_the_id(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 3, 7, 9) == (COMM_SUCCESS, 0)   # answered under the old id
    assert ph.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 9)[:2] == (1020, COMM_SUCCESS)
    with emu.lock:
        assert [fw.id for fw in emu.world.servos] == [1, 2, 9]


def test_bulk_write_and_bulk_read(client):
    ph, port = client.ph, client.port
    bw = sdk.GroupBulkWrite(port, ph)
    assert bw.addParam(1, LED, 1, [1])
    assert bw.addParam(2, GOAL, 4, list(struct.pack("<i", 1234)))
    assert bw.addParam(3, RDT, 1, [17])
    assert bw.txPacket() == COMM_SUCCESS
    br = sdk.GroupBulkRead(port, ph)
    assert br.addParam(1, LED, 1) and br.addParam(2, GOAL, 4) and br.addParam(3, 0, 2)
    assert br.txRxPacket() == COMM_SUCCESS
    assert br.getData(1, LED, 1) == 1
    assert br.getData(2, GOAL, 4) == 1234
    assert br.getData(3, 0, 2) == 1020
    assert ph.read1ByteTxRx(port, 3, RDT)[0] == 17


def test_fast_bulk_read(client):
    ph, port = client.ph, client.port
    assert ph.write4ByteTxRx(port, 2, GOAL, 2222) == (COMM_SUCCESS, 0)
    br = sdk.GroupBulkRead(port, ph)
    # ids 1, 2, 3 with these addresses/lengths avoid the SDK's id-search bug (see below)
    assert br.addParam(1, PRESENT_POS, 4) and br.addParam(2, GOAL, 4) and br.addParam(3, 0, 2)
    client.rx.clear()
    assert br.fastBulkRead() == COMM_SUCCESS
    assert br.getData(2, GOAL, 4) == 2222
    assert br.getData(3, 0, 2) == 1020
    pos = br.getData(1, PRESENT_POS, 4)
    segs = parse_fast_read_reply(bytes(client.rx), [(1, 4), (2, 4), (3, 2)])
    assert segs[0] == (1, 0, struct.pack("<i", pos))
    assert b"\xff\xff\xfd\xfd" not in bytes(client.rx)   # fast replies are never stuffed


def test_fast_bulk_read_sdk_bug_is_the_sdks(tmp_path):
    # ids 1, 4, 5 reading 4 bytes: id 4 equals the length byte of id 1's entry, and the SDK
    # finds ids by value in its flat parameter list.
    text = (CONFIGS / "yaw-pitch-roll.toml").read_text()
    text = text.replace("id = 2\n", "id = 4\n").replace("id = 3\n", "id = 5\n")
    (tmp_path / "ids145.toml").write_text(text)
    cfg = load_config(tmp_path / "ids145.toml")
    assert cfg.ids == (1, 4, 5)
    with Emulator(cfg, world=_world(cfg)) as emu:
        c = Client(emu.port)
        try:
            goals = {1: 1000, 4: 2000, 5: 3000}                 # static, distinct values
            for i, g in goals.items():
                assert c.ph.write4ByteTxRx(c.port, i, GOAL, g) == (COMM_SUCCESS, 0)
            want = [struct.pack("<i", g) for g in goals.values()]
            br = sdk.GroupBulkRead(c.port, c.ph)
            for i in (1, 4, 5):
                assert br.addParam(i, GOAL, 4)
            c.rx.clear()
            assert br.fastBulkRead() == COMM_SUCCESS           # the SDK claims success ...
            with pytest.raises(IndexError):                   # ... but lost a segment
                [br.getData(i, GOAL, 4) for i in (1, 4, 5)]
            # the bytes it received are a correct reply: our codec decodes every segment
            segs = parse_fast_read_reply(bytes(c.rx), [(1, 4), (4, 4), (5, 4)])
            assert [(i, e, d) for i, e, d in segs] == [(1, 0, want[0]), (4, 0, want[1]), (5, 0, want[2])]
            # and plain bulk read of the same items works
            assert br.txRxPacket() == COMM_SUCCESS
            assert [struct.pack("<i", br.getData(i, GOAL, 4)) for i in (1, 4, 5)] == want
        finally:
            c.close()


# ------------------------------------------------------------------ stuffing

def test_multiturn_minus_131073_written_unstuffed_and_read_back_stuffed(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 1, OP_MODE, 4) == (COMM_SUCCESS, 0)     # extended position
    value = -131073
    assert struct.pack("<i", value) == b"\xff\xff\xfd\xff"
    # the SDK sends FF FF FD FF unstuffed (LEN 09); the emulator reads by LEN and accepts it
    assert ph.write4ByteTxRx(port, 1, GOAL, value) == (COMM_SUCCESS, 0)
    assert client.tx[-1] == bytes.fromhex("FF FF FD 00 01 09 00 03 74 00 FF FF FD FF") + client.tx[-1][-2:]
    with emu.lock:
        assert emu.world.servos[0].read(GOAL, 4) == (0, b"\xff\xff\xfd\xff")
    client.rx.clear()
    assert ph.read4ByteTxRx(port, 1, GOAL) == (value & 0xFFFFFFFF, COMM_SUCCESS, 0)
    # the reply was stuffed on the wire (the SDK removed it)
    assert b"\xff\xff\xfd\xfd\xff" in bytes(client.rx)
    assert client.rx[5] == 9            # LEN = 0x55 + ERR + 4 data + 1 stuffing byte + 2 CRC
    # a correctly stuffed write (as gimbalctl.dxl sends it) works the same
    with raw_port(emu.port) as s:
        s.write(instruction_packet(1, Inst.WRITE, struct.pack("<Hi", HOMING, 0)))
        assert read_packet(raw_reply(s))[0].error == 0
        s.write(instruction_packet(1, Inst.WRITE, struct.pack("<Hi", GOAL, 0)))
        s.write(instruction_packet(1, Inst.WRITE, struct.pack("<Hi", GOAL, value)))
        rep = raw_reply(s, packets=2)
    with emu.lock:
        assert emu.world.servos[0].read(GOAL, 4) == (0, b"\xff\xff\xfd\xff")
    assert len(PacketReader().feed(rep)) == 2


# ------------------------------------------------------------------ status return level, alert

def test_status_return_level(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 2, SRL, 1) == (COMM_SUCCESS, 0)   # answered: level was 2
    assert ph.write1ByteTxRx(port, 2, LED, 1)[0] == sdk.COMM_RX_TIMEOUT  # executed, not answered
    assert ph.read1ByteTxRx(port, 2, LED) == (1, COMM_SUCCESS, 0)         # reads answered
    ph.write1ByteTxRx(port, 2, SRL, 0)
    assert ph.read1ByteTxRx(port, 2, LED)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_SUCCESS                             # ping always
    with emu.lock:
        assert emu.world.servos[1].read(SRL, 1) == (0, b"\x00")


def test_alert_bit_in_group_replies(emu, client):
    emu.inject(Fault("hwerror", id=2, bits=0x04))
    sr = sdk.GroupSyncRead(client.port, client.ph, PRESENT_POS, 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    client.rx.clear()
    assert sr.fastSyncRead() == COMM_SUCCESS      # the SDK drops the error bytes ...
    segs = parse_fast_read_reply(bytes(client.rx), [(1, 4), (2, 4), (3, 4)])
    assert [e for _, e, _ in segs] == [0, Err.ALERT, 0]   # ... our codec keeps them
    client.rx.clear()
    assert sr.txRxPacket() == COMM_SUCCESS
    assert [p.error for p in PacketReader().feed(bytes(client.rx))] == [0, Err.ALERT, 0]


def test_bus_watchdog_fires_while_idle(emu, client):
    ph, port = client.ph, client.port
    assert ph.write1ByteTxRx(port, 1, WATCHDOG, 3) == (COMM_SUCCESS, 0)    # 60 ms
    assert ph.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    time.sleep(0.25)                                                       # no instructions
    val = ph.read1ByteTxRx(port, 1, WATCHDOG)[0]
    assert val == 0xFF                                                     # −1: it fired
    assert ph.write4ByteTxRx(port, 1, GOAL, 2100) == (COMM_SUCCESS, Err.DATA_RANGE)


# ------------------------------------------------------------------ faults

def test_fault_drop_crc_delay_and_count(emu, client):
    ph, port = client.ph, client.port
    emu.inject("drop:id=2:count=1")
    assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    emu.inject("crc:id=1")
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_CORRUPT
    emu.inject(f"delay:id=3:ms={2000 * SDK_TIMEOUT_S:.0f}")
    assert ph.ping(port, 3)[1] == sdk.COMM_RX_TIMEOUT       # later than the SDK's window
    time.sleep(1.2 * SDK_TIMEOUT_S)                         # the late reply has gone out by now
    emu.clear_faults()
    assert [ph.ping(port, i)[1] for i in (1, 2, 3)] == [COMM_SUCCESS] * 3


def test_fault_drop_probability_is_seeded(config):
    def pattern(seed):
        with Emulator(config, world=_world(config), faults="drop:id=1:p=0.5", seed=seed) as e:
            c = Client(e.port)
            try:
                return [c.ph.ping(c.port, 1)[1] == COMM_SUCCESS for _ in range(12)]
            finally:
                c.close()
    a = pattern(3)
    assert a == pattern(3)
    assert 0 < sum(a) < 12


def test_fault_disconnect_window_and_fast_read_chain(emu, client):
    ph, port = client.ph, client.port
    end = emu.elapsed() + 1.0
    emu.inject(Fault("disconnect", id=2, at=0.0, until=end))
    assert ph.write1ByteTxRx(port, 2, LED, 1)[0] == sdk.COMM_RX_TIMEOUT
    sr = sdk.GroupSyncRead(port, ph, PRESENT_POS, 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    assert sr.fastSyncRead() != COMM_SUCCESS            # the chain breaks at servo 2
    assert emu.elapsed() < end, "machine too slow: the disconnect window ended early"
    time.sleep(max(0.0, end - emu.elapsed()) + 0.05)
    assert ph.read1ByteTxRx(port, 2, LED) == (0, COMM_SUCCESS, 0)   # the write never arrived
    assert sr.fastSyncRead() == COMM_SUCCESS


def test_fast_read_faults_break_or_corrupt_one_segment(emu):
    req = instruction_packet(BROADCAST_ID, Inst.FAST_SYNC_READ, sync_read_params(PRESENT_POS, 4, [1, 2, 3]))
    with raw_port(emu.port) as s:
        s.write(req)
        full = raw_reply(s)
        assert [i for i, _, _ in parse_fast_read_reply(full, [(1, 4), (2, 4), (3, 4)])] == [1, 2, 3]
        emu.inject("crc:id=2:count=1")
        s.write(req)
        with pytest.raises(ProtocolError, match="id 2") as ei:
            parse_fast_read_reply(raw_reply(s), [(1, 4), (2, 4), (3, 4)])
        assert ei.value.servo_id == 2
        emu.inject("drop:id=2:count=1")
        s.write(req)
        cut = raw_reply(s, 0.15, None)
        assert cut[5] == full[5]                    # LEN still announces three servos ...
        assert len(cut) == 8 + 8                    # ... but the chain stopped after servo 1
        s.write(req)
        assert len(raw_reply(s)) == len(full)


def test_control_table_backup_and_restore(emu):
    store = instruction_packet(1, Inst.BACKUP, BACKUP_STORE_PARAMS)
    restore = instruction_packet(1, Inst.BACKUP, BACKUP_RESTORE_PARAMS)
    with raw_port(emu.port) as s:
        s.write(instruction_packet(1, Inst.BACKUP, BACKUP_RESTORE_PARAMS))
        assert read_packet(raw_reply(s))[0].error == Err.RESULT_FAIL     # nothing stored yet
        s.write(store)
        assert read_packet(raw_reply(s))[0].error == 0
        s.write(instruction_packet(1, Inst.WRITE, bytes((RDT, 0, 33))))
        raw_reply(s)
        with emu.lock:
            assert emu.world.servos[0].read(RDT, 1) == (0, bytes((33,)))
        s.write(restore)
        assert read_packet(raw_reply(s))[0].error == 0
        with emu.lock:
            assert emu.world.servos[0].read(RDT, 1) == (0, bytes((250,)))
        s.write(instruction_packet(1, Inst.WRITE, bytes((TORQUE, 0, 1))))
        raw_reply(s)
        s.write(store)
        assert read_packet(raw_reply(s))[0].error == Err.RESULT_FAIL     # torque must be off


def test_fault_hwerror_at_time(emu, client):
    emu.inject(f"hwerror:id=1:bits=0x20:at={emu.elapsed() + 0.3:.3f}")
    assert client.ph.read1ByteTxRx(client.port, 1, HW_ERR) == (0, COMM_SUCCESS, 0)
    time.sleep(0.4)
    val, res, err = client.ph.read1ByteTxRx(client.port, 1, HW_ERR)
    assert (val, res, err) == (0x20, COMM_SUCCESS, Err.ALERT)


def test_realtime_false_world_moves_only_when_advanced(config):
    with Emulator(config, world=_world(config), realtime=False, faults="hwerror:id=2:at=0.5") as e:
        c = Client(e.port)
        try:
            t0 = c.ph.read2ByteTxRx(c.port, 1, 120)[0]            # Realtime Tick (ms)
            time.sleep(0.1)
            assert c.ph.read2ByteTxRx(c.port, 1, 120)[0] == t0
            assert c.ph.read1ByteTxRx(c.port, 2, HW_ERR) == (0, COMM_SUCCESS, 0)
            e.advance_to(0.6)
            assert c.ph.read2ByteTxRx(c.port, 1, 120)[0] == t0 + 600
            assert c.ph.read1ByteTxRx(c.port, 2, HW_ERR) == (0x20, COMM_SUCCESS, Err.ALERT)
        finally:
            c.close()


def test_fault_spec_grammar():
    fs = parse_faults("drop:id=2:p=0.5,hwerror:id=3:bits=0x20:at=2.0,disconnect:at=5, delay:ms=3:for=2")
    assert fs == [Fault("drop", id=2, p=0.5), Fault("hwerror", id=3, bits=0x20, at=2.0),
                  Fault("disconnect", at=5.0), Fault("delay", ms=3.0, until=2.0)]
    assert parse_faults(None) == [] and parse_faults("") == []
    assert Fault.parse("crc:count=2") == Fault("crc", count=2)


@pytest.mark.parametrize("spec,msg", [
    ("explode", "unknown kind 'explode'"),
    ("drop:id=x", "id='x' is not an integer"),
    ("drop:p=2", "p=2.0 outside 0..1"),
    ("drop,,crc", "part 2 is empty"),
    ("drop:id", "'id' is not KEY=VALUE"),
    ("drop:colour=red", "unknown key 'colour'"),
    ("hwerror:ms=3", "hwerror does not take 'ms'"),
    ("delay:id=1", "needs ms="),
    ("disconnect:at=5:until=1", "before at"),
    ("drop:until=1:for=2", "given twice"),
    ("drop:p=nan", "not a number"),
])
def test_fault_spec_errors_name_the_bad_part(spec, msg):
    with pytest.raises(InputError, match=msg.replace("(", r"\(").replace(".", r"\.")):
        parse_faults(spec)


def test_protocol_layer_survives_random_packets(config):
    # no pty: feed seeded random instruction packets straight to the protocol layer
    import random
    rng = random.Random(66)
    e = Emulator(config, world=_world(config), realtime=False)
    insts = [v for k, v in vars(Inst).items() if k.isupper() and k != "STATUS"] + [0x00, 0x7F, 0xFF]
    n_replies = 0
    for _ in range(1500):
        sid = rng.choice([1, 2, 3, 9, BROADCAST_ID])
        inst = rng.choice(insts)
        if rng.random() < 0.5:
            params = bytes(rng.randrange(256) for _ in range(rng.randrange(12)))
        else:   # plausible addresses/lengths so that reads and writes get past the framing
            params = struct.pack("<HH", rng.randrange(0, 260), rng.randrange(0, 9)) + \
                bytes(rng.choice([1, 2, 3, 0xFF]) for _ in range(rng.randrange(6)))
        pkt, _ = read_packet(instruction_packet(sid, inst, params))
        with e.lock:
            for rep in e.process(pkt):
                n_replies += 1
                if rep.servo_id == BROADCAST_ID:
                    assert rep.data[7] == Inst.STATUS
                else:
                    got, used = read_packet(rep.data)
                    assert used == len(rep.data) and got.instruction == Inst.STATUS
                    assert got.id == rep.servo_id and got.error & 0x7F <= Err.ACCESS
    assert n_replies > 300
    # the servos still answer sensibly afterwards (a reboot restores RAM)
    with e.lock:
        for fw in e.world.servos:
            fw.reboot()
            assert fw.read(0, 2) == (0, (1020).to_bytes(2, "little"))


# ------------------------------------------------------------------ wire timing

def test_other_models_from_their_config():
    cfg = load_config(resolve_config("yaw-pitch-roll-xl430"))
    with Emulator(cfg, world=_world(cfg)) as e:
        c = Client(e.port, cfg.bus.baud)
        try:
            assert c.ph.ping(c.port, 2)[:2] == (1060, COMM_SUCCESS)
            assert c.ph.write2ByteTxRx(c.port, 2, 102, 5) == (COMM_SUCCESS, Err.ACCESS)  # no Goal Current
        finally:
            c.close()


def test_wire_timing_lower_bound(config):
    # 57 600 baud: ping (10 bytes) + status (14 bytes) = 240 bit-times ≈ 4.2 ms, plus the
    # Return Delay Time (default 250 × 2 µs): a reply can never arrive sooner
    with Emulator(config, world=_world(config), wire_timing=True, baud=57600) as e:
        c = Client(e.port, 57600)
        try:
            assert c.ph.ping(c.port, 1)[1] == COMM_SUCCESS
            t = time.perf_counter()
            assert c.ph.ping(c.port, 1)[1] == COMM_SUCCESS
            assert time.perf_counter() - t >= 24 * 10 / 57600 + 0.0005
        finally:
            c.close()


def test_usb_latency_lower_bound(config):
    """A 1 ms-class USB adapter model: a reply under 62 bytes reaches the host no sooner than the
    latency timer after its wire time (here 5 ms, so that it dwarfs the wire at 4 Mbps)."""
    with Emulator(config, world=_world(config), wire_timing=True, baud=4_000_000, usb_latency_ms=5) as e:
        c = Client(e.port, 4_000_000)
        try:
            assert c.ph.ping(c.port, 1)[1] == COMM_SUCCESS
            t = time.perf_counter()
            assert c.ph.ping(c.port, 1)[1] == COMM_SUCCESS
            assert time.perf_counter() - t >= 0.005 + 24 * 10 / 4_000_000
        finally:
            c.close()


class _FakeTime:
    """monotonic/perf_counter that only a sleep advances (the emulator's send on a fake clock)."""

    def __init__(self):
        self.now = 100.0

    def monotonic(self):
        return self.now

    perf_counter = monotonic


def test_usb_latency_model_holds_the_partial_packet(config, monkeypatch):
    """What the adapter passes on, and when: whole 62-byte USB packets as they fill on the wire, the
    partial rest the latency timer after the last byte; the bus is free at the wire's end."""
    import gimbalctl_sim.emulator as em

    fake = _FakeTime()
    monkeypatch.setattr(em, "time", fake)
    monkeypatch.setattr(em, "_sleep_until", lambda t: setattr(fake, "now", max(fake.now, t)))
    e = Emulator(config, world=_world(config), wire_timing=True, baud=4_000_000, usb_latency_ms=1)
    sent: list[tuple[float, bytes]] = []
    monkeypatch.setattr(e, "_write", lambda data: sent.append((fake.now, bytes(data))))
    e._master = -1
    byte = 10 / 4_000_000
    # one 111-byte reply: 62 bytes at its end on the wire, the 49 left 1 ms later
    e._bus_free = fake.now
    t0 = fake.now
    long = bytes(range(111))
    e._send([em._Reply(1, long, 0.0, 0.0, 4_000_000)])
    assert [len(d) for _, d in sent] == [62, 49] and b"".join(d for _, d in sent) == long
    assert sent[0][0] == pytest.approx(t0 + 111 * byte) and sent[1][0] == pytest.approx(t0 + 111 * byte + 1e-3)
    assert e._bus_free == pytest.approx(t0 + 111 * byte)
    # three 19-byte status packets back to back (a plain sync read): one transfer, after the timer
    sent.clear()
    e._bus_free = t0 = fake.now
    reps = [em._Reply(i, bytes([i]) * 19, 0.0, 0.0, 4_000_000) for i in (1, 2, 3)]
    e._send(reps)
    assert [len(d) for _, d in sent] == [57] and sent[0][0] == pytest.approx(t0 + 57 * byte + 1e-3)
    # without the model, each reply as it ends on the wire
    e.usb_latency = 0.0
    sent.clear()
    e._bus_free = t0 = fake.now
    e._send(reps)
    assert [round((t - t0) / byte) for t, _ in sent] == [19, 38, 57]


def test_usb_latency_needs_wire_timing(config, capsys):
    from gimbalctl.cli import main
    with pytest.raises(InputError, match="needs wire_timing"):
        Emulator(config, world=_world(config), usb_latency_ms=1)
    assert main(["emulate", "--usb-latency-ms", "1"]) == 2
    assert "needs wire_timing" in capsys.readouterr().err
    with pytest.raises(InputError, match="0 to 255 ms"):
        Emulator(config, world=_world(config), wire_timing=True, usb_latency_ms=300)


# ------------------------------------------------------------------ the command

def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


@pytest.mark.parametrize("entry,stop", [("gimbalctl", signal.SIGTERM), ("module", signal.SIGINT)])
def test_gimbalctl_emulate_subprocess(entry, stop):
    # `gimbalctl emulate` stopped by SIGTERM, `python -m gimbalctl_sim.emulator` by Ctrl-C
    exe = Path(sys.executable).parent / "gimbalctl"
    if entry == "gimbalctl":
        cmd = [str(exe), "emulate"] if exe.exists() else [sys.executable, "-m", "gimbalctl.cli", "emulate"]
    else:
        cmd = [sys.executable, "-m", "gimbalctl_sim.emulator"]
    p = subprocess.Popen(cmd + ["--config", "yaw-pitch-roll", "--faults", "drop:id=3"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        path = p.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        c = Client(path)
        try:
            assert c.ph.ping(c.port, 1)[:2] == (1020, COMM_SUCCESS)
            assert c.ph.ping(c.port, 3)[1] == sdk.COMM_RX_TIMEOUT       # the fault from the CLI
        finally:
            c.close()
        p.send_signal(stop)
        assert p.wait(timeout=10) == 0
        assert "servos 1 XM430-W350 (yaw)" in p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_gimbalctl_emulate_bad_spec_exits_2(capsys):
    from gimbalctl.cli import main
    assert main(["emulate", "--faults", "drop:p=7"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert "p=7.0 outside 0..1" in err and "drop:p=7" in err
    assert main(["emulate", "--config", "no-such-gimbal"]) == 2
    assert "no-such-gimbal" in capsys.readouterr().err


def test_fault_for_an_unknown_servo_id_is_refused(config):
    from gimbalctl.errors import InputError

    with pytest.raises(InputError, match="no servo with id 9"):
        Emulator(config, faults="drop:id=9:p=0.5")

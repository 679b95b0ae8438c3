"""Protocol 2.0 codec, byte for byte against the e-Manual vectors and what dynamixel-sdk sends
(copied from /work/shared/reference/protocol2-vectors.txt)."""
from __future__ import annotations

import random
import struct

import pytest

from gimbalctl.errors import ProtocolError
from gimbalctl.protocol2 import (
    BROADCAST_ID, Err, Inst, Packet, PacketReader, bulk_read_params, bulk_write_params, crc16,
    error_name, fast_read_reply, instruction_packet, parse_bulk_read_params,
    parse_bulk_write_params, parse_fast_read_reply, parse_sync_read_params,
    parse_sync_write_params, read_packet, status_packet, stuff, sync_read_params,
    sync_write_params, unstuff,
)


def h(s: str) -> bytes:
    return bytes.fromhex(s)


# ---- the vectors ---------------------------------------------------------------------------
PING_1 = h("FF FF FD 00 01 03 00 01 19 4E")
PING_STATUS = h("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")
FAST_SYNC_INST = h("FF FF FD 00 FE 0A 00 8A 84 00 04 00 03 07 04 20 F2")
FAST_SYNC_REPLY = h("FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 00 07 1F 08 00 00 16 CA "
                    "00 04 FF 03 00 00 D1 9E")
FAST_BULK_REPLY = h("FF FF FD 00 FE 14 00 55 00 03 A6 00 00 00 67 A4 00 07 A5 01 24 74 00 04 1F D9 C1")
READ_POS = h("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
WRITE_GOAL = h("FF FF FD 00 01 09 00 03 74 00 00 08 00 00 42 89")
WRITE_TORQUE = h("FF FF FD 00 01 06 00 03 40 00 01 DB 66")
REBOOT_1 = h("FF FF FD 00 01 03 00 08 2F 4E")
SYNC_WRITE = h("FF FF FD 00 FE 16 00 83 74 00 04 00 01 00 04 00 00 02 00 08 00 00 03 00 0C 00 00 24 49")
SYNC_READ = h("FF FF FD 00 FE 0A 00 82 80 00 08 00 01 02 03 49 EA")
FAST_SYNC_READ = h("FF FF FD 00 FE 0A 00 8A 80 00 08 00 01 02 03 79 6A")
BULK_READ = h("FF FF FD 00 FE 0D 00 92 01 00 00 02 00 02 84 00 04 00 16 75")
SDK_UNSTUFFED_HOMING = h("FF FF FD 00 01 09 00 03 14 00 FF FF FD FF AD 05")
MINUS_131073 = struct.pack("<i", -131073)


def test_crc_check_value_and_running_form():
    assert crc16(h("FF FF FD 00 01 03 00 01")) == 0x4E19
    data = SYNC_WRITE[:-2]
    assert crc16(data) == 0x4924
    for cut in (1, 5, 13, len(data) - 1):
        assert crc16(data[cut:], crc16(data[:cut])) == crc16(data)


@pytest.mark.parametrize("pkt", [PING_1, FAST_SYNC_INST, READ_POS, WRITE_GOAL, WRITE_TORQUE, REBOOT_1,
                                 SYNC_WRITE, SYNC_READ, FAST_SYNC_READ, BULK_READ, PING_STATUS,
                                 FAST_SYNC_REPLY, FAST_BULK_REPLY, SDK_UNSTUFFED_HOMING])
def test_every_vector_crc(pkt):
    assert crc16(pkt[:-2]) == pkt[-2] | pkt[-1] << 8


def test_instruction_packets_match_vectors():
    assert instruction_packet(1, Inst.PING) == PING_1
    assert instruction_packet(1, Inst.READ, h("84 00 04 00")) == READ_POS
    assert instruction_packet(1, Inst.WRITE, h("74 00") + (2048).to_bytes(4, "little")) == WRITE_GOAL
    assert instruction_packet(1, Inst.WRITE, h("40 00 01")) == WRITE_TORQUE
    assert instruction_packet(1, Inst.REBOOT) == REBOOT_1
    assert instruction_packet(BROADCAST_ID, Inst.FAST_SYNC_READ, sync_read_params(132, 4, [3, 7, 4])) \
        == FAST_SYNC_INST
    items = [(i, (v).to_bytes(4, "little")) for i, v in ((1, 1024), (2, 2048), (3, 3072))]
    assert instruction_packet(BROADCAST_ID, Inst.SYNC_WRITE, sync_write_params(116, 4, items)) == SYNC_WRITE
    assert instruction_packet(BROADCAST_ID, Inst.SYNC_READ, sync_read_params(128, 8, [1, 2, 3])) == SYNC_READ
    assert instruction_packet(BROADCAST_ID, Inst.FAST_SYNC_READ, sync_read_params(128, 8, [1, 2, 3])) \
        == FAST_SYNC_READ
    assert instruction_packet(BROADCAST_ID, Inst.BULK_READ, bulk_read_params([(1, 0, 2), (2, 132, 4)])) \
        == BULK_READ


def test_fast_bulk_read_instruction_correct_crc():
    # the e-Manual's fast bulk read instruction (id 3: 132/4, id 7: 124/2, id 4: 146/1) carries
    # a copy-pasted CRC (20 F2); DA 2D is right
    pkt = instruction_packet(BROADCAST_ID, Inst.FAST_BULK_READ,
                             bulk_read_params([(3, 132, 4), (7, 124, 2), (4, 146, 1)]))
    assert pkt == h("FF FF FD 00 FE 12 00 9A 03 84 00 04 00 07 7C 00 02 00 04 92 00 01 00 DA 2D")


def test_status_packet_matches_vector():
    assert status_packet(1, 0, h("06 04 26")) == PING_STATUS
    pkt, n = read_packet(PING_STATUS)
    assert n == len(PING_STATUS)
    assert pkt == Packet(1, Inst.STATUS, h("06 04 26"), 0)


def test_fast_sync_read_reply_bytes_exact():
    segs = [(0, 3, h("A6 00 00 00")), (0, 7, h("1F 08 00 00")), (0, 4, h("FF 03 00 00"))]
    assert fast_read_reply(segs) == FAST_SYNC_REPLY
    got = parse_fast_read_reply(FAST_SYNC_REPLY, [(3, 4), (7, 4), (4, 4)])
    assert got == [(3, 0, h("A6 00 00 00")), (7, 0, h("1F 08 00 00")), (4, 0, h("FF 03 00 00"))]


def test_fast_bulk_read_reply_bytes_exact():
    segs = [(0, 3, h("A6 00 00 00")), (0, 7, h("A5 01")), (0, 4, h("1F"))]
    assert fast_read_reply(segs) == FAST_BULK_REPLY
    assert parse_fast_read_reply(FAST_BULK_REPLY, [(3, 4), (7, 2), (4, 1)]) == \
        [(3, 0, h("A6 00 00 00")), (7, 0, h("A5 01")), (4, 0, h("1F"))]


def test_fast_reply_errors_and_alert_survive():
    segs = [(0x80, 1, b"\x01\x02"), (0x07, 2, b""), (0x84, 3, b"\xff\xff\xfd")]
    reply = fast_read_reply(segs)
    assert b"\xff\xff\xfd\xfd" not in reply          # never stuffed
    got = parse_fast_read_reply(reply, [(1, 2), (2, 0), (3, 3)])
    assert [(e, i, d) for i, e, d in got] == segs


@pytest.mark.parametrize("where", [9, 12, 14, 20, 30])
def test_fast_reply_running_crc_detects_corruption(where):
    bad = bytearray(FAST_SYNC_REPLY)
    bad[where] ^= 0x01
    with pytest.raises(ProtocolError) as ei:
        parse_fast_read_reply(bytes(bad), [(3, 4), (7, 4), (4, 4)])
    assert ei.value.servo_id in (3, 7, 4)


def test_fast_reply_wrong_layout_refused():
    with pytest.raises(ProtocolError, match="LEN"):
        parse_fast_read_reply(FAST_SYNC_REPLY, [(3, 4), (7, 4)])
    with pytest.raises(ProtocolError, match="expected id 5"):
        parse_fast_read_reply(FAST_SYNC_REPLY, [(3, 4), (5, 4), (4, 4)])
    with pytest.raises(ProtocolError, match="broadcast"):
        parse_fast_read_reply(PING_STATUS, [(1, 3)])


@pytest.mark.parametrize("pkt,want", [
    (PING_1, Packet(1, Inst.PING, b"", None)),
    (READ_POS, Packet(1, Inst.READ, h("84 00 04 00"), None)),
    (SYNC_WRITE, Packet(0xFE, Inst.SYNC_WRITE, SYNC_WRITE[8:-2], None)),
    (BULK_READ, Packet(0xFE, Inst.BULK_READ, BULK_READ[8:-2], None)),
])
def test_read_packet_decodes_vectors(pkt, want):
    assert read_packet(pkt) == (want, len(pkt))


def test_read_packet_accepts_sdk_unstuffed_packet():
    pkt, n = read_packet(SDK_UNSTUFFED_HOMING)
    assert n == len(SDK_UNSTUFFED_HOMING)
    assert pkt == Packet(1, Inst.WRITE, h("14 00") + MINUS_131073, None)


def test_stuffing_the_minus_131073_write():
    assert MINUS_131073 == h("FF FF FD FF")
    pkt = instruction_packet(1, Inst.WRITE, h("14 00") + MINUS_131073)
    assert pkt[5] == 0x0A                              # LEN grew by one
    assert pkt[7:-2] == h("03 14 00 FF FF FD FD FF")
    assert crc16(pkt[:-2]) == pkt[-2] | pkt[-1] << 8   # CRC over the stuffed bytes
    assert pkt != SDK_UNSTUFFED_HOMING
    assert read_packet(pkt) == (Packet(1, Inst.WRITE, h("14 00") + MINUS_131073, None), len(pkt))
    st = status_packet(1, 0, MINUS_131073)
    assert st[8:-2] == h("00 FF FF FD FD FF")
    assert read_packet(st)[0] == Packet(1, Inst.STATUS, MINUS_131073, 0)


def test_stuff_unstuff_round_trip_seeded():
    rng = random.Random(6)
    alphabet = [0xFF, 0xFD, 0x00, 0x55]
    for _ in range(500):
        body = bytes(rng.choice(alphabet) for _ in range(rng.randint(0, 24)))
        s = stuff(body)
        assert unstuff(s) == body
        i = 0
        while (i := s.find(b"\xff\xff\xfd", i)) >= 0:   # no unstuffed pattern left
            assert s[i + 3:i + 4] == b"\xfd"
            i += 3
        pkt = instruction_packet(rng.randint(0, 252), Inst.WRITE, body)
        got, n = read_packet(b"\x00\xff" + pkt + b"\xff\xff")
        assert n == len(pkt) + 2 and got.params == body


def test_stuff_examples():
    assert stuff(h("FF FF FD")) == h("FF FF FD FD")
    assert stuff(h("01 FF FF FD 02 FF FF FD")) == h("01 FF FF FD FD 02 FF FF FD FD")
    assert stuff(h("FF FD FF FF")) == h("FF FD FF FF")
    assert unstuff(h("FF FF FD FF")) == h("FF FF FD FF")


def test_read_packet_incomplete_and_garbage():
    assert read_packet(b"") == (None, 0)
    assert read_packet(b"\x01\x02\x03") == (None, 3)
    assert read_packet(b"\x01\x02\xff\xff") == (None, 2)    # keeps a partial header
    assert read_packet(b"\x01" + PING_1[:-1]) == (None, 1)
    pkt, n = read_packet(b"\x10\x20" + PING_1 + READ_POS)
    assert pkt.instruction == Inst.PING and n == 2 + len(PING_1)


def test_read_packet_bad_crc_and_len_raise_with_drop():
    bad = bytearray(READ_POS)
    bad[-1] ^= 0xFF
    with pytest.raises(ProtocolError, match="CRC") as ei:
        read_packet(b"\x00\x00" + bytes(bad))
    assert ei.value.drop == 3 and ei.value.servo_id == 1
    badlen = h("FF FF FD 00 01 02 00 01 00 00")
    with pytest.raises(ProtocolError, match="LEN") as ei:
        read_packet(badlen)
    assert ei.value.drop == 1
    with pytest.raises(ProtocolError, match="LEN"):
        read_packet(h("FF FF FD 00 01 FF FF 01"), max_len=1000)


def test_packet_reader_resyncs():
    bad = bytearray(WRITE_GOAL)
    bad[10] ^= 0x40
    r = PacketReader()
    stream = b"\xaa" + bytes(bad) + PING_1 + READ_POS[:5]
    got = r.feed(stream[:7]) + r.feed(stream[7:])
    assert [p.instruction for p in got] == [Inst.PING]
    assert r.errors == 1 and "CRC" in str(r.last_error)
    got = r.feed(READ_POS[5:] + SDK_UNSTUFFED_HOMING)
    assert [p.instruction for p in got] == [Inst.READ, Inst.WRITE]
    assert got[1].params[2:] == MINUS_131073
    assert bytes(r.buffer) == b""


def test_group_params_round_trip_and_checks():
    items = [(1, b"\x01\x02"), (5, b"\xff\xff")]
    p = sync_write_params(116, 2, items)
    assert parse_sync_write_params(p) == (116, 2, items)
    assert parse_sync_read_params(sync_read_params(128, 8, [1, 2, 3])) == (128, 8, [1, 2, 3])
    br = [(1, 0, 2), (2, 132, 4)]
    assert parse_bulk_read_params(bulk_read_params(br)) == br
    bw = [(1, 116, b"\x00\x08\x00\x00"), (3, 64, b"\x01")]
    assert parse_bulk_write_params(bulk_write_params(bw)) == bw
    with pytest.raises(ValueError, match="id 5 has 1 bytes"):
        sync_write_params(116, 2, [(5, b"\x01")])
    with pytest.raises(ValueError, match="multiple"):
        parse_sync_write_params(p[:-1])
    with pytest.raises(ValueError, match="multiple of 5"):
        parse_bulk_read_params(b"\x01\x00")
    with pytest.raises(ValueError, match="announces"):
        parse_bulk_write_params(bulk_write_params(bw)[:-1])
    with pytest.raises(ValueError, match="servo id 253"):
        instruction_packet(253, Inst.PING)
    with pytest.raises(ValueError, match="servo id 254"):
        sync_read_params(0, 1, [254])


def test_error_names():
    assert error_name(0) == "No Error"
    assert error_name(Err.DATA_RANGE) == "Data Range Error"
    assert error_name(0x84) == "Data Range Error + Alert"
    assert error_name(Err.ACCESS) == "Access Error"
    assert error_name(0x80) == "Alert"
    assert error_name(0x01) == "Result Fail"
    assert error_name(0x02) == "Instruction Error"
    assert error_name(0x03) == "CRC Error"
    assert error_name(0x05) == "Data Length Error"
    assert error_name(0x06) == "Data Limit Error"
    assert error_name(0x09) == "Unknown Error 9"

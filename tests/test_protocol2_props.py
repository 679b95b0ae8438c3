"""Property tests of the Protocol 2.0 codec (issue 19): round trips for every packet the codec builds,
stream parsing that survives any garbage, corruption that is always caught, and parameter codecs that
either round-trip or refuse with the codec's own errors — never another exception."""
from __future__ import annotations

from hypothesis import example, given, settings, strategies as st

from gimbalctl import protocol2 as p2
from gimbalctl.errors import ProtocolError

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None)
ids = st.integers(0, p2.MAX_ID)
params = st.binary(max_size=300)
# bodies rich in the header/stuffing pattern, which is where codecs go wrong
pattern_params = st.lists(st.sampled_from([b"\xff", b"\xfd", b"\x00", b"\xff\xff\xfd", b"\xff\xff\xfd\xfd"]),
                          max_size=40).map(b"".join)


@SETTINGS
@given(ids, st.integers(0, 0xFF).filter(lambda i: i != p2.Inst.STATUS), st.one_of(params, pattern_params))
@example(1, p2.Inst.WRITE, b"\xff\xff\xfd")
@example(1, p2.Inst.SYNC_WRITE, b"\xff\xff\xfd\xfd\xff\xff\xfd")
def test_instruction_packets_round_trip(servo_id: int, inst: int, body: bytes) -> None:
    pkt = p2.instruction_packet(servo_id, inst, body)
    assert p2.HEADER not in pkt[7:-2]               # stuffing keeps the header out of INST + params
    got, n = p2.read_packet(pkt)
    assert n == len(pkt) and got == p2.Packet(servo_id, inst, body, None)


@SETTINGS
@given(ids, st.integers(0, 0xFF), st.one_of(params, pattern_params))
def test_status_packets_round_trip(servo_id: int, error: int, body: bytes) -> None:
    got, n = p2.read_packet(p2.status_packet(servo_id, error, body))
    assert got == p2.Packet(servo_id, p2.Inst.STATUS, body, error)


@SETTINGS
@given(st.one_of(params, pattern_params))
@example(b"\xff\xff\xfd")
@example(b"\xff\xff\xfd\xfd")
def test_stuffing_round_trips_and_hides_the_header(body: bytes) -> None:
    s = p2.stuff(body)
    assert p2.unstuff(s) == body
    # a stuffed body never contains a bare FF FF FD that is not followed by the stuffing FD
    i = s.find(b"\xff\xff\xfd")
    while i >= 0:
        assert s[i + 3:i + 4] == b"\xfd"
        i = s.find(b"\xff\xff\xfd", i + 4)


@SETTINGS
@given(st.lists(st.tuples(ids, st.integers(0, 0xFF), pattern_params), min_size=1, max_size=6),
       st.lists(st.binary(max_size=30), min_size=7, max_size=7), st.integers(1, 17))
def test_a_stream_with_garbage_yields_every_packet_in_order(packets, garbage, chunk) -> None:
    """Packets between arbitrary garbage, fed in arbitrary chunks: each packet comes out, in order (a
    garbage run may itself decode as a packet — only if its CRC holds — so the packets are a subsequence)."""
    want = [p2.Packet(i, p2.Inst.STATUS, b, e) for i, e, b in packets]
    stream = garbage[0] + b"".join(p2.status_packet(i, e, b) + g for (i, e, b), g in zip(packets, garbage[1:]))
    r = p2.PacketReader()
    got = []
    for k in range(0, len(stream), chunk):
        got += r.feed(stream[k:k + chunk])
    it = iter(got)
    assert all(any(g == w for g in it) for w in want)


@SETTINGS
@given(ids, pattern_params, st.data())
def test_any_single_byte_corruption_is_caught(servo_id: int, body: bytes, data) -> None:
    """CRC-16 catches every single-byte error: a corrupted packet never decodes as a different packet."""
    pkt = bytearray(p2.status_packet(servo_id, 0, body))
    i = data.draw(st.integers(0, len(pkt) - 1))
    pkt[i] ^= data.draw(st.integers(1, 0xFF))
    try:
        got, _ = p2.read_packet(bytes(pkt))
    except ProtocolError:
        return
    assert got is None, f"byte {i} corrupted, yet decoded as {got}"


@SETTINGS
@given(st.binary(max_size=400))
@example(b"\xff\xff\xfd\x00\x01\xff\xff")                       # impossible LEN
@example(b"\xff\xff\xfd\x00\x01\x03\x00\x55\x00\x00")           # a status packet too short for its ERR
def test_any_bytes_parse_or_raise_protocol_error(data: bytes) -> None:
    r = p2.PacketReader()
    for pkt in r.feed(data):
        assert isinstance(pkt, p2.Packet)
    try:
        p2.read_packet(data)
    except ProtocolError as e:
        assert 0 < e.drop <= len(data)                       # resynchronisation always makes progress


@SETTINGS
@given(st.integers(0, 0xFFFF), st.integers(1, 8), st.lists(ids, min_size=1, max_size=10, unique=True))
def test_sync_read_params_round_trip(address: int, size: int, servo_ids: list[int]) -> None:
    try:
        enc = p2.sync_read_params(address, size, servo_ids)
    except ValueError:
        return                                                 # e.g. address + size past the table
    assert p2.parse_sync_read_params(enc) == (address, size, servo_ids)


@SETTINGS
@given(st.integers(0, 0xFFFF), st.integers(1, 4), st.lists(ids, min_size=1, max_size=10, unique=True),
       st.data())
def test_sync_write_params_round_trip(address: int, size: int, servo_ids: list[int], data) -> None:
    items = [(i, data.draw(st.binary(min_size=size, max_size=size))) for i in servo_ids]
    try:
        enc = p2.sync_write_params(address, size, items)
    except ValueError:
        return
    assert p2.parse_sync_write_params(enc) == (address, size, items)


@SETTINGS
@given(st.binary(max_size=64))
def test_parameter_parsers_refuse_with_value_errors_only(data: bytes) -> None:
    for parse in (p2.parse_sync_read_params, p2.parse_sync_write_params, p2.parse_bulk_read_params,
                  p2.parse_bulk_write_params):
        try:
            parse(data)
        except (ValueError, ProtocolError):
            pass

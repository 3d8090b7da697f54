"""Combined API framing: CRC test vectors, command and reply framing, resynchronisation, and
property tests for round trips and any re-chunking of the byte stream."""

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocaplab.acquisition.protocol.codec import (
    MAX_SHORT_BODY,
    AsciiReply,
    BinaryReply,
    Command,
    CommandDecoder,
    ReplyDecoder,
    StreamedReply,
    encode_ascii_reply,
    encode_binary_reply,
    encode_command,
    encode_stream,
    parse_command,
)
from mocaplab.acquisition.protocol.crc import crc16
from mocaplab.shared.errors import ProtocolError

# docs/combined-api.md section 2.1: quoted in public sources, and derived.
QUOTED = {
    "INIT:": 0xE3A5, "OKAY": 0xA896, "RESET": 0xBE6F, "VER:0": 0x65EE,
    "GETINFO:Features.Firmware.Version": 0x0492, "TSTART:": 0x5423, "TSTOP:": 0x2C14,
    "BX:1803": 0x3D6C, "PHRQ:*********1****": 0xA4C1, "PHSR:00": 0x20FF, "PINIT:01": 0x31EA,
    "PINIT:02": 0x30AA, "PHINF:010075": 0x3CAF, "PHINF:020075": 0x3CEB, "PENA:02D": 0x9D3B,
    "SFLIST:03": 0x500F, "GET:Device.*": 0x722D, "GETINFO:Config.*": 0x1110,
    "SET:Param.Tracking.Illuminator Rate=2": 0x237A, "GETINFO:Info.Status.Alerts": 0x340A,
    "GETINFO:Info.Status.New Alerts": 0x33A3,
}
DERIVED = {
    "TX:0801": 0xC19B, "BX:0801": 0x00EC, "BX:1801": 0xFCED, "TX:1801": 0x3D9A, "BX:0001": 0xC26D,
    "TX:0001": 0x031A, "PHSR:01": 0xE03E, "PHSR:02": 0xE17E, "PHSR:03": 0x21BF, "PHSR:04": 0xE3FE,
    "COMM:50000": 0x0048, "COMM:60001": 0xC0CD, "COMM:70001": 0x00F0, "COMM:00000": 0x0084,
    "APIREV:": 0x443E, "VER:4": 0xA6EF, "SFLIST:00": 0x514F, "IRATE:2": 0xE97B, "BEEP:1": 0x8404,
    "BEEP:2": 0x8544, "PENA:0AD": 0xAD1E,
}


@pytest.mark.parametrize("text,crc", sorted({**QUOTED, **DERIVED}.items()))
def test_crc_vectors(text, crc):
    assert crc16(text.encode()) == crc


def test_crc_check_value_and_zero_property():
    assert crc16(b"123456789") == 0xBB3D
    data = b"any data at all"
    assert crc16(data + struct.pack("<H", crc16(data))) == 0  # CRC-16/ARC residue


def test_encode_command_forms():
    assert encode_command("INIT") == b"INIT:E3A5\r"
    assert encode_command("VER", "0") == b"VER:065EE\r"
    assert encode_command("BX", "0801", crc=False) == b"BX 0801\r"
    assert encode_command("INIT", crc=False) == b"INIT\r"
    for bad in ("init", "IN IT", "", "BX:"):
        with pytest.raises(ValueError):
            encode_command(bad)
    with pytest.raises(ValueError):
        encode_command("SET", "a\rb")


def test_parse_command():
    assert parse_command(b"VER:065EE") == Command("VER", "0", crc=True)
    assert parse_command(b"PHSR 01") == Command("PHSR", "01", crc=False)
    assert parse_command(b"INIT") == Command("INIT", "", crc=False)
    assert parse_command(b"SET:Param.Tracking.Illuminator Rate=2237A").params == \
        "Param.Tracking.Illuminator Rate=2"
    with pytest.raises(ProtocolError, match="does not match") as info:
        parse_command(b"VER:0FFFF", offset=100)
    assert info.value.offset == 105
    with pytest.raises(ProtocolError, match="not 4 hex"):
        parse_command(b"VER:0XYZW")
    with pytest.raises(ProtocolError, match="printable"):
        parse_command(b"VER\x01")


def test_command_decoder_recovers_from_garbage_and_long_lines():
    d = CommandDecoder(max_length=64)
    items = d.feed(b"\xff\xfeGARBAGE\rINIT:E3A5\r" + b"X" * 100)
    assert isinstance(items[0], ProtocolError) and items[1] == Command("INIT", "", True)
    assert isinstance(items[2], ProtocolError) and "longer than 64" in str(items[2])
    assert d.feed(b"more junk\rBX 0801\r") == [Command("BX", "0801", crc=False)]


def test_ascii_replies_and_multiline():
    d = ReplyDecoder()
    assert d.feed(b"OKAYA896\r") == [AsciiReply(b"OKAY")]
    ver = "Polaris Vega\nNDI S/N: P9-00000\nFreeze Tag: Polaris Vega 008.000"
    assert d.feed(encode_ascii_reply(ver)) == [AsciiReply(ver.encode())]
    assert d.feed(b"RESETBE6F\r") == [AsciiReply(b"RESET")]


def test_golden_bx_example():
    wire = bytes.fromhex("c4a52d0030430101010000803f000000000000000000000000000020410000a041"
                         "00007ac4cdcccc3d31000000d2040000000043d8")
    (reply,) = ReplyDecoder().feed(wire)
    assert isinstance(reply, BinaryReply) and len(reply.body) == 45
    assert encode_binary_reply(reply.body) == wire


def test_bad_header_crc_body_crc_length_and_resync():
    good = encode_binary_reply(b"\x00\x00\x00")
    bad_head = bytearray(good)
    bad_head[4] ^= 0xFF
    bad_body = bytearray(good)
    bad_body[-1] ^= 0xFF
    huge = b"\xc4\xa5" + struct.pack("<H", MAX_SHORT_BODY + 1)
    huge += struct.pack("<H", crc16(huge))
    d = ReplyDecoder()
    items = d.feed(bytes(bad_head) + b"OKAYA896\r" + bytes(bad_body) + huge + b"OKAYA896\r")
    kinds = [type(i).__name__ for i in items]
    assert kinds[0] == "ProtocolError" and "header CRC" in str(items[0])
    assert AsciiReply(b"OKAY") in items
    assert any("body CRC" in str(i) for i in items if isinstance(i, ProtocolError))
    assert any("exceeds the largest legal reply" in str(i) for i in items
               if isinstance(i, ProtocolError))
    assert items[-1] == AsciiReply(b"OKAY")
    assert d.pending == 0


def test_error_offsets_count_the_whole_stream():
    d = ReplyDecoder()
    d.feed(b"OKAYA896\r")               # 9 bytes
    (err,) = d.feed(b"OKAY0000\r")
    assert isinstance(err, ProtocolError) and err.offset == 9 + 4


def test_truncated_reply_waits_then_resets():
    d = ReplyDecoder()
    wire = encode_binary_reply(b"\x01" * 40)
    assert d.feed(wire[:20]) == [] and d.pending == 20
    d.reset()
    assert d.feed(b"OKAYA896\r") == [AsciiReply(b"OKAY")]


def test_non_ascii_bytes_in_ascii_reply():
    (err, ok) = ReplyDecoder().feed(b"OK\x80AYA896\rOKAYA896\r")[:2]
    assert isinstance(err, ProtocolError) and err.offset == 2 and "0x80" in str(err)


def test_stream_wrapper_and_long_reply():
    inner = encode_binary_reply(b"\x00\x00\x00")
    wire = encode_stream("track1", inner) + encode_long_reply(b"abc")
    items = ReplyDecoder().feed(wire)
    assert items == [StreamedReply("track1", BinaryReply(b"\x00\x00\x00")),
                     BinaryReply(b"abc", long=True)]


def test_decoder_state_is_bounded():
    d = ReplyDecoder()
    d.feed(b"A" * 200_000)        # an ASCII "reply" that never ends
    assert d.pending <= 70_000


replies = st.one_of(
    st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=60)
    .map(lambda s: ("a", s.encode())),
    st.binary(max_size=300).map(lambda b: ("b", b)),
    st.tuples(st.text(alphabet="abcdef0123", min_size=1, max_size=8), st.binary(max_size=50))
    .map(lambda t: ("s", t)),
)


def _wire(item):
    kind, value = item
    if kind == "a":
        return encode_ascii_reply(value), AsciiReply(value)
    if kind == "b":
        return encode_binary_reply(value), BinaryReply(value)
    ident, body = value
    return encode_stream(ident, encode_binary_reply(body)), StreamedReply(ident, BinaryReply(body))


@settings(max_examples=200, deadline=None)
@given(st.lists(replies, max_size=8), st.data())
def test_any_rechunking_gives_the_same_replies(items, data):
    pairs = [_wire(i) for i in items]
    stream = b"".join(w for w, _ in pairs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    d = ReplyDecoder()
    out = []
    prev = 0
    for c in cuts + [len(stream)]:
        out += d.feed(stream[prev:c])
        prev = c
    assert out == [r for _, r in pairs]
    assert d.pending == 0


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40),
       st.booleans(), st.data())
def test_command_round_trip_any_chunking(params, with_crc, data):
    name = data.draw(st.sampled_from(["INIT", "BX", "PHSR", "SET", "GETINFO", "PVWR"]))
    if not with_crc:
        params = params.strip()
    wire = encode_command(name, params, crc=with_crc) * 3
    d = CommandDecoder()
    out = []
    step = data.draw(st.integers(1, 7))
    for i in range(0, len(wire), step):
        out += d.feed(wire[i:i + step])
    assert out == [Command(name, params, with_crc)] * 3


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_garbage_never_raises(blob):
    d = ReplyDecoder()
    for item in d.feed(blob):
        assert isinstance(item, (AsciiReply, BinaryReply, StreamedReply, ProtocolError))
    for item in CommandDecoder().feed(blob):
        assert isinstance(item, (Command, ProtocolError))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600))
def test_fast_crc_equals_bitwise_definition(blob):
    from mocaplab.acquisition.protocol.crc import crc16_reference

    assert crc16(blob) == crc16_reference(blob)
    assert crc16(bytearray(blob)) == crc16_reference(blob)


def encode_long_reply(body: bytes) -> bytes:
    """A reply in the long form (``C8 A5``, a 32-bit length, the body, no CRCs), which a device
    may send and the decoder must take; the simulator never sends one."""
    import struct

    from mocaplab.acquisition.protocol.codec import LONG_START

    return LONG_START + struct.pack("<I", len(body)) + body

"""BX, TX and set-up replies: golden examples, round trips, and malformed bodies."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mocaplab.acquisition.protocol.crc import crc16
from mocaplab.acquisition.protocol.frame import matrix_to_quaternion, quaternion_to_matrix
from mocaplab.acquisition.protocol.replies import (
    ToolInfo,
    check_reply,
    encode_phinf,
    encode_phsr,
    parse_apirev,
    parse_get,
    parse_phinf,
    parse_phrq,
    parse_phsr,
    parse_ver,
)
from mocaplab.acquisition.protocol.tracking import (
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    STRAY_MISSING,
    ToolData,
    TrackingReply,
    encode_bx,
    encode_tx,
    parse_bx,
    parse_tx,
)
from mocaplab.shared.errors import DeviceError, ProtocolError

GOLDEN_BX_BODY = bytes.fromhex("0101010000803f000000000000000000000000000020410000a04100007ac4cd"
                               "cccc3d31000000d20400000000")
GOLDEN_TX = "0101+10000+00000+00000+00000+001000+002000-100000+0100000000031000004D2\n0000"


def test_golden_bx():
    r = parse_bx(GOLDEN_BX_BODY, 0x0001)
    (t,) = r.tools
    assert t.handle == 1 and t.status == HANDLE_VALID and t.quaternion == (1, 0, 0, 0)
    assert t.translation_mm == (10, 20, -1000) and t.rms_error_mm == pytest.approx(0.1)
    assert t.port_status == 0x31 and t.frame_number == 1234 and r.system_status == 0
    assert encode_bx(r, 0x0001) == GOLDEN_BX_BODY


def test_golden_tx():
    assert crc16(GOLDEN_TX.encode()) == 0x0541
    r = parse_tx(GOLDEN_TX, 0x0001)
    (t,) = r.tools
    assert t.quaternion == (1, 0, 0, 0) and t.translation_mm == (10, 20, -1000)
    assert t.rms_error_mm == 0.1 and t.port_status == 0x31 and t.frame_number == 1234
    assert encode_tx(r, 0x0001) == GOLDEN_TX


def seven_tools(rng, *, with_markers=True):
    tools = []
    for h in range(1, 8):
        if h == 3:
            tools.append(ToolData(h, HANDLE_MISSING, port_status=0x31, frame_number=99,
                                  markers_mm=(), markers_out_of_volume=()))
            continue
        if h == 7:
            tools.append(ToolData(h, HANDLE_DISABLED))
            continue
        q = Rotation.random(random_state=h).as_quat()
        markers = tuple(tuple(rng.uniform(-1000, 1000, 3).astype(np.float32).tolist())
                        for _ in range(4)) if with_markers else ()
        tools.append(ToolData(h, HANDLE_VALID, quaternion=(q[3], q[0], q[1], q[2]),
                              translation_mm=tuple(rng.uniform(-500, 500, 3).tolist()),
                              rms_error_mm=0.25, port_status=0x31, frame_number=100 + h,
                              tool_info=0, marker_info=(3, 3, 3, 0) + (0,) * 16,
                              stray_status=STRAY_MISSING, markers_mm=markers,
                              markers_out_of_volume=(False, True, False, False)[:len(markers)]))
    return TrackingReply(tuple(tools), system_status=0x0040,
                         strays_mm=((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0)),
                         strays_out_of_volume=(False, True, False), strays_extended=(0, 1, 0))


def _close(a, b):
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-4)
    return a == b


@pytest.mark.parametrize("options", [0x0001, 0x0801, 0x0803, 0x0809, 0x1809, 0x180F, 0x380F])
@pytest.mark.parametrize("order", ["first", "last"])
def test_bx_round_trip_seven_tools(options, order):
    reply = seven_tools(np.random.default_rng(options))
    back = parse_bx(encode_bx(reply, options, bit_order=order), options, bit_order=order)
    assert back.system_status == reply.system_status
    for a, b in zip(back.tools, reply.tools):
        assert a.handle == b.handle and a.status == b.status
        if options & 0x0001 and b.status == HANDLE_VALID:
            assert _close(a.quaternion, b.quaternion) and _close(a.translation_mm, b.translation_mm)
        if options & 0x0008 and b.status != HANDLE_DISABLED:
            assert _close(a.markers_mm, b.markers_mm)
            assert a.markers_out_of_volume == b.markers_out_of_volume
    if options & 0x1000:
        assert back.strays_mm == reply.strays_mm
        assert back.strays_out_of_volume == reply.strays_out_of_volume


@pytest.mark.parametrize("options", [0x0001, 0x0801, 0x1801, 0x0803, 0x0805])
def test_tx_round_trip(options):
    reply = seven_tools(np.random.default_rng(1), with_markers=False)
    text = encode_tx(reply, options)
    back = parse_tx(text, options)
    for a, b in zip(back.tools, reply.tools):
        assert a.handle == b.handle and a.status == b.status
        if b.status == HANDLE_VALID and options & 1:
            assert all(abs(x - y) <= 0.5e-4 for x, y in zip(a.quaternion, b.quaternion))
            assert all(abs(x - y) <= 0.005 for x, y in zip(a.translation_mm, b.translation_mm))
    if options & 0x1000:
        assert back.strays_out_of_volume == reply.strays_out_of_volume


@pytest.mark.parametrize("mutate,match", [
    (lambda b: b[:-1], "system status"),
    (lambda b: b[:10], "reply ends inside a transform"),
    (lambda b: b + b"\x00", "after the system status"),
    (lambda b: bytes([2]) + b[1:], "status 0x00|reply ends"),
    (lambda b: b[:2] + bytes([0x09]) + b[3:], "status 0x09"),
])
def test_malformed_bx(mutate, match):
    with pytest.raises(ProtocolError, match=match) as info:
        parse_bx(mutate(GOLDEN_BX_BODY), 0x0001)
    assert info.value.offset is not None


def test_unknown_reply_options():
    with pytest.raises(ProtocolError, match="unknown reply option bits 0x4000"):
        parse_bx(GOLDEN_BX_BODY, 0x4001)
    with pytest.raises(ProtocolError, match="unknown"):
        parse_tx(GOLDEN_TX, 0x0100)


@pytest.mark.parametrize("text,match", [
    (GOLDEN_TX.replace("+10000", "+1X000", 1), "quaternion"),
    (GOLDEN_TX.replace("00000031", "0000003G"), "port status"),
    ("0Z" + GOLDEN_TX[2:], "handle count"),
    (GOLDEN_TX.replace("\n", "-"), "line feed"),
    (GOLDEN_TX + "00", "after the system status"),
    ("02" + GOLDEN_TX[2:], "quaternion|handle|port status"),
])
def test_malformed_tx(text, match):
    with pytest.raises(ProtocolError, match=match):
        parse_tx(text, 0x0001)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200), st.sampled_from([0x0001, 0x0801, 0x0809, 0x1809, 0x080F]))
def test_bx_parser_never_raises_anything_else(blob, options):
    try:
        parse_bx(blob, options)
    except ProtocolError:
        pass


def test_setup_replies():
    assert parse_phsr("020100120031") == [(0x01, 0x001), (0x20, 0x031)]
    assert parse_phsr(encode_phsr([(0x0A, 0x031)])) == [(0x0A, 0x031)]
    with pytest.raises(ProtocolError):
        parse_phsr("03010010")
    assert parse_phrq("0A") == 0x0A
    info = ToolInfo("02", 0, 0, "01", "NDI", "001", "3456789A", 0x31, "8700339", 0x28)
    text = encode_phinf(info, 0x0015)
    assert len(text) == 33 + 20 + 2
    assert parse_phinf(text, 0x0015) == info
    assert parse_phinf("UNOCCUPIED", 0x0001) is None
    assert str(parse_apirev("G.003.004")) == "G.003.004" and parse_apirev("G.003.004").supports_stream
    assert not parse_apirev("G.001.005").supports_stream
    ver = parse_ver("Polaris Vega Control Firmware\nNDI S/N: P9-00001\nFreeze Tag: Polaris Vega 008")
    assert ver["NDI S/N"] == "P9-00001" and ver["type"].startswith("Polaris Vega")
    assert parse_get("Param.Tracking.Frame Frequency=60\nDevice.Type.0=PS") == {
        "Param.Tracking.Frame Frequency": "60", "Device.Type.0": "PS"}
    with pytest.raises(DeviceError) as err:
        check_reply("ERROR0C", "BX:0801")
    assert err.value.code == 0x0C and "current mode" in err.value.meaning


def test_quaternion_matrix_round_trip():
    rot = Rotation.random(50, random_state=3)
    mats = rot.as_matrix()
    q = matrix_to_quaternion(mats)
    np.testing.assert_allclose(quaternion_to_matrix(q), mats, atol=1e-12)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(quaternion_to_matrix(2.0 * q), mats, atol=1e-12)  # not normalised
    assert np.isnan(quaternion_to_matrix(np.full(4, np.nan))).all()


def test_get_errors_name_the_line():
    with pytest.raises(ProtocolError, match="GET line 'broken' has no '='") as err:
        parse_get("a=1\nbroken")
    assert err.value.offset == 4

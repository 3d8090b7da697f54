"""The frame bus: lossless encoding, non-blocking publishing, visible gaps, loopback by default."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocaplab.acquisition.bus.messages import TOPIC_FRAME, TOPIC_STATUS, encode_frame
from mocaplab.acquisition.bus.security import Curve, make_keys
from mocaplab.acquisition.bus.sockets import Publisher, Subscriber
from mocaplab.shared.addresses import is_loopback
from mocaplab.shared.errors import BusError

from helpers import decode_frame, same_frame, sample_frame, subscribed


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 6), st.booleans())
def test_encode_decode_round_trip(seed, n_bodies, gap):
    frame = sample_frame(np.random.default_rng(seed), seed % 1000, n_bodies, gap)
    parts = encode_frame(frame, seq=seed)
    assert parts[0] == TOPIC_FRAME and all(isinstance(p, bytes) for p in parts)
    seq, back = decode_frame(parts)
    assert seq == seed
    same_frame(frame, back)


def test_malformed_messages():
    frame = sample_frame(np.random.default_rng(0))
    parts = encode_frame(frame, 1)
    with pytest.raises(BusError, match="buffer holds"):
        decode_frame(parts[:3] + [parts[3][:-8]] + parts[4:])
    with pytest.raises(BusError, match="schema"):
        decode_frame([parts[0], b'{"v": 99}'] + parts[2:])
    with pytest.raises(BusError, match="not a mocaplab bus message"):
        decode_frame([b"other", b"{}"])


def test_publish_subscribe_in_order():
    pub = Publisher("tcp://127.0.0.1:*")
    sub = Subscriber(pub.endpoint, (TOPIC_FRAME, TOPIC_STATUS), context=pub.context)
    try:
        rng = np.random.default_rng(1)
        subscribed(pub, sub)                     # the slow-joiner handshake
        frames = [sample_frame(rng, n) for n in range(20)]
        for f in frames:
            assert pub.frame(f)
        got = []
        while len(got) < 20:
            msg = sub.receive(timeout_s=2)
            assert msg is not None
            if msg.topic == TOPIC_FRAME:
                got.append(msg)
        assert [m.seq for m in got] == list(range(1, 21)) and sub.lost == 0
        for f, m in zip(frames, got):
            same_frame(f, m.frame)
    finally:
        sub.close()
        pub.close()


def test_stuck_subscriber_never_slows_the_publisher_and_sees_the_gap():
    pub = Publisher("tcp://127.0.0.1:*", hwm=100)
    sub = Subscriber(pub.endpoint, (TOPIC_FRAME, TOPIC_STATUS), context=pub.context, hwm=100)
    try:
        frame = sample_frame(np.random.default_rng(2), n_bodies=7)
        subscribed(pub, sub)
        t0 = time.perf_counter()
        for _ in range(20_000):                      # nobody reads meanwhile
            pub.frame(frame)
        elapsed = time.perf_counter() - t0
        assert elapsed < 10.0                        # never blocked on the subscriber
        seqs = []
        while (msg := sub.receive(timeout_s=0.5)) is not None:
            if msg.topic == TOPIC_FRAME:                 # (a late handshake probe aside)
                seqs.append(msg.seq)
        assert seqs and len(seqs) < 20_000            # the stuck subscriber lost messages...
        pub.frame(frame)                              # ...which the next message it gets shows
        msg = sub.receive(timeout_s=2)
        assert msg is not None and msg.seq == 20_001
        assert msg.lost == 20_000 - seqs[-1] and sub.lost >= msg.lost
    finally:
        sub.close()
        pub.close()


def test_loopback_by_default_and_curve_elsewhere(tmp_path):
    assert is_loopback("tcp://127.0.0.1:5555") and is_loopback("tcp://[::1]:5555")
    assert not is_loopback("tcp://0.0.0.0:5555") and not is_loopback("tcp://192.168.1.5:1")
    with pytest.raises(BusError, match="not a loopback address"):
        Publisher("tcp://0.0.0.0:*")
    server_secret, client_secret = make_keys(tmp_path / "keys")
    server_curve = Curve.load(server_secret)
    client_curve = Curve.load(client_secret, server_secret.with_suffix(".key"))
    pub = Publisher("tcp://127.0.0.1:*", curve=server_curve)
    sub = Subscriber(pub.endpoint, (TOPIC_STATUS,), context=pub.context, curve=client_curve)
    try:
        assert subscribed(pub, sub).header["link"] == "up"
    finally:
        sub.close()
        pub.close()
    assert (tmp_path / "keys" / "server.key_secret").stat().st_mode & 0o077 == 0


def test_keys_command(tmp_path, capsys):
    from mocaplab.acquisition.cli.keys import keys_command

    assert keys_command([str(tmp_path / "k")]) == 0
    assert (tmp_path / "k" / "client.key").is_file()
    assert keys_command([str(tmp_path / "k")]) == 2      # never overwrites keys
    assert "not overwriting" in capsys.readouterr().err


def test_a_frame_header_with_plates_that_are_not_plates_is_refused_in_one_line():
    """A frame message's ``plates`` (docs/bus.md) are checked before any buffer is sized by
    them: a count of samples, a rate or corners out of range are a one-line BusError; a good
    one decodes to the same block."""
    import json

    import numpy as np

    from mocaplab.acquisition.bus.messages import decode_frames, encode_frames
    from mocaplab.acquisition.protocol.frame import FrameBlock, FrameLayout, PlateLayout

    plate = PlateLayout(1, 2, 200.0, tuple(float(v) for v in range(12)))
    lay = FrameLayout(("A",), (1,), (0,), (), (plate,))
    block = FrameBlock(lay, np.zeros((1, lay.n_ints), dtype=np.int64),
                       np.arange(lay.n_floats, dtype=float)[None], np.empty((0, 3)))
    parts = encode_frames(block, 5)
    _, back = decode_frames(parts)
    assert back.layout == lay
    np.testing.assert_array_equal(back.plate_values(), block.plate_values())
    for key, bad, says in (("samples", 10_000, "samples 10000 is not from 1 to 1000"),
                           ("rate_hz", -1, "rate_hz -1 is not a positive number"),
                           ("corners_mm", [0] * 11, "corners_mm is not 12 finite numbers"),
                           ("number", "1", "plate number '1' is not from 1 to 255")):
        header = json.loads(parts[1])
        header["plates"][0][key] = bad
        with pytest.raises(BusError, match=says) as err:
            decode_frames([parts[0], json.dumps(header).encode(), *parts[2:]])
        assert "\n" not in str(err.value)


@pytest.mark.parametrize("host, loopback", [
    ("127.0.0.1", True), ("127.0.0.2", True), ("localhost", True), ("::1", True), ("[::1]", True),
    ("0.0.0.0", False), ("::", False), ("192.168.1.5", False), ("localhost.example.org", False),
    ("", False)])
def test_one_answer_to_is_this_loopback(host, loopback):
    """The bus, the dashboard and the simulator ask one function; a ZeroMQ endpoint's answer is
    its host's."""
    from mocaplab.acquisition.services.dashboard.gate import PageGate
    from mocaplab.shared.addresses import is_loopback_host

    assert is_loopback_host(host) is loopback
    if host:
        assert is_loopback(f"tcp://{host if ':' not in host.strip('[]') else '[' + host.strip('[]') + ']'}:1") \
            is loopback
    # the dashboard asks no token on loopback, and makes one anywhere else
    assert (PageGate(host.strip("[]") or "0.0.0.0", lambda: 8050).token is None) is loopback


def test_no_module_keeps_its_own_list_of_loopback_names():
    import ast
    from pathlib import Path

    import mocaplab.acquisition
    import mocaplab.simulators

    found = []
    for root in (Path(mocaplab.acquisition.__file__).parent, Path(mocaplab.simulators.__file__).parent):
        for f in root.rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.Tuple) and any(
                        isinstance(e, ast.Constant) and e.value in ("localhost", "::1") for e in node.elts):
                    found.append(f"{f.name}:{node.lineno}")
    assert found == []

"""Frames read, published and received in blocks (issue 26, part 2): many BX replies parsed at
once give exactly the frames the replies hold, a block survives the bus unchanged, and a
message written before blocks (schema 1) is still read."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocaplab.acquisition.bus.messages import TOPIC_FRAME, decode_frames, encode_frames, header_of
from mocaplab.acquisition.bus.sockets import Publisher, Subscriber
from mocaplab.acquisition.protocol.frame import FrameBlock
from mocaplab.acquisition.protocol.tracking import (
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    ToolData,
    TrackingReply,
    bx_groups,
    encode_bx,
)
from mocaplab.acquisition.tracker.frames import FrameMaker, Stamps, ToolSlot
from mocaplab.shared.errors import BusError

from helpers import same_frame, sample_frame

F32 = np.float32


def random_reply(rng, number: int, n_tools: int, n_strays: int) -> TrackingReply:
    tools = []
    for h in range(1, n_tools + 1):
        status = rng.choice([HANDLE_VALID] * 4 + [HANDLE_MISSING, HANDLE_DISABLED])
        if status == HANDLE_DISABLED:
            tools.append(ToolData(h, HANDLE_DISABLED))
            continue
        seen = rng.random(4) < 0.8
        info = tuple(3 if s else 0 for s in seen) + (0,) * 16
        markers = tuple(tuple(rng.uniform(-900, 900, 3).tolist()) for _ in range(seen.sum()))
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        valid = status == HANDLE_VALID
        tools.append(ToolData(h, int(status), tuple(q.tolist()) if valid else None,
                              tuple(rng.uniform(-500, 500, 3).tolist()) if valid else None,
                              float(rng.uniform(0, 1)) if valid else None,
                              int(rng.choice([0x31, 0x71])), number, 0, info, None, None,
                              markers, (False,) * len(markers)))
    strays = tuple(tuple(rng.uniform(-900, 900, 3).tolist()) for _ in range(n_strays))
    return TrackingReply(tuple(tools), int(rng.integers(0, 4)), strays,
                         (False,) * n_strays)


def expected(reply: TrackingReply, slots: dict[int, ToolSlot]) -> dict:
    """What the frame of ``reply`` must hold, worked out from the reply's own values (float32
    on the wire), independently of the parser."""
    bodies = []
    for t in reply.tools:
        markers = np.full((4, 3), np.nan)
        if t.status != HANDLE_DISABLED:
            seen = [i for i, v in enumerate(t.marker_info) if v]
            for k, pos in zip(seen, t.markers_mm):
                markers[k] = np.asarray(pos, dtype=F32)
        valid = t.status == HANDLE_VALID
        bodies.append({
            "name": slots[t.handle].name,
            "status": {HANDLE_VALID: "visible", HANDLE_MISSING: "missing",
                       HANDLE_DISABLED: "disabled"}[t.status],
            "quaternion": np.asarray(t.quaternion, dtype=F32) if valid else np.full(4, np.nan),
            "translation": np.asarray(t.translation_mm, dtype=F32) if valid
            else np.full(3, np.nan),
            "error": float(F32(t.rms_error_mm)) if valid else np.nan,
            "port_status": t.port_status or 0, "out_of_volume": bool((t.port_status or 0) & 0x40),
            "markers": markers})
    numbers = [t.frame_number for t in reply.tools if t.status != HANDLE_DISABLED]
    return {"frame": numbers[0] if numbers else 0, "system": reply.system_status,
            "strays": np.asarray(reply.strays_mm, dtype=F32).reshape(-1, 3), "bodies": bodies}


@pytest.mark.parametrize("seed", range(6))
def test_replies_parsed_together_are_the_frames_they_hold(seed):
    """Consecutive replies whose layouts differ (a tool missing, a marker hidden, strays coming
    and going) are parsed in one go, sorted by layout, and the frames come out in their order
    with every value where the reply put it."""
    rng = np.random.default_rng(seed)
    options = 0x180B                       # transforms, tool and marker info, markers, strays
    slots = {h: ToolSlot(h, f"B{h}", 4) for h in range(1, 6)}
    replies = [random_reply(rng, 1000 + i, 5, int(rng.integers(0, 3))) for i in range(40)]
    bodies = [encode_bx(r, options) for r in replies]
    maker = FrameMaker(options)
    groups = maker.groups(bodies)
    assert len(groups) > 1                 # several layouts among them
    marks = {"V1": ("B1", (10.0, 20.0, 30.0))}
    (block,) = maker.blocks(groups, len(bodies), slots, marks, Stamps(7, 8, 400.0, gap=True))
    frames = block.frames()
    # the layouts known, the same bodies again are sorted without a walk, to the same frames
    (again,) = maker.blocks(maker.groups(bodies), len(bodies), slots, marks, Stamps(7, 8, 400.0))
    np.testing.assert_array_equal(again.floats, block.floats)
    keep = np.arange(40) % 3 != 0
    (some,) = maker.blocks(maker.groups(bodies), len(bodies), slots, marks, Stamps(7, 8, 400.0),
                           keep)
    np.testing.assert_array_equal(some.floats, block.floats[keep])
    np.testing.assert_array_equal(some.strays_mm, block.rows(keep).strays_mm)
    assert [f.gap for f in frames] == [True] + [False] * 39
    for reply, frame in zip(replies, frames, strict=True):
        want = expected(reply, slots)
        assert (frame.frame_number, frame.system_status, frame.t_host_ns, frame.t_wall_ns) == \
            (want["frame"], want["system"], 7, 8)
        assert frame.t_device_s == want["frame"] / 400.0
        np.testing.assert_array_equal(frame.strays_mm, want["strays"])
        for body, w in zip(frame.bodies, want["bodies"], strict=True):
            assert (body.name, body.status, body.port_status, body.out_of_volume) == \
                (w["name"], w["status"], w["port_status"], w["out_of_volume"])
            np.testing.assert_array_equal(body.quaternion, w["quaternion"])
            np.testing.assert_array_equal(body.translation_mm, w["translation"])
            np.testing.assert_array_equal(body.markers_mm, w["markers"])
            assert body.fit_error_mm == w["error"] or np.isnan(w["error"])
        b1 = frame.bodies[0]
        if b1.visible:
            np.testing.assert_allclose(frame.virtual_mm["V1"],
                                       b1.rotation @ [10.0, 20.0, 30.0] + b1.translation_mm)
        else:
            assert np.isnan(frame.virtual_mm["V1"]).all()


def test_a_garbled_reply_among_many_is_named():
    options = 0x080B
    rng = np.random.default_rng(1)
    bodies = [encode_bx(random_reply(rng, i, 3, 0), options) for i in range(5)]
    bodies[3] = bodies[3][:-3]
    from mocaplab.shared.errors import ProtocolError

    with pytest.raises(ProtocolError, match="reply 4 of 5"):
        bx_groups(bodies, options)


def blocks_of(frames):
    (block,) = FrameBlock.of(frames)
    return block


def test_a_block_crosses_the_bus_unchanged():
    rng = np.random.default_rng(3)
    frames = [sample_frame(rng, number=100 + i) for i in range(9)]
    parts = encode_frames(blocks_of(frames), 41)
    seq, block = decode_frames(parts)
    assert seq == 41 and len(block) == 9 and header_of(parts)["n"] == 9
    for a, b in zip(frames, block.frames(), strict=True):
        same_frame(a, b)
        for name in a.virtual_mm:
            np.testing.assert_array_equal(a.virtual_mm[name], b.virtual_mm[name])
    some = block.rows(np.array([True, False] * 4 + [True]))
    assert [f.frame_number for f in some.frames()] == [100, 102, 104, 106, 108]
    for a, b in zip(frames[::2], some.frames(), strict=True):
        same_frame(a, b)


def test_a_subscriber_gives_a_blocks_frames_one_at_a_time_with_their_own_seq():
    rng = np.random.default_rng(4)
    pub = Publisher("tcp://127.0.0.1:*")
    sub = Subscriber(pub.endpoint, (TOPIC_FRAME,), context=pub.context)
    try:
        first = [sample_frame(rng, number=1)]
        while sub.receive(timeout_s=0.05) is None:     # until the subscription is live
            pub.frames(blocks_of(first))
        while sub.receive(timeout_s=0.2) is not None:
            pass
        pub.frames(blocks_of([sample_frame(rng, number=n) for n in (5, 6, 7)]))
        pub.seq[TOPIC_FRAME] += 2                     # two frames lost on the way
        pub.frames(blocks_of([sample_frame(rng, number=10)]))
        got = [sub.receive(timeout_s=5) for _ in range(4)]
    finally:
        sub.close()
        pub.close()
    assert [m.frame.frame_number for m in got] == [5, 6, 7, 10]
    assert [m.seq for m in got] == [got[0].seq + k for k in (0, 1, 2, 5)]
    assert [m.lost for m in got] == [0, 0, 0, 2]


def test_a_message_of_schema_1_is_still_read():
    """A journal written before blocks holds one frame per message (schema 1)."""
    header = {"v": 1, "seq": 3, "frame": 12, "t_device_s": 0.12, "t_host_ns": 5, "t_wall_ns": 6,
              "gap": False, "system_status": 0, "virtual": ["VX"], "n_strays": 1,
              "bodies": [{"name": "B0", "handle": 1, "status": "visible", "port_status": 49,
                          "error_mm": 0.2, "n_markers": 2, "out_of_volume": False}]}
    pose = np.array([[1.0, 0, 0, 0, 10, 20, 30]])
    markers = np.array([[1.0, 2, 3], [np.nan] * 3])
    parts = [TOPIC_FRAME, json.dumps(header).encode(), pose.tobytes(), markers.tobytes(),
             np.array([[7.0, 8, 9]]).tobytes(), np.array([[4.0, 5, 6]]).tobytes()]
    seq, block = decode_frames(parts)
    (frame,) = block.frames()
    assert (seq, frame.frame_number, frame.t_host_ns, frame.bodies[0].port_status) == (3, 12, 5, 49)
    np.testing.assert_array_equal(frame.bodies[0].markers_mm, markers)
    np.testing.assert_array_equal(frame.virtual_mm["VX"], [7.0, 8, 9])
    np.testing.assert_array_equal(frame.strays_mm, [[4.0, 5, 6]])


@pytest.mark.parametrize("damage", ["n", "status", "strays", "size"])
def test_a_malformed_block_is_refused_in_one_line(damage):
    rng = np.random.default_rng(5)
    parts = encode_frames(blocks_of([sample_frame(rng, number=n) for n in (1, 2)]), 1)
    header = json.loads(parts[1])
    ints = np.frombuffer(parts[2], "<i8").reshape(2, -1).copy()
    if damage == "n":
        header["n"] = 0
    elif damage == "status":
        ints[0, 6] = 7
    elif damage == "strays":
        ints[1, 5] = -3
    else:
        parts[3] = parts[3][:-8]
    parts = [parts[0], json.dumps(header).encode(), ints.tobytes(), *parts[3:]]
    with pytest.raises(BusError) as err:
        decode_frames(parts)
    assert "\n" not in str(err.value)

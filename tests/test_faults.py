"""Each simulator fault gives exactly the symptom it names, seen from the client side."""

import time

import numpy as np
import pytest

from mocaplab.acquisition.protocol.codec import ReplyDecoder, encode_command
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.acquisition.tracker.transport import TcpTransport
from mocaplab.shared.errors import ProtocolError
from mocaplab.simulators.device import Device, DeviceSettings
from mocaplab.simulators.faults import Faults
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.server import TcpServer

from helpers import tracker_settings


@pytest.fixture(scope="module")
def scene():
    return build_scene(None, None, None, None)[0]


def serve(scene, **faults):
    device = Device(scene, settings=DeviceSettings(preloaded=True))
    return TcpServer(device, "127.0.0.1", 0, faults=Faults(**faults)).start()


def raw_replies(server, n, command="APIREV"):
    """Send a command n times; return what came back for each (a reply, an error, or None)."""
    t = TcpTransport(*server.address)
    d = ReplyDecoder()
    out = []
    try:
        for _ in range(n):
            t.write(encode_command(command))
            items, deadline = [], time.monotonic() + 0.3
            while not items and time.monotonic() < deadline:
                items = d.feed(t.read(0.05))
            out.append(items[0] if items else None)
            if not items:
                d.reset()
    finally:
        t.close()
    return out


def test_corrupt_every_third(scene):
    server = serve(scene, corrupt=3)
    try:
        got = raw_replies(server, 6)
    finally:
        server.stop()
    bad = [i for i, r in enumerate(got) if isinstance(r, ProtocolError)]
    assert bad == [2, 5] and all("CRC" in str(got[i]) for i in bad)


def test_drop_every_second(scene):
    server = serve(scene, drop=2)
    try:
        got = raw_replies(server, 4)
    finally:
        server.stop()
    assert [r is None for r in got] == [False, True, False, True]


def test_truncate_every_second(scene):
    server = serve(scene, truncate=2)
    try:
        got = raw_replies(server, 2)
    finally:
        server.stop()
    # half a reply, then the next reply behind it: the client sees garbage, not a reply
    assert got[0].text == "G.003.004" and not (got[1] is not None and
                                                getattr(got[1], "text", "") == "G.003.004")


def test_delay_and_jitter(scene):
    server = serve(scene, delay=0.05, jitter=0.02, seed=3)
    try:
        t = TcpTransport(*server.address)
        d = ReplyDecoder()
        lat = []
        for _ in range(3):
            t0 = time.monotonic()
            t.write(encode_command("APIREV"))
            items = []
            while not items:
                items = d.feed(t.read(1.0))
            lat.append(time.monotonic() - t0)
        t.close()
    finally:
        server.stop()
    assert min(lat) >= 0.05 and max(lat) < 0.5


def tracker_for(server, **kw):
    host, port = server.address
    return Tracker.open(f"tcp://{host}:{port}", tracker_settings(timeout_s=0.5, **kw))


def test_driver_counts_corrupted_and_dropped_replies(scene):
    server = serve(scene, corrupt=7, drop=11)
    try:
        tracker = tracker_for(server, stream=False)
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        frames = list(tracker.frames(30))
        tracker.close()
    finally:
        server.stop()
    assert len(frames) == 30
    assert tracker.stats.crc_errors >= 3 and tracker.stats.timeouts >= 2


def test_disconnect_then_accept_again(scene):
    server = serve(scene, disconnect=20, accept_after=0.5)
    try:
        tracker = tracker_for(server, reconnect_s=10.0)
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        t_lost = None
        gap_frame = None
        for _ in range(400):
            f = tracker.read_frame()
            if tracker.stats.frames == 21 and t_lost is None:
                t_lost = time.monotonic()
            if f.gap:
                gap_frame = f
                break
        tracker.close()
    finally:
        server.stop()
    assert gap_frame is not None and tracker.stats.reconnects == 1


def test_reboot_is_an_unsolicited_reset(scene):
    server = serve(scene, reboot=15)
    try:
        tracker = tracker_for(server, reconnect_s=10.0)
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        gaps = [f.gap for f in tracker.frames(40)]
        tracker.close()
    finally:
        server.stop()
    assert any(gaps) and tracker.stats.reconnects >= 1


@pytest.mark.parametrize("fault", ["disconnect", "reboot"])
def test_a_fault_on_demand_fires_after_the_next_frame(scene, fault):
    """``SET Sim.Fault=...`` from a second connection: no fault before it, the fault right after
    the next frame served to the controlling client, and then it is spent."""
    server = serve(scene)
    try:
        tracker = tracker_for(server, reconnect_s=10.0)
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        assert not any(f.gap for f in tracker.frames(20)) and tracker.stats.reconnects == 0
        url = f"tcp://{server.address[0]}:{server.address[1]}"
        assert Tracker.one_command(url, "GET", "Sim.Fault") == "Sim.Fault=none"
        Tracker.one_command(url, "SET", f"Sim.Fault={fault}")
        gaps = [f.gap for f in tracker.frames(200)]   # those in flight first, then the fault
        tracker.close()
        assert Tracker.one_command(url, "GET", "Sim.Fault") == "Sim.Fault=none"
    finally:
        server.stop()
    assert gaps.count(True) == 1 and tracker.stats.reconnects == 1


def test_occlusion_and_noise_change_the_markers():
    clean = build_scene(None, None, None, None)[0]
    damaged = build_scene(None, None, None, None, Faults(occlusion=0.2, noise=1.0, seed=1))[0]
    lost_clean = np.mean([np.isnan(m[..., 0]).mean() for m in clean.markers_mm])
    lost = np.mean([np.isnan(m[..., 0]).mean() for m in damaged.markers_mm])
    assert lost == pytest.approx(lost_clean + 0.2 * (1 - lost_clean), abs=0.02)
    both = np.isfinite(clean.markers_mm[0]) & np.isfinite(damaged.markers_mm[0])
    diff = (damaged.markers_mm[0] - clean.markers_mm[0])[both]
    assert diff.std() == pytest.approx(1.0, rel=0.1)
    again = build_scene(None, None, None, None, Faults(occlusion=0.2, noise=1.0, seed=1))[0]
    np.testing.assert_array_equal(again.markers_mm[0], damaged.markers_mm[0])   # seeded


def test_fault_spec_parsing():
    f = Faults.parse(["corrupt=50,delay=0.002", "seed=3"])
    assert f.corrupt == 50 and f.delay == 0.002 and f.seed == 3
    for bad in (["corrupt"], ["nonsense=1"], ["occlusion=2"], ["drop=x"]):
        with pytest.raises(ValueError):
            Faults.parse(bad)

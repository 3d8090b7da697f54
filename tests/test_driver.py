"""The driver against the simulator's device, over loop:// (in memory), TCP on loopback and a
serial pseudo-terminal: the same contract on every transport."""

from __future__ import annotations

import time

import numpy as np
import pytest

from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.acquisition.tracker.transport import LoopTransport
from mocaplab.processing.config import default_config
from mocaplab.processing.synthetic import make_subject
from mocaplab.shared.errors import DeviceError, ProtocolError
from mocaplab.simulators.device import Device
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.scene import scene_from_markers
from mocaplab.simulators.session import Session
from mocaplab.simulators.tools import make_rom

from helpers import tracker_settings


class FakeClock:
    """Device time that moves only when the driver sleeps (or a test says so)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt

    def ns(self) -> int:
        """The same time as the driver's monotonic clock (the pacing of its polls reads it)."""
        return round(self.t * 1e9)


@pytest.fixture(scope="module")
def scene():
    cfg = default_config()
    s = make_subject("D1", seed=21, duration_s=2.0, activities=("gait",))
    trial = s.record.trials[1]
    return scene_from_markers(trial.select(cfg.marker_names), cfg, rate_hz=100.0)


@pytest.fixture(scope="module")
def roms(scene, tmp_path_factory):
    folder = tmp_path_factory.mktemp("roms")
    paths = []
    for name, geom in zip(scene.names, scene.geometry):
        p = folder / f"{name}.rom"
        p.write_bytes(make_rom(name, geom))
        paths.append(p)
    return paths


def preloaded_tracker(scene, **device_kw):
    """A tracker over loop:// to a device whose tools are already in its ports (no tool files),
    on a fake clock, connected and with its tools loaded (not yet tracking)."""
    from mocaplab.simulators.device import DeviceSettings

    clock = FakeClock()
    device = Device(scene, clock=clock, settings=DeviceSettings(preloaded=True), **device_kw)
    tracker = Tracker(LoopTransport(Session(device)), tracker_settings(stream=False),
                      sleep=clock.sleep, monotonic_ns=clock.ns)
    tracker.connect()
    tracker.load_tools()
    return tracker, device, clock


def loop_tracker(scene, roms, *, split=None, **settings):
    clock = FakeClock()
    device = Device(scene, clock=clock)
    transport = LoopTransport(Session(device), split=split)
    counts = {n: len(g) for n, g in zip(scene.names, scene.geometry)}
    settings.setdefault("stream", False)  # pushes come from the servers, not from loop://
    tracker = Tracker(transport, tracker_settings(tools=roms, marker_counts=counts, **settings),
                      sleep=clock.sleep, monotonic_ns=clock.ns)
    return tracker, device, clock


def check_frame_against_scene(frame, scene, device):
    k = frame.frame_number % scene.n_frames
    for body in frame.bodies:
        b = scene.names.index(body.name)
        recorded = scene.markers_mm[b][k]
        np.testing.assert_allclose(body.markers_mm, recorded, atol=1e-3, equal_nan=True)
        if scene.visible(k, b):
            assert body.visible
            np.testing.assert_allclose(body.translation_mm, scene.translation_mm[k, b], atol=1e-3)
            np.testing.assert_allclose(body.quaternion, scene.quaternion[k, b], atol=1e-6)
        else:
            assert body.status == "missing"


def test_polling_drops_repeats_and_times_frames_by_the_device(scene, roms):
    """Polled over loop:// on a fake clock (the tracking sequence itself is the contract suite's
    below): faster than the frame rate, so repeats are dropped; times come from frame numbers."""
    tracker, device, clock = loop_tracker(scene, roms)
    for step in (tracker.connect, tracker.load_tools, tracker.start):
        step()
    numbers = []
    for frame in tracker.frames(30):
        numbers.append(frame.frame_number)
        check_frame_against_scene(frame, scene, device)
        assert frame.t_device_s == pytest.approx(frame.frame_number / 100.0)
    assert numbers == sorted(set(numbers))        # repeats dropped, order kept
    assert tracker.stats.repeated > 0              # it polled faster than the frame rate
    tracker.close()


def test_polls_are_paced_by_the_frames_and_skip_none(scene):
    """Polling on a fake clock: each poll aimed just after the next frame exists
    (acquisition/tracker/pacing.py). Over 500 frames at 100 Hz none is skipped, few polls are
    answered with an old frame (a poll every quarter period, the rule before, had three for
    each new frame), and every frame is fetched inside the same tenth of a period after it
    appeared, the phase never drifting; a host stalled for a while is back on schedule."""
    tracker, device, clock = preloaded_tracker(scene)
    tracker.start()
    first = tracker.read_frame().frame_number
    got = [tracker.read_frame() for _ in range(500)]
    assert [f.frame_number for f in got] == list(range(first + 1, first + 501))
    assert tracker.stats.skipped == 0 and tracker.stats.repeated <= 100
    phase = np.array([f.t_host_ns / 1e9 - f.frame_number / 100.0 for f in got])
    assert phase.max() - phase.min() <= 0.1 / 100.0 + 1e-9
    clock.t += 0.0437                    # the host busy 4.37 periods: frames n+1 to n+4 came,
    before = tracker.stats.repeated      # and the next poll gets the newest, n+4
    after = [tracker.read_frame() for _ in range(50)]
    assert tracker.stats.skipped == 3 and tracker.stats.repeated - before <= 12
    phase = np.array([f.t_host_ns / 1e9 - f.frame_number / 100.0 for f in after[10:]])
    assert phase.max() - phase.min() <= 0.1 / 100.0 + 1e-9


def test_frames_faster_than_the_declared_rate_turn_the_pacing_off(scene):
    """A device whose frames come faster than the rate it declares (here 100 Hz said to be 50):
    the first poll on schedule that finds a frame skipped turns the pacing off, and the driver
    polls as before it, keeping up: one frame lost, none after; a rebuilt link paces again."""
    tracker, device, clock = preloaded_tracker(scene)
    tracker.start()
    tracker.rate_hz = 50.0                       # what a misstating device would say
    first = tracker.read_frame().frame_number
    got = [tracker.read_frame().frame_number for _ in range(100)]
    assert tracker.pacing.off and tracker.stats.skipped == 1
    assert got[-1] - first == 101 and len(set(got)) == 100
    tracker.pacing.reset()
    assert not tracker.pacing.off


def test_skipped_frames_are_counted(scene, roms):
    tracker, device, clock = loop_tracker(scene, roms)
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    a = tracker.read_frame()
    clock.t += 0.05                                # the host was busy for five frames
    b = tracker.read_frame()
    assert b.frame_number - a.frame_number == 5 and tracker.stats.skipped == 4


def test_device_errors_carry_code_and_meaning(scene, roms):
    tracker, device, clock = loop_tracker(scene, roms)
    tracker.connect()
    with pytest.raises(DeviceError) as err:
        tracker.command("BX", "0801")                # before TSTART
    assert err.value.code == 0x0C and "current mode" in str(err.value)
    with pytest.raises(DeviceError) as err:
        tracker.command("PENA", "09D")               # no such handle
    assert err.value.code == 0x08


def test_skipping_pinit_and_pena_shows_disabled(scene, roms):
    tracker, device, clock = loop_tracker(scene, roms)
    tracker.connect()
    handle = int(tracker.text("PHRQ", "*********1****"), 16)
    rom = roms[0].read_bytes()
    for addr in range(0, len(rom), 64):
        tracker.text("PVWR", f"{handle:02X}{addr:04X}{rom[addr:addr + 64].ljust(64, bytes(1)).hex()}")
    tracker.start()
    frame = tracker.read_frame()
    assert [b.status for b in frame.bodies] == ["disabled"]


def test_garbled_reply_is_retried(scene, roms):
    state = {"n": 0}

    def corrupt_fifth(answer: bytes) -> list[bytes]:
        state["n"] += 1
        if state["n"] == 5:
            return [answer[:-3] + b"XX\r"]
        return [answer]

    tracker, device, clock = loop_tracker(scene, roms, split=corrupt_fifth)
    tracker.connect()
    tracker.load_tools()
    assert tracker.stats.crc_errors == 1 and tracker.stats.retries == 1


def test_bad_rom_is_refused(scene, roms, tmp_path):
    bad = tmp_path / "bad.rom"
    data = bytearray(roms[0].read_bytes())
    data[100] ^= 0xFF
    bad.write_bytes(bytes(data))
    tracker, device, clock = loop_tracker(scene, [bad])
    tracker.connect()
    with pytest.raises(DeviceError) as err:
        tracker.load_tools()
    assert err.value.code == 0x40


def test_tx_fallback_gives_the_same_poses(scene, roms):
    tracker, device, clock = loop_tracker(scene, roms, use_tx=True)
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    frame = tracker.read_frame()
    k = frame.frame_number % scene.n_frames
    for body in frame.bodies:
        b = scene.names.index(body.name)
        if scene.visible(k, b):
            np.testing.assert_allclose(body.translation_mm, scene.translation_mm[k, b], atol=0.006)


def test_unknown_options_refused_by_codec():
    from mocaplab.acquisition.protocol.tracking import parse_bx

    with pytest.raises(ProtocolError):
        parse_bx(b"\x00\x00\x00", 0x8000)


@pytest.fixture
def tcp_device(scene):
    from mocaplab.simulators.server import TcpServer

    server = TcpServer(Device(scene), "127.0.0.1", 0).start()
    yield server
    server.stop()


def real_settings(scene, roms, **kw):
    counts = {n: len(g) for n, g in zip(scene.names, scene.geometry)}
    return tracker_settings(tools=roms, marker_counts=counts, timeout_s=2.0, **kw)


@pytest.fixture(params=["loop", "tcp", "pty", "socket"])
def link(request, scene):
    """One simulated device behind each transport the driver speaks: ``loop://`` (in memory, on a
    fake clock), ``tcp://``, a serial pseudo-terminal and pyserial's ``socket://``. Yields a
    function opening the transport, the tracker settings that transport needs, and the sleep
    the tracker must use."""
    from mocaplab.acquisition.tracker.transport import open_transport
    from mocaplab.simulators.server import PtyServer, TcpServer

    kind = request.param
    if kind == "loop":
        clock = FakeClock()
        device = Device(scene, clock=clock)
        yield (lambda: LoopTransport(Session(device))), {"stream": False}, clock.sleep
        return
    server = PtyServer(Device(scene)) if kind == "pty" else TcpServer(Device(scene), "127.0.0.1", 0)
    server.start()
    try:
        if kind == "tcp":
            yield (lambda: open_transport(server.url)), {}, time.sleep
        elif kind == "pty":
            yield (lambda: open_transport(server.path)), {"break_reply_s": 0.2,
                                                          "baudrate": 115200}, time.sleep
        else:
            host, port = server.address
            yield (lambda: open_transport(f"socket://{host}:{port}")), {"break_reply_s": 0.2}, \
                time.sleep
    finally:
        server.stop()


def test_contract_over_every_transport(link, scene, roms):
    """The same conversation, whatever carries it: the tracking sequence, the tools loaded from
    their files and named after them, and frames in order whose poses and markers are the
    replayed trial's."""
    opener, extra, sleep = link
    tracker = Tracker(opener(), real_settings(scene, roms, **extra), sleep=sleep)
    try:
        tracker.connect()
        assert tracker.api is not None and tracker.api.supports_stream
        assert tracker.rate_hz == 100.0
        tracker.load_tools()
        assert [s.name for s in tracker.slots.values()] == list(scene.names)
        tracker.start()
        frames = list(tracker.frames(10))
        numbers = [f.frame_number for f in frames]
        assert numbers == sorted(set(numbers))
        for f in frames:
            check_frame_against_scene(f, scene, None)
    finally:
        tracker.close()


def test_second_tcp_client_is_refused(scene, roms, tcp_device):
    from mocaplab.acquisition.tracker.transport import open_transport

    first = Tracker(open_transport(tcp_device.url), real_settings(scene, roms))
    first.connect()
    second = Tracker(open_transport(tcp_device.url), real_settings(scene, roms, retries=0))
    with pytest.raises(DeviceError) as err:
        second.connect()
    assert err.value.code == 0x39
    second.close()
    first.close()
    # the device is ready for the next client once the first has left
    assert tcp_device.wait_idle(5.0)
    third = Tracker(open_transport(tcp_device.url), real_settings(scene, roms))
    third.connect()
    third.close()


def test_stream_pushes_every_frame_over_tcp(scene, roms, tcp_device):
    from mocaplab.acquisition.tracker.transport import open_transport

    tracker = Tracker(open_transport(tcp_device.url), real_settings(scene, roms))
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    assert tracker.streaming
    frames = list(tracker.frames(20))
    numbers = [f.frame_number for f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + 20))   # no frame skipped
    assert tracker.stats.repeated == 0 and tracker.stats.skipped == 0
    for f in frames:
        check_frame_against_scene(f, scene, None)
    tracker.close()                                   # USTREAM, TSTOP amid pushed packets


def test_polling_when_stream_is_declined(scene, roms, tcp_device):
    from mocaplab.acquisition.tracker.transport import open_transport

    tracker = Tracker(open_transport(tcp_device.url), real_settings(scene, roms, stream=False))
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    assert not tracker.streaming
    assert len(list(tracker.frames(3))) == 3
    tracker.close()


def test_device_reboot_is_recovered_with_a_gap(scene, roms):
    tracker, device, clock = loop_tracker(scene, roms)
    transport = tracker.transport

    def reopen():                               # the same in-memory link, reopened
        transport.closed = False
        return transport

    tracker.opener = reopen
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    before = tracker.read_frame()
    transport._pending.append(device.reset())   # an unsolicited RESET: the device rebooted
    after = tracker.read_frame()
    assert tracker.stats.reconnects == 1 and after.gap and not before.gap
    assert [b.name for b in after.bodies] == list(scene.names)   # tools reloaded
    assert not tracker.read_frame().gap


@pytest.mark.parametrize("stream", [True, False], ids=["streaming", "polling"])
def test_no_frame_twice_across_dropped_links(stream):
    """The TCP link drops right after a frame is served (``Sim.Fault=disconnect``) while the
    device counts on, three times. At 5 Hz the recovery takes far less than the 200 ms to the next
    frame, so the first frame on the new link is the one delivered last on the old: it must not
    be delivered again. Frame numbers strictly increase and every pose is the replayed one."""
    from mocaplab.simulators.device import DeviceSettings
    from mocaplab.simulators.server import TcpServer

    slow = build_scene(None, None, None, 5.0)[0]
    server = TcpServer(Device(slow, settings=DeviceSettings(preloaded=True)), "127.0.0.1",
                       0).start()
    tracker = Tracker.open(server.url, tracker_settings(timeout_s=2.0, reconnect_s=10.0,
                                                       stream=stream))
    try:
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        assert tracker.streaming == stream
        delivered = list(tracker.frames(2))
        for _ in range(3):
            Tracker.one_command(server.url, "SET", "Sim.Fault=disconnect")
            reconnects = tracker.stats.reconnects
            while tracker.stats.reconnects == reconnects:
                delivered.append(tracker.read_frame())
            delivered += list(tracker.frames(2))
        numbers = [f.frame_number for f in delivered]
        assert tracker.stats.reconnects == 3 and sum(f.gap for f in delivered) == 3
        assert all(b > a for a, b in zip(numbers, numbers[1:])), numbers
        for f in delivered:
            k = f.frame_number % slow.n_frames
            for body in f.bodies:
                if body.name in slow.names and body.visible:
                    b = slow.names.index(body.name)
                    np.testing.assert_allclose(body.translation_mm, slow.translation_mm[k, b],
                                               atol=1e-3)
                    np.testing.assert_allclose(body.quaternion, slow.quaternion[k, b], atol=1e-6)
    finally:
        tracker.close()
        server.stop()


def test_lost_tcp_link_is_recovered(scene, roms):
    from mocaplab.simulators.server import TcpServer

    server = TcpServer(Device(scene), "127.0.0.1", 0).start()
    host, port = server.address
    tracker = Tracker.open(f"tcp://{host}:{port}", real_settings(scene, roms, reconnect_s=10.0))
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    tracker.read_frame()
    server.stop()                                # the tracker vanishes...
    replacement = TcpServer(Device(scene), host, port).start()   # ...and comes back
    try:
        # frames already received are delivered first; then the gap
        for _ in range(200):
            frame = tracker.read_frame()
            if frame.gap:
                break
        assert frame.gap and tracker.stats.reconnects == 1
        assert all(b.visible or b.status == "missing" for b in frame.bodies)
        tracker.close()
    finally:
        replacement.stop()


def test_tools_already_in_ports_are_used_and_named(scene):
    tracker, _, _ = preloaded_tracker(scene)
    # named by their part numbers; the simulator's pointer tool comes last
    assert [s.name for s in tracker.slots.values()] == list(scene.names) + ["Pointer"]
    tracker.start()
    frame = tracker.read_frame()
    assert {b.name for b in frame.bodies} == set(scene.names) | {"Pointer"}


def test_silence_times_out_after_retries(scene):
    class Silent:
        def receive(self, data):
            return b""

        def serial_break(self):
            return b""

    tracker = Tracker(LoopTransport(Silent()), tracker_settings(
        timeout_s=0.05, init_timeout_s=0.05, retries=2, break_reply_s=0.05))
    from mocaplab.shared.errors import TransportTimeout

    with pytest.raises(TransportTimeout):
        tracker.connect()
    assert tracker.stats.timeouts == 3 and tracker.stats.retries == 2


def test_virtual_markers_follow_their_body(scene, roms):
    from mocaplab.processing.numerics.rigid import technical_frame

    # A landmark 100 mm along the first body's x axis and 50 mm along z, in its frame.
    local = (100.0, 0.0, 50.0)
    tracker, device, clock = loop_tracker(scene, roms,
                                          landmarks={"VTest": (scene.names[0], local)})
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    frame = tracker.read_frame()
    k = frame.frame_number % scene.n_frames
    from scipy.spatial.transform import Rotation

    q0, qx, qy, qz = scene.quaternion[k, 0]        # the pose the device reported
    expected = Rotation.from_quat([qx, qy, qz, q0]).apply(local) + scene.translation_mm[k, 0]
    np.testing.assert_allclose(frame.virtual_mm["VTest"], expected, atol=1e-3)
    # ...which agrees with the technical frame of the recorded markers within their noise
    m = scene.markers_mm[0][k]
    rot = technical_frame(m[None, 0], m[None, 1], m[None, 2])[0]
    np.testing.assert_allclose(frame.virtual_mm["VTest"], m[0] + rot @ np.array(local), atol=1.0)


def test_pyserial_socket_url_and_serial_numbers(scene, roms, tcp_device):
    """A pyserial URL (socket://) reaches the simulator like a serial line; tools already in
    ports are named by their serial numbers."""
    from mocaplab.simulators.device import DeviceSettings
    from mocaplab.simulators.server import TcpServer

    server = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1",
                       0).start()
    host, port = server.address
    serials = {f"{0x4D4C0000 + i + 1:08X}": f"body{i}" for i in range(len(scene.names) + 1)}
    try:
        tracker = Tracker.open(f"socket://{host}:{port}",
                               tracker_settings(serials=serials, break_reply_s=0.2, timeout_s=2.0,
                                               stream=False))
        tracker.connect()
        tracker.load_tools()
        assert [s.name for s in tracker.slots.values()] == [f"body{i}" for i in
                                                            range(len(scene.names) + 1)]
        tracker.start()
        assert len(list(tracker.frames(3))) == 3
        tracker.close()
    finally:
        server.stop()


def test_replay_equals_the_workbook(tmp_path, roms):
    """A trial written to a subject workbook, replayed by the simulator and read by the driver,
    comes back with the workbook's marker positions (BX float precision) and its gaps."""
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.formats.workbook import read_subject_workbook
    from mocaplab.simulators.library import build_scene

    cfg = default_config()
    s = make_subject("R1", seed=33, duration_s=2.0, activities=("gait",))
    path = tmp_path / "R1.xlsx"
    write_subject_workbook(path, s.record)
    scene, _ = build_scene(path, "gait01", None, None)
    trial = read_subject_workbook(path).trials[1]
    recorded = trial.select(cfg.marker_names)
    tracker, device, clock = loop_tracker(scene, roms)
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    pos = {m: i for i, m in enumerate(cfg.marker_names)}
    missing_seen = 0
    for frame in tracker.frames(60):
        k = frame.frame_number % scene.n_frames
        for body in frame.bodies:
            cols = [pos[m] for m in cfg.body(body.name).markers]
            np.testing.assert_allclose(body.markers_mm, recorded[k, cols], atol=1e-3,
                                       equal_nan=True)
            missing_seen += int(np.isnan(body.markers_mm[:, 0]).sum())
    assert missing_seen > 0          # the workbook's gaps are still gaps


def test_markers_of_no_body_are_replayed_as_strays(tmp_path, roms):
    from dataclasses import replace

    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.simulators.library import build_scene

    s = make_subject("S9", seed=4, duration_s=1.0, activities=("squat",))
    gait = s.record.trials[1]
    loose = np.tile([[100.0, 200.0, -2000.0]], (len(gait.frame), 1))
    loose[10:20] = np.nan
    trial = replace(gait, marker_names=gait.marker_names + ("Loose",),
                    markers=np.concatenate([gait.markers, loose[:, None]], axis=1))
    rec = replace(s.record, trials=[s.record.trials[0], trial])
    write_subject_workbook(tmp_path / "S9.xlsx", rec)
    scene, _ = build_scene(tmp_path / "S9.xlsx", "squat01", None, None)
    tracker, device, clock = loop_tracker(scene, roms, reply_options=0x180B)
    tracker.connect()
    tracker.load_tools()
    tracker.start()
    seen = {}
    for frame in tracker.frames(40):
        seen[frame.frame_number % scene.n_frames] = frame.strays_mm
    for k, strays in seen.items():
        if 10 <= k < 20:
            assert strays.shape == (0, 3)
        else:
            np.testing.assert_allclose(strays, [[100.0, 200.0, -2000.0]], atol=1e-3)


def test_pointer_visits_a_landmark_on_request():
    """The simulator's pointer holds its tip on a landmark asked for with SET Sim.Pointer.Target."""
    from scipy.spatial.transform import Rotation

    from mocaplab.processing.config import default_config
    from mocaplab.simulators.library import build_scene
    scene = build_scene(None, None, None, None)[0]      # the built-in subject has landmarks
    tip = default_config().pointer.tip_mm
    tracker, _, _ = preloaded_tracker(scene)
    tracker.start()
    assert tracker.read_frame().body("Pointer").status == "missing"   # nobody asked yet
    name = "VRLKnee"
    body_index, local = scene.landmarks[name]
    tracker.text("SET", f"Sim.Pointer.Target={name}")
    for _ in range(5):
        frame = tracker.read_frame()
        k = frame.frame_number % scene.n_frames
        if not scene.visible(k, body_index):
            continue
        p = frame.body("Pointer")
        assert p.visible
        tip_world = p.rotation @ np.array(tip) + p.translation_mm
        q0, qx, qy, qz = scene.quaternion[k, body_index]
        expected = Rotation.from_quat([qx, qy, qz, q0]).apply(local) + scene.translation_mm[
            k, body_index]
        np.testing.assert_allclose(tip_world, expected, atol=1e-3)
    with pytest.raises(DeviceError) as err:
        tracker.text("SET", "Sim.Pointer.Target=NoSuchLandmark")
    assert err.value.code == 0x36


def test_retried_tstart_whose_reply_was_lost(scene, roms):
    state = {"drop_next_okay": False}

    def lose_tstart_reply(answer: bytes) -> list[bytes]:
        if state["drop_next_okay"]:
            state["drop_next_okay"] = False
            return []                              # the device did it; the reply is lost
        return [answer]

    tracker, device, clock = loop_tracker(scene, roms, split=lose_tstart_reply, timeout_s=0.05)
    tracker.connect()
    tracker.load_tools()
    state["drop_next_okay"] = True
    tracker.start()                                # retried, meets ERROR0C, which means done
    assert device.mode.tracking and tracker.stats.timeouts == 1
    assert tracker.read_frame().frame_number >= 0


def test_cohort_trials_switch_on_request(tmp_path):
    """SET Sim.Trial=<subject>/<trial> replays that trial from its first frame, the frame
    counter running on; a trial the cohort lacks is refused with ERROR36."""
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.simulators.library import build_library

    for sid, seed in (("A1", 3), ("B2", 4)):
        write_subject_workbook(tmp_path / f"{sid}.xlsx", make_subject(
            sid, seed=seed, activities=("squat",), duration_s=1.0, static_s=0.5).record)
    (tmp_path / "broken.xlsx").write_bytes(b"not a workbook")
    warnings = []
    library = build_library(tmp_path, None, None, warn=warnings.append)
    assert list(library) == ["A1/static", "A1/squat01", "B2/static", "B2/squat01"]
    assert len(warnings) == 1 and "broken" in warnings[0]
    tracker, device, clock = preloaded_tracker(library["A1/static"], library=library,
                                               trial="A1/static")
    tracker.start()
    before = tracker.read_frame().frame_number
    clock.t += 0.123                           # somewhere in the middle of the static trial
    assert tracker.text("GET", "Sim.Trial") == "Sim.Trial=A1/static"
    tracker.text("SET", "Sim.Trial=B2/squat01")
    squat = library["B2/squat01"]
    for k in range(5):
        frame = tracker.read_frame()
        assert frame.frame_number > before
        shown = (frame.frame_number - device.replay.origin) % squat.n_frames
        assert shown == k                                          # from the first frame on
        pelvis = frame.body("Pelvis")
        np.testing.assert_allclose(pelvis.translation_mm, squat.translation_mm[k, 0], atol=1e-3)
        clock.t += 0.01
    with pytest.raises(DeviceError) as err:
        tracker.text("SET", "Sim.Trial=C3/static")
    assert err.value.code == 0x36
    # a trial type alone (issue 41, item 4: mocaplab trial --simulator): the shown subject's
    # trial of that type, else the first subject's; a type the cohort lacks is refused
    tracker.text("SET", "Sim.Trial=static")
    assert tracker.text("GET", "Sim.Trial") == "Sim.Trial=B2/static"
    tracker.text("SET", "Sim.Trial=SQUAT")
    assert tracker.text("GET", "Sim.Trial") == "Sim.Trial=B2/squat01"
    with pytest.raises(DeviceError) as err:
        tracker.text("SET", "Sim.Trial=gait")
    assert err.value.code == 0x36
    # Held: the subject stands still on the new trial's first frame while the frames go on,
    # then plays on from there.
    tracker.text("SET", "Sim.Hold=1")
    tracker.text("SET", "Sim.Trial=A1/squat01")
    assert tracker.text("GET", "Sim.Hold") == "Sim.Hold=1"
    squat = library["A1/squat01"]
    numbers = []
    for _ in range(4):
        clock.t += 0.01
        frame = tracker.read_frame()
        numbers.append(frame.frame_number)
        np.testing.assert_allclose(frame.body("Pelvis").translation_mm,
                                   squat.translation_mm[0, 0], atol=1e-3)
    assert numbers == sorted(set(numbers))                 # new frames, the same pose
    tracker.text("SET", "Sim.Hold=0")                     # at frame numbers[-1], showing 0
    for _ in range(3):
        frame = tracker.read_frame()
        k = frame.frame_number - numbers[-1]
        assert 1 <= k <= 5
        np.testing.assert_allclose(frame.body("Pelvis").translation_mm,
                                   squat.translation_mm[k, 0], atol=1e-3)
        clock.t += 0.01
    other = make_subject("X", seed=1, activities=("gait",), duration_s=0.5)
    cfg = default_config()
    narrow = scene_from_markers(other.record.trials[1].select(cfg.marker_names), cfg,
                                rate_hz=50.0)
    with pytest.raises(ValueError, match="50 Hz"):
        Device(squat, library={"odd": narrow}, trial="squat")


def test_a_frame_carries_one_set_of_landmarks_when_they_are_swapped_mid_frame(scene):
    """The daemon's control thread hands the tracker new landmarks while its reader is making a
    frame; the reader once read them twice (is there any, then each), so a swap between the two
    reads gave a frame the other set. One read now: the frame has the set it started with."""

    tracker, _, clock = preloaded_tracker(scene)
    swapped = []

    class SwappedOnFirstLook(dict):
        def __len__(self):
            if not swapped:                            # the control thread, between the reads
                swapped.append(True)
                tracker.set_landmarks({})
            return super().__len__()

    tracker.start()
    tracker.settings.landmarks = SwappedOnFirstLook({"VRMKnee": ("RThigh", (1.0, 2.0, 3.0))})
    frame = tracker.read_frame()
    assert swapped and list(frame.virtual_mm) == ["VRMKnee"]
    thigh = frame.body("RThigh")
    np.testing.assert_allclose(frame.virtual_mm["VRMKnee"],
                               thigh.rotation @ [1.0, 2.0, 3.0] + thigh.translation_mm)
    clock.sleep(0.01)
    assert tracker.read_frame().virtual_mm == {}       # the next frame has the new set

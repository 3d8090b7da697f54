"""The simulated QTM (docs/qtm.md) against Qualisys's own client, ``qtm-rt``: the parameters it
asks for, and every streamed marker and body pose equal to the replayed trial's to float32,
frame numbers consecutive, at 100 and 1,000 Hz; a malformed or oversized packet is refused in
one line and the server serves the next client."""

from __future__ import annotations

import asyncio
import socket
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mocaplab.processing.config import default_config
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.qtm import HEADER, QtmServer

qtm_rt = pytest.importorskip("qtm_rt")
pytestmark = pytest.mark.processes          # a server of threads, and a client's event loop


@pytest.fixture
def served(request):
    rate = getattr(request, "param", 100.0)
    scene = build_scene(None, None, None, rate)[0]
    server = QtmServer(scene, list(default_config().body_markers), port=0).start()
    yield server, scene
    server.stop()


async def stream(address, count: int, components=("3d", "6d"),
                 groups=("general", "3d", "6d")):
    conn = await qtm_rt.connect(address[0], address[1], version="1.25", timeout=10)
    assert conn is not None
    try:
        xml = await conn.get_parameters(list(groups))
        got: list = []
        done = asyncio.Event()

        def on_packet(p):
            if len(got) < count:        # packets still come until the stop is answered
                got.append(p)
            if len(got) >= count:
                done.set()

        await conn.stream_frames(components=list(components), on_packet=on_packet)
        await asyncio.wait_for(done.wait(), 60)
        await conn.stream_frames_stop()
        return xml, got
    finally:
        conn.disconnect()


@pytest.mark.parametrize("served", [100.0, 1000.0], indirect=True)
def test_qtm_rt_streams_the_trials_markers_and_bodies(served):
    server, scene = served
    count = 300 if scene.rate_hz < 500 else 1500
    xml, packets = asyncio.run(stream(server.address, count))
    root = ET.fromstring(xml)
    assert root.tag == "QTM_Parameters_Ver_1.25"
    assert float(root.findtext("General/Frequency")) == scene.rate_hz
    labels = [e.text for e in root.findall("The_3D/Label/Name")]
    # the bodies' markers, then the trial's other markers (heels, toes) by their names
    assert scene.stray_names and "LHEE" in scene.stray_names
    assert labels == list(default_config().body_markers) + list(scene.stray_names)
    assert [e.text for e in root.findall("The_6D/Body/Name")] == list(scene.names)
    numbers = [p.framenumber for p in packets]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))   # none lost or twice
    markers = np.concatenate([*scene.markers_mm, scene.strays_mm], axis=1)
    for p in packets:
        i = (p.framenumber - 1) % scene.n_frames
        info, points = p.get_3d_markers()
        assert info.marker_count == markers.shape[1]
        np.testing.assert_array_equal(np.array([tuple(m) for m in points], dtype=np.float32),
                                      markers[i].astype(np.float32))
        info, bodies = p.get_6d()
        assert info.body_count == len(scene.names)
        for b, (position, rotation) in enumerate(bodies):
            np.testing.assert_array_equal(np.array(tuple(position), dtype=np.float32),
                                          scene.translation_mm[i, b].astype(np.float32))
            if scene.visible(i, b):
                from mocaplab.acquisition.protocol.frame import quaternion_to_matrix

                r = quaternion_to_matrix(scene.quaternion[i, b][None])[0]
                np.testing.assert_array_equal(np.array(rotation.matrix, dtype=np.float32),
                                              r.ravel(order="F").astype(np.float32))
            else:
                assert np.isnan(rotation.matrix).all()


def test_mocaplab_simulate_serves_qtm_to_qtm_rt(tmp_path):
    from mocaplab.chain import Child

    sim = Child("simulate", ["simulate", "--protocol", "qtm", "--listen", "127.0.0.1:0"],
                tmp_path / "logs")
    try:
        url = sim.wait_announcement("ready", 60)["tracker"]
        assert url.startswith("qtm://127.0.0.1:")
        host, port = url.removeprefix("qtm://").rsplit(":", 1)
        xml, packets = asyncio.run(stream((host, int(port)), 20))
        assert len(packets) == 20 and b"<The_6D><Bodies>7</Bodies>" in xml
    finally:
        assert sim.stop(10) == 0


def raw_reply(address, payload: bytes) -> list[tuple[int, bytes]]:
    """The packets the server sends back to ``payload`` (after its greeting), until it closes
    or goes quiet."""
    with socket.create_connection(address, timeout=5) as s:
        s.sendall(payload)
        data = b""
        s.settimeout(1.0)
        try:
            while chunk := s.recv(65536):
                data += chunk
        except socket.timeout:
            pass
    out = []
    while len(data) >= HEADER.size:
        size, kind = HEADER.unpack_from(data)
        out.append((kind, data[HEADER.size:size].rstrip(b"\0")))
        data = data[size:]
    return out[1:]


def test_bad_packets_are_refused_in_one_line_and_the_next_client_is_served(served):
    server, _ = served
    command = lambda text: struct.pack("<II", 8 + len(text) + 1, 1) + text.encode() + b"\0"  # noqa: E731
    replies = raw_reply(server.address, struct.pack("<II", 10_000_000, 1))
    assert replies == [(0, b"Packet size 10000000 is not from 8 to 65536 bytes")]
    replies = raw_reply(server.address, struct.pack("<II", 12, 2) + b"<x/>")
    assert replies == [(0, b"Packet type 2 is not a command")]
    replies = raw_reply(server.address, command("Version 0.9") + command("fly away")
                        + command("GetParameters Skeleton") + command("StreamFrames AllFrames 2D"))
    assert [k for k, _ in replies] == [0, 0, 0, 0]
    assert replies[0][1].startswith(b"Version NOT supported: 0.9")
    assert all(b"\n" not in text for _, text in replies)
    # a frequency of 0 killed the client's thread (a division by zero); -1, a divisor of 0 or -5
    # were taken (issue 39, item 13): each an error packet of one line, the client served on
    bad = ["Frequency:0", "Frequency:-1", "Frequency:nan", "FrequencyDivisor:0",
           "FrequencyDivisor:-5"]
    replies = raw_reply(server.address, command("Version 1.19")
                        + b"".join(command(f"StreamFrames {b} 3D") for b in bad)
                        + command("GetCurrentFrame 3D"))
    assert [k for k, _ in replies[1:len(bad) + 1]] == [0] * len(bad), replies
    assert all(t.startswith(b"Parse error: ") and b"\n" not in t for _, t in replies[1:len(bad) + 1])
    assert replies[-1][0] == 3                  # the frame asked for after them: data
    # and a client after them is served as ever
    xml, packets = asyncio.run(stream(server.address, 5, components=("3d",)))
    assert len(packets) == 5 and b"The_3D" in xml


def qtm_daemon(url: str, tmp_path):
    from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.registry import open_tracker

    config = default_config()
    tracker = open_tracker(url, TrackerSettings(
        marker_counts={b.name: len(b.markers) for b in config.bodies},
        body_markers={b.name: b.markers for b in config.bodies}, backoff_s=(0.05, 0.2)),
        wait=True)
    return Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                          journal_dir=tmp_path / "journal")).start()


def test_the_daemon_reads_qtm_as_it_reads_an_ndi_tracker(served, tmp_path):
    from mocaplab.acquisition.tracker.qtm import QtmTracker

    from helpers import frames, receive, status_where

    server, scene = served
    url = f"qtm://{server.address[0]}:{server.address[1]}"
    daemon = qtm_daemon(url, tmp_path)
    try:
        assert isinstance(daemon.tracker, QtmTracker)
        assert daemon.wait_ready(20)
        got = frames(daemon.publisher.endpoint, 50, context=daemon.context)
        numbers = [f.frame_number for f in got]
        assert numbers == list(range(numbers[0], numbers[0] + 50))
        markers = np.concatenate(scene.markers_mm, axis=1)
        for f in got:
            i = (f.frame_number - 1) % scene.n_frames
            assert [b.name for b in f.bodies] == list(scene.names)
            seen = np.concatenate([b.markers_mm for b in f.bodies])
            np.testing.assert_array_equal(seen, markers[i].astype(np.float32).astype(float))
            for k, b in enumerate(f.bodies):
                assert b.visible == scene.visible(i, k)
                if b.visible:
                    np.testing.assert_allclose(b.translation_mm, scene.translation_mm[i, k],
                                               atol=1e-3)
                    q = scene.quaternion[i, k]
                    assert min(np.abs(b.quaternion - q).max(), np.abs(b.quaternion + q).max()) \
                        < 1e-6
        # QTM goes away and comes back on the same port, having captured meanwhile: frames go
        # on, the first of them marked as a gap, none twice
        host, port = server.address
        server.stop()
        status_where(daemon.publisher.endpoint, lambda h: h.get("link") != "up",
                     context=daemon.context)               # the daemon saw QTM go
        last = daemon.tracker.numbering.last               # no old frame comes after this
        again = QtmServer(scene, list(default_config().body_markers), host, port,
                          first_frame=last + 1000).start()
        try:
            first = receive(daemon.publisher.endpoint, context=daemon.context,
                            until=lambda m: m.frame.frame_number > last, timeout_s=30)[0].frame
            assert first.frame_number >= last + 1000 and first.gap
            after = frames(daemon.publisher.endpoint, 20, context=daemon.context)
            seen = [f.frame_number for f in after]
            assert seen == sorted(set(seen)) and seen[0] > first.frame_number
            assert not any(f.gap for f in after)
            assert daemon.tracker.stats.reconnects >= 1
        finally:
            again.stop()
    finally:
        daemon.stop()


def test_a_qtm_address_that_is_not_one_is_refused():
    from mocaplab.acquisition.tracker.qtm import qtm_address
    from mocaplab.shared.errors import MocapError

    assert qtm_address("qtm://10.0.0.5") == ("10.0.0.5", 22223)
    assert qtm_address("qtm://localhost:22224") == ("localhost", 22224)
    for bad in ("qtm://", "qtm://host:port", "qtm://host/path"):
        with pytest.raises(MocapError, match="is not a QTM address"):
            qtm_address(bad)


def test_a_malformed_qtm_packet_is_left_out_and_the_stream_goes_on(tmp_path):
    from helpers import frames

    class Corrupting(QtmServer):
        """Every 25th frame's 3D component claims a million markers."""

        def frame_packet(self, kinds, advance=1):
            data = super().frame_packet(kinds, advance)
            if struct.unpack_from("<I", data, 16)[0] % 25 == 0:
                out = bytearray(data)
                struct.pack_into("<I", out, 32, 1_000_000)       # the 3D marker count
                return bytes(out)
            return data

    scene = build_scene(None, None, None, 100.0)[0]
    server = Corrupting(scene, list(default_config().body_markers), port=0).start()
    daemon = qtm_daemon(f"qtm://{server.address[0]}:{server.address[1]}", tmp_path)
    try:
        assert daemon.wait_ready(20)
        got = [f.frame_number for f in frames(daemon.publisher.endpoint, 80,
                                              context=daemon.context)]
        assert not [n for n in got if n % 25 == 0]            # each malformed frame left out
        assert daemon.tracker.stats.crc_errors >= 2 and daemon.tracker.stats.skipped >= 2
        assert got == sorted(set(got))                          # and the rest in order
    finally:
        daemon.stop()
        server.stop()


def test_qtm_stopping_mid_frame_is_a_lost_link_and_a_recovery(tmp_path):
    from mocaplab.simulators.qtm import _Client

    from helpers import frames

    class CutMidFrame(_Client):
        """Sends the first half of its 40th frame's packet, then hangs up."""

        sent = 0

        def send(self, data: bytes) -> None:
            CutMidFrame.sent += data.count(b"\x03\x00\x00\x00")     # data packets, roughly
            if CutMidFrame.sent >= 40 and not getattr(CutMidFrame, "done", False):
                CutMidFrame.done = True
                super().send(data[:len(data) // 2])
                raise ConnectionAbortedError("cut mid-frame")
            super().send(data)

    scene = build_scene(None, None, None, 100.0)[0]
    server = QtmServer(scene, list(default_config().body_markers), port=0)
    server.client_class = CutMidFrame
    server.start()
    daemon = qtm_daemon(f"qtm://{server.address[0]}:{server.address[1]}", tmp_path)
    try:
        assert daemon.wait_ready(20)
        got = frames(daemon.publisher.endpoint, 120, context=daemon.context, timeout_s=40)
        numbers = [f.frame_number for f in got]
        assert numbers == sorted(set(numbers))                 # none twice, in order
        assert any(f.gap for f in got) and daemon.tracker.stats.reconnects >= 1
    finally:
        daemon.stop()
        server.stop()


def _connect_refused(scene_class, match: str):
    """The QtmLost of connecting the tracker to a QTM server whose scene is ``scene_class``
    (a QtmScene that answers wrongly), its message matching ``match``."""
    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.qtm import QtmTracker
    from mocaplab.shared.errors import QtmLost

    scene = build_scene(None, None, None, 100.0)[0]
    server = QtmServer(scene, list(default_config().body_markers), port=0)
    server.qtm.__class__ = scene_class
    server.start()
    tracker = QtmTracker(f"qtm://{server.address[0]}:{server.address[1]}", TrackerSettings())
    try:
        with pytest.raises(QtmLost, match=match) as err:
            tracker.connect()
        return err.value
    finally:
        tracker.close()
        server.stop()


def test_oversized_parameters_are_refused_in_one_line(tmp_path):
    from mocaplab.acquisition.tracker.qtm import MAX_PARAMETERS
    from mocaplab.simulators.qtm import QtmScene

    class Huge(QtmScene):
        def parameters(self, groups, version):
            return super().parameters(groups, version).replace(
                "<General>", "<General><Pad>" + "x" * (MAX_PARAMETERS + 10) + "</Pad>", 1)

    _connect_refused(Huge, r"its parameters are [\d,]+ bytes, more than QTM's")


def test_acquire_from_qtm_records_trials_the_batch_turns_into_the_workbooks_angles(tmp_path):
    """``mocaplab acquire --tracker qtm://...`` and ``mocaplab record`` (processes) record a
    static trial from one QTM measurement and a squat from the next (QTM closed and opened on
    the same port between them, as a lab loads its next capture); the batch then gives the
    recorded squat, frame by frame, the angles it gives the workbook the simulator replayed."""
    import dataclasses

    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.formats.workbook import read_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    cfg = default_config()
    subject = make_subject("Q01", seed=4, activities=("squat",), duration_s=3.0, static_s=1.0,
                           noise_mm=0.0, gaps=False)
    static = subject.record.trials[0]          # standing still: any of its frames calibrate alike
    static.markers[:] = static.markers[:1]
    source = tmp_path / "source" / "Q01.xlsx"
    source.parent.mkdir()
    write_subject_workbook(source, subject.record)
    # the subject's landmarks wait in the recordings folder, as digitised in an earlier session
    recordings = tmp_path / "run" / "recordings"
    recordings.mkdir(parents=True)
    write_subject_workbook(recordings / "Q01.xlsx",
                           dataclasses.replace(subject.record, trials=[]))
    static_scene = build_scene(source, "static", None, None)[0]
    squat_scene = build_scene(source, "squat01", None, None)[0]
    (server_first,) = record_from_qtm(tmp_path / "run", "Q01", [("static", static_scene),
                                                                 ("squat01", squat_scene)],
                                      next_first=lambda last, scene: last + 500)
    recorded = read_subject_workbook(recordings / "Q01.xlsx")
    assert [t.name for t in recorded.trials] == ["static", "squat01"]
    got = {t.name: t for t in process_subject(recorded, cfg).trials}["squat01"]
    # what QTM's protocol carries of the workbook: its markers to float32
    replayed = read_subject_workbook(source)
    for t in replayed.trials:
        t.markers[:] = t.markers.astype(np.float32)
    want = {t.name: t for t in process_subject(replayed, cfg).trials}["squat01"]
    frames_seen = recorded.trials[1].frame
    assert len(frames_seen) >= squat_scene.n_frames
    assert np.all(np.diff(frames_seen) == 1)                       # no frame lost or twice
    index = (frames_seen - 1) % squat_scene.n_frames                # the replayed frame
    assert frames_seen[0] >= server_first
    assert np.isfinite(got.angles).all() and np.isfinite(want.angles).all()
    np.testing.assert_allclose(got.angles, want.angles[index], atol=1e-9, rtol=0)


def test_qtm_rt_reads_the_trials_force_plates_sample_by_sample():
    """A walking trial's two plates over the Force component: qtm-rt reads, frame after frame,
    each plate's ten samples of the frame, numbered on, equal to the plate's force, moment
    (N m) and centre of pressure to float32, and the plates' corners from the parameters."""
    from mocaplab.processing.numerics.plates import centre_of_pressure
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.simulators.scene import scene_from_markers

    cfg = default_config()
    trial = make_subject("F1", seed=2, activities=("gait",), duration_s=4.0,
                         plates=True).record.trials[1]
    assert len(trial.plates) == 2
    scene = scene_from_markers(trial.select(cfg.marker_names), cfg, rate_hz=100.0,
                               plates=trial.plates)
    server = QtmServer(scene, list(cfg.body_markers), port=0).start()
    try:
        xml, packets = asyncio.run(stream(server.address, 120, components=("force",),
                                          groups=("force",)))
    finally:
        server.stop()
    plates_xml = ET.fromstring(xml).findall("The_Force/Plate")
    for plate, truth in zip(plates_xml, trial.plates, strict=True):
        corners = [[float(plate.findtext(f"Location/Corner{c}/{a}")) for a in "XYZ"]
                   for c in range(1, 5)]
        np.testing.assert_allclose(corners, truth.geometry.corners, atol=1e-6)
        assert float(plate.findtext("Frequency")) == pytest.approx(truth.rate_hz, rel=1e-9)
    numbers = [p.framenumber for p in packets]
    assert numbers == list(range(numbers[0], numbers[0] + len(packets)))
    loaded = 0
    for p in packets:
        _, plates = p.get_force()
        i = (p.framenumber - 1) % scene.n_frames
        assert [plate.id for plate, _ in plates] == [1, 2]
        for (plate, samples), truth in zip(plates, trial.plates):
            k = truth.samples_per_frame
            assert plate.force_count == k == len(samples)
            assert plate.force_number == (p.framenumber - 1) * k + 1      # numbered on
            at = slice(i * k, (i + 1) * k)
            cop, _ = centre_of_pressure(truth.geometry, truth.force[at], truth.moment[at],
                                        threshold_n=20.0)
            want = np.concatenate([truth.force[at], truth.moment[at] / 1000, cop], axis=1)
            got = np.array([tuple(s) for s in samples])
            np.testing.assert_array_equal(got, want.astype(np.float32).astype(float))
            loaded += int(np.isfinite(cop[:, 0]).any())
    assert loaded > 0                                  # some frames with a foot on a plate


def test_the_daemon_carries_qtms_force_plates_with_the_frames(tmp_path):
    """With plates in QTM's parameters, the tracker streams the Force component too: every
    frame on the daemon's bus carries each plate's samples of that frame, force (N) and
    moment about the surface centre (N mm) equal to the plate's to float32, and the plates'
    numbers, rates and corners in its layout."""
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.simulators.scene import scene_from_markers

    cfg = default_config()
    trial = make_subject("F2", seed=2, activities=("gait",), duration_s=4.0,
                         plates=True).record.trials[1]
    scene = scene_from_markers(trial.select(cfg.marker_names), cfg, rate_hz=100.0,
                               plates=trial.plates)
    server = QtmServer(scene, list(cfg.body_markers), port=0).start()
    daemon = qtm_daemon(f"qtm://{server.address[0]}:{server.address[1]}", tmp_path)
    try:
        assert daemon.wait_ready(20)
        got = receive_blocks(daemon, 150)
    finally:
        daemon.stop()
        server.stop()
    checked = 0
    for block in got:
        lay = block.layout
        assert [p.number for p in lay.plates] == [1, 2]
        for p, truth in zip(lay.plates, trial.plates):
            assert p.samples_per_frame == truth.samples_per_frame
            np.testing.assert_allclose(np.reshape(p.corners_mm, (4, 3)), truth.geometry.corners,
                                       atol=1e-6)
        values = block.plate_values()
        for r, number in enumerate(block.frame_number.tolist()):
            i = (number - 1) % scene.n_frames
            at = 0
            for truth in trial.plates:
                k = truth.samples_per_frame
                want = np.concatenate([truth.force[i * k:(i + 1) * k],
                                       truth.moment[i * k:(i + 1) * k] / 1000], axis=1)
                want = want.astype(np.float32).astype(float)
                want[:, 3:] *= 1000
                np.testing.assert_allclose(values[r, at:at + 6 * k].reshape(k, 6), want,
                                           rtol=1e-12, atol=0)
                at += 6 * k
            checked += 1
    assert checked >= 150


def receive_blocks(daemon, count: int) -> list:
    """The frame blocks the daemon publishes, until ``count`` frames."""
    import zmq

    from mocaplab.acquisition.bus.messages import decode_frames, header_of

    sub = daemon.context.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"frame.")
    sub.setsockopt(zmq.RCVTIMEO, 20_000)
    sub.connect(daemon.publisher.endpoint)
    try:
        got, n = [], 0
        while n < count:
            parts = sub.recv_multipart()
            _, block = decode_frames(parts, header_of(parts))
            got.append(block)
            n += len(block)
        return got
    finally:
        sub.close(linger=0)


def test_a_walk_over_qtms_plates_is_recorded_with_them_and_the_batch_gives_its_moments(tmp_path):
    """A Qualisys lab's walking trial, end to end: ``mocaplab acquire --tracker qtm://...`` and
    ``mocaplab record`` (processes) record it with QTM's plates and its labelled heels and toes;
    the workbook holds every recorded frame's plate samples equal to QTM's (float32), and the
    batch gives the recording the angles, joint moments, powers and ground reactions it gives
    the frames QTM served as the replayed trial holds them (markers and loads to float32, the
    virtual markers on QTM's float32 poses, as the tracker computes them live). The
    recorder's own kinematics workbook, from the subject's registered body mass, is the
    batch's, moments and all."""
    import dataclasses

    from mocaplab.processing.analysis.pipeline import process_subject
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.formats.loads import lab_plate
    from mocaplab.processing.formats.workbook import read_subject_workbook
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.simulators.scene import scene_from_markers


    cfg = default_config()
    subject = make_subject("W01", seed=2, activities=("gait",), duration_s=4.0, plates=True,
                           noise_mm=0.0, gaps=False)
    static, walk = subject.record.trials
    static.markers[:] = static.markers[:1]          # standing still: any frames calibrate alike
    recordings = tmp_path / "run" / "recordings"
    recordings.mkdir(parents=True)
    write_subject_workbook(recordings / "W01.xlsx", dataclasses.replace(subject.record,
                                                                       trials=[]))
    extra = tuple(m for m in walk.marker_names if m not in cfg.marker_names)
    assert set(cfg.point_names) <= set(extra)             # the heels and toes, QTM-labelled
    scenes = [scene_from_markers(t.select(cfg.marker_names), cfg, rate_hz=100.0,
                                 strays_mm=t.select(extra), stray_names=extra, plates=t.plates,
                                 landmarks=subject.record.landmarks)
              for t in (static, walk)]
    n = scenes[1].n_frames
    # the walk's frame 1 at a number n divides, so (number - 1) % n is its frame; each trial
    # ends with the last frame of a whole pass
    record_from_qtm(tmp_path / "run", "W01", [("static", scenes[0]), ("gait01", scenes[1])],
                    next_first=lambda last, scene: (last // n + 2) * n + 1, whole_pass=True)
    recorded = read_subject_workbook(recordings / "W01.xlsx")
    assert not recorded.trial_errors
    got_trial = recorded.trials[1]
    index = (got_trial.frame - 1) % n
    assert np.all(np.diff(got_trial.frame) == 1) and index[-1] == n - 1
    # the plates' samples as QTM carried them: float32 force, and moment in N m
    f32 = lambda a: a.astype(np.float32).astype(float)  # noqa: E731
    carried = tuple(lab_plate(p.number, p.geometry.corners, p.rate_hz, p.samples_per_frame,
                              f32(p.force), f32(p.moment / 1000) * 1000) for p in walk.plates)
    for got, want in zip(got_trial.plates, carried, strict=True):
        k = want.samples_per_frame
        rows = (index[:, None] * k + np.arange(k)).ravel()
        np.testing.assert_array_equal(got.force, want.force[rows])
        np.testing.assert_array_equal(got.moment, want.moment[rows])
        np.testing.assert_allclose(got.geometry.corners, want.geometry.corners, atol=1e-6)
    # the batch: the recording against the frames QTM served, as the replayed trial holds
    # them (its markers and loads to float32, in the order served)
    rows_of = lambda p: (index[:, None] * p.samples_per_frame  # noqa: E731
                         + np.arange(p.samples_per_frame)).ravel()
    served = dataclasses.replace(
        walk, frame=got_trial.frame, time_s=np.arange(len(index)) / 100.0,
        markers=f32(walk.markers[index]),
        plates=tuple(lab_plate(p.number, p.geometry.corners, p.rate_hz, p.samples_per_frame,
                               p.force[rows_of(p)], p.moment[rows_of(p)]) for p in carried))
    # the virtual markers as the tracker computes them live: each landmark on QTM's float32
    # pose of its body at the frame served
    from mocaplab.acquisition.protocol.frame import quaternion_to_matrix

    walk_scene = scenes[1]
    for name, (body, local) in subject.record.landmarks.items():
        b = walk_scene.names.index(body)
        rot = f32(quaternion_to_matrix(walk_scene.quaternion[index, b]))
        t = f32(walk_scene.translation_mm[index, b])
        served.markers[:, served.marker_names.index(name)] = t + rot @ np.asarray(local)
    replayed = dataclasses.replace(subject.record, trials=[
        dataclasses.replace(static, markers=f32(static.markers)), served])
    want = process_subject(replayed, cfg).trials[1]
    got = process_subject(recorded, cfg).trials[1]
    assert want.kinetics is not None and got.kinetics is not None, got.kinetics_warnings
    assert len(got.kinetics.contacts) == 4                     # two plates, two passes
    np.testing.assert_allclose(got.angles, want.angles, atol=1e-9, rtol=0)
    for joint, moment in want.kinetics.moments.items():
        np.testing.assert_allclose(got.kinetics.moments[joint], moment, rtol=0,
                                   atol=1e-8 * np.nanmax(np.abs(moment)))
        np.testing.assert_allclose(got.kinetics.powers[joint], want.kinetics.powers[joint],
                                   rtol=0, atol=1e-8 * np.nanmax(np.abs(want.kinetics.powers[joint])))
    for side in want.kinetics.sides:
        np.testing.assert_allclose(got.kinetics.grf[side], want.kinetics.grf[side], rtol=0,
                                   atol=1e-9)
    # the recorder's kinematics of each trial as it was saved, moments and all, are what the
    # batch writes for the same recordings, cell for cell
    from mocaplab.processing.batch.runner import run_batch
    from mocaplab.shared.version import __version__

    from helpers import assert_same_workbooks, workbook_cells

    assert not run_batch(recordings, tmp_path / "batch", cfg, plots=False,
                         version=__version__).failures
    live = recordings / "W01_kinematics.xlsx"
    assert_same_workbooks(live, tmp_path / "batch" / "W01_kinematics.xlsx")
    header = workbook_cells(live)["gait01"][0]
    assert sum("_moment_" in str(h) for h in header) == 18


def test_a_force_plate_that_is_not_one_is_refused_in_one_line():
    """Parameters naming a plate without corners, or with a rate that is no multiple of the
    frames', are refused on connecting, naming the plate."""
    from mocaplab.simulators.qtm import QtmScene

    class Broken(QtmScene):
        def _force_parameters(self):
            return ("<The_Force><Plate><Force_Plate_Index>3</Force_Plate_Index>"
                    "<Frequency>0</Frequency><Location></Location></Plate></The_Force>")

    err = _connect_refused(Broken, "force plate 3: index, rate 0 Hz or corners")
    assert "\n" not in str(err)


def record_from_qtm(run, subject: str, measurements, *, next_first, whole_pass: bool = False
                    ) -> list[int]:
    """``mocaplab acquire --tracker qtm://...`` and ``mocaplab record`` (processes, their
    recordings in ``run/recordings``) record each ``(trial, scene)`` from a QTM measurement of
    its own, QTM closed and opened again on the same port between them, the next counting from
    ``next_first(last frame number, scene)``; a trial stops after a pass of its scene and 20
    frames, or (``whole_pass``) with the last frame of the next whole pass. The first frame
    numbers of the measurements after the first."""
    import zmq

    from mocaplab.chain import Chain

    from helpers import frames, receive
    from helpers import request_to as control_request

    names = list(default_config().body_markers)
    server = QtmServer(measurements[0][1], names, port=0).start()
    host, port = server.address
    ctx = zmq.Context()
    firsts = []
    try:
        chain = Chain(run, parts=("acquire", "record"))
        chain.tracker_url = f"qtm://{host}:{port}"
        with chain:
            for k, (trial, scene) in enumerate(measurements):
                if k:                                     # the next measurement, on one port
                    first = next_first(server.frame_number, scene)
                    server.stop()
                    server = QtmServer(scene, names, host, port, first_frame=first).start()
                    firsts.append(first)
                    # the daemon has QTM again: a frame of the new measurement (the last of
                    # the old one may still be on their way, on a loaded machine)
                    receive(chain.bus, context=ctx,
                            until=lambda m, first=first: m.frame.frame_number >= first)
                answer = {}
                for _ in range(100):                      # until the daemon's link is up
                    answer = control_request(ctx, chain.control, {
                        "cmd": "start_trial", "subject": subject, "trial": trial}, timeout_s=10)
                    error = answer.get("error", "")
                    # the daemon has QTM again, but its frames may not have come yet
                    if answer["ok"] or ("link" not in error and "no frame has come" not in error):
                        break
                    frames(chain.bus, 1, context=ctx)
                assert answer["ok"], answer
                stop = {"cmd": "stop_trial"}
                if whole_pass:
                    now = frames(chain.bus, 1, context=ctx)[0].frame_number
                    stop["at_frame"] = ((now - 1) // scene.n_frames + 2) * scene.n_frames
                else:
                    frames(chain.bus, scene.n_frames + 20, context=ctx, timeout_s=60)
                assert control_request(ctx, chain.control, stop, timeout_s=10)["ok"]
                chain.children["record"].wait_announcement("saved", 120, subject=subject, trial=trial)
    finally:
        server.stop()
        ctx.term()
    return firsts


def test_a_packet_short_of_a_labelled_point_leaves_the_plates_in_place():
    """A 3D component with fewer markers than QTM's labels leaves the points past its end
    unseen, and every value after them (the plates' samples) where the layout says."""
    from types import SimpleNamespace

    from mocaplab.acquisition.protocol.frame import PlateLayout
    from mocaplab.acquisition.tracker.frames import ToolSlot
    from mocaplab.acquisition.tracker.qtm import QtmTracker

    tracker = QtmTracker("qtm://127.0.0.1:1")
    tracker.slots = {1: ToolSlot(1, "A", 0)}
    tracker._marker_index = [np.empty(0, dtype=int)]
    tracker._points = [("RHEE", 5), ("LHEE", 0)]             # RHEE's label past the packet
    tracker.plates = (PlateLayout(1, 2, 200.0, tuple(float(v) for v in range(12))),)
    samples = [tuple(float(10 * k + j) for j in range(9)) for k in range(2)]
    packet = (7, 70_000, 1, 2, [(1.0, 2.0, 3.0)], [], [(SimpleNamespace(id=1), samples)])
    block = tracker._block([packet])
    assert block.layout.virtual == ("RHEE", "LHEE")
    values = block.marker_values()[0]
    assert np.isnan(values[:3]).all()
    np.testing.assert_array_equal(values[3:], [1.0, 2.0, 3.0])
    want = np.array([s[:6] for s in samples]) * [1, 1, 1, 1000, 1000, 1000]
    np.testing.assert_array_equal(block.plate_values()[0], want.ravel())


@pytest.mark.parametrize("claim", [0, 4, 2_000_000_000], ids=["size 0", "below the header", "2 GB"])
def test_a_packet_claiming_an_impossible_size_drops_the_link_and_the_next_one_is_served(claim):
    """Issue 39, items 4 and 17: a QTM server whose packet header claims 0 (or below 8) bytes
    made Qualisys's client parse the same header for ever, the daemon's event loop at full CPU;
    a claim of 2 GB was buffered without bound. Every packet is framed by mocaplab first: the
    link is lost, in one line, and the same tracker connects to a real QTM on that address
    next."""
    import threading

    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.qtm import QtmTracker
    from mocaplab.shared.errors import MocapError

    bad = socket.create_server(("127.0.0.1", 0))
    host, port = bad.getsockname()[:2]

    def serve_once():
        conn, _ = bad.accept()
        with conn:
            conn.sendall(struct.pack("<II", claim, 1) + b"\0" * 64)
            conn.recv(1024)                                 # until the client drops it
    server_thread = threading.Thread(target=serve_once, daemon=True)
    server_thread.start()
    tracker = QtmTracker(f"qtm://{host}:{port}", TrackerSettings())
    try:
        with pytest.raises(MocapError) as refused:
            tracker.connect()
        assert "\n" not in str(refused.value)
        server_thread.join(10)
        assert not server_thread.is_alive()                 # the client hung up on it
        bad.close()
        scene = build_scene(None, None, None, 100.0)[0]
        good = QtmServer(scene, list(default_config().body_markers), host, port).start()
        try:
            tracker.connect()                               # the client's loop is not stuck
            assert tracker.rate_hz == 100.0
        finally:
            good.stop()
    finally:
        tracker.close()


def test_frame_numbers_that_go_back_are_a_new_count_not_repeats():
    """Issue 39, item 5: QTM starting a new measurement (or a relay renumbering) sends smaller
    frame numbers; they were dropped as repeated for ever while the link said up. A number
    below the last is a new count: delivered, the first of it flagged as a gap; only the same
    number again is a repeat."""
    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.qtm import QtmTracker

    tracker = QtmTracker("qtm://127.0.0.1:22223", TrackerSettings())
    tracker._points, tracker._marker_index, tracker.plates = [], [], ()
    numbers = [10, 11, 12, 3, 4, 4, 5]
    packets = [(n, n * 10_000, 0, 0, [], [], []) for n in numbers]
    block = tracker._block(packets)
    frames = block.frames()
    assert [f.frame_number for f in frames] == [10, 11, 12, 3, 4, 5]
    assert [f.gap for f in frames] == [False, False, False, True, False, False]
    assert tracker.stats.repeated == 1 and tracker.stats.frames == 6


def test_a_packet_the_client_cannot_parse_is_counted_and_said_once(caplog):
    """Issue 39, item 16: a QTM server whose packets Qualisys's client cannot parse (here a
    packet type there is none of) flooded the log with a traceback each; now the link is
    dropped, the packet counted, and said in one line, no traceback."""
    import logging
    import threading

    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.qtm import QtmTracker
    from mocaplab.shared.errors import MocapError

    bad = socket.create_server(("127.0.0.1", 0))
    host, port = bad.getsockname()[:2]

    def serve_once():
        conn, _ = bad.accept()
        with conn:
            conn.sendall(struct.pack("<II", 12, 99) + b"\0" * 4)   # type 99: no such packet
            conn.recv(1024)
    threading.Thread(target=serve_once, daemon=True).start()
    tracker = QtmTracker(f"qtm://{host}:{port}", TrackerSettings())
    try:
        with caplog.at_level(logging.ERROR), pytest.raises(MocapError):
            tracker.connect()
    finally:
        tracker.close()
        bad.close()
    assert tracker.stats.crc_errors == 1
    said = [r for r in caplog.records if "cannot parse" in r.getMessage()]
    assert len(said) == 1 and "\n" not in said[0].getMessage()
    assert not any(r.exc_info for r in caplog.records)

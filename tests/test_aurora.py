"""The simulator as an NDI Aurora (docs/aurora.md), and the driver with it: ndicapi's own client
(ndicapy) finds the wired sensors through PHSR and PINIT alone, the second sensor of each port
only after the first is initialised, and reads each 5-DOF sensor at its marker with no roll; the
driver does the same and hands the daemon the lab's bodies with their markers, at the Aurora's
40 Hz, over BX or TX, through a lost link."""

from __future__ import annotations

import ndicapy
import numpy as np
import pytest

from mocaplab.acquisition.protocol.frame import quaternion_to_matrix
from mocaplab.acquisition.tracker.backend import TrackerSettings
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.processing.config import default_config
from mocaplab.simulators.aurora import aurora_scene, roll_free_quaternion, sampled
from mocaplab.simulators.device import Device, aurora_settings
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.server import TcpServer

CFG = default_config()
KNEE = ("RThigh", "RShank")                    # eight markers: the eight sensors of an Aurora
MARKERS = {b.name: b.markers for b in CFG.bodies}
NAMES = [m for b in KNEE for m in MARKERS[b]]


def lab_settings(**kw) -> TrackerSettings:
    return TrackerSettings(body_markers={b.name: b.markers for b in CFG.bodies},
                           marker_counts={b.name: len(b.markers) for b in CFG.bodies}, **kw)


def test_a_5dof_quaternion_turns_z_onto_the_sensor_axis_without_roll():
    # hand-worked: z onto x is a quarter turn about y, q = (cos 45, 0, sin 45, 0)
    np.testing.assert_allclose(roll_free_quaternion(np.array([1.0, 0, 0])),
                               [np.sqrt(0.5), 0, np.sqrt(0.5), 0], atol=1e-15)
    np.testing.assert_allclose(roll_free_quaternion(np.array([0, 0, -1.0])), [0, 1, 0, 0])
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = roll_free_quaternion(d)
    assert np.all(q[:, 3] == 0)                                  # no roll
    np.testing.assert_allclose(quaternion_to_matrix(q)[:, :, 2], d, atol=1e-12)


def test_a_trial_is_sampled_at_the_aurora_rate_in_real_time():
    idx = sampled(1000, 100.0, 40.0)
    assert len(idx) == 400 and idx[0] == 0
    assert np.abs(idx / 100.0 - np.arange(400) / 40.0).max() <= 0.005 + 1e-12   # the nearest
    assert np.array_equal(sampled(50, 30.0, 40.0), np.arange(50))       # slower: every frame


@pytest.fixture(scope="module")
def scenes():
    scene = build_scene(None, None, None, None)[0]
    return scene, aurora_scene(scene, MARKERS, KNEE)


def test_each_sensor_is_its_marker_pointing_along_its_bodys_z(scenes):
    scene, sensors = scenes
    assert sensors.rate_hz == 40.0 and sensors.names == tuple(NAMES)
    keep = sampled(scene.n_frames, scene.rate_hz, 40.0)
    xyz = np.concatenate([scene.markers_mm[scene.names.index(b)] for b in KNEE], axis=1)[keep]
    np.testing.assert_array_equal(sensors.translation_mm, xyz)     # NaN where not seen
    at = 0
    for body in KNEE:
        z = quaternion_to_matrix(scene.quaternion[keep, scene.names.index(body)])[:, :, 2]
        for j in range(len(MARKERS[body])):
            ok = np.isfinite(xyz[:, at + j, 0]) & np.isfinite(z[:, 0])
            got = quaternion_to_matrix(sensors.quaternion[ok, at + j])[:, :, 2]
            np.testing.assert_allclose(got, z[ok], atol=1e-12)
        at += len(MARKERS[body])


@pytest.fixture
def aurora(scenes, request):
    firmware = getattr(request, "param", "Rev 015")
    device = Device(scenes[1], settings=aurora_settings(preloaded=True, firmware=firmware))
    server = TcpServer(device, "127.0.0.1", 0).start()
    yield server, device
    server.stop()


@pytest.mark.processes
def test_ndicapy_finds_and_reads_the_aurora_sensors(scenes, tmp_path):
    from mocaplab.chain import Child

    _, sensors = scenes
    sim = Child("simulate", ["simulate", "--device", "aurora", "--bodies", ",".join(KNEE),
                            "--listen", "127.0.0.1:0"],
                tmp_path / "logs")
    try:
        host, port = sim.wait_announcement("ready", 60)["tracker"].removeprefix("tcp://").rsplit(":", 1)
        dev = ndicapy.ndiOpenNetwork(host, int(port))
        assert dev is not None
        try:
            assert ndicapy.ndiCommand(dev, "INIT:") == "OKAY"
            assert "Freeze Tag: AURORA Rev" in ndicapy.ndiCommand(dev, "VER:4")
            with pytest.raises(OSError, match="0x34"):            # no optical parameters
                ndicapy.ndiCommand(dev, "GET:Param.Tracking.Frame Frequency")
            rounds = []
            while True:                                   # as public clients do: until none
                ndicapy.ndiCommand(dev, "PHSR:02")
                n = ndicapy.ndiGetPHSRNumberOfHandles(dev)
                if not n:
                    break
                handles = [ndicapy.ndiGetPHSRHandle(dev, i) for i in range(n)]
                rounds.append(handles)
                for h in handles:
                    assert ndicapy.ndiCommand(dev, f"PINIT:{h:02X}") == "OKAY"
            # the first sensor of each port, then the second ones that their PINIT showed
            assert [len(r) for r in rounds] == [len(NAMES) // 2, len(NAMES) // 2]
            ndicapy.ndiCommand(dev, "PHSR:03")
            enabled = [ndicapy.ndiGetPHSRHandle(dev, i)
                       for i in range(ndicapy.ndiGetPHSRNumberOfHandles(dev))]
            assert len(enabled) == len(NAMES)
            by_name, ports = {}, {}
            for h in enabled:
                assert ndicapy.ndiCommand(dev, f"PENA:{h:02X}D") == "OKAY"
                info = ndicapy.ndiCommand(dev, f"PHINF:{h:02X}0025")
                by_name[info[33:53].strip()] = h
                where = info[53:67]                        # device, Aurora, wired, port, channel
                assert where[8:10] == "10" and where[12:] in ("00", "01"), where
                ports.setdefault(where[10:12], set()).add(where[12:])
            assert sorted(by_name) == sorted(NAMES)
            assert all(c == {"00", "01"} for c in ports.values())     # two sensors a port
            assert ndicapy.ndiCommand(dev, "TSTART:") == "OKAY"
            checked = 0
            for _ in range(5):
                assert ndicapy.ndiCommand(dev, "TX:0801") != ""
                for j, name in enumerate(NAMES):
                    port_char = bytes([by_name[name]])
                    k = ndicapy.ndiGetTXFrame(dev, port_char) % sensors.n_frames
                    xf = ndicapy.ndiGetTXTransform(dev, port_char)
                    if not np.isfinite(sensors.translation_mm[k, j, 0]):
                        assert xf == "MISSING"
                        continue
                    q, t = np.array(xf[:4]), np.array(xf[4:7])
                    assert q[3] == 0                                       # no roll
                    np.testing.assert_allclose(q, sensors.quaternion[k, j], atol=1e-4)
                    np.testing.assert_allclose(t, sensors.translation_mm[k, j], atol=0.006)
                    checked += 1
            assert checked >= 5 * len(NAMES) // 2
            assert ndicapy.ndiCommand(dev, "TSTOP:") == "OKAY"
        finally:
            ndicapy.ndiCloseNetwork(dev)
    finally:
        assert sim.stop(10) == 0


def check_frames(blocks, device, sensors, atol: float) -> int:
    """Every frame's lab bodies carry the sensors' positions as their markers, to ``atol`` and
    the float32 they pass through (half a float32 step: 2.4e-4 mm past 4,096 mm, where
    -4097.4019 once came for -4097.4021); the count."""
    n = 0
    for block in blocks:
        assert block.layout.names == KNEE
        for f in block.frames():
            k = device.replay.frame_index(f.frame_number)
            xyz = np.concatenate([b.markers_mm for b in f.bodies])
            np.testing.assert_array_equal(np.isnan(xyz), np.isnan(sensors.translation_mm[k]))
            np.testing.assert_allclose(xyz, sensors.translation_mm[k], atol=atol, rtol=2.0**-24)
            assert not any(b.visible for b in f.bodies)     # no 6-DOF sensor poses them
            n += 1
    return n


@pytest.mark.parametrize("aurora, tx", [("Rev 015", False), ("Rev 008", True)],
                         indirect=["aurora"])
def test_the_driver_gives_the_lab_bodies_with_the_sensors_as_markers(aurora, scenes, tx):
    server, device = aurora
    sensors = scenes[1]
    tracker = Tracker.open(server.url, lab_settings())
    try:
        tracker.connect()
        assert tracker.aurora and tracker.rate_hz == 40.0        # GET refused: the Aurora's
        assert tracker.use_tx is tx                    # Rev 008: TX, as public clients poll
        tracker.load_tools()
        assert sorted(s.name for s in tracker.slots.values()) == sorted(NAMES)
        tracker.start()
        # BX float32 (2.4e-4 mm apart at 3 m); TX's 0.01 mm, half of it, and the float32 the
        # positions pass through on the way (0.00506 mm was seen once at -2948 mm)
        assert check_frames(tracker.read_blocks(), device, sensors,
                            0.005 + 2.5e-4 if tx else 2e-4) >= 1
    finally:
        tracker.close()


def test_a_lost_aurora_is_found_again_with_every_sensor(aurora, scenes):
    from mocaplab.acquisition.tracker.driver import one_command

    server, device = aurora
    tracker = Tracker.open(server.url, lab_settings(backoff_s=(0.05, 0.2)))
    try:
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        before = tracker.read_blocks()
        assert one_command(server.url, "SET", "Sim.Fault=disconnect") == "OKAY"
        seen, gap = check_frames(before, device, scenes[1], 2e-4), False
        while tracker.stats.reconnects == 0 or seen < 20:
            blocks = tracker.read_blocks()
            gap = gap or any(bool(b.ints[:, 4].any()) for b in blocks)
            seen += check_frames(blocks, device, scenes[1], 2e-4)
        assert gap and len(tracker.slots) == len(NAMES)            # the late sensors too
    finally:
        tracker.close()


def test_more_sensors_than_an_aurora_wires_are_refused_in_one_line(capsys):
    from mocaplab.simulators.cli import simulate_command

    with pytest.raises(ValueError, match="at most 8 sensors"):
        aurora_scene(build_scene(None, None, None, None)[0], MARKERS)
    assert simulate_command(["--device", "aurora", "--bodies", "RThigh,Tail", "--no-tcp",
                             "--pty"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no body 'Tail'" in err


def test_an_aurora_killed_mid_stream_and_restarted_is_found_again(aurora, scenes):
    """The server goes away mid-stream and a fresh Aurora (counting from zero again) answers on
    the same port: the driver rebuilds the sequence, every sensor is back, the first frame
    after is a gap, and frames go on."""
    server, device = aurora
    host, port = server.url.removeprefix("tcp://").rsplit(":", 1)
    tracker = Tracker.open(server.url, lab_settings(backoff_s=(0.05, 0.2)))
    again = None
    try:
        tracker.connect()
        tracker.load_tools()
        tracker.start()
        check_frames(tracker.read_blocks(), device, scenes[1], 2e-4)
        server.stop()
        fresh = Device(scenes[1], settings=aurora_settings(preloaded=True))
        again = TcpServer(fresh, host, int(port)).start()
        seen, gap = 0, False
        while tracker.stats.reconnects == 0 or seen < 20:
            blocks = tracker.read_blocks()
            if tracker.stats.reconnects:
                gap = gap or any(bool(b.ints[:, 4].any()) for b in blocks)
                seen += check_frames(blocks, fresh, scenes[1], 2e-4)
        assert gap and len(tracker.slots) == len(NAMES)
    finally:
        tracker.close()
        if again is not None:
            again.stop()

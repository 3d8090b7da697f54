"""The track and simulate commands."""

import json

import pytest

from mocaplab.acquisition.cli.track import track_command
from mocaplab.simulators.cli import simulate_command
from mocaplab.simulators.device import Device, DeviceSettings
from mocaplab.simulators.library import build_scene
from mocaplab.simulators.server import TcpServer


@pytest.fixture(scope="module")
def preloaded_server():
    scene, _ = build_scene(None, None, None, None)
    server = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1",
                       0).start()
    yield server, scene
    server.stop()


def test_track_json(preloaded_server, capsys):
    server, scene = preloaded_server
    assert track_command([server.url, "--frames", "5", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5
    records = [json.loads(line) for line in lines]
    numbers = [r["frame"] for r in records]
    assert numbers == list(range(numbers[0], numbers[0] + 5))
    body = records[0]["bodies"][0]
    assert body["name"] == scene.names[0] and len(body["quaternion"]) == 4
    k = numbers[0] % scene.n_frames
    assert body["translation_mm"] == pytest.approx(scene.translation_mm[k, 0].tolist(), abs=1e-3)
    assert server.wait_idle(5.0)


def test_track_errors(capsys):
    assert track_command(["tcp://127.0.0.1:1", "--frames", "1", "--timeout", "0.2"]) == 1
    assert "cannot connect" in capsys.readouterr().err
    assert track_command(["tcp://x", "--tools", "/no/such.rom"]) == 2
    assert track_command(["tcp://x", "--baud", "12345"]) == 2


def test_simulate_usage_errors(tmp_path, capsys):
    assert simulate_command(["--no-tcp"]) == 2
    assert simulate_command(["--listen", "nonsense"]) == 2
    assert simulate_command(["--workbook", str(tmp_path / "absent.xlsx")]) == 2
    assert "absent.xlsx" in capsys.readouterr().err


def test_scene_from_workbook_trial(tmp_path):
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    s = make_subject("W1", seed=3, duration_s=2.0, activities=("squat",))
    write_subject_workbook(tmp_path / "W1.xlsx", s.record)
    scene, source = build_scene(tmp_path / "W1.xlsx", None, None, None)
    assert "squat01" in source and scene.rate_hz == pytest.approx(100.0)
    with pytest.raises(Exception, match="no trial 'gait01'"):
        build_scene(tmp_path / "W1.xlsx", "gait01", None, None)


@pytest.mark.processes              # the C3D is read in a reader process
def test_a_c3d_trial_replayed_is_tracked_with_its_poses(tmp_path, capsys):
    import ezc3d
    import numpy as np

    from mocaplab.processing.config import default_config
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.simulators.scene import scene_from_markers

    s = make_subject("W2", seed=4, duration_s=2.0, activities=("gait",), noise_mm=0.0, gaps=False)
    trial = s.record.trials[1]
    # as another lab's software writes it: metres, subject prefixes, a first frame of 31
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(f"W2:{m}" for m in trial.marker_names)
    pts = np.ones((4, len(trial.marker_names), len(trial.frame)))
    pts[:3] = np.moveaxis(trial.markers / 1000.0, (0, 1, 2), (2, 1, 0))
    c["data"]["points"] = pts
    c["header"]["points"]["first_frame"] = 30
    c.add_parameter("POINT", "UNITS", ["m"])
    c.add_parameter("SUBJECTS", "USES_PREFIXES", 1)
    path = tmp_path / "gait01.c3d"
    c.write(str(path))
    scene, source = build_scene(None, None, None, None, c3d=path)
    assert str(path) in source and scene.rate_hz == pytest.approx(100.0)
    truth = scene_from_markers(trial.select(default_config().marker_names), default_config(),
                               rate_hz=100.0)
    server = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1",
                       0).start()
    try:
        assert track_command([server.url, "--frames", "5", "--json"]) == 0
    finally:
        server.stop()
    records = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert len(records) == 5
    for r in records:
        k = r["frame"] % scene.n_frames
        bodies = [body for body in r["bodies"] if body["name"] in truth.names]  # not the pointer
        assert [body["name"] for body in bodies] == list(truth.names)
        for b, body in enumerate(bodies):
            # float32 metres in the file: poses within the protocol's resolution (0.01 mm,
            # 1e-4 of a quaternion component) of the float64 trial's
            assert body["translation_mm"] == pytest.approx(truth.translation_mm[k, b].tolist(),
                                                           abs=6e-3)
            q = np.array(body["quaternion"])
            assert min(np.abs(q - truth.quaternion[k, b]).max(),
                       np.abs(q + truth.quaternion[k, b]).max()) < 6e-5


def test_simulate_sources_exclude_each_other(tmp_path, capsys):
    assert simulate_command(["--c3d", str(tmp_path / "a.c3d"), "--cohort", str(tmp_path)]) == 2
    assert "exclude each other" in capsys.readouterr().err


@pytest.mark.processes              # the C3D is read in a reader process
def test_a_cohort_takes_c3d_subject_folders_beside_workbooks(tmp_path):
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.formats.c3d import write_c3d
    from mocaplab.processing.synthetic import make_subject
    from mocaplab.simulators.library import build_library

    a = make_subject("A1", seed=6, duration_s=1.0, activities=("squat",))
    write_subject_workbook(tmp_path / "A1.xlsx", a.record)
    b = make_subject("B2", seed=7, duration_s=1.0, activities=("gait",))
    (tmp_path / "B2").mkdir()
    for t in b.record.trials:
        write_c3d(tmp_path / "B2" / f"{t.name}.c3d", t, rate_hz=100.0)
    library = build_library(tmp_path, None, None)
    assert list(library) == ["A1/static", "A1/squat01", "B2/gait01", "B2/static"]
    assert library["B2/gait01"].n_frames == len(b.record.trials[1].frame)

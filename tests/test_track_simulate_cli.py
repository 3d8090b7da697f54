"""The track and simulate commands."""

import json

import pytest

from mocaplab.acquisition.cli import track_command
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
    from mocaplab.processing.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    s = make_subject("W1", seed=3, duration_s=2.0, activities=("squat",))
    write_subject_workbook(tmp_path / "W1.xlsx", s.record)
    scene, source = build_scene(tmp_path / "W1.xlsx", None, None, None)
    assert "squat01" in source and scene.rate_hz == pytest.approx(100.0)
    with pytest.raises(Exception, match="no trial 'gait01'"):
        build_scene(tmp_path / "W1.xlsx", "gait01", None, None)

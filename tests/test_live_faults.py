"""Faults along the live chain: nothing already captured is lost."""

import time

import numpy as np
import pytest

from acquisition.daemon import Daemon, DaemonSettings
from acquisition.driver import Tracker, TrackerSettings
from processing.workbook import read_subject_workbook
from simulators.cli import build_scene
from simulators.device import Device, DeviceSettings
from simulators.faults import Faults
from simulators.server import TcpServer
from tests.helpers import control_request as request
from tests.helpers import running_recorder, wait_until
from tests.test_recorder import journal_frames_of_trial


@pytest.mark.parametrize("fault", [dict(disconnect=150, accept_after=2.0), dict(reboot=150)],
                         ids=["tracker vanishes for 2 s", "tracker reboots"])
def test_trial_survives_tracker_faults(tmp_path, fault):
    scene = build_scene(None, None, None, None)[0]
    server = TcpServer(Device(scene, settings=DeviceSettings(preloaded=True)), "127.0.0.1", 0,
                       faults=Faults(**fault)).start()
    host, port = server.address
    tracker = Tracker.open(f"tcp://{host}:{port}", TrackerSettings(timeout_s=1.0,
                                                                   reconnect_s=20.0))
    daemon = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                            journal_dir=tmp_path / "j")).start()
    try:
        assert daemon.wait_ready(10)
        with running_recorder(daemon, tmp_path / "out", kinematics=True) as rec:
            time.sleep(0.5)
            assert request(daemon, {"cmd": "start_trial", "subject": "F1",
                                    "trial": "gait01"})["ok"]
            assert wait_until(lambda: tracker.stats.reconnects >= 1, 15), "the fault did not happen"
            time.sleep(0.5)                               # frames again after the recovery
            assert request(daemon, {"cmd": "stop_trial"})["ok"]
            wait_until(lambda: rec.saved, 20)
    finally:
        daemon.stop()
        server.stop()
    expected = journal_frames_of_trial(daemon, subject="F1")
    assert any(f.gap for f in expected)                   # the gap is marked in the stream
    trial = [x for x in read_subject_workbook(tmp_path / "out" / "F1.xlsx").trials
             if x.name == "gait01"][0]
    assert list(trial.frame) == [f.frame_number for f in expected]
    assert np.all(np.diff(trial.time_s) > 0)              # a clock restart is bridged
    assert (tmp_path / "out" / "F1_kinematics.xlsx").is_file()

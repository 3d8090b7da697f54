"""The recorder writes every frame the daemon delivered into the subject workbook, filling bus
losses from the journal, and runs the batch kinematics for the subject."""


import numpy as np
import pytest

from mocaplab.acquisition.bus.messages import TOPIC_FRAME
from mocaplab.acquisition.services.recorder.service import Recorder
from mocaplab.processing.config import default_config
from mocaplab.processing.formats.workbook import read_subject_workbook

from helpers import control_request as request
from helpers import frames, journal_frames_of_trial, running_recorder


class LossyRecorder(Recorder):
    """A recorder whose bus connection loses every third frame."""

    def handle(self, msg):
        if msg.topic == TOPIC_FRAME and msg.seq % 3 == 0:
            return None
        return super().handle(msg)


def record_one_trial(daemon, recorder_cls, tmp_path, name="gait01"):
    with running_recorder(daemon, tmp_path / "out", recorder_cls) as rec:
        assert request(daemon, {"cmd": "start_trial", "subject": "S07", "trial": name})["ok"]
        frames(daemon.publisher.endpoint, 60, context=daemon.context)   # the trial holds them
        rec.stop_reply = request(daemon, {"cmd": "stop_trial"})
        assert rec.stop_reply["ok"]
        rec.saved_count(1)
    return rec


@pytest.mark.parametrize("recorder_cls", [Recorder, LossyRecorder])
def test_every_delivered_frame_reaches_the_workbook(daemon, tmp_path, recorder_cls):
    rec = record_one_trial(daemon, recorder_cls, tmp_path)
    daemon.journal.flush()
    expected = journal_frames_of_trial(daemon.journal_path, "S07")
    book = read_subject_workbook(tmp_path / "out" / "S07.xlsx")
    (trial,) = [t for t in book.trials if t.name == "gait01"]
    assert list(trial.frame) == [f.frame_number for f in expected]
    # the reply to stop_trial names exactly the first and last rows of the sheet
    assert (rec.stop_reply["first_frame"], rec.stop_reply["last_frame"]) == \
        (trial.frame[0], trial.frame[-1])
    cfg = default_config()
    pelvis = cfg.body("Pelvis").markers
    cols = [trial.marker_names.index(m) for m in pelvis]
    body = [f.body("Pelvis").markers_mm for f in expected]
    np.testing.assert_allclose(trial.markers[:, cols], np.array(body), atol=1e-9, equal_nan=True)
    if recorder_cls is LossyRecorder:
        assert rec.finisher.from_journal > 0
    assert (tmp_path / "out" / "S07_kinematics.xlsx").is_file()


def test_digitised_landmark_reaches_the_workbook_and_every_frame(daemon, tmp_path):
    device = daemon.tracker.transport.peer.device
    scene = device.replay.scene
    name = "VRMKnee"
    body_index, local = scene.landmarks[name]
    with running_recorder(daemon, tmp_path / "out", kinematics=False) as rec:
        r = request(daemon, {"cmd": "digitize", "subject": "S10", "landmark": name})
        assert not r["ok"] and "not both visible" in r["error"]     # the pointer is away
        device.replay.aim(name)                                # the operator points
        r = request(daemon, {"cmd": "digitize", "subject": "S10", "landmark": name})
        assert r["ok"] and r["body"] == scene.names[body_index]
        np.testing.assert_allclose(r["xyz_mm"], local, atol=1e-2)
        assert rec.landmark_saved.wait(20), "the recorder did not save the landmark"
        bad = request(daemon, {"cmd": "digitize", "subject": "S10", "landmark": "Nowhere"})
        assert not bad["ok"] and "not a virtual marker" in bad["error"]
    book = read_subject_workbook(tmp_path / "out" / "S10.xlsx", allow_no_trials=True)
    body, xyz = book.landmarks[name]
    assert body == scene.names[body_index]
    np.testing.assert_allclose(xyz, local, atol=1e-2)
    frame = daemon.recent.blocks[-1].frames()[-1]
    assert name in frame.virtual_mm                  # reported in every frame from then on


def test_unreadable_workbook_is_left_alone_and_journal_rebuilds_everything(daemon, tmp_path,
                                                                           capsys):
    """A subject workbook the recorder cannot read is never touched: the trial is saved alone
    under recovered/. `mocaplab record --from-journal` rebuilds every trial of the journal, the
    one the daemon died inside included."""
    from mocaplab.acquisition.cli.record import record_command

    out = tmp_path / "out"
    out.mkdir()
    (out / "S11.xlsx").write_bytes(b"not a workbook at all")
    with running_recorder(daemon, out, kinematics=False) as rec:
        assert request(daemon, {"cmd": "start_trial", "subject": "S11", "trial": "gait01"})["ok"]
        frames(daemon.publisher.endpoint, 50, context=daemon.context)
        assert request(daemon, {"cmd": "stop_trial"})["ok"]
        rec.saved_count(1)
    assert (out / "S11.xlsx").read_bytes() == b"not a workbook at all"
    (alone,) = (out / "recovered").glob("S11-gait01-*.xlsx")
    assert rec.saved == [alone]
    assert request(daemon, {"cmd": "start_trial", "subject": "S12", "trial": "gait01"})["ok"]
    frames(daemon.publisher.endpoint, 30, context=daemon.context)
    daemon.stop()                                    # dies inside S12's trial
    rebuilt = tmp_path / "rebuilt"
    assert record_command(["--from-journal", str(daemon.journal_path), "--out", str(rebuilt),
                           "--no-kinematics"]) == 0
    assert "2 trial(s) rebuilt" in capsys.readouterr().out
    expected = journal_frames_of_trial(daemon.journal_path, "S11")
    trial = read_subject_workbook(rebuilt / "S11.xlsx").trials[0]
    assert list(trial.frame) == [f.frame_number for f in expected]
    assert read_subject_workbook(alone).trials[0].frame.tolist() == trial.frame.tolist()
    unfinished = read_subject_workbook(rebuilt / "S12.xlsx").trials[0]
    assert len(unfinished.frame) > 20 and np.all(np.diff(unfinished.frame) > 0)
    assert record_command(["--from-journal", str(tmp_path / "nope.journal"), "--out",
                           str(rebuilt)]) == 2
    assert "no such journal file" in capsys.readouterr().err


def test_a_damaged_journal_rebuilds_every_trial_and_says_what_was_lost(daemon, tmp_path, capsys):
    """One flipped byte a third of the way into a journal of three trials once stopped the
    rebuild there, called it a torn tail, rebuilt one trial and exited 0. Now the reader passes
    over the damaged record, every trial is rebuilt, the range and the frames lost are named, and
    the exit status says the journal was damaged."""
    from mocaplab.acquisition.cli.record import record_command

    bus = daemon.publisher.endpoint
    for name in ("gait01", "gait02", "gait03"):
        assert request(daemon, {"cmd": "start_trial", "subject": "J1", "trial": name})["ok"]
        frames(bus, 30, context=daemon.context)
        assert request(daemon, {"cmd": "stop_trial"})["ok"]
    daemon.stop()
    journal = daemon.journal_path
    data = bytearray(journal.read_bytes())
    frames_at, pos = [], len(b"MOCAPLAB-JOURNAL 1\n")     # where each frame record starts
    while pos < len(data):
        size = int.from_bytes(data[pos:pos + 4], "little")
        if data[pos + 13:pos + 19] == b"frame.":
            frames_at.append(pos)
        pos += 8 + size
    target = next(q for q in frames_at if q >= len(data) // 3)   # a frame a third of the way
    data[target + 40] ^= 0xFF
    journal.write_bytes(bytes(data))
    out = tmp_path / "rebuilt"
    assert record_command(["--from-journal", str(journal), "--out", str(out),
                           "--no-kinematics"]) == 1
    captured = capsys.readouterr()
    assert "3 trial(s) rebuilt" in captured.out
    assert "is damaged: 1 range(s) passed over (bytes " in captured.err
    book = read_subject_workbook(out / "J1.xlsx")
    assert [t.name for t in book.trials] == ["gait01", "gait02", "gait03"]


def test_a_recorded_trial_is_never_overwritten(daemon, tmp_path):
    """``S01\\n`` once passed the id check (``$`` matches before a final newline) and replaced
    S01's recorded gait01. Now the name is refused; a name the subject's workbook already holds
    is refused at start_trial; and a recorder that is sent such a trial anyway (a journal
    replayed into the folder) keeps the workbook as it was and saves the newcomer apart."""
    from mocaplab.acquisition.cli.record import record_command

    out = tmp_path / "out"
    with running_recorder(daemon, out, kinematics=False) as rec:
        assert request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "gait01"})["ok"]
        frames(daemon.publisher.endpoint, 40, context=daemon.context)
        assert request(daemon, {"cmd": "stop_trial"})["ok"]
        rec.saved_count(1)
    original = read_subject_workbook(out / "S01.xlsx").trials[0]
    for subject in ("S01\n", "S01\r\n", " S01", "S01 "):
        bad = request(daemon, {"cmd": "start_trial", "subject": subject, "trial": "gait09"})
        assert not bad["ok"] and "not a valid subject id" in bad["error"], subject
    daemon.settings.subjects_dir = out
    again = request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "gait01"})
    assert not again["ok"] and "already recorded" in again["error"]
    daemon.stop()
    # The same journal replayed into the same folder: gait01 is there already.
    assert record_command(["--from-journal", str(daemon.journal_path), "--out", str(out),
                           "--no-kinematics"]) == 0
    kept = read_subject_workbook(out / "S01.xlsx").trials
    assert [t.name for t in kept] == ["gait01"]
    assert kept[0].frame.tolist() == original.frame.tolist()
    (apart,) = (out / "recovered").glob("S01-gait01-*.xlsx")
    assert read_subject_workbook(apart).trials[0].frame.tolist() == original.frame.tolist()


@pytest.mark.processes          # the C3D is read back in a reader process
def test_c3d_written_by_the_recorder_equals_the_recorded_sheet(daemon, tmp_path):
    from mocaplab.processing.formats.c3d import read_c3d

    with running_recorder(daemon, tmp_path / "out", c3d=True) as rec:
        assert request(daemon, {"cmd": "start_trial", "subject": "S07", "trial": "walk01"})["ok"]
        frames(daemon.publisher.endpoint, 80, context=daemon.context)
        assert request(daemon, {"cmd": "stop_trial"})["ok"]
        rec.saved_count(1)
    (sheet,) = read_subject_workbook(tmp_path / "out" / "S07.xlsx").trials
    info, trial = read_c3d(tmp_path / "out" / "S07" / "walk01.c3d")
    assert trial.marker_names == sheet.marker_names
    # a C3D is a uniform grid: a frame the poll missed (a loaded machine) is a row of nothing
    rows = sheet.frame - sheet.frame[0]
    np.testing.assert_array_equal(trial.frame, np.arange(sheet.frame[0], sheet.frame[-1] + 1))
    np.testing.assert_array_equal(trial.markers[rows],
                                  sheet.markers.astype(np.float32).astype(float))
    others = np.setdiff1d(np.arange(len(trial.frame)), rows)
    assert np.isnan(trial.markers[others]).all()
    # the C3D's clock counts from the capture's frame 1; the sheet's from the trial's first frame
    rate = 1.0 / np.median(np.diff(sheet.time_s) / np.diff(sheet.frame))
    np.testing.assert_allclose(trial.time_s[rows] - trial.time_s[0],
                               sheet.time_s - sheet.time_s[0], rtol=0, atol=1e-9)
    assert trial.time_s[0] == pytest.approx((sheet.frame[0] - 1) / rate, abs=1e-9)


def test_a_save_is_announced_on_the_bus_once_the_trial_is_in_both_workbooks(daemon, tmp_path):
    """The recorder tells the daemon each trial it saved, and the daemon publishes it as a
    trial_saved event (what the dashboard waits for, instead of polling the workbooks): it comes
    after the trial is in the subject workbook and its kinematics, with the frames saved."""
    from python_calamine import CalamineWorkbook

    from mocaplab.acquisition.bus.messages import TOPIC_EVENT
    from mocaplab.acquisition.bus.sockets import Subscriber

    events = Subscriber(daemon.publisher.endpoint, (TOPIC_EVENT, b"status."), context=daemon.context)
    try:
        assert events.receive(timeout_s=10) is not None                     # subscribed
        with running_recorder(daemon, tmp_path / "out", control=daemon.control_endpoint):
            assert request(daemon, {"cmd": "start_trial", "subject": "S08", "trial": "squat01"})["ok"]
            frames(daemon.publisher.endpoint, 40, context=daemon.context)
            assert request(daemon, {"cmd": "stop_trial"})["ok"]
            saved = events.receive_until(lambda m: m.header.get("event") == "trial_saved", 30)
            assert saved is not None, "no trial_saved event"
            (trial,) = read_subject_workbook(tmp_path / "out" / "S08.xlsx").trials
            kinematics = CalamineWorkbook.from_path(str(tmp_path / "out" / "S08_kinematics.xlsx"))
            assert "squat01" in kinematics.sheet_names
            assert (saved.header["subject"], saved.header["trial"], saved.header["frames"]) == \
                ("S08", "squat01", len(trial.frame))
    finally:
        events.close()
    refused = request(daemon, {"cmd": "saved", "subject": "../x", "trial": "squat01", "frames": 1})
    assert not refused["ok"] and "subject" in refused["error"]

"""The recorder's kinematics of a trial are the batch's: one per-trial step
(``processing.batch.trial.add_recorded_trial``, the batch's own ``subject_trial``) reads the
subject as the batch reads it (its info and body mass, the meta's force plates, its landmarks),
so the kinematics workbook the recorder builds trial by trial equals, sheet for sheet and cell
for cell, the one ``mocaplab batch`` writes for the same recordings."""

import dataclasses

import numpy as np
import pytest

from mocaplab.processing.config import default_config, parse_config

from helpers import assert_same_workbooks, workbook_cells


def gait_lab(extra: str = ""):
    return parse_config('[gait]\npelvis = "Pelvis"\n' + extra, source="lab.toml",
                        base=default_config())


# filters the frames' 100 Hz rate is too low for (at most 40 % of it): the settings sheet says,
# per trial, that they were left out; the plates' own rate takes the kinetics' filter
TOO_HIGH = "[filter]\nenabled = true\ncutoff_hz = 45.0\n[kinetics]\ncutoff_hz = 45.0\n"


@pytest.mark.parametrize("extra", ["", TOO_HIGH], ids=["the paper's filters", "cut-offs above 40 %"])
def test_a_trial_saved_with_plates_and_a_body_mass_has_the_batchs_kinematics(tmp_path, extra):
    """A subject with force plates under its walk and a body mass in its ``subject`` sheet
    (written before the session, as a lab does): each trial saved by the recorder's own saving,
    then the batch on the same folder. The recorder's workbook holds the walk's angles,
    moments and powers, its events and cycles, every cell the batch's."""
    from mocaplab.acquisition.services.recorder.capture import OpenTrial
    from mocaplab.acquisition.services.recorder.saving import TrialFiles
    from mocaplab.processing.batch.runner import run_batch
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    lab = gait_lab(extra)
    subject = make_subject("K01", seed=3, activities=("gait", "squat"), duration_s=4.0,
                           plates=True)
    assert subject.record.info["mass_kg"] > 0
    rec = tmp_path / "recordings"
    rec.mkdir()
    write_subject_workbook(rec / "K01.xlsx", dataclasses.replace(subject.record, trials=[]))
    files = TrialFiles(rec, lab, version="v", kinematics=True, c3d=False)
    for trial in subject.record.trials:
        saved = files.save_trial(OpenTrial("K01", trial.name, 0, None, 0, 3), trial, None)
        assert saved.workbooks == [rec / "K01.xlsx"] and saved.kinematics_error is None
    report = run_batch(rec, tmp_path / "batch", lab, jobs=1, plots=False, version="v")
    assert not report.failures, report.failures
    batch = tmp_path / "batch" / "K01_kinematics.xlsx"
    assert_same_workbooks(rec / "K01_kinematics.xlsx", batch)
    walk = workbook_cells(batch)["gait01"]
    header = walk[0]
    moments = [c for c, h in enumerate(header) if "_moment_" in str(h)]
    assert len(moments) == 18, header                       # six joints' moments, in the book
    # a number where the foot's load is known, blank where it stands off the plates
    values = [row[moments[0]] for row in walk[1:]]
    assert all(isinstance(v, float) or v in ("", None) for v in values)
    assert sum(isinstance(v, float) for v in values) > len(values) // 2
    assert len(workbook_cells(batch)["gait_cycles"]) > 1
    settings = {row[0]: row[1] for row in workbook_cells(batch)["settings"][1:]}
    skipped = {k for k in settings if k.startswith(("filter_", "kinetics_filter_"))}
    if extra:
        assert skipped == {f"filter_{t.name}" for t in subject.record.trials} | {"kinetics_filter_gait01"}
        assert settings["kinetics_filter_gait01"] == (
            "unfiltered markers: cut-off 45 Hz is above 40% of the 100 Hz rate of the frames")
    else:
        assert not skipped


def test_a_trial_without_kinematics_is_said_failed_with_its_reason(tmp_path):
    """A trial the batch could not compute (two frames) is saved, frames and all, but its
    kinematics are not: the save says why, naming the sheet, and writes no kinematics."""
    from mocaplab.acquisition.services.recorder.capture import OpenTrial
    from mocaplab.acquisition.services.recorder.saving import TrialFiles
    from mocaplab.processing.synthetic import make_subject

    trial = make_subject("K02", seed=4, activities=("squat",), duration_s=1.0).record.trials[1]
    short = dataclasses.replace(trial, frame=trial.frame[:2], time_s=trial.time_s[:2],
                                markers=trial.markers[:2])
    rec = tmp_path / "recordings"
    files = TrialFiles(rec, default_config(), version="v", kinematics=True, c3d=False)
    rec.mkdir()
    saved = files.save_trial(OpenTrial("K02", "squat01", 0, None, 0, 3), short, None)
    assert saved.workbooks == [rec / "K02.xlsx"]
    assert saved.kinematics_error is not None
    assert "sheet 'squat01'" in saved.kinematics_error and "only 2 frame(s)" in saved.kinematics_error
    assert "\n" not in saved.kinematics_error
    assert not (rec / "K02_kinematics.xlsx").exists()
    np.testing.assert_array_equal(workbook_cells(rec / "K02.xlsx")["squat01"][1][0], short.frame[0])


def test_a_live_trial_without_kinematics_is_announced_failed_never_saved(daemon, tmp_path):
    """Live: a trial of one frame (stopped at its first frame, which has passed when the stop
    comes: the trial ends there all the same) is saved, but the daemon publishes
    ``trial_failed`` with the batch's reason, not ``trial_saved``; the next trial, whole, is
    ``trial_saved``; one stopped before its first frame writes nothing and is ``trial_failed``
    of 0 frames."""
    from mocaplab.acquisition.bus.messages import TOPIC_EVENT, TOPIC_FRAME
    from mocaplab.acquisition.bus.sockets import Subscriber

    from helpers import control_request as request
    from helpers import frames, running_recorder

    events = Subscriber(daemon.publisher.endpoint, (TOPIC_EVENT, TOPIC_FRAME, b"status."),
                        context=daemon.context)
    ended = ("trial_saved", "trial_failed")
    try:
        assert events.receive(timeout_s=10) is not None                     # subscribed
        with running_recorder(daemon, tmp_path / "out", control=daemon.control_endpoint) as rec:
            assert request(daemon, {"cmd": "start_trial", "subject": "F01", "trial": "squat01"})["ok"]
            start = events.receive_until(lambda m: m.header.get("event") == "trial_start", 30)
            assert start is not None
            first = events.receive_until(lambda m: m.topic == TOPIC_FRAME, 30)
            at = first.frame.frame_number                   # published: the stop comes after
            stopped = request(daemon, {"cmd": "stop_trial", "at_frame": at})
            assert stopped["ok"] and stopped["first_frame"] == stopped["last_frame"] == at
            said = events.receive_until(lambda m: m.header.get("event") in ended, 30)
            assert said is not None and said.header["event"] == "trial_failed", said
            assert "sheet 'squat01'" in said.header["reason"] and "frame(s)" in said.header["reason"]
            assert said.header["frames"] == 1
            rec.saved_count(1)
            assert request(daemon, {"cmd": "start_trial", "subject": "F01", "trial": "squat02"})["ok"]
            frames(daemon.publisher.endpoint, 30, context=daemon.context)
            assert request(daemon, {"cmd": "stop_trial"})["ok"]
            said = events.receive_until(lambda m: m.header.get("event") in ended, 30)
            assert said is not None and said.header["event"] == "trial_saved", said
            assert said.header["trial"] == "squat02"
            # stopped before its first frame: nothing to write, and said so to whoever waits
            assert request(daemon, {"cmd": "start_trial", "subject": "F01", "trial": "squat03"})["ok"]
            empty = request(daemon, {"cmd": "stop_trial", "at_frame": 0})
            assert empty["ok"] and empty["last_frame"] is None
            said = events.receive_until(lambda m: m.header.get("event") in ended, 30)
            assert said is not None and said.header["event"] == "trial_failed", said
            assert said.header["trial"] == "squat03" and said.header["frames"] == 0
            assert said.header["reason"] == "holds no frame; nothing written"
    finally:
        events.close()
    assert "squat03" not in workbook_cells(tmp_path / "out" / "F01.xlsx")
    assert "squat01" in workbook_cells(tmp_path / "out" / "F01.xlsx")
    assert list(workbook_cells(tmp_path / "out" / "F01_kinematics.xlsx"))[0] == "squat02"

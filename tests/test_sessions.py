"""Sessions as a lab records them: trials one after another, a recorder busy saving, bus messages
lost, a daemon that dies mid-trial. No trial is ever lost, and every one holds its frames."""

import dataclasses
import os
import signal
import threading

import numpy as np
import pytest
import zmq

from mocaplab.acquisition.bus.journal import read_journal
from mocaplab.acquisition.bus.messages import TOPIC_EVENT, TOPIC_FRAME, header_of
from mocaplab.acquisition.protocol.frame import FrameBlock, FrameLayout
from mocaplab.acquisition.services.recorder.service import Recorder
from mocaplab.chain import Chain
from mocaplab.processing.config import default_config
from mocaplab.processing.formats.workbook import read_subject_workbook

from helpers import control_request as request
from helpers import frames, frames_of, running_recorder, trial_written
from helpers import request_to as control_request


class OverflowingRecorder(Recorder):
    """A recorder whose subscription loses what an overflowing one loses: every trial_start
    event, the trial_stop of every other trial and every third frame; and whose first save
    takes until ``release`` is set (a slow disk, a long trial), while trials go on."""

    release = threading.Event()

    def handle(self, msg):
        if msg.topic == TOPIC_EVENT:
            event = msg.header.get("event")
            if event == "trial_start" or (event == "trial_stop" and
                                          msg.header["trial"].endswith(("1", "3"))):
                return None
        if msg.topic == TOPIC_FRAME and msg.seq % 3 == 0:
            return None
        return super().handle(msg)

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        finish = self.finisher.finish

        def slow_finish(trial, last_seq, reason=None):
            assert self.release.wait(60), "the test never released the saver"
            return finish(trial, last_seq, reason)

        self.finisher.finish = slow_finish


def journal_trials(journal) -> dict[str, list[int]]:
    """Device frame numbers of each trial, as the daemon journaled them (ground truth)."""
    frame_of, bounds = {}, {}
    for parts in read_journal(journal):
        h = header_of(parts)
        if parts[0] == TOPIC_FRAME:
            frame_of.update({s: f.frame_number for s, f in frames_of(parts).items()})
        elif h.get("event") in ("trial_start", "trial_stop"):
            bounds.setdefault(h["trial"], []).append(h["frame_seq"])
    return {name: [frame_of[s] for s in range(a + 1, b + 1)] for name, (a, b) in bounds.items()}


def test_lost_events_and_a_busy_saver_lose_no_trial(daemon, tmp_path):
    OverflowingRecorder.release.clear()
    names = [f"walk0{k}" for k in range(1, 5)]
    with running_recorder(daemon, tmp_path / "out", OverflowingRecorder,
                          control=daemon.control_endpoint) as rec:
        replies = {}
        for name in names:
            assert request(daemon, {"cmd": "start_trial", "subject": "B1", "trial": name})["ok"]
            frames(daemon.publisher.endpoint, 25, context=daemon.context)
            replies[name] = request(daemon, {"cmd": "stop_trial"})
            assert replies[name]["ok"]
        assert rec.saved == []                      # the first save is still waiting
        OverflowingRecorder.release.set()
        rec.saved_count(len(names), timeout_s=60)
    daemon.journal.flush()
    truth = journal_trials(daemon.journal_path)
    book = read_subject_workbook(tmp_path / "out" / "B1.xlsx")
    assert [t.name for t in book.trials] == names   # every trial, in the order recorded
    for t in book.trials:
        assert list(t.frame) == truth[t.name], t.name
        assert (t.frame[0], t.frame[-1]) == (replies[t.name]["first_frame"],
                                             replies[t.name]["last_frame"])
        assert f"stop_reason_{t.name}" not in book.meta      # each ended by its own stop
    assert rec.finisher.from_journal > 0
    kinematics = tmp_path / "out" / "B1_kinematics.xlsx"
    from python_calamine import CalamineWorkbook

    assert CalamineWorkbook.from_path(str(kinematics)).sheet_names[:4] == names


@pytest.mark.processes
def test_a_daemon_killed_mid_trial_leaves_the_trial_saved_with_its_reason(tmp_path):
    ctx = zmq.Context()
    try:
        with Chain(tmp_path, parts=("simulate", "acquire", "record")) as chain:
            answer = control_request(ctx, chain.control, {"cmd": "start_trial", "subject": "K9",
                                                          "trial": "run01"}, timeout_s=10)
            assert answer["ok"]
            seen = frames(chain.bus, 60, context=ctx)
            os.kill(chain.children["acquire"].pid, signal.SIGKILL)
            saved = trial_written(chain.children["record"], 60, subject="K9", trial="run01")
    finally:
        ctx.term()
    book = read_subject_workbook(saved["path"])
    (trial,) = book.trials
    reason = book.meta["stop_reason_run01"]
    assert "no word from the acquisition daemon" in reason
    numbers = list(trial.frame)
    assert numbers == sorted(set(numbers))                   # in order, none twice
    # All it saw inside the trial, but for what a SIGKILL may take (docs/live.md): the journal's
    # last chunk, if the recorder had not had those newest frames from the bus either.
    lost = sorted({f.frame_number for f in seen[10:]} - set(numbers))
    assert not lost or (lost[0] > numbers[-1] and len(lost) <= 200), lost


def test_a_session_past_one_workbook_continues_in_the_next_and_the_batch_reads_it_whole(tmp_path):
    from mocaplab.processing.batch.subject import discover, read_job
    from mocaplab.processing.formats.books import add_trial_to_series, content_mb
    from mocaplab.processing.records import Trial

    rng = np.random.default_rng(12)
    limit = 0.5
    names = ("M1", "M2", "M3", "M4")
    trials = []
    for k in range(6):
        markers = rng.uniform(-900, 900, (300, len(names), 3))
        markers[rng.random(markers.shape[:2]) < 0.05] = np.nan
        trials.append(Trial(f"walk{k:02d}", np.arange(300) + 1000 * k, np.arange(300) / 100,
                            names, markers))
    written = [add_trial_to_series(tmp_path / "P1.xlsx", t, subject={"id": "P1"},
                                   meta={"lab": "test"}, max_mb=limit) for t in trials]
    assert written[0] == tmp_path / "P1.xlsx" and len(set(written)) >= 2
    assert [p.name for p in sorted(set(written))][-1].startswith("P1.")
    for path in set(written):
        assert content_mb(path) <= limit            # every workbook opens within the limit
    (job,) = discover(tmp_path, max_mb=limit)
    cfg = default_config()
    cfg = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, max_workbook_mb=limit))
    record = read_job(job, cfg)
    assert [t.name for t in record.trials] == [t.name for t in trials]
    assert not record.trial_errors
    for got, want in zip(record.trials, trials):
        np.testing.assert_array_equal(got.markers, want.markers)   # exactly, NaN as NaN
        np.testing.assert_array_equal(got.frame, want.frame)


def test_a_trial_longer_than_one_workbook_is_saved_in_consecutive_segments(tmp_path):
    """Nothing is refused for its length: a trial that no workbook under the lab's limit can
    hold is saved as consecutive trials, each in a workbook the readers accept, together every
    frame once."""
    from mocaplab.acquisition.services.recorder.capture import OpenTrial
    from mocaplab.processing.formats.books import content_mb
    from mocaplab.processing.formats.names import parts_of
    from mocaplab.processing.formats.workbook import read_subject_workbook as read

    cfg = default_config()
    limit = 2.0
    cfg = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, max_workbook_mb=limit))
    rec = Recorder("tcp://127.0.0.1:1", tmp_path, cfg, kinematics=False)
    try:
        trial = OpenTrial("L1", "long01", 0, None, 0, rec.intake.rows.width)
        rng = np.random.default_rng(3)
        n = 2500                                   # 2,500 rows x 140 columns: over 2 MB
        stamps = FrameBlock(FrameLayout((), (), ()), np.zeros((n, 6), dtype=np.int64),
                            np.zeros((n, 1)), np.empty((0, 3)))
        stamps.ints[:, 0] = 5000 + np.arange(n)
        stamps.ints[:, 1] = 10**9 + np.arange(n) * 2_500_000
        stamps.floats[:, 0] = np.arange(n) / 400.0
        trial.buffer.append(np.arange(1, n + 1), stamps,
                            rng.uniform(-900, 900, (n, rec.intake.rows.width)))
        rec.finisher.finish(trial, n)
    finally:
        rec.close()
    books = parts_of(tmp_path / "L1.xlsx")        # L1.xlsx, L1.2.xlsx... in order
    assert len(books) >= 2
    frames, names = [], []
    for path in books:
        assert content_mb(path) <= limit
        book = read(path, max_mb=limit)
        for t in book.trials:
            names.append(t.name)
            frames += list(t.frame)
            assert book.meta[f"segment_{t.name}"].endswith("of trial long01")
    assert names[0] == "long01" and all(m.startswith("long01-") for m in names[1:])
    assert frames == list(range(5000, 5000 + n))   # every frame once, in order

"""Faults along the live chain, with the simulator, the daemon, the recorder and the monitor as
separate processes: nothing already captured is lost."""


import numpy as np
import pytest
import zmq

from mocaplab.acquisition.bus.messages import TOPIC_ANGLES
from mocaplab.acquisition.bus.sockets import Subscriber
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.chain import Chain
from mocaplab.processing.formats.workbook import read_subject_workbook

from helpers import frames, frames_of, journal_frames_of_trial, receive, status_where
from helpers import request_to as request

pytestmark = pytest.mark.processes


@pytest.mark.parametrize("fault,options", [("disconnect", ["--fault", "accept_after=2.0"]),
                                           ("reboot", [])],
                         ids=["tracker vanishes for 2 s", "tracker reboots"])
def test_trial_survives_tracker_faults(tmp_path, fault, options):
    ctx = zmq.Context()
    try:
        with Chain(tmp_path, args={"simulate": options}) as chain:
            def ask(payload):
                return request(ctx, chain.control, payload, timeout_s=10)

            frames(chain.bus, 20, context=ctx)             # tracking
            assert ask({"cmd": "start_trial", "subject": "F1", "trial": "gait01"})["ok"]
            frames(chain.bus, 50, context=ctx)             # inside the trial, then the fault
            Tracker.one_command(chain.tracker_url, "SET", f"Sim.Fault={fault}")
            status_where(chain.bus, lambda s: s["reconnects"] >= 1 and s["link"] == "up",
                         context=ctx, timeout_s=60)        # the fault happened, and is over
            frames(chain.bus, 30, context=ctx)             # frames again after the recovery
            assert ask({"cmd": "stop_trial"})["ok"]
            chain.children["record"].wait_announcement("saved", 60, subject="F1", trial="gait01")
            angles = Subscriber(chain.angles, (TOPIC_ANGLES,), context=ctx)
            try:                                           # the monitor lived through it too
                assert angles.receive(timeout_s=5) is not None
            finally:
                angles.close()
            statuses = chain.stop()
    finally:
        ctx.term()
    assert statuses == {"monitor": 0, "record": 0, "acquire": 0, "simulate": 0}
    journal = next(chain.journal_dir.glob("*.journal"))
    expected = journal_frames_of_trial(journal, "F1")
    assert any(f.gap for f in expected)                   # the gap is marked in the stream
    trial = [x for x in read_subject_workbook(chain.recordings / "F1.xlsx").trials
             if x.name == "gait01"][0]
    assert list(trial.frame) == [f.frame_number for f in expected]
    assert np.all(np.diff(trial.time_s) > 0)              # a clock restart is bridged
    assert (chain.recordings / "F1_kinematics.xlsx").is_file()


def test_mistakes_and_a_killed_recorder_along_the_chain(tmp_path):
    """The four processes: every control mistake is refused with a reason and changes nothing;
    a subscriber reading one message a second slows nothing; the recorder SIGKILLed mid-trial
    and started again still writes every frame of the trial."""
    import signal

    ctx = zmq.Context()
    try:
        with Chain(tmp_path) as chain:
            def ask(payload):
                return request(ctx, chain.control, payload, timeout_s=10)

            for payload, why in (({"cmd": "explode"}, "unknown command"),
                                 ({"cmd": "stop_trial"}, "no trial is recording"),
                                 ({"cmd": "start_trial", "subject": "../etc", "trial": "t1"},
                                  "not a valid subject id"),
                                 ({"cmd": "start_trial", "subject": "K1", "trial": "=cmd()"},
                                  "not a valid trial name")):
                answer = ask(payload)
                assert not answer["ok"] and why in answer["error"], (payload, answer)
            slow = Subscriber(chain.bus, (b"frame.",), context=ctx, hwm=10)
            try:
                assert slow.receive(timeout_s=20) is not None   # then it reads nothing more
                assert ask({"cmd": "start_trial", "subject": "K1", "trial": "gait01"})["ok"]
                again = ask({"cmd": "start_trial", "subject": "K1", "trial": "gait02"})
                assert not again["ok"] and "still recording" in again["error"]
                seen = receive(chain.bus, context=ctx, count=200)
                seqs = [m.seq for m in seen]                # a reader that keeps up lost nothing
                assert seqs == list(range(seqs[0], seqs[0] + 200))
            finally:
                slow.close()
            first = chain.children["record"]
            first.proc.send_signal(signal.SIGKILL)
            first.proc.wait()
            frames(chain.bus, 50, context=ctx)             # frames go by with no recorder
            chain.start_recorder()
            frames(chain.bus, 50, context=ctx)
            assert ask({"cmd": "stop_trial"})["ok"]
            chain.children["record"].wait_announcement("saved", 60, subject="K1", trial="gait01")
            status = ask({"cmd": "status"})
            statuses = chain.stop()
    finally:
        ctx.term()
    assert statuses["acquire"] == statuses["monitor"] == statuses["simulate"] == 0
    assert status["dropped"]["publisher"] == 0
    expected = journal_frames_of_trial(next(chain.journal_dir.glob("*.journal")), "K1")
    trial = read_subject_workbook(chain.recordings / "K1.xlsx").trials[0]
    assert list(trial.frame) == [f.frame_number for f in expected]
    assert len(expected) > 300                             # 200 + 50 + 50 frames at least


def test_full_disk_refuses_trials_and_keeps_the_journal(tmp_path):
    ctx = zmq.Context()
    try:
        with Chain(tmp_path, parts=("simulate", "acquire"),
                   args={"acquire": ["--min-free-mb", "1e12"]}) as chain:
            answer = request(ctx, chain.control, {"cmd": "start_trial", "subject": "D1",
                                                  "trial": "gait01"}, timeout_s=10)
            assert not answer["ok"] and "MB free" in answer["error"]
            seen = frames(chain.bus, 20, context=ctx)     # tracking goes on meanwhile
            statuses = chain.stop()
    finally:
        ctx.term()
    assert statuses == {"acquire": 0, "simulate": 0}
    journal = next(chain.journal_dir.glob("*.journal"))
    from mocaplab.acquisition.bus.journal import read_journal

    journaled = {f.frame_number for p in read_journal(journal) if p[0] == b"frame."
                 for f in frames_of(p).values()}
    assert {f.frame_number for f in seen} <= journaled     # what was published was journaled

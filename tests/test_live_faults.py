"""Faults along the live chain, with the simulator, the daemon, the recorder and the monitor as
separate processes: nothing already captured is lost."""

import time

import numpy as np
import pytest
import zmq

from acquisition.bus import TOPIC_ANGLES, Subscriber
from acquisition.control import request
from mocaplab.chain import Chain
from processing.workbook import read_subject_workbook
from tests.helpers import journal_frames_of_trial, wait_until


@pytest.mark.parametrize("fault", [["disconnect=150", "accept_after=2.0"], ["reboot=150"]],
                         ids=["tracker vanishes for 2 s", "tracker reboots"])
def test_trial_survives_tracker_faults(tmp_path, fault):
    ctx = zmq.Context()
    faults = [arg for f in fault for arg in ("--fault", f)]
    try:
        with Chain(tmp_path, args={"simulate": faults}) as chain:
            def ask(payload):
                return request(ctx, chain.control, payload, timeout_s=10)

            time.sleep(0.5)
            assert ask({"cmd": "start_trial", "subject": "F1", "trial": "gait01"})["ok"]
            assert wait_until(lambda: ask({"cmd": "status"})["reconnects"] >= 1, 20), \
                "the fault did not happen"
            assert wait_until(lambda: ask({"cmd": "status"})["link"] == "up", 20)
            time.sleep(0.5)                                # frames again after the recovery
            assert ask({"cmd": "stop_trial"})["ok"]
            chain.children["record"].wait_for(r"^saved gait01 of F1: ", 60)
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

"""Trials from the command line and the session protocol: ``mocaplab trial start|stop|next`` and
``mocaplab status`` against the real processes, and ``next_trial`` continuing a session from
what the subject's workbook already holds."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mocaplab.chain import Chain

from helpers import control_request as request
from helpers import loop_daemon, trial_written


def _workbook_with(folder, subject, names):
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.records import SubjectRecord, Trial

    trials = [Trial(n, np.arange(4), np.arange(4) / 100.0, ("PA",), np.zeros((4, 1, 3)))
              for n in names]
    write_subject_workbook(folder / f"{subject}.xlsx", SubjectRecord(
        subject, info={"id": subject}, meta={"schema_version": 1}, trials=trials))


def test_the_next_trial_continues_an_interrupted_session(tmp_path):
    """A session interrupted after static and squat01 (a new daemon, the subject's workbook as
    recorded) goes on with squat02; nobody types a trial name."""
    from mocaplab.processing.config import default_config, parse_config

    _workbook_with(tmp_path, "P1", ["static", "squat01"])
    lab = parse_config('[session]\ntrials = [{ type = "static" }, { type = "squat", count = 2 }]\n',
                       source="lab.toml", base=default_config())
    d = loop_daemon(tmp_path / "journal", config=lab, subjects_dir=tmp_path)
    try:
        assert d.wait_ready(10)
        session = request(d, {"cmd": "session", "subject": "P1"})
        assert [(t["name"], t["done"]) for t in session["trials"]] == [
            ("static", True), ("squat01", True), ("squat02", False)]
        assert session["next"] == "squat02"
        started = request(d, {"cmd": "next_trial", "subject": "P1"})
        assert started["ok"] and started["trial"] == "squat02"
        assert request(d, {"cmd": "stop_trial"})["ok"]
        done = request(d, {"cmd": "next_trial", "subject": "P1"})    # this run's trial counts
        assert not done["ok"] and "complete" in done["error"]
        extra = request(d, {"cmd": "next_trial", "subject": "P1", "type": "squat"})
        assert extra["ok"] and extra["trial"] == "squat03"
        assert request(d, {"cmd": "stop_trial"})["ok"]
        first = request(d, {"cmd": "next_trial", "subject": "P2", "type": "gait"})
        assert first["ok"] and first["trial"] == "gait01"
        assert request(d, {"cmd": "stop_trial"})["ok"]
        bad = request(d, {"cmd": "next_trial", "subject": "P2", "type": "gait7"})
        assert not bad["ok"] and "not a trial type" in bad["error"]
    finally:
        d.stop()


def _mocaplab(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-P", "-m", "mocaplab", *args], capture_output=True,
                          text=True, timeout=60)


def _some_frames(chain, count: int = 5) -> None:
    """Frames published after this call: the trial just started holds them."""
    import zmq

    from helpers import frames

    context = zmq.Context()
    try:
        frames(chain.bus, count, context=context)
    finally:
        context.term()


@pytest.mark.processes
def test_trials_from_the_command_line(tmp_path):
    with Chain(tmp_path, parts=("simulate", "acquire", "record")) as chain:
        control = ["--control", chain.control]
        first = _mocaplab("trial", "next", "S01", *control)
        assert first.returncode == 0 and first.stdout.strip() == "recording S01 static", first
        # no landmark digitised yet: said, not refused (issue 41, item 4)
        assert first.stderr.strip() == (
            "mocaplab trial next: warning: S01 lacks 12 landmark(s) the lab needs (VLASIS, "
            "VLLAnkle, VLLKnee, VLMAnkle, ...): this trial's kinematics wait for them; digitise "
            "them (mocaplab digitize)"), first.stderr
        _some_frames(chain)       # a trial stopped at once on a loaded machine held no frame
        stop = _mocaplab("trial", "stop", *control)
        assert stop.returncode == 0 and stop.stdout.startswith("stopped S01 static: frames ")
        trial_written(chain.children["record"], 60, subject="S01", trial="static")
        second = _mocaplab("trial", "next", "S01", *control)
        assert second.returncode == 0 and second.stdout.strip() == "recording S01 squat01"
        status = _mocaplab("status", "--subject", "S01", *control)
        lines = status.stdout.splitlines()         # one line, the protocol in it (issue 39, 24)
        assert status.returncode == 0 and len(lines) == 1 and lines[0].startswith("link up at ")
        assert "recording S01 squat01" in lines[0]
        assert lines[0].endswith("; S01: 2 of 10 trials of the protocol done (static, squat01), "
                                 "next squat02")
        as_json = _mocaplab("status", "--subject", "S01", "--json", *control)
        doc = json.loads(as_json.stdout)           # one document: fails on two
        assert doc["ok"] and doc["link"] == "up" and doc["trial"]["trial"] == "squat01"
        assert doc["session"]["next"] == "squat02"
        assert _mocaplab("trial", "stop", *control).returncode == 0
        again = _mocaplab("trial", "start", "S01", "static", *control)
        assert again.returncode == 1 and "refused" in again.stderr and "already recorded" in again.stderr
        nothing = _mocaplab("trial", "stop", "--json", *control)
        assert nothing.returncode == 1 and '"ok": false' in nothing.stdout
        usage = _mocaplab("trial", "start", "S01", *control)
        assert usage.returncode == 2


@pytest.mark.parametrize("argv", [["status"], ["trial", "start", "S1", "gait01"]])
def test_no_daemon_is_said_from_the_connection_not_a_reply_timeout(argv, capsys):
    """Issue 41, item 6: with no daemon, trial and status waited the reply's 10 s to say so;
    now a connection nothing accepts is said after the 1 s a loopback connect never needs."""
    import socket

    from mocaplab.acquisition.cli.trial import status_command, trial_command

    spare = socket.socket()
    spare.bind(("127.0.0.1", 0))
    port = spare.getsockname()[1]
    spare.close()                               # a port where nothing listens
    command = status_command if argv[0] == "status" else trial_command
    assert command(argv[1:] + ["--control", f"tcp://127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"no daemon accepted a connection at tcp://127.0.0.1:{port} within "
                        f"1 s (is mocaplab acquire running, on that --control?)"), err


@pytest.mark.processes
def test_a_trial_replays_its_own_activity_with_the_simulator_option(tmp_path):
    """Issue 41, item 4: the README's live recipe recorded the simulator's gait trial as the
    static, the squats and the stairs. With ``--simulator``, a trial first switches a cohort
    simulator to a trial of its type; a type the cohort lacks is said, and the trial recorded."""
    from mocaplab.acquisition.tracker.driver import Tracker
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    cohort = tmp_path / "cohort"
    cohort.mkdir()
    write_subject_workbook(cohort / "A1.xlsx", make_subject(
        "A1", seed=3, activities=("squat",), duration_s=1.0, static_s=0.5).record)
    with Chain(tmp_path, parts=("simulate", "acquire"),
               args={"simulate": ["--cohort", str(cohort)]}) as chain:
        control = ["--control", chain.control, "--simulator", chain.tracker_url]
        squat = _mocaplab("trial", "start", "S01", "squat01", *control)
        assert squat.returncode == 0 and squat.stdout.strip() == "recording S01 squat01"
        assert Tracker.one_command(chain.tracker_url, "GET", "Sim.Trial") == \
            "Sim.Trial=A1/squat01"
        assert _mocaplab("trial", "stop", "--control", chain.control).returncode == 0
        walk = _mocaplab("trial", "start", "S01", "gait01", *control)
        assert walk.returncode == 0 and walk.stdout.strip() == "recording S01 gait01"
        assert "warning: the simulator replays on as it was (no 'gait' trial in its cohort" \
            in walk.stderr
        assert Tracker.one_command(chain.tracker_url, "GET", "Sim.Trial") == \
            "Sim.Trial=A1/squat01"

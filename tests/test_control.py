"""The daemon's control protocol: every bad request refused with a reason, trials well-ordered."""

import pytest

from mocaplab.acquisition.bus.control import RequestError, TrialState, parse_request, start_trial, stop_trial


@pytest.mark.parametrize("raw,match", [
    (b"not json", "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"cmd": 5}', "JSON object"),
    (b'{"cmd": "format_disk"}', "unknown command 'format_disk'"),
    (b"x" * 70000, "larger than"),
])
def test_malformed_requests(raw, match):
    with pytest.raises(RequestError, match=match):
        parse_request(raw)


def test_trial_sequence():
    s = TrialState()
    t = start_trial(s, {"subject": "S01", "trial": "squat01"}, wall_ns=1)
    assert s.current is t
    with pytest.raises(RequestError, match="still recording"):
        start_trial(s, {"subject": "S01", "trial": "squat02"}, wall_ns=2)
    assert stop_trial(s) is t and s.current is None
    with pytest.raises(RequestError, match="no trial is recording"):
        stop_trial(s)
    with pytest.raises(RequestError, match="already recorded"):
        start_trial(s, {"subject": "S01", "trial": "squat01"}, wall_ns=3)


@pytest.mark.parametrize("subject,trial", [
    ("../etc", "squat01"), ("S/1", "squat01"), ("", "squat01"), (7, "squat01"),
    ("S01", "../x"), ("S01", "meta"), ("S01", "a" * 40), ("S01", "=HYPERLINK(1)"),
])
def test_names_that_could_reach_a_path_or_a_formula(subject, trial):
    with pytest.raises(RequestError, match="not a valid"):
        start_trial(TrialState(), {"subject": subject, "trial": trial}, wall_ns=0)


def test_refusing_new_trials():
    s = TrialState(refusing="disk full: 0 bytes free in /data")
    with pytest.raises(RequestError, match="disk full"):
        start_trial(s, {"subject": "S01", "trial": "gait01"}, wall_ns=0)

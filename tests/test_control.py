"""The daemon's control protocol, as :mod:`mocaplab.acquisition.bus.schema` declares it: every
bad request refused with a one-line reason naming what is wrong, every reply and event read
back as the type it was written as, and the trial book's rules."""

import json

import pytest

from mocaplab.acquisition.bus import schema
from mocaplab.acquisition.services.daemon.trials import DISK, JOURNAL, TrialBook
from mocaplab.shared.errors import BadMessage, RequestError


@pytest.mark.parametrize("raw,match", [
    (b"not json", "not JSON"),
    (b"[1, 2]", "JSON object"),
    (b'{"cmd": 5}', "JSON object"),
    (b'{"cmd": "format_disk"}', "unknown command 'format_disk'"),
    (b"x" * 70000, "larger than"),
    (b"[" * 30000 + b"]" * 30000, "nested too deeply"),
    (b'{"cmd": "start_trial", "subject": "S01"}', r'names no trial \("trial": a trial name'),
    (b'{"cmd": "start_trial", "subject": "S01", "trial": "gait01", "trail": 1}',
     "unknown field `trail`"),
    (b'{"cmd": "stop_trial", "at_frame": "12"}', "at_frame"),
    (b'{"cmd": "stop_trial", "at_frame": true}', "at_frame"),
    (b'{"cmd": "stop_trial", "at_frame": 4294967296}', "not a frame number"),
    (b'{"cmd": "events", "after": -1}', "not a sequence number"),
    (b'{"cmd": "report", "class": "Bad Class", "id": "x", "received": 1, "lost": 0}', "class"),
    (b'{"cmd": "report", "class": "ok", "id": "x", "received": -1, "lost": 0}', "received"),
    (b'{"cmd": "digitize", "subject": "S01", "landmark": "../etc"}', "not a landmark name"),
    (b'{"cmd": "next_trial", "subject": "S01", "type": "gait7"}', "not a trial type"),
    (b'{"cmd": "saved", "subject": "S01", "trial": "t1", "frames": 3, "kinematics_error": "a\\nb"}',
     "one printable line"),
])
def test_malformed_requests(raw, match):
    with pytest.raises(RequestError, match=match) as got:   # noqa: PT011
        schema.decode_request(raw)
    assert "\n" not in str(got.value)


@pytest.mark.parametrize("subject,trial", [
    ("../etc", "squat01"), ("S/1", "squat01"), ("", "squat01"), (7, "squat01"),
    ("S01", "../x"), ("S01", "meta"), ("S01", "a" * 40), ("S01", "=HYPERLINK(1)"),
])
def test_names_that_could_reach_a_path_or_a_formula(subject, trial):
    raw = json.dumps({"cmd": "start_trial", "subject": subject, "trial": trial}).encode()
    with pytest.raises(RequestError, match="not a valid|Expected `str`"):
        schema.decode_request(raw)
    if isinstance(subject, str):             # and the client cannot even make such a request
        with pytest.raises(RequestError, match="not a valid"):
            schema.StartTrial(subject, trial)


def test_every_request_round_trips_and_has_its_reply_type():
    requests = [schema.StatusRequest(), schema.StartTrial("S01", "gait01"), schema.StopTrial(),
                schema.StopTrial(17), schema.Digitize("S01", "VRASIS"), schema.Shutdown(),
                schema.Report("recorder", "h:1", 10, 2), schema.Events(5),
                schema.Saved("S01", "gait01", 400, "no kinematics"), schema.SessionRequest("S01"),
                schema.NextTrial("S01", "gait")]
    assert {type(r) for r in requests} == set(schema.REQUEST_TYPES) == set(schema.REPLY_OF)
    assert {schema.command_of(r) for r in requests} == set(schema.ControlCommand)
    for r in requests:
        raw = schema.encode_request(r)
        assert json.loads(raw)["cmd"] == schema.command_of(r)
        assert schema.decode_request(raw) == r
    assert json.loads(schema.encode_request(schema.Report("monitor", "x", 1, 0)))["class"] == "monitor"


def test_replies_and_refusals_are_read_as_their_types():
    stopped = schema.TrialStopped(subject="S01", trial="gait01", first_frame=3, last_frame=9)
    raw = schema.encode_reply(stopped)
    assert json.loads(raw) == {"ok": True, "subject": "S01", "trial": "gait01",
                               "scheduled": False, "at_frame": None, "first_frame": 3,
                               "last_frame": 9}
    assert schema.decode_reply(raw, schema.TrialStopped) == stopped
    assert json.loads(schema.encode_reply(schema.Done())) == {"ok": True}
    refused = schema.decode_reply(schema.encode_refusal("no trial\nis recording"), schema.TrialStopped)
    assert refused == schema.Refusal("no trial is recording")
    with pytest.raises(BadMessage):                 # a reply that is not a TrialStopped
        schema.decode_reply(b'{"ok": true, "subject": "S01"}', schema.TrialStopped)


def test_events_are_published_and_read_back_as_their_types():
    start = schema.TrialStart(subject="S01", trial="gait01", t_wall_ns=12)
    out = schema.published(start, v=schema.EVENTS_VERSION, seq=4, frame_seq=99, after_frame=120,
                           journal="j.journal", journal_offset=4096)
    header = json.loads(schema.encode_event(out))
    assert header["event"] == "trial_start" and header["seq"] == 4 and header["v"] == 2
    assert schema.event_of(header) == out
    assert schema.event_of({**header, "event": "a_newer_daemons_event"}) is None
    assert schema.event_of({**header, "added_by_a_newer_daemon": 1}) == out
    with pytest.raises(BadMessage, match="trial_start"):
        schema.event_of({**header, "t_wall_ns": "soon"})
    assert schema.event_payload(out) == header


def test_the_status_is_declared_whole():
    status = schema.Status(
        link="up", rate_hz=100.0, frames=5, last_frame=9, skipped=0, repeated=0, crc_errors=0,
        timeouts=0, reconnects=0,
        dropped=schema.Dropped(publisher=0, subscribers={
            "recorder": schema.SubscriberCounts(1, 5, 0)}),
        journal="j", refusing="", event_seq=2, trial=schema.TrialRef("S01", "gait01"),
        landmarks=schema.CarriedLandmarks("S01", ["VRASIS"]))
    header = json.loads(schema.encode_status(status, 7))
    assert header["v"] == 2 and header["seq"] == 7
    assert schema.status_of(header) == status
    assert schema.decode_reply(schema.encode_reply(status), schema.Status) == status
    with pytest.raises(BadMessage):
        schema.status_of({"link": "up"})


def test_trial_sequence():
    book = TrialBook()
    t = book.start("S01", "squat01", wall_ns=1)
    assert book.current is t
    with pytest.raises(RequestError, match="still recording"):
        book.start("S01", "squat02", wall_ns=2)
    assert book.stop() is t and book.current is None
    with pytest.raises(RequestError, match="no trial is recording"):
        book.stop()
    with pytest.raises(RequestError, match="already recorded"):
        book.start("S01", "squat01", wall_ns=3)
    assert book.done_names("S01") == {"squat01"} and book.done_names("S02") == set()


def test_a_scheduled_stop_falls_before_the_first_frame_past_it():
    import numpy as np

    book = TrialBook()
    t = book.start("S01", "gait01", wall_ns=0)
    assert book.stop_at(20, last_frame=10) == (t, True)              # not passed yet
    assert book.due(np.array([15, 16, 17])) is None and book.current is t
    assert book.due(np.array([18, 19, 20, 21, 22])) == (3, t)
    assert book.current is None and book.due(np.array([30])) is None
    t2 = book.start("S01", "gait02", wall_ns=0)
    assert book.stop_at(25, last_frame=30) == (t2, False)            # passed: stopped now
    assert book.current is None


def test_a_trial_cut_at_a_frame_past_ends_at_its_last_frame_not_above():
    """The stream's record of an open trial's frames: a stop at a frame already past ends the
    trial at the last frame numbered at most it (skipped numbers and a tracker's restart of
    its numbering included), and the bus sequence number of that frame."""
    import numpy as np

    from mocaplab.acquisition.services.daemon.stream import TrialFrames

    held = TrialFrames(after_seq=100)            # frames 101, 102, ... on the bus
    assert held.cut(None) == (100, None, None) and held.cut(5) == (100, None, None)
    held.add(np.array([10, 11, 13]))             # 12 skipped
    held.add(np.array([14, 15]))
    held.add(np.array([1, 2]))                   # the tracker restarted its numbering
    assert held.cut(None) == (107, 10, 2)
    assert held.cut(12) == (102, 10, 11)         # 13 is past 12: the trial ends at 11
    assert held.cut(14) == (104, 10, 14)
    assert held.cut(9) == (100, None, None)      # before its first frame: it holds none
    assert held.cut(99) == (107, 10, 2)


def test_refusals_are_kept_by_cause():
    book = TrialBook()
    book.refuse(DISK, "only 5 MB free for the journal in /data")
    book.refuse(JOURNAL, "cannot write the journal j: No space left on device")
    with pytest.raises(RequestError, match="only 5 MB free.*cannot write the journal"):
        book.start("S01", "gait01", wall_ns=0)
    book.allow(DISK)                          # room again: the journal's own reason stays
    assert book.refusing == "cannot write the journal j: No space left on device"
    book.allow(JOURNAL)
    assert book.refusing == "" and book.start("S01", "gait01", wall_ns=0)


@pytest.mark.parametrize("key, value", [("t_wall_ns", 2**70), ("t_wall_ns", -1),
                                        ("t_wall_ns", 1e30), ("frame_seq", 2**63),
                                        ("journal_offset", -5), ("seq", True)])
def test_an_event_whose_numbers_no_daemon_writes_is_refused_as_it_is_read(key, value):
    """The bounds of an event's numbers are the schema's (a whole number that fits an int64), so
    no reader meets a forged ``t_wall_ns = 2**70`` at its clock conversion."""
    good = {"event": "trial_start", "subject": "S01", "trial": "gait01", "seq": 3,
            "frame_seq": 10, "journal_offset": 0, "t_wall_ns": 1_700_000_000_000_000_000}
    assert schema.event_of(good).t_wall_ns == 1_700_000_000_000_000_000
    with pytest.raises(BadMessage, match=key):
        schema.event_of({**good, key: value})

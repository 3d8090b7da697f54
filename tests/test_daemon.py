"""The acquisition daemon against the simulator's device: frames on the bus and in the journal,
trials as events, every control mistake refused with a reason."""

import dataclasses
import json
import time

import pytest
import zmq

from mocaplab.acquisition.bus.journal import read_journal
from mocaplab.acquisition.bus.messages import (
    TOPIC_EVENT,
    TOPIC_FRAME,
    TOPIC_STATUS,
    decode_frames,
    header_of,
)
from mocaplab.acquisition.bus.sockets import Subscriber
from mocaplab.acquisition.protocol.frame import FrameBlock
from mocaplab.acquisition.tracker.driver import Tracker
from mocaplab.chain import Chain

from helpers import control_request as request
from helpers import frames, frames_of, fuzz_request, loop_daemon, receive, request_to, status_where


def simulator_and_daemon(tmp_path):
    """``mocaplab simulate`` and ``mocaplab acquire`` as processes on ephemeral loopback ports."""
    return Chain(tmp_path, parts=("simulate", "acquire"))


def test_trial_recorded_on_bus_and_in_journal(daemon):
    sub = Subscriber(daemon.publisher.endpoint, (TOPIC_FRAME, TOPIC_EVENT, TOPIC_STATUS),
                     context=daemon.context)
    try:
        deadline = time.monotonic() + 5
        while sub.receive(timeout_s=0.1) is None and time.monotonic() < deadline:
            pass
        assert request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "gait01"})["ok"]
        while sub.receive(timeout_s=5).topic != TOPIC_EVENT:     # frames before the start
            pass
        for _ in range(30):                                      # frames of the trial
            assert sub.receive(timeout_s=5) is not None
        stop = request(daemon, {"cmd": "stop_trial"})
        assert stop["ok"] and stop["first_frame"] is not None
        seen = {TOPIC_FRAME: 30, TOPIC_EVENT: ["trial_start"], TOPIC_STATUS: 0}
        deadline = time.monotonic() + 5
        while len(seen[TOPIC_EVENT]) < 2 and time.monotonic() < deadline:
            msg = sub.receive(timeout_s=0.2)
            if msg is None:
                continue
            if msg.topic == TOPIC_EVENT:
                seen[TOPIC_EVENT].append(msg.header["event"])
            elif msg.topic == TOPIC_FRAME:
                seen[TOPIC_FRAME] += 1
            else:
                seen[TOPIC_STATUS] += 1
        assert seen[TOPIC_EVENT] == ["trial_start", "trial_stop"] and seen[TOPIC_FRAME] > 5
    finally:
        sub.close()
    status = request(daemon, {"cmd": "status"})
    assert status["ok"] and status["link"] == "up" and status["frames"] > 0
    daemon.stop()
    topics = [parts[0] for parts in read_journal(daemon.journal_path)]
    assert topics.count(TOPIC_EVENT) == 2
    assert topics.count(TOPIC_FRAME) >= status["frames"]   # every frame published is journaled
    start = topics.index(TOPIC_EVENT)
    assert TOPIC_FRAME in topics[start:]                 # frames recorded inside the trial
    numbers = [f.frame_number for p in read_journal(daemon.journal_path)
               if p[0] == TOPIC_FRAME for f in frames_of(p).values()]
    assert numbers == sorted(numbers)


@pytest.mark.parametrize("payload,match", [
    (b"rubbish", "not JSON"),
    ({"cmd": "explode"}, "unknown command"),
    ({"cmd": "stop_trial"}, "no trial is recording"),
    ({"cmd": "start_trial", "subject": "../../etc", "trial": "gait01"}, "not a valid subject"),
])
def test_bad_requests_are_refused(daemon, payload, match):
    r = request(daemon, payload)
    assert not r["ok"] and match in r["error"]


def test_trial_started_twice_and_full_disk(daemon):
    assert request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "a01"})["ok"]
    r = request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "a02"})
    assert not r["ok"] and "still recording" in r["error"]
    assert request(daemon, {"cmd": "stop_trial"})["ok"]
    daemon.settings.min_free_mb = 1e12                  # the disk is now "full"
    r = request(daemon, {"cmd": "start_trial", "subject": "S01", "trial": "a03"})
    assert not r["ok"] and "MB free" in r["error"]
    assert daemon.journal_path.exists()                   # the journal it has is kept


def test_shutdown_request(daemon):
    assert request(daemon, {"cmd": "shutdown"})["ok"]
    assert daemon.stopping.wait(2)


@pytest.mark.processes
def test_acquire_command_as_separate_processes(tmp_path):
    """Simulator and daemon as separate processes on ephemeral loopback ports; SIGTERM stops the
    daemon cleanly and its journal holds the frames."""
    with simulator_and_daemon(tmp_path) as chain:
        sub = Subscriber(chain.bus, (TOPIC_FRAME,))
        try:
            msg = sub.receive(timeout_s=10)
            assert msg is not None and len(msg.frame.bodies) == 8   # 7 bodies and the pointer
        finally:
            sub.close()
        daemon = chain.children["acquire"]
        assert daemon.stop(timeout_s=20) == 0                       # SIGTERM, then clean exit
        assert "acquisition stopped" in daemon.lines
    journal = next(chain.journal_dir.glob("*.journal"))
    assert sum(1 for p in read_journal(journal) if p[0] == TOPIC_FRAME) > 0


def test_acquire_refuses_an_open_bus_without_keys(tmp_path, capsys):
    from mocaplab.acquisition.cli.acquire import acquire_command

    assert acquire_command(["--tracker", "tcp://127.0.0.1:1", "--bus", "tcp://0.0.0.0:*",
                            "--journal", str(tmp_path)]) == 2
    assert "not a loopback address" in capsys.readouterr().err


def test_a_subscriber_that_stops_reading_slows_nothing(daemon):
    """A subscriber that reads one message and then nothing (its queue of 10 fills) while 300
    frames go by: every one of them reaches a subscriber that keeps up, none lost on the way, and
    the publisher refuses nothing."""
    slow = Subscriber(daemon.publisher.endpoint, (TOPIC_FRAME,), context=daemon.context, hwm=10)
    try:
        assert slow.receive(timeout_s=10) is not None
        seen = receive(daemon.publisher.endpoint, context=daemon.context, count=300)
        seqs = [m.seq for m in seen]
        assert seqs == list(range(seqs[0], seqs[0] + 300))
        numbers = [m.frame.frame_number for m in seen]
        assert numbers == sorted(set(numbers))
        assert daemon.publisher.dropped == 0
    finally:
        slow.close()


def test_status_says_what_each_subscriber_class_lost(daemon):
    """A PUB socket drops silently; subscribers count their sequence gaps and report them, and
    the status sums them per class."""
    from mocaplab.acquisition.bus.client import Reporter

    endpoint = daemon.publisher.endpoint
    sub = Subscriber(endpoint, (TOPIC_FRAME,), context=daemon.context)
    reporter = Reporter(daemon.context, daemon.control_endpoint, "slowpoke", period_s=0.0)
    try:
        assert sub.receive(timeout_s=5) is not None
        sub.sock.disconnect(endpoint)            # everything published meanwhile is lost to it
        frames(endpoint, 30, context=daemon.context)
        sub.sock.connect(endpoint)
        while sub.lost == 0:
            assert sub.receive(timeout_s=5) is not None
        reporter.tick(sub)
        got = {}
        deadline = time.monotonic() + 5
        while "slowpoke" not in got and time.monotonic() < deadline:
            got = request(daemon, {"cmd": "status"})["dropped"]["subscribers"]
        assert got["slowpoke"] == {"subscribers": 1, "received": sub.received, "lost": sub.lost}
        assert sub.lost >= 30                    # the frames published while it was away
    finally:
        reporter.close()
        sub.close()
    bad = request(daemon, {"cmd": "report", "class": "Bad Class", "id": "x", "received": 1,
                           "lost": 0})
    assert not bad["ok"] and "class" in bad["error"]
    bad = request(daemon, {"cmd": "report", "class": "ok", "id": "x", "received": -1, "lost": 0})
    assert not bad["ok"] and "received" in bad["error"]


@pytest.mark.processes
def test_digitize_command_against_simulator_and_daemon_processes(tmp_path, capsys):
    from mocaplab.acquisition.cli.digitize import digitize_command

    with simulator_and_daemon(tmp_path) as chain, zmq.Context() as ctx:
        frames(chain.bus, 1, context=ctx)        # tracking
        assert digitize_command(["--subject", "S01", "--landmark", "VRASIS", "--control",
                                 chain.control, "--simulator", chain.tracker_url]) == 0
        out = capsys.readouterr().out
        assert "VRASIS of S01" in out and "in the frame of Pelvis" in out
        assert digitize_command(["--subject", "../x", "--landmark", "VRASIS", "--control",
                                 chain.control]) == 1
        assert "not a valid subject id" in capsys.readouterr().err
        # several landmarks at a real tracker: each after Enter, once the pointer rests on it
        # (here the simulator's pointer is put there first, as an operator would hold it)
        import io

        from mocaplab.acquisition.tracker.driver import Tracker

        Tracker.one_command(chain.tracker_url, "SET", "Sim.Pointer.Target=VLASIS")
        twice = ["--subject", "S01", "--landmark", "VLASIS", "--landmark", "VLASIS",
                 "--control", chain.control]
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr("sys.stdin", io.StringIO("\n\n"))
            assert digitize_command(twice) == 0
        said = capsys.readouterr()
        assert said.err.count("VLASIS: place the pointer's tip on it, hold it still, press "
                              "Enter") == 2
        assert said.out.count("VLASIS of S01") == 2
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr("sys.stdin", io.StringIO(""))            # no operator: stops, says so
            assert digitize_command(twice) == 1
        assert "no more input; stopped" in capsys.readouterr().err


def _next_frame(daemon, after_ns):
    """The first frame the tracker delivered after ``after_ns`` (host clock)."""
    return receive(daemon.publisher.endpoint, context=daemon.context,
                   until=lambda m: m.frame.t_host_ns > after_ns)[0].frame


def test_landmarks_belong_to_their_subject(daemon, tmp_path):
    """Frames carry the recording subject's landmarks: digitised in this session, else read from
    the subject's workbook; never another subject's."""
    import numpy as np

    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.records import SubjectRecord

    device = daemon.tracker.transport.peer.device
    device.replay.aim("VRMKnee")
    assert request(daemon, {"cmd": "digitize", "subject": "S1", "landmark": "VRMKnee"})["ok"]
    assert "VRMKnee" in _next_frame(daemon, time.monotonic_ns()).virtual_mm
    start = request(daemon, {"cmd": "start_trial", "subject": "S2", "trial": "gait01"})
    assert start["ok"] and start["landmarks"] == []
    assert _next_frame(daemon, time.monotonic_ns()).virtual_mm == {}
    during = request(daemon, {"cmd": "digitize", "subject": "S1", "landmark": "VRMKnee"})
    assert not during["ok"] and "S2 is recording" in during["error"]
    assert request(daemon, {"cmd": "stop_trial"})["ok"]

    local = (12.5, -40.0, 7.25)
    write_subject_workbook(tmp_path / "S3.xlsx", SubjectRecord(
        "S3", info={"id": "S3"}, meta={"schema_version": 1},
        landmarks={"VLLKnee": ("LThigh", np.array(local)),
                   "VRASIS": ("LFoot", np.array(local))}))    # carried by the wrong body
    daemon.settings.subjects_dir = tmp_path
    start = request(daemon, {"cmd": "start_trial", "subject": "S3", "trial": "gait01"})
    assert start["ok"] and start["landmarks"] == ["VLLKnee"]
    frame = _next_frame(daemon, time.monotonic_ns())
    thigh = frame.body("LThigh")
    expected = thigh.rotation @ np.array(local) + thigh.translation_mm
    np.testing.assert_allclose(frame.virtual_mm["VLLKnee"], expected, atol=1e-9)
    assert request(daemon, {"cmd": "stop_trial"})["ok"]
    start = request(daemon, {"cmd": "start_trial", "subject": "S1", "trial": "gait02"})
    assert start["landmarks"] == ["VRMKnee"]
    assert request(daemon, {"cmd": "stop_trial"})["ok"]


@pytest.mark.processes
@pytest.mark.parametrize("state", ["tracking", "recovering", "refusing trials", "trial open"])
def test_sigint_stops_the_daemon_cleanly_in_every_state(tmp_path, state):
    """SIGINT ends ``mocaplab acquire`` with status 0 and a whole journal, whatever it is doing:
    a recovery in progress (the tracker gone, refusing reconnections for a minute) is
    interrupted, and a trial still open is closed with the reason. (The daemon gives each thread
    1.5 s; the bound here is generous for a loaded machine, and far below the 30 s a recovery
    would otherwise take.)"""
    import signal

    from mocaplab.acquisition.tracker.driver import Tracker

    sim_args = ["--fault", "accept_after=60"] if state == "recovering" else []
    acq_args = ["--min-free-mb", "1e12"] if state == "refusing trials" else []
    with Chain(tmp_path, parts=("simulate", "acquire"),
               args={"simulate": sim_args, "acquire": acq_args}) as chain, \
            zmq.Context() as ctx:
        frames(chain.bus, 5, context=ctx)
        ask = {"cmd": "start_trial", "subject": "Q1", "trial": "gait01"}
        if state == "trial open":
            assert request_to(ctx, chain.control, ask)["ok"]
            frames(chain.bus, 20, context=ctx)
        elif state == "refusing trials":
            assert not request_to(ctx, chain.control, ask)["ok"]
        elif state == "recovering":
            Tracker.one_command(chain.tracker_url, "SET", "Sim.Fault=disconnect")
            status_where(chain.bus, lambda s: s["link"] == "recovering", context=ctx)
        acquire = chain.children["acquire"]
        t0 = time.monotonic()
        acquire.proc.send_signal(signal.SIGINT)
        assert acquire.proc.wait(timeout=10) == 0
        took = time.monotonic() - t0
        assert "acquisition stopped" in acquire.lines
    journal = next(chain.journal_dir.glob("*.journal"))
    records = list(read_journal(journal))                 # whole: no torn tail
    events = [header_of(p) for p in records if p[0] == TOPIC_EVENT]
    if state == "trial open":
        assert [e["event"] for e in events] == ["trial_start", "trial_stop"]
        assert events[1]["reason"] == "the acquisition daemon stopped"
        assert events[1]["last_frame"] >= events[1]["first_frame"]
    assert took < 10


def test_a_stop_at_a_frame_ends_the_trial_exactly_there(daemon):
    """``stop_trial`` with ``at_frame``: the trial holds every frame up to that number and none
    after it, however late the request is answered; a frame already past stops at once, the
    trial ending at that frame all the same (before its first frame: it holds none); a bad
    number is refused."""
    bus = daemon.publisher.endpoint
    assert request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait01"})["ok"]
    now = frames(bus, 1, context=daemon.context)[0].frame_number
    at = now + 40
    sub = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT), context=daemon.context)
    try:
        answer = request(daemon, {"cmd": "stop_trial", "at_frame": at})
        assert answer["ok"] and answer["scheduled"] and answer["at_frame"] == at
        again = request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait02"})
        assert not again["ok"] and "still recording" in again["error"]
        before, stop = [], None
        while stop is None:
            msg = sub.receive(timeout_s=10)
            assert msg is not None
            if msg.topic == TOPIC_EVENT:
                stop = msg.header if msg.header["event"] == "trial_stop" else None
            else:
                before.append(msg.frame.frame_number)
        after = sub.receive(timeout_s=10)
        assert after.topic == TOPIC_FRAME and after.frame.frame_number > at
    finally:
        sub.close()
    assert stop["event"] == "trial_stop" and stop["last_frame"] <= at
    assert before[-1] == stop["last_frame"] and all(n <= at for n in before)
    for bad in (-1, 2**32, "12", True, 1.5):
        refused = request(daemon, {"cmd": "stop_trial", "at_frame": bad})
        assert not refused["ok"]
    assert request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait03"})["ok"]
    got = [f.frame_number for f in frames(bus, 5, context=daemon.context)]
    past = request(daemon, {"cmd": "stop_trial", "at_frame": got[2]})   # passed: now, cut there
    assert past["ok"] and past["scheduled"] is False
    assert past["first_frame"] <= got[0] and past["last_frame"] == got[2]
    assert request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait04"})["ok"]
    frames(bus, 2, context=daemon.context)
    before = request(daemon, {"cmd": "stop_trial", "at_frame": 0})   # before the trial began
    assert before["ok"] and before["scheduled"] is False
    assert before["first_frame"] is None and before["last_frame"] is None


class TenAtATime(Tracker):
    """A tracker whose frames come ten at a time, numbered one after another, as from a fast
    tracker's stream (renumbered: a simulator polled slowly on a loaded machine skips numbers,
    which could put a block's end exactly where the test means to stop inside one)."""

    number = 0

    def read_blocks(self, **kw):
        got = []
        while len(got) < 10:
            got += [f for block in super().read_blocks(**kw) for f in block.frames()]
        renumbered = []
        for f in got:
            self.number += 1
            renumbered.append(dataclasses.replace(f, frame_number=self.number))
        return FrameBlock.of(renumbered)


def test_a_stop_inside_a_block_of_frames_splits_it_there(tmp_path):
    """Frames read together go out as one message, but never across a trial boundary: a
    scheduled stop that falls inside them splits them, the stop event between the parts."""
    daemon = loop_daemon(tmp_path / "journal", tracker_cls=TenAtATime)
    try:
        assert daemon.wait_ready(10)
        bus = daemon.publisher.endpoint
        raw = Subscriber(bus, (TOPIC_FRAME, TOPIC_EVENT), context=daemon.context,
                         decode_frames=False)
        while raw.receive(timeout_s=10).topic != TOPIC_FRAME:
            pass                                          # the subscription is live
        assert request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait01"})["ok"]
        msg = raw.receive(timeout_s=10)
        while msg.topic != TOPIC_FRAME:
            msg = raw.receive(timeout_s=10)
        at = msg.header["frame"] + 45                     # inside a later block of ten
        assert request(daemon, {"cmd": "stop_trial", "at_frame": at})["ok"]
        seen = []
        while not seen or seen[-1][0] != "after":
            msg = raw.receive(timeout_s=10)
            if msg.topic == TOPIC_EVENT:
                if msg.header["event"] == "trial_stop":
                    stop = msg.header
                    seen.append(("stop", []))
                continue
            numbers = decode_frames(msg.parts, msg.header)[1].frame_number.tolist()
            seen.append(("after" if seen and seen[-1][0] == "stop" else "frames", numbers))
        raw.close()
    finally:
        daemon.stop()
    before, after = seen[-3][1], seen[-1][1]
    assert stop["last_frame"] == before[-1] <= at < after[0]
    assert len(before) + len(after) == 10                # one block of ten, split in two
    assert all(len(n) == 10 for kind, n in seen[:-3] if kind == "frames")


def _raw_request(daemon, parts: list[bytes]) -> dict:
    """Send ``parts`` (any framing) on a REQ socket; the daemon's one reply, decoded."""
    sock = daemon.context.socket(zmq.REQ)
    sock.linger = 0
    try:
        sock.connect(daemon.control_endpoint)
        sock.send_multipart(parts)
        assert sock.poll(10_000), "the daemon did not answer"
        return json.loads(sock.recv())
    finally:
        sock.close()


def test_no_request_kills_the_control_thread(daemon):
    """Deeply nested JSON (a RecursionError in the parser) and a two-part message (once fatal to
    the control thread) get one-line refusals; status, start and stop still work after them."""
    nested = _raw_request(daemon, [b"[" * 30_000 + b"]" * 30_000])
    assert not nested["ok"] and "nested too deeply" in nested["error"]
    two = _raw_request(daemon, [b'{"cmd": "status"}', b"more"])
    assert not two["ok"] and "one message part" in two["error"]
    assert request(daemon, {"cmd": "status"})["ok"]
    assert request(daemon, {"cmd": "start_trial", "subject": "Z1", "trial": "gait01"})["ok"]
    assert request(daemon, {"cmd": "stop_trial"})["ok"]


def test_control_socket_fuzz(daemon):
    """A bounded fuzz: random bytes, random framing, random JSON up to the size limit and nested
    structures; the daemon answers every one, and answers status after each (a longer run:
    ``python bench/control_fuzz.py``)."""
    import random

    rng = random.Random(17)
    for i in range(150):
        parts = fuzz_request(rng, i)
        answer = _raw_request(daemon, parts)
        assert isinstance(answer, dict) and "ok" in answer
        if not answer["ok"]:
            assert isinstance(answer["error"], str) and "\n" not in answer["error"]
        if daemon.trials.current is not None:         # a fuzzed start_trial may have opened one
            request(daemon, {"cmd": "stop_trial"})
        assert request(daemon, {"cmd": "status"})["ok"], parts


def test_curve_keys_authenticate_not_only_encrypt(tmp_path):
    """A keyed daemon once served anyone holding the public server.key: a client with a fresh
    random key pair received frames and had start_trial accepted. Now only the client keys in
    keys/authorized are admitted; one added later is admitted within a second, a revoked one is
    refused; the recorder records against a keyed daemon with its own keys."""
    from mocaplab.acquisition.bus.security import Curve, add_client, make_keys, revoke_client
    from mocaplab.shared.errors import ControlTimeout

    from helpers import loop_daemon, running_recorder
    from helpers import request_to as ask

    keys = tmp_path / "keys"
    make_keys(keys)
    d = loop_daemon(tmp_path / "journal", curve=Curve.server(keys))
    try:
        assert d.wait_ready(10)
        lab = Curve.client(keys)
        public, secret = zmq.curve_keypair()
        intruder = Curve(public, secret, Curve.server(keys).public)

        def first_frame(curve, timeout_s):
            sub = Subscriber(d.publisher.endpoint, (TOPIC_FRAME,), context=d.context, curve=curve)
            try:
                return sub.receive(timeout_s=timeout_s)
            finally:
                sub.close()

        assert first_frame(lab, 10) is not None
        assert ask(d.context, d.control_endpoint, {"cmd": "status"}, curve=lab)["ok"]
        assert first_frame(intruder, 2) is None                 # refused at the handshake
        with pytest.raises(ControlTimeout):
            ask(d.context, d.control_endpoint, {"cmd": "start_trial", "subject": "X1",
                                                "trial": "gait01"}, timeout_s=2, curve=intruder)
        assert d.trials.current is None
        add_client(keys, "lab2")                                # admitted while running
        d.authenticator.reload()                                # (it also does so every second)
        assert first_frame(Curve.client(keys, "lab2"), 10) is not None
        revoke_client(keys, "lab2")
        d.authenticator.reload()                                # (it also does so every second)
        assert first_frame(Curve.client(keys, "lab2"), 2) is None
        with running_recorder(d, tmp_path / "out", kinematics=False, curve=lab) as rec:
            assert ask(d.context, d.control_endpoint, {"cmd": "start_trial", "subject": "K1",
                                                       "trial": "gait01"}, curve=lab)["ok"]
            sub = Subscriber(d.publisher.endpoint, (TOPIC_FRAME,), context=d.context, curve=lab)
            try:
                for _ in range(30):
                    assert sub.receive(timeout_s=10) is not None
            finally:
                sub.close()
            assert ask(d.context, d.control_endpoint, {"cmd": "stop_trial"}, curve=lab)["ok"]
            rec.saved_count(1)
    finally:
        d.stop()
    assert (keys / "authorized" / "client.key").stat().st_mode & 0o777 == 0o644
    assert (keys / "client.key_secret").stat().st_mode & 0o077 == 0


def test_a_failing_frame_sink_does_not_make_the_next_sink_miss_a_frame(daemon):
    """A sink that fails is dropped; the sink after it once missed that frame, because the
    failing one was removed from the list being iterated."""
    seen_bad, seen_good = [], []
    got = __import__("threading").Event()

    def bad(frame):
        seen_bad.append(frame.frame_number)
        raise RuntimeError("this sink fails")

    def good(frame):
        seen_good.append(frame.frame_number)
        if len(seen_good) >= 3:
            got.set()

    daemon.frame_sinks.extend([bad, good])
    assert got.wait(10)
    assert seen_bad and seen_bad[0] in seen_good             # the frame the bad sink failed on
    assert daemon.frame_sinks == [good]


def test_a_landmark_capture_does_not_hold_the_control_socket(tmp_path):
    """A capture waits for the pointer's still window; it once held the single control thread
    for that long, so every other client (status, the recorder, a stop) waited behind it. Now
    the status asked during a capture is answered while the capture is still going on. The
    capture and that status go down one DEALER socket, so the daemon has the capture before the
    status whatever else it reads (it fair-queues between clients)."""
    from mocaplab.processing.config import default_config, parse_config

    from helpers import loop_daemon

    config = parse_config("[pointer]\nstill_s = 4.0\n", source="test", base=default_config())
    d = loop_daemon(tmp_path / "journal", config=config)
    slow = d.context.socket(zmq.DEALER)
    slow.linger = 0
    try:
        assert d.wait_ready(10)
        d.tracker.transport.peer.device.replay.aim("VRMKnee")
        slow.connect(d.control_endpoint)
        slow.send_multipart([b"", b'{"cmd": "digitize", "subject": "S1", "landmark": "VRMKnee"}'])
        slow.send_multipart([b"", b'{"cmd": "status"}'])
        assert slow.poll(10_000)
        first = json.loads(slow.recv_multipart()[-1])
        assert first["ok"] and "link" in first, "the capture had ended before the status"
        again = request(d, {"cmd": "digitize", "subject": "S1", "landmark": "VRMKnee"})
        assert not again["ok"] and "in progress" in again["error"]
        assert slow.poll(20_000)
        captured = json.loads(slow.recv_multipart()[-1])
        assert captured["ok"] and captured["landmark"] == "VRMKnee" and captured["frames"] >= 3
        assert "VRMKnee" in _next_frame(d, time.monotonic_ns()).virtual_mm
    finally:
        slow.close()
        d.stop()


class Silenced(Tracker):
    """A tracker that stops delivering frames while ``quiet`` is set (its link stays up: the
    driver calls it down only after its timeout)."""

    quiet = None

    def read_blocks(self):
        import threading

        if Silenced.quiet is None:
            Silenced.quiet = threading.Event()
        if Silenced.quiet.is_set():
            time.sleep(0.01)                 # the device's silence, as the driver waits it out
            return []
        return super().read_blocks()


def test_a_trial_does_not_start_in_a_silence_the_link_has_not_yet_called_down(tmp_path):
    """Issue 41, item 6: a trial started while the tracker had been silent for 4 s (the link is
    called down only after 5 s), so it began with a gap of seconds."""
    import threading

    Silenced.quiet = threading.Event()
    daemon = loop_daemon(tmp_path / "journal", tracker_cls=Silenced)
    try:
        assert daemon.wait_ready(10)
        Silenced.quiet.set()
        recent = daemon.recent
        # waited on the daemon's own clock of its last frame, not slept
        deadline = time.monotonic() + 30
        while not (recent.silent_for() or 0) > 1.2:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert daemon.status().link == "up"
        reply = request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait01"})
        assert reply == {"ok": False, "error": "no frame has come from the tracker in the last "
                                               "1 s: a trial starts while frames come"}
        Silenced.quiet.clear()
        while not (recent.silent_for() or 9) < 0.5:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert request(daemon, {"cmd": "start_trial", "subject": "T1", "trial": "gait01"})["ok"]
    finally:
        daemon.stop()

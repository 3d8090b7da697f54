"""The dashboard's feed: the newest angles at a bounded rate with frame numbers that only grow,
a status every second, the session's events, and controls that reach the daemon with its own
checks; a hostile browser gets one-line refusals and the feed lives on."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from mocaplab.acquisition.bus.angles import decode_angles
from mocaplab.acquisition.bus.schema import StartTrial
from mocaplab.acquisition.services.dashboard.service import MAX_FEED_HZ, check_control
from mocaplab.processing.config import default_config
from mocaplab.shared.errors import MessageError

from helpers import DashboardChain as Running


@pytest.fixture
def running(tmp_path):
    r = Running(tmp_path)
    try:
        yield r
    finally:
        r.close()


def messages(ws, until, timeout_s: float = 20.0) -> list[dict]:
    """Messages as they come until ``until(received)`` holds."""
    got: list[dict] = []
    deadline = time.monotonic() + timeout_s
    while not until(got):
        left = deadline - time.monotonic()
        assert left > 0, f"the condition never held; got {[m['type'] for m in got][-20:]}"
        got.append(json.loads(ws.recv(timeout=left)))
    return got


def of(kind: str, got: list[dict]) -> list[dict]:
    return [m for m in got if m["type"] == kind]


def test_the_feed_sends_the_newest_angles_at_a_bounded_rate_and_a_status_each_second(running):
    with connect(running.url) as ws:
        got = messages(ws, lambda g: len(of("status", g)) >= 4)
        angles = of("angles", got)
        frames = [m["frame"] for m in angles]
        assert frames == sorted(set(frames)), "frame numbers must only grow"
        stamps = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:          # what arrives in two seconds of the feed
            m = json.loads(ws.recv(timeout=5))
            if m["type"] == "angles":
                stamps.append(time.monotonic())
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        # the simulator runs at 100 Hz: decimated to at most 60 a second, and at least 20
        assert 20 <= rate <= MAX_FEED_HZ * 1.15, rate
        last = angles[-1]
        assert set(last["joints"]) == {j.name for j in default_config().joints}
        assert all(len(v) == 3 for v in last["joints"].values())
        status = of("status", got)[-1]
        assert status["daemon"]["link"] == "up" and status["daemon_silent_s"] < 2.0
        assert status["monitor_silent_s"] < 2.0


def test_controls_reach_the_daemon_with_its_checks_and_events_come_back(running):
    with connect(running.url) as ws:
        ws.send(json.dumps({"type": "control", "id": 1,
                            "request": {"cmd": "start_trial", "subject": "D1", "trial": "gait01"}}))
        got = messages(ws, lambda g: any(m["type"] == "event" and m.get("event") == "trial_start"
                                         for m in g) and of("reply", g))
        (reply,) = of("reply", got)
        assert reply["id"] == 1 and reply["reply"]["ok"]
        ws.send(json.dumps({"type": "control", "id": 2, "request": {"cmd": "stop_trial"}}))
        got = messages(ws, lambda g: any(m["type"] == "event" and m.get("event") == "trial_stop"
                                         for m in g))
        # the daemon's own refusal comes back as its reply
        ws.send(json.dumps({"type": "control", "id": 3, "request": {"cmd": "stop_trial"}}))
        got = messages(ws, lambda g: [m for m in of("reply", g) if m["id"] == 3])
        (third,) = [m for m in of("reply", got) if m["id"] == 3]
        assert third["reply"] == {"ok": False, "error": "no trial is recording"}


@pytest.mark.parametrize("raw, says", [
    ("not json", "JSON object"),
    ("[1, 2]", "JSON object"),
    ('{"type": "shout"}', "unknown message type"),
    ('{"type": "control", "request": {"cmd": "shutdown"}}', "not offered to the browser"),
    ('{"type": "control", "request": {"cmd": "start_trial", "subject": "../x", "trial": "t1"}}',
     "not a valid subject id"),
    ('{"type": "control", "request": {"cmd": "start_trial", "subject": "S1", "trial": "=1+1"}}',
     "not a valid trial name"),
    ('{"type": "control", "id": "x", "request": {"cmd": "status"}}', "not a whole number"),
    ('{"type": "control", "request": {"cmd": "stop_trial", "at_frame": -4}}', "not a frame number"),
])
def test_a_hostile_message_gets_one_line_and_the_feed_lives_on(running, raw, says):
    with connect(running.url) as ws:
        ws.send(raw)
        got = messages(ws, lambda g: of("error", g))
        error = of("error", got)[0]["error"]
        assert says in error and "\n" not in error
        ws.send(json.dumps({"type": "control", "id": 9, "request": {"cmd": "status"}}))
        got = messages(ws, lambda g: of("reply", g) and of("angles", g))
        assert of("reply", got)[0]["reply"]["ok"]


def test_an_oversized_message_closes_that_browser_only(running):
    with connect(running.url) as ws, connect(running.url) as other:
        ws.send("x" * (64 * 1024))
        with pytest.raises(ConnectionClosed) as closed:
            for _ in range(1000):
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009   # too big
        assert messages(other, lambda g: of("angles", g))


def test_another_sites_page_and_a_wrong_path_are_refused(running):
    host, port = running.dash.address
    with pytest.raises(InvalidStatus) as err:
        connect(running.url, origin="http://evil.example:80")
    assert err.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as err:
        connect(running.url.replace("/ws", "/other"))
    assert err.value.response.status_code == 404
    with connect(running.url, origin=f"http://{host}:{port}") as ws:   # its own page
        assert messages(ws, lambda g: of("status", g))


def test_off_loopback_a_token_is_needed(tmp_path):
    r = Running(tmp_path, token="s3cret-token")   # as if bound off loopback: a token is set
    try:
        with pytest.raises(InvalidStatus) as err:
            connect(r.url)
        assert err.value.response.status_code == 403
        with pytest.raises(InvalidStatus):
            connect(r.url + "?token=wrong")
        with connect(r.url + "?token=s3cret-token") as ws:
            assert messages(ws, lambda g: of("status", g))
    finally:
        r.close()


def test_check_control_decodes_the_request_by_the_daemons_schema():
    """A browser's request is the daemon's own request type; a field the schema does not declare
    is refused in one line, as the daemon itself refuses it, and so is a command not offered."""
    assert check_control({"type": "control", "request": {
        "cmd": "start_trial", "subject": "S1", "trial": "gait01"}}) == StartTrial("S1", "gait01")
    assert check_control({"request": {"cmd": "digitize", "subject": "S1",
                                      "landmark": "VRMKnee"}}).landmark == "VRMKnee"
    with pytest.raises(MessageError, match="extra"):
        check_control({"request": {"cmd": "start_trial", "subject": "S1", "trial": "gait01",
                                   "extra": "x"}})
    with pytest.raises(MessageError, match="not offered to the browser"):
        check_control({"request": {"cmd": "shutdown"}})


@pytest.mark.processes
@pytest.mark.parametrize("listen", ["127.0.0.1:0", "0.0.0.0:0"])
def test_the_command_says_where_its_feed_is_and_stops_on_sigint(listen):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    cmd = [str(Path(sys.executable).parent / "mocaplab"), "dashboard", "--listen", listen,
           "--json-events", "--control", "none", "--bus", "tcp://127.0.0.1:9",
           "--angles", "tcp://127.0.0.1:9"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while not lines or not lines[-1].startswith("{"):
            line = proc.stdout.readline()
            assert line, f"the dashboard ended: {proc.stderr.read()}"
            lines.append(line)
        ready = json.loads(lines[-1])
        assert ready["event"] == "ready"
        url = ready["feed"].replace("0.0.0.0", "127.0.0.1")
        if listen.startswith("0.0.0.0"):
            assert "?token=" in url and any("warning" in line for line in lines)
        else:
            assert "token" not in url
        with connect(url) as ws:
            status = messages(ws, lambda g: of("status", g))[-1]
            assert status["daemon_silent_s"] is None          # no daemon there: said so
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def test_the_feeds_angles_are_the_monitors_of_the_same_frames(running):
    import numpy as np
    import zmq

    from mocaplab.acquisition.bus.messages import TOPIC_ANGLES

    sub = running.daemon.context.socket(zmq.SUB)
    sub.connect(running.monitor.publisher.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, TOPIC_ANGLES)
    published = {}
    try:
        with connect(running.url) as ws:
            got = messages(ws, lambda g: len(of("angles", g)) >= 40)
            while sub.poll(0) or len(published) < 10:
                if not sub.poll(5000):
                    break
                block = decode_angles(sub.recv_multipart())
                for k, frame in enumerate(block.frame.tolist()):
                    published[frame] = (list(block.joints), block.values[k])
    finally:
        sub.close(linger=0)
    shared = [m for m in of("angles", got) if m["frame"] in published]
    assert shared, "no frame both in the feed and on the monitor's topic"
    for m in shared:
        joints, values = published[m["frame"]]
        for j, joint in enumerate(joints):
            fed = np.array([np.nan if v is None else v for v in m["joints"][joint]])  # null: NaN
            np.testing.assert_allclose(fed, values[j], atol=6e-4, equal_nan=True)  # 1e-3 rounding


def test_a_stalled_browser_is_sent_the_newest_frame_not_a_backlog(running):
    with connect(running.url) as ws:
        messages(ws, lambda g: of("angles", g))
        time.sleep(3.0)              # the browser does not read for 3 s (a busy tab)
        newest = running.monitor.last[0]
        t0 = time.monotonic()
        before = 0
        while True:                  # read until the frame that was newest when it woke
            m = json.loads(ws.recv(timeout=10))
            if m["type"] != "angles":
                continue
            if m["frame"] >= newest:
                break
            before += 1
        # what waited in the pipes is at most the decimated stream of those 3 s, read at once
        assert before <= 3.0 * MAX_FEED_HZ * 1.2, before
        assert time.monotonic() - t0 < 2.0


def _http(port: int, method: str, path: str, **headers: str) -> tuple[int, dict, bytes]:
    """One raw HTTP request to the dashboard (http.client sends what it is told, malformed
    headers included)."""
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest(method, path, skip_host="Host" in headers)
        for k, v in headers.items():
            conn.putheader(k, v)
        conn.endheaders()
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), resp.read()
    finally:
        conn.close()


def test_off_loopback_the_page_and_its_files_need_the_token_too(tmp_path):
    r = Running(tmp_path, token="t0ken")
    try:
        port = r.dash.address[1]
        assert _http(port, "GET", "/")[0] == 403
        assert _http(port, "GET", "/static/dashboard.js")[0] == 403
        status, headers, body = _http(port, "GET", "/?token=t0ken")
        assert status == 200 and b"mocaplab live" in body
        # no cookie (a cookie would go to every service of the host): the page's own
        # references carry the token, as its feed's address does
        assert "Set-Cookie" not in headers
        assert b'src="/static/dashboard.js?token=t0ken"' in body
        assert b'href="/static/dashboard.css?token=t0ken"' in body
        assert _http(port, "GET", "/static/dashboard.js?token=t0ken")[0] == 200
        assert _http(port, "GET", "/static/dashboard.js?token=wrong")[0] == 403
        with connect(r.url + "?token=t0ken") as ws:         # as the page connects
            assert messages(ws, lambda g: of("status", g))
        assert "default-src 'self'" in headers["Content-Security-Policy"]
    finally:
        r.close()


def test_requests_are_refused_before_anything_that_can_fail(tmp_path, caplog):
    """Issue 28: a malformed Origin or path was a 500 and a traceback before the token check;
    POST, DELETE and TRACE returned the page and HEAD a body."""
    r = Running(tmp_path, token="t0ken")
    try:
        port = r.dash.address[1]
        good = f"127.0.0.1:{port}"
        for method in ("POST", "DELETE", "TRACE", "PUT", "OPTIONS"):
            status, headers, body = _http(port, method, "/?token=t0ken")
            assert status == 405 and headers["Allow"] == "GET, HEAD" and b"mocaplab" not in body
        status, headers, body = _http(port, "HEAD", "/static/dashboard.js?token=t0ken")
        assert status == 200 and body == b"" and int(headers["Content-Length"]) > 1000
        # malformed Origins and paths: one refusal each, token first, never a 500
        assert _http(port, "GET", "/", Origin="http://[::1")[0] == 403
        assert _http(port, "GET", "//[x/?token=t0ken")[0] == 404
        assert _http(port, "GET", "/?token=t0ken", Origin="http://[::1")[0] == 403
        assert _http(port, "GET", "/?token=t0ken", Origin="http://evil.example")[0] == 403
        assert _http(port, "GET", "/?token=t0ken", Origin=f"http://{good}")[0] == 200
        # a page of another name that resolves to loopback (DNS rebinding) is refused
        assert _http(port, "GET", "/?token=t0ken", Host=f"evil.example:{port}")[0] == 403
        assert _http(port, "GET", "/?" + "&".join(["a=1"] * 300) + "&token=t0ken")[0] == 403
    finally:
        r.close()
    assert "Traceback" not in caplog.text and "500" not in caplog.text


def test_listening_on_every_address_accepts_the_address_the_browser_used(tmp_path):
    """Issue 28: with --listen 0.0.0.0:P a browser using the machine's address got the page but
    its feed was refused."""
    r = Running(tmp_path, host="0.0.0.0")
    try:
        port, token = r.dash.address[1], r.dash.token
        assert token and not r.dash.loopback
        url = f"ws://127.0.0.1:{port}/ws?token={token}"
        with connect(url, origin=f"http://127.0.0.1:{port}") as ws:
            assert messages(ws, lambda g: of("status", g))
        with pytest.raises(InvalidStatus):
            connect(url, origin=f"http://evil.example:{port}").close()
        assert _http(port, "GET", f"/?token={token}", Origin=f"http://127.0.0.1:{port}")[0] == 200
    finally:
        r.close()
    from mocaplab.acquisition.services.dashboard.gate import url_host

    assert url_host("::1") == "[::1]" and url_host("10.0.0.5") == "10.0.0.5"   # printed IPv6


def test_bad_endpoints_are_refused_at_start(capsys):
    """Issue 28: --control garbage started and dropped every control message; --bus garbage was
    a traceback."""
    from mocaplab.acquisition.cli.dashboard import dashboard_command

    for option in ("--control", "--bus", "--angles"):
        assert dashboard_command([option, "garbage"]) == 2
        err = capsys.readouterr().err
        assert f"{option}: 'garbage' is not a bus address" in err and "Traceback" not in err


@pytest.mark.processes
def test_the_live_chain_with_its_dashboard_as_processes(tmp_path):
    """The chain ``demo --web`` runs: the feed, and (issue 41, item 4) each trial the recorder
    saves shown to the browser, as the chain's dashboard reads the recordings (it had no
    ``--recordings``, so the demo's page never showed a saved trial)."""
    from mocaplab.chain import Chain

    from helpers import request_to

    chain = Chain(tmp_path, parts=("simulate", "acquire", "record", "monitor", "dashboard"))
    with chain:
        assert chain.page.startswith("http://127.0.0.1:") and chain.feed.endswith("/ws")
        with connect(chain.feed) as ws:
            got = messages(ws, lambda g: len(of("angles", g)) >= 10 and any(
                m["daemon"].get("link") for m in of("status", g)))
            import zmq

            context = zmq.Context()
            try:
                assert request_to(context, chain.control, {"cmd": "start_trial",
                                                           "subject": "W1",
                                                           "trial": "squat01"})["ok"]
                # a trial of 4 s or more (the feed sends 60 angles a second at most): longer
                # than the replayed walk's 1.5 s gap of a frame-defining marker, so that the
                # trial has kinematics wherever in the replay it falls
                messages(ws, lambda g: len(of("angles", g)) >= 240, timeout_s=60)
                assert request_to(context, chain.control, {"cmd": "stop_trial"})["ok"]
            finally:
                context.destroy(linger=0)
            saved = messages(ws, lambda g: of("trial_curves", g), timeout_s=60)
        assert [m for m in of("status", got) if m["daemon"]][-1]["daemon"]["link"] == "up"
        assert of("lab", got)[0]["joints"] == [j.name for j in default_config().joints]
        curves = of("trial_curves", saved)[0]
        assert (curves["subject"], curves["trial"]) == ("W1", "squat01")
        assert (tmp_path / "recordings" / "W1_kinematics.xlsx").is_file()
        statuses = chain.stop()
    assert statuses and all(status == 0 for status in statuses.values()), statuses


def test_every_strike_is_told_to_the_browsers_though_angles_are_decimated():
    """The monitor's strikes ride on its angles messages; the dashboard decimates angles to 60
    a second but tells every strike to every browser, as an event."""
    import asyncio

    from mocaplab.acquisition.bus.angles import encode_angles
    from mocaplab.acquisition.services.dashboard.service import Dashboard

    comps = ["flexion", "abduction", "rotation"]
    messages = [encode_angles(k, k, k / 100, k, ["RKnee"], comps, np.zeros((1, 3)),
                              strikes=(("L" if k % 2 else "R", k - 3, (k - 3) / 100),))
                for k in range(5, 10)]

    class Feed:
        async def recv_multipart(self):
            if not messages:
                await asyncio.sleep(3600)
            return messages.pop(0)

    async def run():
        dash = Dashboard(bus="tcp://127.0.0.1:9", angles="tcp://127.0.0.1:9", control=None)
        queue: asyncio.Queue = asyncio.Queue()
        dash._queues = {queue}
        task = asyncio.create_task(dash._listen_angles(Feed()))
        got = [await asyncio.wait_for(queue.get(), 5) for _ in range(5)]
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        dash.requests.term()
        dash.context.term()
        return got

    got = asyncio.run(run())
    assert [(g["type"], g["side"], g["frame"]) for g in got] == [
        ("strike", "L" if k % 2 else "R", k - 3) for k in range(5, 10)]


def test_the_cycle_band_of_the_labs_walking_trials_is_sent_when_there_are_results(tmp_path):
    """With --results and a [gait] lab, a browser is sent the population's mean and SD over the
    gait cycle (population.xlsx's cycles_<type>) to draw each last cycle against."""
    from mocaplab.acquisition.services.dashboard.service import Dashboard
    from mocaplab.processing.config import parse_config
    from mocaplab.processing.formats.xlsx import SheetWriter

    lab = parse_config('[gait]\npelvis = "Pelvis"\n', source="lab.toml", base=default_config())
    pct = np.arange(101.0)
    mean, sd = 30 + 20 * np.sin(pct / 16), np.full(101, 4.0)
    w = SheetWriter()
    w.numeric_sheet("cycles_gait", ["percent", "RKnee_flexion_mean", "RKnee_flexion_sd",
                                    "RKnee_flexion_n"], np.column_stack([pct, mean, sd,
                                                                         np.full(101, 5.0)]))
    w.save(tmp_path / "population.xlsx")
    kept = {}
    for results in (tmp_path, tmp_path / "none"):
        dash = Dashboard(bus="tcp://127.0.0.1:9", angles="tcp://127.0.0.1:9", control=None,
                         config=lab, results=results)
        try:
            kept[results] = dash.cycle_bands()
        finally:
            dash.requests.term()
            dash.context.term()
    got = kept[tmp_path]
    assert got["type"] == "cycle_bands" and got["trial_type"] == "gait"
    assert list(got["bands"]) == ["RKnee_flexion"]
    np.testing.assert_allclose(got["bands"]["RKnee_flexion"]["mean"], np.round(mean, 3))
    assert kept[tmp_path / "none"] is None


def test_two_host_or_origin_headers_are_refused_in_one_line(tmp_path):
    """Issue 39, item 14: a request with two ``Host`` headers was answered 500 with a traceback
    in the log; it is a 400 of one line, and the dashboard serves on."""
    import http.client

    r = Running(tmp_path)
    try:
        port = r.dash.address[1]
        for name, values in (("Host", (f"127.0.0.1:{port}", "evil.example")),
                             ("Origin", (f"http://127.0.0.1:{port}", "http://evil.example"))):
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
            try:
                conn.putrequest("GET", "/", skip_host=name == "Host")
                if name == "Origin":
                    conn.putheader("Host", f"127.0.0.1:{port}")
                for v in values:
                    conn.putheader(name, v)
                conn.endheaders()
                resp = conn.getresponse()
                body = resp.read()
            finally:
                conn.close()
            assert resp.status == 400 and body.count(b"\n") == 1, (name, resp.status, body)
        assert _http(port, "GET", "/")[0] == 200            # and it serves on
    finally:
        r.close()


def test_every_message_to_the_page_is_strict_json():
    """Issue 39, item 21: a saved walk's ``gvs_deg``/``gps`` of 1e308 squared went out as
    ``Infinity``, which a browser's ``JSON.parse`` refuses; a non-finite number is null. Parsed
    here as strictly as a browser does (Python's own reader would take ``Infinity``)."""
    import json
    import math

    from mocaplab.acquisition.services.dashboard.service import page_json

    def strict(text: str):
        def refuse(name):
            raise ValueError(f"{name} is not JSON")
        return json.loads(text, parse_constant=refuse)

    message = {"type": "cycles", "gps": 1e308 * 10, "gvs_deg": [1.0, float("nan"), -math.inf],
               "bands": [{"mean": [0.5, float("inf")]}], "n": 3, "name": "gait01"}
    got = strict(page_json(message))
    assert got == {"type": "cycles", "gps": None, "gvs_deg": [1.0, None, None],
                   "bands": [{"mean": [0.5, None]}], "n": 3, "name": "gait01"}
    assert strict(page_json({"a": [1.5, 2]})) == {"a": [1.5, 2]}


def test_angles_after_a_tracker_restart_reach_the_browser():
    """Issue 39, item 2: after a tracker restart (its frames numbered from 0 again) the dashboard
    dropped every frame at or below the highest seen before, showing "the feed has stopped" for
    minutes while angles flowed. A new count is just the newest angles."""
    import asyncio

    from mocaplab.acquisition.bus.angles import encode_angles
    from mocaplab.acquisition.services.dashboard.service import Dashboard

    comps = ["flexion", "abduction", "rotation"]
    numbers = [500, 501, 502, 0, 1, 2]                      # the tracker restarted after 502
    messages = [encode_angles(k, k, k / 100, k, ["RKnee"], comps, np.full((1, 3), float(k)))
                for k in numbers]

    class Feed:
        async def recv_multipart(self):
            if not messages:
                await asyncio.sleep(3600)
            return messages.pop(0)

    class Browser:
        def __init__(self):
            self.frames: list[int] = []

        async def send(self, text):
            self.frames.append(json.loads(text)["frame"])
            if self.frames[-1] == numbers[-1]:
                raise asyncio.CancelledError

    async def run():
        dash = Dashboard(bus="tcp://127.0.0.1:9", angles="tcp://127.0.0.1:9", control=None)
        browser = Browser()
        feed = asyncio.create_task(dash._listen_angles(Feed()))
        sender = asyncio.create_task(dash._send_angles(browser))
        try:
            await asyncio.wait_for(asyncio.gather(sender, return_exceptions=True), 10)
        finally:
            feed.cancel()
            await asyncio.gather(feed, return_exceptions=True)
            dash.requests.term()
            dash.context.term()
        return browser.frames

    frames = asyncio.run(run())
    assert frames[-1] == 2, frames


def test_a_band_with_a_text_cell_is_left_out_and_the_others_are_sent(tmp_path):
    """Issue 39, item 7: one text cell in ``population.xlsx``'s ``cycles_<type>`` raised inside
    the feed and closed every browser's WebSocket (1011); the band it is in is left out, with
    its reason in the log, and the others are read."""
    from mocaplab.acquisition.services.dashboard.saved import cycle_bands_message
    from mocaplab.processing.formats.results import band_columns

    from helpers import write_rows_workbook

    cols = [c for j in ("RKnee", "LKnee") for c in band_columns(f"{j}_flexion")]
    rows = [["percent", *cols]] + [[float(p), *[float(p) / 10] * len(cols)] for p in range(101)]
    rows[40][1] = "n/a"                                     # RKnee's mean, row 41
    write_rows_workbook(tmp_path / "population.xlsx", {"cycles_gait": rows})
    message = cycle_bands_message(tmp_path, "gait", ["RKnee", "LKnee"])
    assert message is not None and set(message["bands"]) == {"LKnee_flexion"}
    assert message["bands"]["LKnee_flexion"]["mean"][50] == 5.0


def test_the_dashboard_stops_at_once_with_a_browser_keeping_its_connection(tmp_path):
    """Issue 39, item 23: with a browser holding a keep-alive connection (the page fetched, the
    connection left open), SIGINT took the dashboard 10 s, the handshake timeout of that idle
    connection. It closes every connection and ends, in half a second (asserted here: within 5 s,
    where it took 10)."""
    import http.client

    r = Running(tmp_path)
    port = r.dash.address[1]
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", "/")
        resp = conn.getresponse()
        assert resp.status == 200 and resp.read()
        serving = r.threads[-1]
        r.loop.call_soon_threadsafe(r.stop.set)
        serving.join(5.0)
        assert not serving.is_alive(), "the dashboard still serving 5 s after it was stopped"
    finally:
        conn.close()
        r.close()

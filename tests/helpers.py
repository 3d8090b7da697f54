"""Small helpers of the tests: workbooks, sample frames, control requests, a recorder thread,
waiting on events."""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from openpyxl import Workbook

from mocaplab.acquisition.protocol.frame import BodyState, Frame


def write_rows_workbook(path: Path, sheets: dict[str, list[list]]) -> Path:
    """A workbook with the given sheets of raw rows (anything openpyxl accepts)."""
    wb = Workbook()
    wb.remove(wb.active)
    for name, rows in sheets.items():
        ws = wb.create_sheet(name)
        for row in rows:
            ws.append(row)
    wb.save(path)
    return path


def loop_daemon(journal_dir: Path, *, tracker_cls=None, **settings):
    """An acquisition daemon tracking the simulator's device (its tools preloaded) over loop://,
    polling, on ephemeral loopback ports; started, not yet waited for."""
    from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
    from mocaplab.acquisition.tracker.driver import Tracker

    tracker_cls = tracker_cls or Tracker
    from mocaplab.acquisition.tracker.transport import LoopTransport
    from mocaplab.simulators.device import Device, DeviceSettings
    from mocaplab.simulators.library import build_scene
    from mocaplab.simulators.session import Session

    scene = build_scene(None, None, None, None)[0]
    device = Device(scene, settings=DeviceSettings(preloaded=True))
    counts = {name: len(g) for name, g in zip(scene.names, scene.geometry)}
    tracker = tracker_cls(LoopTransport(Session(device)),
                          tracker_settings(stream=False, marker_counts=counts))
    return Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                          journal_dir=journal_dir, **settings)).start()


def request_to(context, endpoint: str, payload: dict | bytes, *, timeout_s: float = 5.0,
               curve=None) -> dict:
    """One request, as any JSON (or bytes) a test may send, to a daemon's control socket, and
    its reply as JSON: the tests' own way to send what the typed client never would."""
    from mocaplab.acquisition.bus.client import exchange

    raw = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
    return json.loads(exchange(context, endpoint, raw, timeout_s=timeout_s, curve=curve))


def control_request(daemon, payload) -> dict:
    """One request to a running daemon's control socket, and its decoded reply."""
    return request_to(daemon.context, daemon.control_endpoint, payload)


@contextlib.contextmanager
def running_recorder(daemon, out_dir: Path, recorder_cls=None, **kw):
    """A recorder of ``daemon``'s bus running in a thread of this process, yielded once its
    subscription receives; stopped on exit. ``rec.saved_count(n)`` waits until ``n`` trials are
    saved, ``rec.landmark_saved`` is set when a landmark is."""
    from mocaplab.acquisition.services.recorder.service import Recorder
    from mocaplab.processing.config import default_config

    saved = threading.Condition()
    landmark = threading.Event()

    def on_saved(*_):
        with saved:
            saved.notify_all()

    rec = (recorder_cls or Recorder)(daemon.publisher.endpoint, out_dir, default_config(),
                                     context=daemon.context, on_saved=on_saved,
                                     on_landmark=lambda *_: landmark.set(), **kw)

    def saved_count(n: int, timeout_s: float = 30.0) -> None:
        with saved:
            assert saved.wait_for(lambda: len(rec.saved) >= n, timeout_s), \
                f"{len(rec.saved)} trial(s) saved within {timeout_s:g} s, {n} expected"

    rec.saved_count, rec.landmark_saved = saved_count, landmark
    stop = threading.Event()
    t = threading.Thread(target=rec.run, args=(stop,))
    t.start()
    try:
        assert rec.subscriber.joined.wait(10), "the recorder received nothing from the bus"
        yield rec
    finally:
        stop.set()
        t.join(timeout=30)
        assert not t.is_alive(), "the recorder thread did not stop"
        rec.close()


def receive(endpoint: str, *, context, topics=(b"frame.",), until=None, count: int = 1,
            timeout_s: float = 20.0) -> list:
    """Subscribe to ``endpoint`` and return the first ``count`` messages (of ``topics``) for
    which ``until(msg)`` holds: waiting on the stream itself, never on the clock."""
    from mocaplab.acquisition.bus.sockets import Subscriber

    sub = Subscriber(endpoint, tuple(topics), context=context)
    got: list = []
    deadline = time.monotonic() + timeout_s
    try:
        while len(got) < count:
            msg = sub.receive_until(until or (lambda m: True), deadline - time.monotonic())
            assert msg is not None, (f"{len(got)} of {count} messages from {endpoint} within "
                                     f"{timeout_s:g} s")
            got.append(msg)
    finally:
        sub.close()
    return got


def subscribed(publisher, subscriber, timeout_s: float = 10.0):
    """The handshake ZeroMQ leaves to its users: publish ``status`` probes until ``subscriber``
    receives one (its subscription has reached the publisher); the probe received. Probes are
    status messages, so frame sequence numbers are untouched."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publisher.send(encode_json(b"status.", publisher.next_seq(b"status."),
                                   {"link": "up", "probe": True}))
        msg = subscriber.receive(timeout_s=0.05)
        if msg is not None:
            return msg
    raise AssertionError(f"the subscription did not reach the publisher within {timeout_s:g} s")


def frames(endpoint: str, count: int, *, context, timeout_s: float = 20.0) -> list:
    """The next ``count`` frames published on ``endpoint``."""
    return [m.frame for m in receive(endpoint, context=context, count=count, timeout_s=timeout_s)]


def status_where(endpoint: str, condition, *, context, timeout_s: float = 30.0) -> dict:
    """The first status tick (published at least once a second) whose header satisfies
    ``condition``."""
    return receive(endpoint, context=context, topics=(b"status.",),
                   until=lambda m: condition(m.header), timeout_s=timeout_s)[0].header


def frames_of(parts: list[bytes]) -> dict:
    """A frame message's frames by their sequence numbers (a message may hold several)."""
    from mocaplab.acquisition.bus.messages import decode_frames

    seq, block = decode_frames(parts)
    return {seq + i: f for i, f in enumerate(block.frames())}


def journal_frames_of_trial(journal: Path, subject: str) -> list:
    """The frames a daemon journaled between the start and stop events of ``subject``'s trial
    (the ground truth of what the tracker delivered)."""
    from mocaplab.acquisition.bus.journal import read_journal
    from mocaplab.acquisition.bus.messages import TOPIC_FRAME, header_of

    events, frames = [], {}
    for parts in read_journal(journal):
        h = header_of(parts)
        if parts[0] == TOPIC_FRAME:
            frames.update(frames_of(parts))
        elif h.get("event") in ("trial_start", "trial_stop") and h.get("subject") == subject:
            events.append(h["frame_seq"])
    first, last = events[0], events[1]
    return [frames[s] for s in range(first + 1, last + 1)]


def sample_frame(rng, number=7, n_bodies=3, gap=False):
    bodies = []
    for i in range(n_bodies):
        visible = i != 1
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        markers = rng.uniform(-1000, 1000, (4, 3))
        markers[rng.random(4) < 0.3] = np.nan
        bodies.append(BodyState(f"B{i}", i + 1, "visible" if visible else "missing",
                                q if visible else np.full(4, np.nan),
                                rng.uniform(-500, 500, 3) if visible else np.full(3, np.nan),
                                0.2 if visible else float("nan"), 0x31, markers))
    return Frame(number, number / 100.0, 123456789, 1_700_000_000_000_000_000, tuple(bodies),
                 rng.uniform(-1, 1, (2, 3)), 0x40, gap, {"VX": rng.uniform(-1, 1, 3)})


def same_frame(a, b):
    assert (a.frame_number, a.t_device_s, a.t_host_ns, a.t_wall_ns, a.gap, a.system_status) == \
        (b.frame_number, b.t_device_s, b.t_host_ns, b.t_wall_ns, b.gap, b.system_status)
    for x, y in zip(a.bodies, b.bodies, strict=True):
        assert (x.name, x.handle, x.status, x.port_status) == (y.name, y.handle, y.status,
                                                               y.port_status)
        for f in ("quaternion", "translation_mm", "markers_mm"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
        assert x.fit_error_mm == y.fit_error_mm or (np.isnan(x.fit_error_mm)
                                                    and np.isnan(y.fit_error_mm))
    np.testing.assert_array_equal(a.strays_mm, b.strays_mm)
    assert a.virtual_mm.keys() == b.virtual_mm.keys()


def fuzz_json(rng, depth: int = 0):
    """A random JSON value, leaning to the control protocol's own keys and commands."""
    kind = rng.randrange(7 if depth < 4 else 4)
    if kind == 0:
        return rng.choice([None, True, False, 0, -1, 2**70, 1e308, "", "cmd"])
    if kind == 1:
        return rng.uniform(-1e9, 1e9)
    if kind == 2:
        return "".join(chr(rng.randrange(1, 0x2FFF)) for _ in range(rng.randrange(20)))
    if kind == 3:
        return rng.choice(["status", "start_trial", "stop_trial", "digitize", "report"])
    if kind == 4:
        return [fuzz_json(rng, depth + 1) for _ in range(rng.randrange(4))]
    keys = ["cmd", "subject", "trial", "at_frame", "class", "id", "received", "lost",
            "landmark", "x"]
    return {rng.choice(keys): fuzz_json(rng, depth + 1) for _ in range(rng.randrange(5))}


def fuzz_request(rng, i: int) -> list[bytes]:
    """The ``i``-th fuzzed control request, as message parts: random bytes, random framing,
    random JSON, deep nesting, or a request around the size limit, in turn."""
    from mocaplab.acquisition.bus.schema import MAX_REQUEST

    kind = i % 5
    if kind == 0:
        return [rng.randbytes(rng.randrange(1, 2000))]
    if kind == 1:
        return [rng.randbytes(rng.randrange(0, 50)) for _ in range(rng.randrange(2, 5))]
    if kind == 2:
        return [json.dumps(fuzz_json(rng)).encode()]
    if kind == 3:
        return [rng.choice([b"[", b'{"a":']) * rng.randrange(100, 20_000)]
    size = rng.randrange(MAX_REQUEST - 40, MAX_REQUEST + 40)
    return [b'{"cmd": "status", "pad": "' + b"x" * size + b'"}']


class DashboardChain:
    """A daemon (over loop://), a monitor publishing angles and a dashboard, in this process;
    ``url`` is the feed's address, ``close()`` stops them all."""

    def __init__(self, tmp_path, **dashboard) -> None:
        self.daemon = loop_daemon(tmp_path / "journal")
        assert self.daemon.wait_ready(10)
        from mocaplab.acquisition.services.dashboard.service import Dashboard
        from mocaplab.acquisition.services.monitor.service import Monitor
        from mocaplab.processing.config import default_config

        self.monitor = Monitor(self.daemon.publisher.endpoint, default_config(),
                               publish="tcp://127.0.0.1:*", context=self.daemon.context)
        self.stop_monitor = threading.Event()
        self.threads = [threading.Thread(target=self.monitor.run, args=(self.stop_monitor,))]
        self.loop = asyncio.new_event_loop()
        # the dashboard's blocking work (control requests, saved trials) runs in the loop's
        # executor: its threads started here, at once, so that a chain shared by a module's
        # tests never starts one inside a test, which the leak check would take for the test's
        self.executor = ThreadPoolExecutor(max_workers=4, thread_name_prefix="dashboard-chain")
        started = threading.Barrier(5)
        for _ in range(4):
            self.executor.submit(started.wait)
        started.wait(10)
        self.loop.set_default_executor(self.executor)
        self.dash = Dashboard(bus=self.daemon.publisher.endpoint,
                              angles=self.monitor.publisher.endpoint,
                              control=self.daemon.control_endpoint, port=0, **dashboard)
        self.stop = asyncio.Event()
        self.threads.append(threading.Thread(target=self.loop.run_until_complete,
                                             args=(self.dash.serve(self.stop),)))
        for t in self.threads:
            t.start()
        ready = threading.Event()
        self.loop.call_soon_threadsafe(lambda: asyncio.ensure_future(self._flag(ready)))
        assert ready.wait(20), "the dashboard did not start"
        host, port = self.dash.address
        self.url = f"ws://{host}:{port}/ws"

    async def _flag(self, ready: threading.Event) -> None:
        await self.dash.ready.wait()
        ready.set()

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.stop.set)
        self.stop_monitor.set()
        for t in self.threads:
            t.join(30)
        self.loop.close()
        self.executor.shutdown(wait=True)
        self.monitor.close()
        self.daemon.stop()


def workbook_cells(path: Path) -> dict[str, list[tuple]]:
    """Every sheet of a workbook, in order, as its rows of values, read by openpyxl (not by
    mocaplab's own reader)."""
    from openpyxl import load_workbook

    wb = load_workbook(path, read_only=True, data_only=False)
    try:
        return {ws.title: [tuple(row) for row in ws.iter_rows(values_only=True)]
                for ws in wb.worksheets}
    finally:
        wb.close()


def assert_same_workbooks(got: Path, want: Path) -> None:
    """``got`` holds the sheets of ``want``, in its order, cell for cell (floats to the bit)."""
    a, b = workbook_cells(got), workbook_cells(want)
    assert list(a) == list(b), f"{got.name}: sheets {list(a)}, {want.name}: {list(b)}"
    for sheet, rows in b.items():
        assert len(a[sheet]) == len(rows), f"sheet {sheet!r}: {len(a[sheet])} rows, {len(rows)} wanted"
        for r, (x, y) in enumerate(zip(a[sheet], rows), start=1):
            assert x == y, f"sheet {sheet!r}, row {r}: {x!r} != {y!r}"


def encode_json(topic: bytes, seq: int, payload: dict) -> list[bytes]:
    """A ``status.`` or ``event.`` message of any payload, as a test forges one: the header
    carries it (the daemon's own are typed, ``bus.schema``)."""
    return [topic, json.dumps({"v": 2, "seq": seq, **payload}, separators=(",", ":")).encode()]


def tracker_settings(**fields):
    """``TrackerSettings`` from one flat list of fields, each put in the part that declares it
    (the common settings, or the NDI driver's)."""
    import dataclasses

    from mocaplab.acquisition.tracker.backend import NdiSettings, TrackerSettings

    ndi = {f.name for f in dataclasses.fields(NdiSettings)}
    own = {k: v for k, v in fields.items() if k in ndi}
    return TrackerSettings(**{k: v for k, v in fields.items() if k not in ndi},
                           ndi=NdiSettings(**own))


def decode_frame(parts: list[bytes], header: dict | None = None) -> tuple[int, Frame]:
    """``(seq, Frame)`` of a one-frame ``frame.`` message (the tests' reading of what the
    daemon's bus and journal carry: the product decodes whole blocks)."""
    from mocaplab.acquisition.bus.messages import decode_frames

    seq, block = decode_frames(parts, header)
    assert len(block) == 1, f"frame message {seq} holds {len(block)} frames, not one"
    return seq, block.frames()[0]


def to_local(rotation: np.ndarray, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Lab points ``(n, k, 3)`` into body coordinates ``R^T (p - o)``: the inverse of
    ``rigid.to_lab``, which the product needs only one way."""
    return np.einsum("nji,nkj->nki", rotation, points - origin[:, None, :])


def wait_for(condition, what: str, timeout_s: float = 30.0):
    """Poll ``condition`` (a process's state, a log line, a file) until it holds, and return
    what it gave; fail naming ``what``. Waiting on the state itself, never on a fixed sleep."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = condition()
        if got:
            return got
        time.sleep(0.01)
    raise AssertionError(f"not {what} within {timeout_s:g} s")


def trial_written(recorder, timeout_s: float, **match) -> dict:
    """A recorder process's announcement (``--json-events``) that a trial is in its workbook:
    ``saved``, or ``failed`` when it has no kinematics (a short trial of the simulator's
    built-in walk can fall in its gap of a frame-defining marker, RFA); its frames are written
    either way."""
    return recorder.wait_announcement(("saved", "failed"), timeout_s, **match)

"""Small helpers of the tests: workbooks, sample frames, control requests, a recorder thread,
waiting on events."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

import numpy as np
from openpyxl import Workbook

from mocaplab.acquisition.frame import BodyState, Frame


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


def control_request(daemon, payload) -> dict:
    """One request to a running daemon's control socket, and its decoded reply."""
    from mocaplab.acquisition.control import request

    return request(daemon.context, daemon.control_endpoint, payload)


@contextlib.contextmanager
def running_recorder(daemon, out_dir: Path, recorder_cls=None, **kw):
    """A recorder of ``daemon``'s bus running in a thread of this process; stopped on exit."""
    from mocaplab.acquisition.recorder import Recorder
    from mocaplab.processing.config import default_config

    rec = (recorder_cls or Recorder)(daemon.publisher.endpoint, out_dir, default_config(),
                                     context=daemon.context, **kw)
    stop = threading.Event()
    t = threading.Thread(target=rec.run, args=(stop,))
    t.start()
    try:
        yield rec
    finally:
        stop.set()
        t.join(timeout=30)
        rec.subscriber.sock.close(linger=0)


def wait_until(condition, timeout_s: float, step_s: float = 0.05) -> bool:
    """Poll ``condition()`` until it is true or ``timeout_s`` passes; its last value."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(step_s)
    return bool(condition())


def journal_frames_of_trial(journal: Path, subject: str) -> list:
    """The frames a daemon journaled between the start and stop events of ``subject``'s trial
    (the ground truth of what the tracker delivered)."""
    from mocaplab.acquisition.bus import TOPIC_FRAME, decode_frame, header_of
    from mocaplab.acquisition.journal import read_journal

    events, frames = [], {}
    for parts in read_journal(journal):
        h = header_of(parts)
        if parts[0] == TOPIC_FRAME:
            frames[h["seq"]] = decode_frame(parts)[1]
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

"""Small helpers of the tests: workbooks, control requests, a recorder thread, waiting."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

from openpyxl import Workbook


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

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
    from acquisition.control import request

    return request(daemon.context, daemon.control_endpoint, payload)


@contextlib.contextmanager
def running_recorder(daemon, out_dir: Path, recorder_cls=None, **kw):
    """A recorder of ``daemon``'s bus running in a thread of this process; stopped on exit."""
    from acquisition.recorder import Recorder
    from processing.config import default_config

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

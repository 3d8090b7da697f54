"""Small builders of workbooks for the tests."""

from __future__ import annotations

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
    import json

    import zmq

    sock = daemon.context.socket(zmq.REQ)
    sock.linger = 0
    sock.connect(daemon.control_endpoint)
    try:
        sock.send(payload if isinstance(payload, bytes) else json.dumps(payload).encode())
        assert sock.poll(5000), "no reply from the control socket"
        return json.loads(sock.recv())
    finally:
        sock.close()

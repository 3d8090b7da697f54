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
    from acquisition.control import request

    return request(daemon.context, daemon.control_endpoint, payload)

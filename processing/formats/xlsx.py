"""Writing workbooks and CSV safely: atomic replacement and no text that a spreadsheet would run.

openpyxl's write-only mode streams rows; every file is written to a temporary name in the target
folder and moved over the target only when complete, so a crash never leaves half a workbook.
"""

from __future__ import annotations

import math
import os
import re
import stat
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r", "\n")
ILLEGAL_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff\ud800-\udfff]")


def ooxml_escape(value: str) -> str:
    """``value`` with each character XML 1.0 cannot hold (control characters, lone surrogates)
    in the OOXML ``_xHHHH_`` form, which Excel and mocaplab's reader turn back into it: one
    subject's odd text is kept, and never stops a workbook from being written."""
    return ILLEGAL_XML.sub(lambda m: f"_x{ord(m.group()):04X}_", value)


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def safe_text(value: str) -> str:
    """Text that no spreadsheet reads as a formula: a leading ``= + - @`` or control character is
    escaped with an apostrophe (OWASP's advice for CSV and spreadsheet injection)."""
    value = ooxml_escape(value)
    if value and value.startswith(FORMULA_PREFIXES):
        return "'" + value
    return value


def cell(value: Any) -> Any:
    """A value as written to a cell: NaN and None blank, numpy scalars as Python, text made safe."""
    if value is None:
        return None
    if isinstance(value, str):
        return safe_text(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return None if math.isnan(f) or math.isinf(f) else f
    return safe_text(str(value))


def regular_file_size(path: Path) -> int:
    """The size of ``path`` if it is a regular file (a link is followed); ``OSError`` if it
    cannot be seen, ``ValueError`` for a device, a FIFO, a socket or a folder, which a reader
    would read for ever or wait on (a link to ``/dev/zero`` named ``.xlsx``)."""
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise ValueError("not a regular file (a device, a FIFO, a socket or a folder); only "
                         "files are read")
    return st.st_size


@contextmanager
def atomic_path(target: str | Path, suffix: str) -> Iterator[Path]:
    """A temporary path beside ``target`` that replaces it on success and vanishes on failure."""
    target = Path(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _file_mode())  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


class SheetWriter:
    """Rows appended to a write-only workbook, every value passed through :func:`cell`."""

    def __init__(self) -> None:
        from openpyxl import Workbook  # here: a process that only reads never pays for it

        self.workbook = Workbook(write_only=True)

    def sheet(self, title: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
        ws = self.workbook.create_sheet(title=title)
        ws.append([cell(h) for h in header])
        for row in rows:
            ws.append([cell(v) for v in row])

    def numeric_sheet(self, title: str, header: Sequence[str], data: np.ndarray) -> None:
        """A sheet of numbers ``(n_rows, n_cols)``; NaN cells are left blank."""
        ws = self.workbook.create_sheet(title=title)
        ws.append([cell(h) for h in header])
        arr = np.asarray(data, dtype=float)
        obj = arr.astype(object)
        obj[~np.isfinite(arr)] = None
        for row in obj.tolist():
            ws.append(row)

    def save(self, path: str | Path) -> None:
        with atomic_path(path, ".xlsx") as tmp:
            self.workbook.save(tmp)

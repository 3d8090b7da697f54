"""What an ``.xlsx`` file may hold before any of it is parsed.

A workbook is a zip of XML parts; the reader (python-calamine) inflates the parts it needs and
builds each sheet as a dense grid from its first to its last cell. Three cheap checks keep a
hostile or broken file from costing more than its share, before the reader sees it:

- the parts' declared uncompressed sizes add up to at most the lab's ``limits.max_workbook_mb``;
- no large part is compressed more than :data:`MAX_RATIO` to 1 (a zip bomb);
- a sheet's extent (its last row times its last column, read from the cell references of its
  XML, streamed) is at most :data:`CELLS_PER_MB` cells per MB of that limit: one value at
  ``XFD1048576`` would otherwise make the reader allocate some 550 GB and abort the process.

Every refusal is a :class:`~mocaplab.shared.errors.WorkbookError` naming the file, and the
sheet where there is one; a sheet too large is a
:class:`~mocaplab.shared.errors.TrialError`, so a subject's other trials are still read.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from xml.etree import ElementTree

from mocaplab.shared.errors import TrialError, WorkbookError

MAX_RATIO = 1000          # compression ratio refused for a part over RATIO_FROM_BYTES
RATIO_FROM_BYTES = 10_000_000
MAX_PARTS = 10_000
CELLS_PER_MB = 60_000     # 500 MB allows 30 million cells (a 10-minute, 400 Hz, 80-column trial)
_CELL_REF = re.compile(rb'<(?:\w+:)?c\b[^>]*?\br="([A-Z]{1,3})([0-9]{1,7})"')
# A cell reference beyond column JZ (270) or a cell or row reference beyond row 99,999: none in
# an ordinary sheet, so one pass that finds nothing bounds the sheet by 99,999 x 270 cells
# without reading every reference; only a sheet with one is read reference by reference.
_FAR_REF = re.compile(rb'r="(?:(?:[K-Z][A-Z]|[A-Z]{3})[0-9]|[A-Z]{0,3}[0-9]{6})')
_NEAR_ROWS, _NEAR_COLS = 99_999, 270
_ROW_REF = re.compile(rb'<(?:\w+:)?row\b[^>]*?\br="([0-9]{1,7})"')
_FORMULA = re.compile(rb'<(?:\w+:)?c\b[^>]*?\br="([A-Z]{1,3})([0-9]{1,7})"[^>]*>\s*'
                      rb'<(?:\w+:)?f\b[^>]*?(?:/>|>([^<]*)<)')
# A formula in a cell with no reference (the cells of a row may go without one): where it stands
# is not known without counting cells, and no sheet mocaplab reads should hold a formula at all.
_FORMULA_NO_REF = re.compile(rb'<(?:\w+:)?c\b(?:(?!\br=)[^>])*>\s*<(?:\w+:)?f\b')
_NS_REL = "{http://schemas.openxmlformats.org/officeDocument/2006/relationships}id"
_CHUNK = 1 << 20


def check_zip(path: Path, *, max_mb: float) -> None:
    """Refuse a workbook whose parts would inflate past ``max_mb`` or look like a zip bomb."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (OSError, zipfile.BadZipFile, ValueError) as exc:
        raise WorkbookError(f"cannot read: {exc}", path=str(path)) from None
    if len(infos) > MAX_PARTS:
        raise WorkbookError(f"holds {len(infos)} zip parts, more than a workbook has",
                            path=str(path))
    total = sum(i.file_size for i in infos)
    if total > max_mb * 1e6:
        raise WorkbookError(f"workbook content is {total / 1e6:.0f} MB, above the limit of "
                            f"{max_mb:g} MB (limits.max_workbook_mb)", path=str(path))
    for i in infos:
        if i.file_size > RATIO_FROM_BYTES and i.file_size > MAX_RATIO * max(1, i.compress_size):
            raise WorkbookError(f"part {i.filename!r} inflates {i.file_size / 1e6:.0f} MB from "
                                f"{i.compress_size / 1e3:.0f} kB: refused as a zip bomb",
                                path=str(path))


def _sheet_parts(zf: zipfile.ZipFile) -> dict[str, str]:
    """Sheet name -> its XML part, from ``xl/workbook.xml`` and its relationships."""
    try:
        book = ElementTree.fromstring(zf.read("xl/workbook.xml"))
        rels = ElementTree.fromstring(zf.read("xl/_rels/workbook.xml.rels"))
    except (KeyError, ElementTree.ParseError):
        return {}
    targets = {r.get("Id"): r.get("Target", "") for r in rels}
    out: dict[str, str] = {}
    for sheet in book.iter():
        name = sheet.get("name")
        if sheet.tag.endswith("}sheet") and name is not None:
            target = targets.get(sheet.get(_NS_REL), "")
            target = target.lstrip("/") if target.startswith("/") else f"xl/{target}"
            out[name] = target
    return out


def _column_number(letters: bytes) -> int:
    n = 0
    for ch in letters:
        n = n * 26 + (ch - 64)
    return n


class SheetGuard:
    """The extent check of one workbook's sheets, done before the reader builds each one."""

    def __init__(self, path: Path, *, max_mb: float) -> None:
        self.path = path
        self.max_cells = int(max_mb * CELLS_PER_MB)
        self.max_bytes = int(max_mb * 1e6)
        self._formulas: dict[str, dict[tuple[int, int], str]] = {}
        try:
            with zipfile.ZipFile(path) as zf:
                self.parts = _sheet_parts(zf)
        except (OSError, zipfile.BadZipFile, ValueError):
            self.parts = {}           # not a zip (a legacy .xls): its format caps the extent

    def _scan(self, sheet: str, part: str, *, exact: bool):
        """Stream the sheet's XML once: ``(far, rows, cols, formulas)``. ``formulas`` are its
        formula cells; with ``exact``, ``rows`` and ``cols`` are its last row and column; else
        ``far`` says whether any reference lies beyond 99,999 x 270."""
        rows = cols = 0
        far = False
        formulas: dict[tuple[int, int], str] = {}
        read = 0
        tail = b""
        try:
            with zipfile.ZipFile(self.path) as zf, zf.open(part) as fh:
                while chunk := fh.read(_CHUNK):
                    read += len(chunk)
                    if read > self.max_bytes:
                        raise WorkbookError("sheet inflates past limits.max_workbook_mb",
                                            path=str(self.path), sheet=sheet)
                    data = tail + chunk
                    if b"<f" in data:
                        if _FORMULA_NO_REF.search(data):
                            raise WorkbookError("holds a formula in a cell without a reference; "
                                                "a recorded sheet holds values",
                                                path=str(self.path), sheet=sheet)
                        for m in _FORMULA.finditer(data):
                            key = (int(m.group(2)) - 1, _column_number(m.group(1)) - 1)
                            formulas[key] = (m.group(3) or b"").decode("utf-8", "replace")
                    if exact:
                        for m in _CELL_REF.finditer(data):
                            cols = max(cols, _column_number(m.group(1)))
                            rows = max(rows, int(m.group(2)))
                        for m in _ROW_REF.finditer(data):
                            rows = max(rows, int(m.group(1)))
                    elif not far:
                        far = _FAR_REF.search(data) is not None
                    tail = data[-512:]
        except (KeyError, OSError, zipfile.BadZipFile, ValueError) as exc:
            raise WorkbookError(f"cannot read sheet ({exc})", path=str(self.path),
                                sheet=sheet) from None
        return far, rows, cols, formulas

    def check(self, sheet: str) -> None:
        """Refuse ``sheet`` when its last row times its last column exceeds the allowance; note
        its formula cells for :meth:`formulas` on the way (one pass over the XML)."""
        part = self.parts.get(sheet)
        if part is None:
            return
        quick = _NEAR_ROWS * _NEAR_COLS <= self.max_cells
        far, rows, cols, self._formulas[sheet] = self._scan(sheet, part, exact=not quick)
        if quick and not far:
            return                             # nothing far: within 99,999 x 270 cells
        if quick:
            _, rows, cols, _ = self._scan(sheet, part, exact=True)
        if rows * cols > self.max_cells:
            raise TrialError(f"sheet spans {rows:,} rows by {cols:,} columns "
                             f"({rows * cols:,} cells), more than the {self.max_cells:,} cells "
                             f"limits.max_workbook_mb allows; a value far from the data (a stray "
                             f"cell) does this", path=str(self.path), sheet=sheet)

    def formulas(self, sheet: str) -> dict[tuple[int, int], str]:
        """The sheet's formula cells, ``(row, column)`` 0-based -> the formula's text (empty for
        a shared formula's followers), as :meth:`check` found them: a recorded sheet holds
        values, and a formula is either a mistake or an attempt to make a spreadsheet run
        something."""
        if sheet in self.parts and sheet not in self._formulas:
            self.check(sheet)
        return self._formulas.get(sheet, {})

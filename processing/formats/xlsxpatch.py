"""Sheets added to (or replaced in) an existing workbook without rewriting the others.

A recorded session adds one trial after another to the subject's workbook. Rewriting the whole
workbook for each new trial makes every save slower than the one before it (and no workbook
library adds a sheet to an ``.xlsx`` without loading and rewriting all of it), so this module works
on the file as the zip archive it is:

- every part that does not change is copied byte for byte, still compressed (no sheet is parsed,
  inflated or rewritten), so the cost of an addition is that of the new sheet plus a disk copy;
- the new sheets are written as SpreadsheetML: inline strings and plain numbers, no shared
  strings and no styles, valid in any workbook whoever wrote it;
- ``xl/workbook.xml``, its relationships and ``[Content_Types].xml`` get one element per new sheet,
  inserted as text so that everything else in them (prefixes, extensions) is left as it was; a
  replaced sheet keeps its part and its place;
- the result replaces the file atomically, like every workbook mocaplab writes.

Numbers are written with Python's shortest round-trip ``repr``, so a reader gets back exactly the
float64 that was written; NaN and infinities are blank cells; text goes through
:func:`.xlsx.cell`, so nothing recorded can become a formula.
"""

from __future__ import annotations

import re
import struct
import time
import xml.etree.ElementTree as ET
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import orjson
from isal import isal_zlib
from openpyxl.utils import get_column_letter

from mocaplab.shared.errors import WorkbookError

from .xlsx import atomic_path, cell

MAIN_NS = "http://schemas.openxmlformats.org/spreadsheetml/2006/main"
DOC_REL_NS = "http://schemas.openxmlformats.org/officeDocument/2006/relationships"
PKG_REL_NS = "http://schemas.openxmlformats.org/package/2006/relationships"
TYPES_NS = "http://schemas.openxmlformats.org/package/2006/content-types"
WORKSHEET_REL = DOC_REL_NS + "/worksheet"
OFFICE_DOCUMENT_REL = DOC_REL_NS + "/officeDocument"
WORKSHEET_TYPE = "application/vnd.openxmlformats-officedocument.spreadsheetml.worksheet+xml"
MAX_ROWS = 1_048_576           # Excel's rows per sheet
MAX_COLUMNS = 16_384
MAX_PART = 0xFFFF_FFFF         # no zip64 here: every part and the archive stay below 4 GiB
COMPRESS_LEVEL = 1             # ISA-L's level 1: 3.4 x zlib level 1's speed, 10 % fewer bytes
_LOCAL = struct.Struct("<4sHHHHHIIIHH")
_CENTRAL = struct.Struct("<4sHHHHHHIIIHHHHHII")
_END = struct.Struct("<4sHHHHIIH")


# --- sheet XML ---------------------------------------------------------------------------------

def _text(value: str) -> str:
    """XML text of a cell string that :func:`~.xlsx.cell` made (the characters XML 1.0 forbids
    already in the OOXML ``_xHHHH_`` form), escaped."""
    return escape(value)


def _header_row(header: Sequence[str], columns: list[str]) -> str:
    cells = "".join(f'<c r="{c}1" t="inlineStr"><is><t>{_text(str(cell(h)))}</t></is></c>'
                    for c, h in zip(columns, header))
    return f'<row r="1">{cells}</row>'


def _wrap(rows: str, n_rows: int, n_cols: int) -> bytes:
    dim = f"A1:{get_column_letter(max(n_cols, 1))}{max(n_rows, 1)}"
    return (f'<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
            f'<worksheet xmlns="{MAIN_NS}"><dimension ref="{dim}"/><sheetData>{rows}'
            f'</sheetData></worksheet>').encode("utf-8")


def _check_shape(n_rows: int, n_cols: int, title: str) -> None:
    if n_rows > MAX_ROWS:
        raise WorkbookError(f"{n_rows - 1} data rows do not fit in a sheet (Excel holds "
                            f"{MAX_ROWS - 1} below the header)", sheet=title)
    if n_cols > MAX_COLUMNS:
        raise WorkbookError(f"{n_cols} columns do not fit in a sheet (at most {MAX_COLUMNS})",
                            sheet=title)


def numeric_sheet_xml(title: str, header: Sequence[str], data: np.ndarray,
                      integer_columns: Sequence[int] = (), *, block_rows: int = 2048
                      ) -> Iterator[bytes]:
    """A sheet of a text header and numbers ``(n_rows, n_cols)``, as pieces of XML made block by
    block (a long trial is never one string in memory); NaN and infinities blank;
    ``integer_columns`` written as integers (frame numbers). The shape is checked at once.

    The numbers are written as their shortest text that reads back to the same float64 (what
    ``repr`` gives), formatted by orjson for a whole block at once, in cells without a
    reference (``<c><v>1.5</v></c>``, a blank ``<c/>``: the cells of a row in order, which
    Excel, LibreOffice, openpyxl and calamine read as such); the rows keep theirs. ``repr``
    and a referenced cell one at a time cost 1 us a cell, most of the time it took to save a
    long fast trial."""
    arr = np.asarray(data, dtype=float)
    n, k = arr.shape
    width = max(k, len(header))
    _check_shape(n + 1, width, title)
    columns = [get_column_letter(j + 1) for j in range(width)]
    ints = [j for j in integer_columns if j < k]

    def pieces() -> Iterator[bytes]:
        head, tail = _wrap("\0", n + 1, width).split(b"\0")
        yield head + _header_row(header, columns).encode("utf-8")
        for start in range(0, n, block_rows):
            block = arr[start:start + block_rows]
            if not k:
                yield b"".join(b'<row r="%d"/>' % i for i in range(start + 2, start + 2 +
                                                                   len(block)))
                continue
            values = block.tolist()
            for j in ints:
                col = block[:, j]
                for i in np.flatnonzero(np.isfinite(col)).tolist():
                    values[i][j] = int(col[i])
            # every number as orjson writes it (NaN and infinities as null), then the cells
            # made by replacing the separators: no Python work per cell
            rows = orjson.dumps(values)[2:-2].split(b"],[")
            out: list[bytes] = []
            for i, row in zip(range(start + 2, start + 2 + len(rows)), rows):
                out += (b'<row r="%d"><c><v>' % i, row, b"</v></c></row>")
            yield b"".join(out).replace(b",", b"</v></c><c><v>").replace(
                b"<c><v>null</v></c>", b"<c/>")
        yield tail

    return pieces()


def rows_sheet_xml(title: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> bytes:
    """A sheet of a header and rows of text, numbers, booleans and blanks (None, NaN), every
    value through :func:`.xlsx.cell`."""
    body: list[str] = []
    width = len(header)
    columns = [get_column_letter(j + 1) for j in range(max(width, 1))]
    for i, row in enumerate(rows, start=2):
        row = list(row)
        while len(columns) < len(row):
            columns.append(get_column_letter(len(columns) + 1))
        width = max(width, len(row))
        cells = []
        for c, v in zip(columns, row):
            v = cell(v)
            if v is None:
                continue
            if isinstance(v, bool):
                cells.append(f'<c r="{c}{i}" t="b"><v>{int(v)}</v></c>')
            elif isinstance(v, (int, float)):
                cells.append(f'<c r="{c}{i}"><v>{v!r}</v></c>')
            else:
                cells.append(f'<c r="{c}{i}" t="inlineStr"><is><t xml:space="preserve">'
                             f'{_text(v)}</t></is></c>')
        body.append(f'<row r="{i}">{"".join(cells)}</row>')
    n_rows = len(body) + 1
    _check_shape(n_rows, width, title)
    return _wrap(_header_row(header, columns) + "".join(body), n_rows, width)


# --- the archive -------------------------------------------------------------------------------

def _dos_time(date_time: tuple[int, ...]) -> tuple[int, int]:
    y, mo, d, h, mi, s = date_time[:6]
    return (h << 11) | (mi << 5) | (s // 2), ((max(y, 1980) - 1980) << 9) | (mo << 5) | d


class _ZipOut:
    """A zip archive written entry by entry: raw copies of compressed entries and new ones."""

    def __init__(self, fh) -> None:
        self.fh = fh
        self.central: list[bytes] = []

    def _entry(self, name: str, flags: int, method: int, date_time, crc: int, csize: int,
               usize: int, external: int, offset: int | None = None) -> None:
        """The entry's local header (at ``offset``: over the placeholder written there) and
        its central directory record."""
        if max(csize, usize, self.fh.tell()) >= MAX_PART:
            raise WorkbookError(f"part {name} or the workbook would pass 4 GiB")
        raw = name.encode("utf-8")
        flags = (flags & 0x0800) | (0x0800 if not name.isascii() else 0)
        tm, dt = _dos_time(date_time)
        end = None
        if offset is None:
            offset = self.fh.tell()
        else:
            end = self.fh.tell()
            self.fh.seek(offset)
        self.fh.write(_LOCAL.pack(b"PK\x03\x04", 20, flags, method, tm, dt, crc, csize, usize,
                                  len(raw), 0) + raw)
        if end is not None:
            self.fh.seek(end)
        self.central.append(_CENTRAL.pack(b"PK\x01\x02", 20, 20, flags, method, tm, dt, crc,
                                          csize, usize, len(raw), 0, 0, 0, 0, external, offset)
                            + raw)

    def copy(self, src, info: zipfile.ZipInfo) -> None:
        """``info``'s entry of the open archive ``src``, still compressed."""
        src.seek(info.header_offset)
        head = src.read(30)
        if len(head) != 30 or head[:4] != b"PK\x03\x04":
            raise WorkbookError(f"part {info.filename}: no local header where the archive's "
                                f"directory says (byte {info.header_offset})")
        name_len, extra_len = struct.unpack("<HH", head[26:30])
        src.seek(info.header_offset + 30 + name_len + extra_len)
        self._entry(info.filename, info.flag_bits, info.compress_type, info.date_time,
                    info.CRC, info.compress_size, info.file_size, info.external_attr)
        left = info.compress_size
        while left:
            block = src.read(min(left, 1 << 20))
            if not block:
                raise WorkbookError(f"part {info.filename} is cut short")
            self.fh.write(block)
            left -= len(block)

    def add(self, name: str, data: bytes | Iterable[bytes]) -> None:
        """A new entry, deflated as its pieces come."""
        offset = self.fh.tell()
        self.fh.write(b"\0" * (30 + len(name.encode("utf-8"))))      # the header, once known
        packer = isal_zlib.compressobj(COMPRESS_LEVEL, isal_zlib.DEFLATED, -15)
        crc = size = packed = 0
        for piece in ([data] if isinstance(data, bytes) else data):
            crc = isal_zlib.crc32(piece, crc)
            size += len(piece)
            out = packer.compress(piece)
            packed += len(out)
            self.fh.write(out)
        out = packer.flush()
        packed += len(out)
        self.fh.write(out)
        self._entry(name, 0, zipfile.ZIP_DEFLATED, time.localtime()[:6], crc, packed, size,
                    0o600 << 16, offset)

    def close(self) -> None:
        start = self.fh.tell()
        for rec in self.central:
            self.fh.write(rec)
        size = self.fh.tell() - start
        if len(self.central) > 0xFFFF or self.fh.tell() >= MAX_PART:
            raise WorkbookError("the workbook would need zip64 (too many parts or over 4 GiB)")
        self.fh.write(_END.pack(b"PK\x05\x06", 0, 0, len(self.central), len(self.central), size,
                                start, 0))


def _target(base: str, target: str) -> str:
    """A relationship's target as a part name (relative to the part's folder, or absolute)."""
    if target.startswith("/"):
        return target.lstrip("/")
    parts = [p for p in base.split("/")[:-1]]
    for piece in target.split("/"):
        if piece == "..":
            if parts:
                parts.pop()
        elif piece and piece != ".":
            parts.append(piece)
    return "/".join(parts)


def _rels_name(part: str) -> str:
    folder, _, name = part.rpartition("/")
    return f"{folder}/_rels/{name}.rels" if folder else f"_rels/{name}.rels"


def _parse(zf: zipfile.ZipFile, name: str, path: Path) -> tuple[str, ET.Element]:
    try:
        text = zf.read(name).decode("utf-8")
        return text, ET.fromstring(text)
    except KeyError:
        raise WorkbookError(f"no part {name}", path=str(path)) from None
    except (ET.ParseError, UnicodeDecodeError, zipfile.BadZipFile, zlib.error) as exc:
        raise WorkbookError(f"part {name} is not readable XML ({exc})", path=str(path)) from None


def _insert_before_end(text: str, local: str, element: str, part: str, path: Path) -> str:
    """``element`` inserted before the closing tag of the ``local`` element (any prefix)."""
    found = list(re.finditer(rf"</(?:[A-Za-z_][\w.-]*:)?{local}\s*>", text))
    if found:
        at = found[-1].start()
        return text[:at] + element + text[at:]
    empty = list(re.finditer(rf"<((?:[A-Za-z_][\w.-]*:)?{local})(\s[^>]*)?/>", text))
    if not empty:
        raise WorkbookError(f"part {part} has no <{local}> element", path=str(path))
    m = empty[-1]
    return text[:m.start()] + f"<{m.group(1)}{m.group(2) or ''}>{element}</{m.group(1)}>" + \
        text[m.end():]


def _insert_sheet(text: str, element: str, before: str | None, part: str, path: Path) -> str:
    """The ``<sheet>`` element placed before the sheet named ``before`` if there is one, else
    after the last sheet."""
    if before is not None:
        name = re.escape(escape(before, {'"': "&quot;"}))
        m = re.search(rf'<(?:[A-Za-z_][\w.-]*:)?sheet\s[^>]*\bname\s*=\s*"{name}"', text)
        if m is not None:
            return text[:m.start()] + element + text[m.start():]
    return _insert_before_end(text, "sheets", element, part, path)


def set_sheets(path: str | Path, sheets: dict[str, bytes | Iterable[bytes]], *,
               source: str | Path | None = None, before: str | None = None) -> None:
    """Replace the sheets of ``sheets`` (title -> sheet XML) that the workbook has and add the
    others, in the order given, before the sheet named ``before`` (default: after the last
    sheet); every other part is copied unchanged. Reads ``source`` (default: ``path``) and
    replaces ``path`` atomically. Raises :class:`WorkbookError` for an archive or workbook
    structure it cannot follow."""
    path = Path(path)
    source = Path(source) if source is not None else path
    try:
        zf = zipfile.ZipFile(source)
    except (OSError, zipfile.BadZipFile) as exc:
        raise WorkbookError(f"not a readable workbook archive ({exc})", path=str(source)) from None
    with zf, open(source, "rb") as raw:
        infos = zf.infolist()
        names = [i.filename for i in infos]
        if len(set(names)) != len(names):
            raise WorkbookError("the archive holds a part twice", path=str(source))
        if any(i.flag_bits & 0x1 for i in infos):
            raise WorkbookError("the archive is encrypted", path=str(source))
        _, root_rels = _parse(zf, "_rels/.rels", source)
        book = next((_target("", r.get("Target", "")) for r in root_rels
                     if r.get("Type") == OFFICE_DOCUMENT_REL), None)
        if book is None or book not in names:
            raise WorkbookError("no workbook part in the archive", path=str(source))
        book_rels_name = _rels_name(book)
        book_text, book_xml = _parse(zf, book, source)
        rels_text, rels_xml = _parse(zf, book_rels_name, source)
        types_text, _ = _parse(zf, "[Content_Types].xml", source)
        rel_target = {r.get("Id"): _target(book, r.get("Target", "")) for r in rels_xml}
        existing: dict[str, str] = {}
        ids = []
        for s in book_xml.iter(f"{{{MAIN_NS}}}sheet"):
            ids.append(int(s.get("sheetId", "0")) if str(s.get("sheetId", "")).isdigit() else 0)
            part = rel_target.get(s.get(f"{{{DOC_REL_NS}}}id"))
            if part is not None:
                existing[s.get("name", "")] = part
        replaced = {existing[t]: xml for t, xml in sheets.items() if t in existing}
        new_parts: list[tuple[str, bytes | Iterable[bytes]]] = []
        next_id = max(ids, default=0) + 1
        rid = 1
        taken_ids = set(rel_target)
        number = 1
        for title, xml in sheets.items():
            if title in existing:
                continue
            while f"xl/worksheets/sheet{number}.xml" in names:
                number += 1
            part = f"xl/worksheets/sheet{number}.xml"
            number += 1                              # the next new sheet takes a later one
            while f"rId{rid}" in taken_ids:
                rid += 1
            taken_ids.add(f"rId{rid}")
            target = "/" + part
            book_text = _insert_sheet(
                book_text,
                f'<sheet xmlns:r="{DOC_REL_NS}" name={quoteattr(title)} sheetId="{next_id}" '
                f'r:id="rId{rid}"/>', before, book, source)
            rels_text = _insert_before_end(
                rels_text, "Relationships",
                f'<Relationship xmlns="{PKG_REL_NS}" Id="rId{rid}" Type="{WORKSHEET_REL}" '
                f'Target="{target}"/>', book_rels_name, source)
            types_text = _insert_before_end(
                types_text, "Types",
                f'<Override xmlns="{TYPES_NS}" PartName="{target}" '
                f'ContentType="{WORKSHEET_TYPE}"/>', "[Content_Types].xml",
                source)
            new_parts.append((part, xml))
            next_id += 1
        changed = {book: book_text.encode("utf-8"), book_rels_name: rels_text.encode("utf-8"),
                   "[Content_Types].xml": types_text.encode("utf-8"), **replaced}
        with atomic_path(path, ".xlsx") as tmp, open(tmp, "wb") as out:
            z = _ZipOut(out)
            for info in infos:
                if info.filename in changed:
                    z.add(info.filename, changed[info.filename])
                else:
                    z.copy(raw, info)
            for part, xml in new_parts:
                z.add(part, xml)
            z.close()


_STYLES = (f'<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n<styleSheet xmlns="{MAIN_NS}">'
           '<fonts count="1"><font><sz val="11"/><name val="Calibri"/></font></fonts>'
           '<fills count="2"><fill><patternFill patternType="none"/></fill>'
           '<fill><patternFill patternType="gray125"/></fill></fills>'
           '<borders count="1"><border><left/><right/><top/><bottom/><diagonal/></border>'
           '</borders><cellStyleXfs count="1"><xf numFmtId="0" fontId="0" fillId="0" '
           'borderId="0"/></cellStyleXfs><cellXfs count="1"><xf numFmtId="0" fontId="0" '
           'fillId="0" borderId="0" xfId="0"/></cellXfs><cellStyles count="1"><cellStyle '
           'name="Normal" xfId="0" builtinId="0"/></cellStyles></styleSheet>').encode()


def write_workbook(path: str | Path, sheets: list[tuple[str, bytes | Iterable[bytes]]]) -> None:
    """A new workbook of the given sheets (title, sheet XML), in that order, atomically: the
    package's few parts (content types, relationships, the workbook, a one-style stylesheet)
    and the sheets, nothing else."""
    path = Path(path)
    titles = [t for t, _ in sheets]
    if len(set(titles)) != len(titles):
        raise WorkbookError("two sheets of the same name", path=str(path))
    head = '<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
    n = len(sheets)
    types = (head + f'<Types xmlns="{TYPES_NS}">'
             '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.'
             'relationships+xml"/><Default Extension="xml" ContentType="application/xml"/>'
             '<Override PartName="/xl/workbook.xml" ContentType="application/vnd.openxmlformats-'
             'officedocument.spreadsheetml.sheet.main+xml"/><Override PartName="/xl/styles.xml" '
             'ContentType="application/vnd.openxmlformats-officedocument.spreadsheetml.styles+xml"'
             '/>' + "".join(f'<Override PartName="/xl/worksheets/sheet{k}.xml" '
                            f'ContentType="{WORKSHEET_TYPE}"/>' for k in range(1, n + 1))
             + "</Types>")
    root_rels = (head + f'<Relationships xmlns="{PKG_REL_NS}"><Relationship Id="rId1" '
                 f'Type="{OFFICE_DOCUMENT_REL}" Target="xl/workbook.xml"/></Relationships>')
    book = (head + f'<workbook xmlns="{MAIN_NS}" xmlns:r="{DOC_REL_NS}"><sheets>'
            + "".join(f'<sheet name={quoteattr(t)} sheetId="{k}" r:id="rId{k}"/>'
                      for k, t in enumerate(titles, start=1)) + "</sheets></workbook>")
    book_rels = (head + f'<Relationships xmlns="{PKG_REL_NS}">'
                 + "".join(f'<Relationship Id="rId{k}" Type="{WORKSHEET_REL}" '
                           f'Target="worksheets/sheet{k}.xml"/>' for k in range(1, n + 1))
                 + f'<Relationship Id="rId{n + 1}" Type="{DOC_REL_NS}/styles" '
                   f'Target="styles.xml"/></Relationships>')
    with atomic_path(path, ".xlsx") as tmp, open(tmp, "wb") as out:
        z = _ZipOut(out)
        for name, data in (("[Content_Types].xml", types), ("_rels/.rels", root_rels),
                           ("xl/workbook.xml", book), ("xl/_rels/workbook.xml.rels", book_rels)):
            z.add(name, data.encode("utf-8"))
        z.add("xl/styles.xml", _STYLES)
        for k, (_, xml) in enumerate(sheets, start=1):
            z.add(f"xl/worksheets/sheet{k}.xml", xml)
        z.close()


def text_sheet(title: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> tuple[str, bytes]:
    """``(title, XML)`` of a sheet of text and numbers, for :func:`write_workbook`."""
    return title, rows_sheet_xml(title, header, rows)

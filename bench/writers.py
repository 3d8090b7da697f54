"""Workbook writers compared: speed on a recorded trial's sheet, and whether what each writes reads
back exactly.

The sheet is a subject-workbook trial as the recorder writes one: a text header, then 8,000 rows
(20 s at 400 Hz) of a frame number, a time and 32 markers x 3 coordinates (float64 of float32
tracker values, 3 % blank). Each writer makes a one-sheet workbook; python-calamine (the batch's
reader) and openpyxl read it back, and every value is compared with the float64 written, blanks
with NaN. Writers that are not installed are skipped (``pip install -e '.[bench]'`` has them).

    python bench/writers.py [--rows 8000]

The figure that decides: seconds per sheet, and "exact" only if both readers give back every
value bit for bit.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from python_calamine import CalamineWorkbook


def sheet_data(rows: int) -> tuple[list[str], np.ndarray]:
    rng = np.random.default_rng(7)
    markers = rng.uniform(-1500, 1500, (rows, 96)).astype(np.float32).astype(float)
    markers[rng.random(markers.shape) < 0.03] = np.nan
    data = np.column_stack([np.arange(rows, dtype=float) + 1000, np.arange(rows) / 400.0,
                            markers])
    header = ["frame", "time_s"] + [f"M{j // 3:02d}_{'xyz'[j % 3]}" for j in range(96)]
    return header, data


def rows_of(data: np.ndarray) -> list[list]:
    obj = data.astype(object)
    obj[~np.isfinite(data)] = None
    return obj.tolist()


def w_openpyxl(path: Path, header, data) -> None:
    from openpyxl import Workbook

    wb = Workbook(write_only=True)
    ws = wb.create_sheet("trial")
    ws.append(header)
    for row in rows_of(data):
        ws.append(row)
    wb.save(path)


def w_xlsxwriter(path: Path, header, data) -> None:
    import xlsxwriter

    wb = xlsxwriter.Workbook(str(path), {"constant_memory": True})
    ws = wb.add_worksheet("trial")
    ws.write_row(0, 0, header)
    for r, row in enumerate(data.tolist(), start=1):
        for c, v in enumerate(row):
            if v - v == 0:
                ws.write_number(r, c, v)
    wb.close()


def w_pyexcelerate(path: Path, header, data) -> None:
    from pyexcelerate import Workbook

    wb = Workbook()
    wb.new_sheet("trial", data=[header] + rows_of(data))
    wb.save(str(path))


def w_rustpy(path: Path, header, data) -> None:
    import rustpy_xlsxwriter as rx

    rx.write_worksheet([dict(zip(header, row)) for row in rows_of(data)], str(path),
                       sheet_name="trial")


def w_mocaplab(path: Path, header, data) -> None:
    from mocaplab.processing.formats.xlsxpatch import numeric_sheet_xml, write_workbook

    write_workbook(path, [("trial", numeric_sheet_xml("trial", header, data,
                                                      integer_columns=(0,)))])


WRITERS = [("openpyxl (write-only)", "openpyxl", w_openpyxl),
           ("XlsxWriter (constant_memory)", "xlsxwriter", w_xlsxwriter),
           ("PyExcelerate", "pyexcelerate", w_pyexcelerate),
           ("rustpy-xlsxwriter", "rustpy_xlsxwriter", w_rustpy),
           ("mocaplab xlsxpatch", "mocaplab", w_mocaplab)]


def exact(got_rows, data: np.ndarray) -> tuple[bool, int]:
    """Whether every value reads back bit for bit (blank = NaN); and how many differ."""
    bad = 0
    for i, row in enumerate(got_rows[1:len(data) + 1]):
        for j in range(data.shape[1]):
            want = data[i, j]
            v = row[j] if j < len(row) else None
            if v in ("", None):
                bad += not math.isnan(want)
            else:
                bad += float(v) != want
    bad += abs(len(got_rows) - 1 - len(data)) * data.shape[1]
    return bad == 0, bad


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=8000)
    args = p.parse_args()
    header, data = sheet_data(args.rows)
    cells = data.size
    print(f"one sheet of {args.rows:,} rows x {data.shape[1]} columns ({cells:,} cells)")
    with tempfile.TemporaryDirectory() as tmp:
        for label, module, write in WRITERS:
            if importlib.util.find_spec(module) is None:
                print(f"  {label:30s} not installed")
                continue
            path = Path(tmp) / f"{module}.xlsx"
            t = time.perf_counter()
            try:
                write(path, header, data)
            except Exception as exc:                    # noqa: BLE001 - report and go on
                print(f"  {label:30s} failed: {type(exc).__name__}: {exc}")
                continue
            dt = time.perf_counter() - t
            cal = CalamineWorkbook.from_path(str(path))
            ok_c, bad_c = exact(cal.get_sheet_by_name(cal.sheet_names[0]).to_python(), data)
            from openpyxl import load_workbook

            wb = load_workbook(path, read_only=True)
            ok_o, bad_o = exact([list(r) for r in wb.worksheets[0].iter_rows(values_only=True)],
                                data)
            wb.close()
            print(f"  {label:30s} {dt:6.2f} s ({cells / dt / 1e6:4.2f} M cells/s), "
                  f"{path.stat().st_size / 1e6:5.1f} MB; read back exactly by calamine: "
                  f"{ok_c} ({bad_c} differ), by openpyxl: {ok_o} ({bad_o} differ)")


if __name__ == "__main__":
    main()

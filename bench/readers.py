"""Workbook readers compared: python-calamine against openpyxl's read-only mode.

Writes a few synthetic subject workbooks, reads every cell of every sheet with each library
(the same work: rows of Python values), and prints seconds per workbook and the ratio.

    python bench/readers.py [--subjects N] [--duration S]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from openpyxl import load_workbook
from python_calamine import CalamineWorkbook

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.formats.books import write_subject_workbook
from mocaplab.processing.synthetic import make_subject


def read_calamine(path: Path) -> int:
    wb = CalamineWorkbook.from_path(str(path))
    return sum(len(row) for name in wb.sheet_names
               for row in wb.get_sheet_by_name(name).to_python(skip_empty_area=False))


def read_openpyxl(path: Path) -> int:
    wb = load_workbook(path, read_only=True, data_only=True)
    try:
        return sum(len(row) for ws in wb.worksheets for row in ws.iter_rows(values_only=True))
    finally:
        wb.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--subjects", type=int, default=3)
    p.add_argument("--duration", type=float, default=10.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i in range(args.subjects):
            s = make_subject(f"R{i}", seed=i, duration_s=args.duration)
            path = Path(tmp) / f"R{i}.xlsx"
            write_subject_workbook(path, s.record)
            paths.append(path)
        results = {}
        for name, fn in (("python-calamine", read_calamine), ("openpyxl read-only", read_openpyxl)):
            t0 = time.perf_counter()
            cells = sum(fn(p) for p in paths)
            dt = time.perf_counter() - t0
            results[name] = dt
            print(f"{name:20s} {dt / len(paths):7.3f} s per workbook, "
                  f"{cells / dt / 1e6:6.2f} M cells/s ({cells} cells)")
        ratio = results["openpyxl read-only"] / results["python-calamine"]
        print(f"calamine is {ratio:.1f} times faster")


if __name__ == "__main__":
    main()

"""The clinical gait report's cost (docs/report.md).

Generates typical synthetic walkers and builds their reference, then prints:

- the seconds one subject's report takes (HTML and PDF; target <= 2 s), best of 3;
- the batch of ``--subjects`` subjects with and without ``--reference`` (every subject scored
  and reported), end to end with all cores, and their ratio (target <= 1.5).

With ``--pages DIR``, also renders the report of one synthetic subject (who walked over force
plates) page by page to ``DIR/report-page-<n>.png`` with poppler's pdftoppm (docs/report.md
shows them).

    python bench/report.py [--subjects 50] [--pages docs/report]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.batch.report import report
from mocaplab.processing.batch.runner import run_batch
from mocaplab.processing.config import Gait, default_config
from mocaplab.processing.formats.books import write_kinematics_workbook, write_subject_workbook
from mocaplab.processing.formats.reference import build_reference, write_reference
from mocaplab.processing.synthetic import make_subject

LAB = replace(default_config(), gait=Gait(pelvis=("Pelvis",), pelvis_body="Pelvis",
                                           feet=(("L", "LFoot"), ("R", "RFoot"))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=50)
    ap.add_argument("--typical", type=int, default=10)
    ap.add_argument("--pages", type=Path, help="render one report's pages here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "typical").mkdir()
        for i in range(args.typical):
            s = make_subject(f"T{i:03d}", seed=500 + i, activities=("gait",), duration_s=8.0)
            write_kinematics_workbook(root / "typical" / f"T{i:03d}_kinematics.xlsx",
                                      process_subject(s.record, LAB, path="t"), LAB, "bench")
        ref, _ = build_reference(sorted((root / "typical").iterdir()), trial_type="gait",
                                 lab=LAB.name)
        write_reference(root / "ref.json", ref)
        s = make_subject("P001", seed=77, activities=("gait",), duration_s=8.0, plates=True)
        book = root / "P001_kinematics.xlsx"
        write_kinematics_workbook(book, process_subject(s.record, LAB, path="p"), LAB, "bench")
        report(book, ref, root / "warm")
        best = min(_timed(lambda: report(book, ref, root / "one")) for _ in range(3))
        print(f"one subject's report (HTML and PDF, 8 s of gait with kinetics): {best:.2f} s "
              f"(target <= 2 s)")
        if args.pages:
            args.pages.mkdir(parents=True, exist_ok=True)
            for old in args.pages.glob("report-page-*.png"):
                old.unlink()
            subprocess.run(["pdftoppm", "-r", "60", "-png", str(root / "one" / "P001_report.pdf"),
                            str(args.pages / "report-page")], check=True)
            print(f"pages: {', '.join(p.name for p in sorted(args.pages.glob('*.png')))}")
        if args.subjects < 1:
            return
        cohort = root / "cohort"
        cohort.mkdir()
        for i in range(args.subjects):
            s = make_subject(f"S{i:03d}", seed=900 + i, activities=("gait",), duration_s=8.0)
            write_subject_workbook(cohort / f"S{i:03d}.xlsx", s.record)
        jobs = os.cpu_count() or 1
        plain = _timed(lambda: run_batch(cohort, root / "plain", LAB, jobs=jobs, plots=False))
        scored = _timed(lambda: run_batch(cohort, root / "scored", LAB, jobs=jobs, plots=False,
                                          reference=ref))
        reports = len(list((root / "scored" / "reports").glob("*.pdf")))
        print(f"batch of {args.subjects} subjects, {jobs} jobs, no plots: {plain:.1f} s; with "
              f"--reference ({reports} reports): {scored:.1f} s; ratio {scored / plain:.2f} "
              f"(target <= 1.5)")
        shutil.rmtree(root / "scored", ignore_errors=True)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()

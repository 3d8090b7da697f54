"""C3D, TRC and the subject workbook compared on one trial: seconds to write and to read.

The trial is 10 s at 100 Hz of 40 markers (float32 tracker values as float64, 3 % missing), the
size the formats issue names. Each format is written and read back through mocaplab's own
functions (the C3D read includes its reader process), best of ``--repeat`` runs.

    python bench/formats.py [--seconds 10] [--rate 100] [--markers 40] [--repeat 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.formats.books import write_subject_workbook
from mocaplab.processing.formats.c3d import read_c3d, write_c3d
from mocaplab.processing.formats.opensim import write_trc
from mocaplab.processing.formats.workbook import read_subject_workbook
from mocaplab.processing.records import SubjectRecord, Trial


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--markers", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = int(args.seconds * args.rate)
    rng = np.random.default_rng(3)
    markers = rng.uniform(-1500, 1500, (n, args.markers, 3)).astype(np.float32).astype(float)
    markers[rng.random((n, args.markers)) < 0.03] = np.nan
    frame = np.arange(1, n + 1)
    trial = Trial("walk01", frame, (frame - 1) / args.rate,
                  tuple(f"M{i:02d}" for i in range(args.markers)), markers)
    record = SubjectRecord("S01", info={"id": "S01"}, meta={"schema_version": 1,
                                                            "rate_hz": args.rate},
                           trials=[trial])
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        read_c3d_first = d / "warm.c3d"
        write_c3d(read_c3d_first, trial, rate_hz=args.rate)
        read_c3d(read_c3d_first)              # starts the reader's fork server once
        rows = [
            ("C3D", best(lambda: write_c3d(d / "walk01.c3d", trial, rate_hz=args.rate),
                         args.repeat),
             best(lambda: read_c3d(d / "walk01.c3d"), args.repeat), d / "walk01.c3d"),
            ("workbook", best(lambda: write_subject_workbook(d / "S01.xlsx", record),
                              args.repeat),
             best(lambda: read_subject_workbook(d / "S01.xlsx"), args.repeat), d / "S01.xlsx"),
            ("TRC", best(lambda: write_trc(d / "walk01.trc", trial, rate_hz=args.rate),
                         args.repeat), None, d / "walk01.trc"),
        ]
        print(f"one trial: {n:,} frames ({args.seconds:g} s at {args.rate:g} Hz) x "
              f"{args.markers} markers, best of {args.repeat}")
        print(f"{'format':10} {'write s':>9} {'read s':>9} {'size kB':>9}")
        for name, w, r, path in rows:
            shown = f"{r:9.3f}" if r is not None else f"{'-':>9}"
            print(f"{name:10} {w:9.3f} {shown} {path.stat().st_size / 1e3:9.0f}")
        c3d, book = rows[0], rows[1]
        print(f"C3D against the workbook: write {c3d[1] / book[1]:.2f}x, read "
              f"{c3d[2] / book[2]:.2f}x the time")


if __name__ == "__main__":
    main()

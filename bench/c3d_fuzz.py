"""Mutated C3D files against the reader: how many read, how many are refused and why, and
that the process reading them lives (ezc3d itself crashes on some, docs/formats.md).

    python bench/c3d_fuzz.py [--files 1000] [--seed 1]
"""

from __future__ import annotations

import argparse
import collections
import tempfile
import time
from pathlib import Path

import ezc3d
import numpy as np

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.formats.c3d import read_c3d
from mocaplab.shared.errors import DataFileError


def base_file(path: Path) -> bytes:
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("A", "B", "C")
    c["data"]["points"] = np.ones((4, 3, 50))
    c.add_parameter("POINT", "UNITS", ["mm"])
    c.add_event([0, 0.5], "Left", "Foot Strike")
    c.write(str(path))
    return path.read_bytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    kinds: collections.Counter = collections.Counter()
    slowest = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        base = base_file(Path(tmp) / "base.c3d")
        path = Path(tmp) / "walk01.c3d"
        t0 = time.perf_counter()
        for _ in range(args.files):
            raw = bytearray(base)
            for _ in range(int(rng.integers(1, 6))):
                pos = int(rng.integers(0, 2048)) if rng.random() < 0.8 else \
                    int(rng.integers(0, len(raw)))
                raw[pos] = int(rng.integers(0, 256))
            path.write_bytes(bytes(raw))
            t = time.perf_counter()
            try:
                read_c3d(path)
                kinds["read"] += 1
            except DataFileError as exc:
                kinds["refused: " + str(exc).split(": ", 1)[1][:70]] += 1
            slowest = max(slowest, time.perf_counter() - t)
        total = time.perf_counter() - t0
    for kind, count in kinds.most_common():
        print(f"{count:6d}  {kind}")
    print(f"{args.files} files in {total:.1f} s, slowest {slowest:.2f} s; this process lived")


if __name__ == "__main__":
    main()

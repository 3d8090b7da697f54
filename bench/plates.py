"""Force plates read by mocaplab against ezc3d's own plate extraction, on C3D files on disk.

For every ``.c3d`` of the folders given (the public test files of pyomeca/ezc3d-testFiles are
the ones docs/kinetics.md reports), reads the plates with mocaplab and with
``ezc3d.c3d(path, extract_forceplat_data=True)`` and prints, per plate, the largest difference
of force, moment about the plate's centre, centre of pressure and free moment (samples loaded
above the threshold only for the last two), and the plates mocaplab refused, with why.

    python bench/plates.py DIR [DIR...] [--threshold-n 20] [--events-n 10]

For a file that stores gait events (``EVENT``), it also prints each plate's loaded runs at the
event threshold (where mocaplab puts a force-plate foot strike and foot off) beside the nearest
stored event of the file (the software that recorded it).

ezc3d gives a type 1 plate's moment with the opposite sign (F x P - Tz, where the moment of a
load F at P with free moment Tz about the centre is P x F + Tz); it is compared negated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import ezc3d
import numpy as np

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()   # before the kernels are imported (as the mocaplab command does)

from mocaplab.processing.formats.c3d import read_c3d_plates
from mocaplab.processing.formats.c3dparams import UNIT_MM
from mocaplab.processing.numerics.plates import centre_of_pressure


def compare(path: Path, threshold_n: float) -> None:
    plates, refused = read_c3d_plates(path)
    print(f"{path.name}: {len(plates)} plate(s) read, {len(refused)} refused")
    for line in refused:
        print(f"  refused: {line.split(': ', 1)[1]}")
    if not plates:
        return
    c = ezc3d.c3d(str(path), extract_forceplat_data=True)
    units = c["parameters"]["POINT"].get("UNITS", {}).get("value") or ["mm"]
    mm = UNIT_MM.get(str(units[0]).strip().lower(), 1.0)
    for p in plates:
        e = c["data"]["platform"][p.number - 1]
        force, moment = e["force"].T, e["moment"].T * mm
        cop, tz = e["center_of_pressure"].T * mm, e["Tz"].T * mm
        if p.geometry.kind == 1:
            moment = -moment
        m = min(len(force), len(p.force))
        ours_cop, ours_free = centre_of_pressure(p.geometry, p.force, p.moment,
                                                 threshold_n=threshold_n)
        ok = np.isfinite(ours_cop[:m, 0])
        normal = p.geometry.axes[:, 2]

        def worst(a: np.ndarray, b: np.ndarray) -> float:
            return float(np.abs(a - b).max()) if a.size else 0.0

        print(f"  plate {p.number} (type {p.geometry.kind}, {len(p.force):,} samples, "
              f"{int(ok.sum()):,} loaded, peak |F| {np.abs(p.force).max():.1f} N): max diff "
              f"force {worst(p.force[:m], force[:m]):.2g} N, moment "
              f"{worst(p.moment[:m], moment[:m]):.2g} N mm, COP "
              f"{worst(ours_cop[:m][ok], cop[:m][ok]):.2g} mm, free moment "
              f"{worst(ours_free[:m][ok] @ normal, tz[:m][ok] @ normal):.2g} N mm")


def stored_events(path: Path, threshold_n: float) -> None:
    c = ezc3d.c3d(str(path))
    group = c["parameters"].get("EVENT", {})
    times = np.asarray(group.get("TIMES", {}).get("value", np.zeros((2, 0))), dtype=float)
    labels = list(group.get("LABELS", {}).get("value", []))
    if times.size == 0:
        return
    events = sorted(zip(60 * times[0] + times[1], labels))
    t0 = c["header"]["points"]["first_frame"] / c["header"]["points"]["frame_rate"]
    plates, _ = read_c3d_plates(path)
    print(f"  stored events: {', '.join(f'{lab} {t:.3f} s' for t, lab in events)}")
    for p in plates:
        normal = np.abs(p.force @ p.geometry.axes[:, 2])
        on = normal >= threshold_n
        for j in np.flatnonzero(on[1:] != on[:-1]):
            a, b = normal[j], normal[j + 1]
            when = t0 + (j + (threshold_n - a) / (b - a)) / p.rate_hz
            kind = "on" if b > a else "off"
            t, lab = min(events, key=lambda e: abs(e[0] - when))
            print(f"  plate {p.number} {kind:3s} at {when:.4f} s: nearest stored {lab} "
                  f"{t:.3f} s, {1000 * (when - t):+.1f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--threshold-n", type=float, default=20.0)
    ap.add_argument("--events-n", type=float, default=10.0)
    args = ap.parse_args()
    for folder in args.folders:
        for path in sorted(folder.glob("*.c3d")):
            compare(path, args.threshold_n)
            stored_events(path, args.events_n)


if __name__ == "__main__":
    main()

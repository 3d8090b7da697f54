"""OpenSim's text formats: TRC (marker trajectories) and MOT (motions), as OpenSim 4 reads them
(docs/formats.md).

Numbers are written as the shortest text that reads back as the same float64 (``repr``), so what
OpenSim reads equals what was written. A missing sample is ``NaN``: OpenSim's TRC reader drops
empty fields at the end of a row and then refuses the row for its column count, so a blank field
cannot mark a marker missing in the last columns.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..records import Trial

TRC_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
            "OrigDataStartFrame", "OrigNumFrames")
_SPACE = re.compile(r"\s+")


def _text(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "NaN"


def _rows(values: np.ndarray) -> Iterable[str]:
    """Tab-separated rows of a 2-D float array, ``NaN`` where missing."""
    for row in values.tolist():
        yield "\t".join(map(_text, row))


def _write_atomic(path: Path, lines: Iterable[str]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with tmp.open("w", encoding="utf-8", newline="\n") as fh:
            for line in lines:
                fh.write(line)
                fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def external_load_columns(sides: tuple[str, ...]) -> list[str]:
    """An external-loads file's columns per foot, as OpenSim's ExternalForce identifiers
    expect them: ``<s>_ground_force_v{x,y,z}`` (N), ``<s>_ground_force_p{x,y,z}`` (m) and
    ``<s>_ground_torque_{x,y,z}`` (N m), ``<s>`` the side in lower case."""
    out = []
    for side in sides:
        s = side.lower()
        out += [f"{s}_ground_force_v{a}" for a in "xyz"] + [f"{s}_ground_force_p{a}" for a in "xyz"]
        out += [f"{s}_ground_torque_{a}" for a in "xyz"]
    return out


def write_external_loads_xml(path: str | Path, mot_name: str, sides: tuple[str, ...],
                             bodies: dict[str, str]) -> None:
    """An ExternalLoads setup beside the ``.mot``: one ExternalForce a foot, applied to the
    model body ``bodies[side]``, force and point expressed in the ground frame."""
    forces = []
    for side in sides:
        s = side.lower()
        forces.append(
            f'      <ExternalForce name="{s}_foot">\n'
            f"        <applied_to_body>{bodies[side]}</applied_to_body>\n"
            f"        <force_expressed_in_body>ground</force_expressed_in_body>\n"
            f"        <point_expressed_in_body>ground</point_expressed_in_body>\n"
            f"        <force_identifier>{s}_ground_force_v</force_identifier>\n"
            f"        <point_identifier>{s}_ground_force_p</point_identifier>\n"
            f"        <torque_identifier>{s}_ground_torque_</torque_identifier>\n"
            f"        <data_source_name>{mot_name}</data_source_name>\n"
            f"      </ExternalForce>")
    text = ['<?xml version="1.0" encoding="UTF-8" ?>', '<OpenSimDocument Version="40000">',
            '  <ExternalLoads name="externalloads">', "    <objects>", *forces, "    </objects>",
            f"    <datafile>{mot_name}</datafile>", "  </ExternalLoads>", "</OpenSimDocument>"]
    _write_atomic(Path(path), text)


def trc_label(name: str) -> str:
    """A marker name as a TRC column label: OpenSim splits the header at spaces and tabs."""
    return _SPACE.sub("_", name.strip()) or "marker"


def write_trc(path: str | Path, trial: Trial, *, rate_hz: float) -> None:
    """``trial``'s markers as a TRC file: mm, the trial's frame numbers and times, ``NaN`` for a
    missing sample, every row ``3N + 2`` fields."""
    path = Path(path)
    n, m = len(trial.frame), len(trial.marker_names)
    labels = [trc_label(x) for x in trial.marker_names]
    first = int(trial.frame[0]) if n else 1
    rate = _text(rate_hz)
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(TRC_KEYS),
        "\t".join([rate, rate, str(n), str(m), "mm", rate, str(first), str(n)]),
        "\t".join(["Frame#", "Time"] + [f"{x}\t\t" for x in labels]).rstrip("\t"),
        "\t".join(["", ""] + [f"{a}{k}" for k in range(1, m + 1) for a in "XYZ"]),
        "",
    ]
    body = np.column_stack([trial.time_s, trial.markers.reshape(n, 3 * m)])
    frames = [str(int(f)) for f in trial.frame]
    _write_atomic(path, [*header, *(f"{f}\t{r}" for f, r in zip(frames, _rows(body)))])


def write_mot(path: str | Path, name: str, time_s: np.ndarray, columns: list[str],
              values: np.ndarray, *, in_degrees: bool = True) -> None:
    """An OpenSim motion file (``.mot``; angles in degrees, or none, ``in_degrees=False``):
    ``time`` then ``columns``; ``NaN`` where a value is missing."""
    path = Path(path)
    n = len(time_s)
    header = [name, "version=1", f"nRows={n}", f"nColumns={len(columns) + 1}",
              f"inDegrees={'yes' if in_degrees else 'no'}", "endheader",
              "\t".join(["time", *columns])]
    _write_atomic(path, [*header, *_rows(np.column_stack([time_s, values]))])

"""Force plates in a subject workbook (docs/workbooks.md, "Force plates"): a trial recorded from a
tracker that streams its plates (QTM) keeps them in its own sheet and the workbook's ``meta``.

- The trial sheet gets, after the marker columns, six columns a plate and a sample of the frame:
  ``FP<n>_<q>_s<j>``, ``q`` one of ``Fx Fy Fz`` (the force on the plate, N) and ``Mx My Mz``
  (its moment about the plate's surface centre, N mm), lab axes, ``j`` the sample of the frame
  from 0 (a frame's samples start at its instant).
- ``meta`` gets ``plates_<trial>``: a JSON list of each plate's ``number``, ``rate_hz``,
  ``samples_per_frame`` and ``corners_mm`` (its four corners' x y z in the lab).

Such a plate is read back as a type 2 plate whose sensor is at its surface centre, so its
channels are the force and moment in the plate's own axes: the kinetics and a C3D export treat
it as any plate of a C3D file.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np

from ..numerics.plates import PlateGeometry, load_problem
from ..records import ForcePlate, Trial

QUANTITIES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
COLUMN_RE = re.compile(r"FP(?P<plate>[1-9][0-9]{0,2})_(?P<q>[FM][xyz])_s(?P<sample>[0-9]{1,4})")
META_PREFIX = "plates_"
UNITS = ("N", "N", "N", "Nmm", "Nmm", "Nmm")


def lab_plate(number: int, corners_mm, rate_hz: float, samples_per_frame: int,
              force: np.ndarray, moment: np.ndarray) -> ForcePlate:
    """A plate from its load in lab axes (force N, moment about the surface centre N mm, at the
    analog rate): a type 2 plate with its sensor at the surface centre."""
    geometry = PlateGeometry(2, np.asarray(corners_mm, dtype=float).reshape(4, 3), np.zeros(3))
    r = geometry.axes
    samples = np.concatenate([force @ r, moment @ r], axis=1)        # the plate's own axes
    return ForcePlate(number, geometry, np.asarray(force, dtype=float),
                      np.asarray(moment, dtype=float), float(rate_hz), int(samples_per_frame),
                      tuple(f"FP{number}_{q}" for q in QUANTITIES), samples, UNITS)


def plate_header(trial: Trial) -> list[str]:
    return [f"FP{p.number}_{q}_s{j}" for p in trial.plates
            for j in range(p.samples_per_frame) for q in QUANTITIES]


def plate_table(trial: Trial) -> np.ndarray:
    """The plates' columns ``(frames, 6 x samples per frame x plates)`` of a trial sheet."""
    n = len(trial.frame)
    parts = [np.concatenate([p.force[:n * p.samples_per_frame],
                             p.moment[:n * p.samples_per_frame]], axis=1).reshape(n, -1)
             for p in trial.plates]
    return np.concatenate(parts, axis=1) if parts else np.empty((n, 0))


def plate_meta(trial: Trial) -> dict[str, str]:
    """The ``meta`` key that places the trial's plates (none for a trial without)."""
    if not trial.plates:
        return {}
    return {META_PREFIX + trial.name: json.dumps([
        {"number": p.number, "rate_hz": p.rate_hz, "samples_per_frame": p.samples_per_frame,
         "corners_mm": [round(float(v), 6) for v in np.ravel(p.geometry.corners)]}
        for p in trial.plates], separators=(",", ":"))}


def sheet_plates(name: str, header: list[str], values: np.ndarray, meta: dict
                 ) -> tuple[tuple[ForcePlate, ...], tuple[str, ...]]:
    """The plates of a trial sheet's ``FP`` columns, placed by ``meta``, and the one-line
    refusal of each whose load no plate measures (:func:`.plates.load_problem`: that plate's
    kinetics are refused, the trial is read); raises ``ValueError`` naming the column or key
    at fault."""
    cols = {}
    for c, h in enumerate(header):
        m = COLUMN_RE.fullmatch(h)
        if m:
            cols[(int(m["plate"]), int(m["sample"]), m["q"])] = c
    if not cols:
        return (), ()
    key = META_PREFIX + name
    try:
        specs = json.loads(str(meta[key]))
    except KeyError:
        raise ValueError(f"the trial has force-plate columns but meta has no {key!r} "
                         f"placing its plates") from None
    except ValueError as exc:
        raise ValueError(f"meta {key!r} is not JSON ({exc})") from None
    plates, problems = [], []
    for s in specs if isinstance(specs, list) else [{}]:
        try:
            number, rate = int(s["number"]), float(s["rate_hz"])
            per, corners = int(s["samples_per_frame"]), [float(v) for v in s["corners_mm"]]
        except (TypeError, KeyError, ValueError):
            raise ValueError(f"meta {key!r} lists a plate without number, rate_hz, "
                             f"samples_per_frame and corners_mm") from None
        if len(corners) != 12 or not all(map(math.isfinite, corners + [rate])) or rate <= 0 \
                or not 1 <= per <= 1000:
            raise ValueError(f"meta {key!r}: plate {number} has not 12 corner "
                             f"numbers, a positive rate and 1 to 1000 samples a frame")
        idx = []
        for j in range(per):
            for q in QUANTITIES:
                column = cols.get((number, j, q))
                if column is None:
                    raise ValueError(f"plate {number} has no column FP{number}_{q}_s{j}")
                idx.append(column)
        load = values[:, idx].reshape(-1, 6)
        problem = load_problem(load[:, :3], load[:, 3:])
        if problem:
            problems.append(f"force plate {number} (columns FP{number}_...): {problem}")
            continue
        plates.append(lab_plate(number, corners, rate, per, load[:, :3], load[:, 3:]))
    return tuple(plates), tuple(problems)

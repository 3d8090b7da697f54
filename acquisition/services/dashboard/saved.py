"""The dashboard's views of saved work (docs/dashboard.md): a saved trial's curves over the
trial, with the population's band (``--results``); the population's cycle bands of the lab's
walking trials; and a saved walking trial's mean gait cycles against a reference population,
with its scores (``--reference``). Each is a feed message read from the recorder's and the
batch's files, or None while there is nothing to show."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def finite(values: np.ndarray) -> list:
    return [None if not math.isfinite(v) else round(float(v), 3) for v in values]


def band(mean: np.ndarray, sd: np.ndarray) -> dict:
    """A band as the feed sends it: mean and SD, point by point."""
    return {"mean": finite(mean), "sd": finite(sd)}


def cycle_bands_message(results, trial_type: str, joints: list[str]) -> dict | None:
    """The ``cycle_bands`` message: the population's mean and SD over the gait cycle of each
    joint's flexion for ``trial_type`` (``population.xlsx``'s ``cycles_<type>``), or None when
    there is none."""
    from mocaplab.processing.formats.names import POPULATION
    from mocaplab.processing.formats.results import cycles_sheet, read_bands
    from mocaplab.shared.errors import MocapError

    try:
        bands = read_bands(Path(results) / POPULATION, cycles_sheet(trial_type),
                           [f"{j}_flexion" for j in joints])
    except MocapError:
        return None
    if not bands:
        return None
    return {"type": "cycle_bands", "trial_type": trial_type,
            "bands": {name: band(mean, sd)
                      for name, (mean, sd) in bands.items()}}


def saved_curves(recordings, subject: str, trial: str, results=None) -> dict | None:
    """The ``trial_curves`` message of a saved trial: its joint angles over 0-100 % of the trial
    from ``<recordings>/<subject>_kinematics.xlsx``, and the population's mean and SD of its
    trial type from ``<results>/population.xlsx`` when given; None until the recorder has
    written the trial's sheet (or when it cannot be read)."""
    from mocaplab.processing.analysis.pipeline import normalise_time
    from mocaplab.processing.formats.names import POPULATION, kinematics_workbook
    from mocaplab.processing.formats.results import curves_sheet, read_bands
    from mocaplab.processing.formats.workbook import read_kinematics_workbook
    from mocaplab.processing.records import trial_type
    from mocaplab.shared.errors import MocapError

    book = Path(recordings) / kinematics_workbook(subject)
    if not book.is_file():
        return None
    try:
        _, trials = read_kinematics_workbook(book)
    except MocapError:
        return None
    found = next((t for t in trials if t.name == trial), None)
    if found is None:
        return None
    angles = found.angle_columns()
    curves = normalise_time(found.time_s, found.values[:, angles])
    message: dict[str, Any] = {"type": "trial_curves", "subject": subject, "trial": trial,
               "trial_type": trial_type(trial),
               "curves": {found.columns[i]: finite(curves[:, k]) for k, i in enumerate(angles)},
               "bands": None}
    if results is not None:
        try:
            bands = read_bands(Path(results) / POPULATION, curves_sheet(trial_type(trial)),
                               [found.columns[i] for i in angles])
        except MocapError:
            bands = None
        if bands is not None:
            message["bands"] = {name: band(mean, sd)
                                for name, (mean, sd) in bands.items()}
    return message


def saved_cycles(recordings, subject: str, trial: str, reference) -> dict | None:
    """The ``trial_cycles`` message of a saved walking trial: each side's mean cycle (101
    points, 0-100 % of the gait cycle) of every variable the reference scores, from the
    ``cycle_curves`` sheet of ``<recordings>/<subject>_kinematics.xlsx``, the reference's mean
    and SD of each, the trial's GVS and GPS against it, each with its z against the reference's
    own distribution (docs/scores.md), as ``mocaplab report`` computes them for a subject. None
    for a trial of another type than the reference's, or until its cycles are written; a
    trial the reference cannot score gets its curves and the one-line reason."""
    from mocaplab.processing.formats.names import kinematics_workbook
    from mocaplab.processing.formats.reference import SIDES, cycle_rows, of_trial_type, score, side_means
    from mocaplab.processing.formats.workbook import read_sheet_rows
    from mocaplab.shared.errors import MocapError, ReferencePopulationError

    if not of_trial_type(trial, reference.trial_type):
        return None
    book = Path(recordings) / kinematics_workbook(subject)
    if not book.is_file():
        return None
    try:
        sheet = read_sheet_rows(book, ["cycle_curves"]).get("cycle_curves")
        if not sheet:
            return None
        own = [sheet[0]] + [r for r in sheet[1:] if r and r[0] == trial]
        if len(own) < 2:
            return None
        variables, stacks = cycle_rows(own, reference.trial_type, book)
    except MocapError:
        return None
    curves = side_means(stacks, variables)
    message = {"type": "trial_cycles", "subject": subject, "trial": trial,
               "trial_type": reference.trial_type,
               "cycles": {side: len(c) for side, c in stacks.items() if c},
               "sides": {}, "scores": [], "gps": None, "error": None}
    for side in SIDES:
        shown = {}
        for v in reference.scored(side):
            mine, ref = curves.get((v, side)), reference.curves.get((v, side))
            shown[v] = {"curve": None if mine is None else finite(mine),
                        **({"mean": None, "sd": None} if ref is None else band(*ref[:2]))}
        message["sides"][side] = shown
    try:
        rows = score(curves, reference, where=f"{book}, trial {trial!r}")
    except ReferencePopulationError as exc:
        message["error"] = str(exc)
        return message
    message["scores"] = [{"side": side, "variable": v, "gvs_deg": round(g, 3),
                          "z": None if not math.isfinite(z) else round(z, 3)}
                         for side, v, g, z in rows]
    message["gps"] = {("overall" if v == "GPS_overall" else side): round(g, 3)
                      for side, v, g, _ in rows if v.startswith("GPS")}
    return message

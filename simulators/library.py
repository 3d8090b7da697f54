"""The scenes a simulator replays: one trial of a subject workbook or a C3D file (or a built-in
synthetic gait trial), or every trial of a folder of subjects, each turned into tool poses by
:func:`~mocaplab.simulators.scene.scene_from_markers`."""

from __future__ import annotations

from pathlib import Path

from mocaplab.processing.numerics.signal import sample_rate_hz
from mocaplab.shared.errors import MocapError

from .scene import scene_from_markers


def _trial_scene(chosen, landmarks, config, rate_hz: float | None, faults, source: str):
    """The scene of one recorded trial; marker faults (extra occlusion and noise) are applied
    before the tool poses are fitted."""
    try:
        rate = rate_hz or sample_rate_hz(chosen.time_s)
    except ValueError as exc:
        raise MocapError(f"{source}: {exc}") from None
    markers = chosen.select(config.marker_names)
    extra = tuple(m for m in chosen.marker_names if m not in config.marker_names)
    strays = chosen.select(extra) if extra else None
    if faults is not None and (faults.noise or faults.occlusion):
        from .faults import FaultState

        markers = FaultState(faults).damage_markers(markers)
    try:
        return scene_from_markers(markers, config, rate_hz=rate, strays_mm=strays,
                                  landmarks=landmarks, plates=chosen.plates,
                                  stray_names=extra if strays is not None else ())
    except ValueError as exc:
        raise MocapError(f"{source}: {exc}") from None


def build_scene(workbook: Path | None, trial: str | None, config_path: Path | None,
                rate_hz: float | None, faults=None, c3d: Path | None = None):
    """The scene to replay: a workbook's trial, a C3D trial (its markers named as the lab
    file's), or a built-in synthetic gait trial."""
    from mocaplab.processing.config import load_config

    config = load_config(config_path)
    if c3d is not None:
        from mocaplab.processing.formats.c3d import read_c3d

        _, chosen = read_c3d(c3d, max_mb=config.limits.max_workbook_mb)
        source = f"C3D trial {c3d}"
        return _trial_scene(chosen, {}, config, rate_hz, faults, source), source
    if workbook is None:
        from mocaplab.processing.synthetic import make_subject

        subject = make_subject("SIM", seed=1, activities=("gait",), duration_s=10.0)
        chosen = subject.record.trials[1]
        landmarks = subject.record.landmarks
        source = "built-in synthetic gait trial"
    else:
        from mocaplab.processing.formats.workbook import read_subject_workbook

        record = read_subject_workbook(workbook, max_mb=config.limits.max_workbook_mb)
        names = [t.name for t in record.trials]
        if not names:
            raise MocapError(f"{workbook}: no readable trial")
        wanted = trial or next((n for n in names if n != "static"), names[0])
        if wanted not in names:
            raise MocapError(f"{workbook}: no trial {wanted!r} (trials: {', '.join(names)})")
        chosen = record.trials[names.index(wanted)]
        landmarks = record.landmarks
        source = f"trial {wanted!r} of {workbook}"
    return _trial_scene(chosen, landmarks, config, rate_hz, faults, source), source


def build_library(folder: Path, config_path: Path | None, rate_hz: float | None, faults=None,
                  warn=None) -> dict:
    """Every trial of every subject workbook and subject folder of C3D trials in ``folder`` (the
    batch's layouts), as scenes named ``"<subject>/<trial>"`` (subjects in file order, trials in
    sheet or file-name order). A subject that cannot
    be read is passed over with a warning (``warn(text)``), as the batch does."""
    from mocaplab.processing.batch.subject import discover, read_job
    from mocaplab.processing.config import load_config

    config = load_config(config_path)
    if not folder.is_dir():
        raise MocapError(f"{folder}: not a folder of subject workbooks")
    library = {}
    for job in discover(folder):
        if job.kind not in ("workbook", "c3d"):
            continue
        try:
            record = read_job(job, config)
            for t in record.trials:
                library[f"{record.subject_id}/{t.name}"] = _trial_scene(
                    t, record.landmarks, config, rate_hz, faults,
                    f"trial {t.name!r} of {job.paths[0]}")
        except MocapError as exc:
            if warn is not None:
                warn(f"warning: subject {job.label} passed over: {exc}")
    if not library:
        raise MocapError(f"{folder}: no subject workbook or C3D folder with a readable trial")
    return library

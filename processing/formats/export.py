"""``mocaplab export``: a subject workbook, a kinematics workbook or a C3D trial into the files
other tools read (docs/formats.md).

| input | ``c3d`` | ``trc`` | ``mot`` |
| --- | --- | --- | --- |
| subject workbook ``<subject>.xlsx`` | markers, subject info, gait events | markers | - |
| kinematics workbook ``<subject>_kinematics.xlsx`` | angles as angle points | - | angles |
| C3D trial ``<subject>/<trial>.c3d`` | - | markers | its plates' external loads |

Every file is ``OUT/<subject>_<trial>.<ext>`` (the angles of a kinematics workbook as
``<subject>_<trial>_angles.c3d``, beside its markers; a C3D trial's ground reactions as
``<subject>_<trial>_grf.mot`` with its OpenSim ExternalLoads setup ``_grf.xml``), written
under a temporary name and moved into place. A file that is already there is never replaced
(it is that trial's failure) unless ``replace`` says so (``--replace``); an input never is.
Subject and trial names are checked by their readers, so none becomes a path outside ``OUT``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocaplab.shared.errors import DataFileError, WorkbookError
from mocaplab.shared.names import is_trial_name

from ..config import COMPONENTS, LabConfig, default_config
from ..records import MarkedEvent, Trial
from .c3d import read_c3d, trial_rate, write_c3d
from .names import kinematics_subject, kinematics_workbook
from .opensim import external_load_columns, write_external_loads_xml, write_mot, write_trc
from .workbook import (
    check_subject_id,
    read_kinematics_workbook,
    read_sheet_rows,
    read_subject_workbook,
)

FORMATS = ("c3d", "trc", "mot")


@dataclass
class Exported:
    files: list[Path]
    notes: list[str]
    failures: list[str]
    replace: bool = False

    def target(self, out: Path, name: str) -> Path | None:
        """``out / name`` to write, or None (a failure said) when a file is there already
        that this export may not replace."""
        path = out / name
        if path.exists() and not self.replace and path not in self.files:
            self.failures.append(f"{path} exists; not replaced (--replace replaces it)")
            return None
        return path


def _rate(meta: dict) -> float | None:
    try:
        rate = float(meta.get("rate_hz"))  # type: ignore[arg-type]  # None: no rate
    except (TypeError, ValueError):
        return None
    return rate if rate > 0 else None


def _markers(subject: str, trials: list[Trial], info: dict, rate_hz: float | None,
             kinds: list[str], out: Path, done: Exported) -> None:
    for trial in trials:
        try:
            rate = trial_rate(trial, rate_hz)
        except ValueError as exc:
            done.failures.append(str(exc))
            continue
        if "c3d" in kinds and (target := done.target(out, f"{subject}_{trial.name}.c3d")):
            done.notes += write_c3d(target, trial, rate_hz=rate, info=info)
            done.files.append(target)
        if "trc" in kinds and (target := done.target(out, f"{subject}_{trial.name}.trc")):
            write_trc(target, trial, rate_hz=rate)
            done.files.append(target)


def _angles(path: Path, kinds: list[str], out: Path, done: Exported, max_mb: float) -> None:
    subject, trials = read_kinematics_workbook(path, max_mb=max_mb)
    for tr in trials:
        angle_cols = tr.angle_columns()
        names = [tr.columns[i] for i in angle_cols]
        values = tr.values[:, angle_cols]
        if "mot" in kinds and (target := done.target(out, f"{subject}_{tr.name}.mot")):
            write_mot(target, f"{subject}_{tr.name}", tr.time_s, names, values)
            done.files.append(target)
        if "c3d" in kinds:
            joints = [n[:-len("_flexion")] for n in names if n.endswith("_flexion")]
            col = {n: i for i, n in enumerate(names)}
            if any(f"{j}_{c}" not in col for j in joints for c in COMPONENTS):
                done.failures.append(f"{path}, sheet {tr.name!r}: a joint lacks one of its "
                                     f"{', '.join(COMPONENTS)} columns; no C3D written")
                continue
            xyz = np.stack([values[:, [col[f"{j}_{c}"] for c in COMPONENTS]] for j in joints],
                           axis=1) if joints else np.empty((len(tr.time_s), 0, 3))
            dt = np.diff(tr.time_s)
            if len(dt) == 0 or not np.all(dt > 0):
                done.failures.append(f"{path}, sheet {tr.name!r}: times do not increase; no "
                                     f"C3D written")
                continue
            rate = float(1.0 / np.median(dt))
            frame = np.rint(tr.time_s * rate).astype(np.int64) + 1
            carrier = Trial(tr.name, frame, tr.time_s, (), np.empty((len(frame), 0, 3)))
            target = done.target(out, f"{subject}_{tr.name}_angles.c3d")
            if target is None:
                continue
            done.notes += write_c3d(target, carrier, rate_hz=rate,
                                    angles=(tuple(f"{j}Angles" for j in joints), xyz))
            done.files.append(target)


GRF_BODIES = {"L": "calcn_l", "R": "calcn_r"}    # the feet of OpenSim's gait models


def _external_loads(path: Path, subject: str, trial: Trial, config: LabConfig, out: Path,
                    done: Exported) -> None:
    """The trial's ground reactions per foot (docs/kinetics.md) as OpenSim's external loads:
    ``<subject>_<trial>_grf.mot`` (N, m, N m, lab axes; zero where a foot bears no assigned
    load) and the ExternalLoads setup ``_grf.xml`` that reads it."""
    from mocaplab.shared.errors import MocapError

    from ..analysis.kinetics import kinetic_plates
    from ..analysis.pipeline import Layout, process_trial

    if config.kinetics is None or not (trial.plates or trial.plate_errors):
        done.failures.append(f"{path}: holds no force plates (or lab {config.name!r} has no "
                             f"[kinetics]); no external loads written")
        return
    try:
        layout = Layout.from_config(config)
        _, clean = process_trial(trial, config, layout, path=str(path), known_local={})
        plates = kinetic_plates(trial, clean, layout.names, config, where=str(path),
                              max_gap_s=config.preprocessing.max_gap_s)
    except (MocapError, ValueError) as exc:
        said = str(exc).replace(f"{path}: ", "")          # the file is named once, first
        done.failures.append(f"{path}: no external loads: {said}")
        return
    if plates is None:
        done.failures.append(f"{path}: no external loads: the trial has no force plates the "
                             f"lab's kinetics can use")
        return
    name = f"{subject}_{trial.name}_grf"
    target = done.target(out, f"{name}.mot")
    xml = done.target(out, f"{name}.xml")
    if target is None or xml is None:
        return
    cols, values = [], []
    for side in plates.sides:
        load = plates.loads[side]
        cols += external_load_columns((side,))
        values += [load.force, np.where(load.loaded[:, None], load.cop / 1000.0, 0.0),
                   load.free_moment / 1000.0]
    write_mot(target, name, trial.time_s, cols, np.column_stack(values), in_degrees=False)
    write_external_loads_xml(xml, target.name, plates.sides, GRF_BODIES)
    done.files += [target, xml]
    done.notes += [f"{c.reason}: force plate {trial.plates[c.plate].number}, frames "
                   f"{int(trial.frame[c.start])}-{int(trial.frame[c.end - 1])} left out"
                   for c in plates.contacts if c.side is None]


def export_file(path: str | Path, kinds: list[str], out_dir: str | Path, *,
                max_mb: float = 500.0, replace: bool = False,
                config: LabConfig | None = None) -> Exported:
    """Write ``kinds`` (of :data:`FORMATS`) of the trials of ``path`` into ``out_dir`` (files
    there already replaced only with ``replace``). Raises :class:`DataFileError` for an input
    that cannot be read or cannot give a kind asked for, or an ``out_dir`` that cannot be
    written into."""
    path, out = Path(path), Path(out_dir)
    done = Exported([], [], [], replace)
    try:
        return _export(path, kinds, out, done, max_mb, config or default_config())
    except OSError as exc:
        where = exc.filename or out
        raise WorkbookError(f"cannot write the export into {out} ({where}: "
                            f"{exc.strerror or exc})", path=str(path)) from None


def _export(path: Path, kinds: list[str], out: Path, done: Exported, max_mb: float,
            config: LabConfig) -> Exported:
    suffix = path.suffix.lower()
    is_kinematics = kinematics_subject(path) is not None
    offers = ("mot", "c3d") if is_kinematics else ("trc", "mot") if suffix == ".c3d" else \
        ("c3d", "trc")
    refused = [k for k in kinds if k not in offers]
    if refused:
        what = "a kinematics workbook" if is_kinematics else "a C3D trial" \
            if suffix == ".c3d" else "a subject workbook"
        hint = ""
        if "mot" in refused and not is_kinematics and suffix != ".c3d":
            hint = (f"; the angles are in the kinematics workbook beside it: mocaplab export "
                    f"{path.with_name(kinematics_workbook(path.stem))} --to mot")
        raise WorkbookError(f"{', '.join(refused)} cannot be made from {what} (it gives "
                            f"{', '.join(offers)}){hint}", path=str(path))
    out.mkdir(parents=True, exist_ok=True)
    if is_kinematics:
        _angles(path, kinds, out, done, max_mb)
    elif suffix == ".c3d":
        info, trial = read_c3d(path, max_mb=max_mb)
        # the subject the file names (mocaplab's own C3D files do), else its folder's
        subject = info.get("id") or check_subject_id(path.parent.name, where=str(path))
        prefix = f"{subject}_"
        if trial.name.startswith(prefix) and is_trial_name(trial.name[len(prefix):]):
            trial = dataclasses.replace(trial, name=trial.name[len(prefix):])  # an export's
        _markers(subject, [trial], info, None, kinds, out, done)
        if "mot" in kinds:
            _external_loads(path, subject, trial, config, out, done)
    else:
        record = read_subject_workbook(path, max_mb=max_mb)
        done.failures += [msg for _, msg in record.trial_errors]
        trials = record.trials
        beside = path.with_name(kinematics_workbook(record.subject_id))
        if "c3d" in kinds and beside.is_file():
            marks = gait_events(beside, max_mb=max_mb)
            trials = [dataclasses.replace(t, events=marks.get(t.name, t.events)) for t in trials]
        _markers(record.subject_id, trials, record.info, _rate(record.meta), kinds, out, done)
    return done


C3D_LABELS = {"foot_strike": "Foot Strike", "foot_off": "Foot Off"}
C3D_CONTEXTS = {"L": "Left", "R": "Right"}


def gait_events(path: Path, *, max_mb: float) -> dict[str, tuple[MarkedEvent, ...]]:
    """The gait events of a kinematics workbook's ``events`` sheet (docs/gait.md) by trial, as
    C3D events (``Foot Strike``/``Foot Off`` on ``Left``/``Right``); none if it has no such
    sheet or cannot be read (the export goes on without them)."""
    try:
        rows = read_sheet_rows(path, ["events"], max_mb=max_mb).get("events") or []
    except DataFileError:
        return {}
    out: dict[str, list[MarkedEvent]] = {}
    for row in rows[1:]:
        try:
            trial, side, event, _, time_s = row[:5]
            mark = MarkedEvent(C3D_LABELS[event], C3D_CONTEXTS[side], float(time_s))
        except (KeyError, ValueError, TypeError):
            continue                       # a row that is not an event of ours
        out.setdefault(str(trial), []).append(mark)
    return {k: tuple(v) for k, v in out.items()}

"""One subject from its record to its kinematics: the paper's method applied trial by trial.

A trial that cannot be processed is listed in ``failures`` and the subject's other trials go on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocaplab.shared.errors import GaitError, MocapError, TrialError

from ..config import COMPONENTS, LabConfig
from ..numerics.anthropometry import SideIndex, anthropometry
from ..numerics.gait import (
    UNIT_AXES,
    GaitResult,
    analyse,
    file_events,
    foot_progression,
    pelvis_angles,
    progression_frame,
    segment_cycles,
)
from ..numerics.kinematics import JointIndex, joint_kinematics
from ..numerics.posture import segment_problems
from ..numerics.preprocess import LEFT_MISSING, RIGID_FIT, SPLINE, BodyIndex, fill_gaps, fill_runs, preprocess
from ..numerics.rigid import technical_frame
from ..numerics.signal import cutoff_problem, resample_between, sample_rate_hz
from ..records import SubjectRecord, Trial, trial_type
from .kinetics import KineticsResult, contact_warnings, kinetic_cycles, kinetic_plates

CURVE_POINTS = 101
MIN_FRAMES = 4


@dataclass
class TrialResult:
    """Kinematics of one trial: arrays ``(n, n_joints, 3)`` in degrees, deg/s and deg/s^2."""

    name: str
    frame: np.ndarray
    time_s: np.ndarray
    angles: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    quality: list[tuple[str, int, int, int, int, int]]
    runs: list[tuple[str, str, int, int]]
    gait: GaitResult | None = None      # a gait trial's events, cycles and per-cycle curves
    kinetics: KineticsResult | None = None   # a trial with force plates: moments and powers
    kinetics_warnings: list[str] = field(default_factory=list)   # contacts left out
    gait_warnings: list[str] = field(default_factory=list)       # gait analysis not done
    # the filters the lab asks for that this trial's rates left out: setting -> why, one line
    # (the settings sheet says so: formats.results.trial_settings_rows)
    unfiltered: dict[str, str] = field(default_factory=dict)

    @property
    def trial_type(self) -> str:
        return trial_type(self.name)

    def curves(self) -> np.ndarray:
        """Time-normalised angles ``(101, n_joints, 3)``, 0 to 100 % of the trial."""
        return normalise_time(self.time_s, self.angles)


@dataclass
class SubjectResult:
    subject_id: str
    info: dict
    joints: tuple[str, ...]
    trials: list[TrialResult] = field(default_factory=list)
    anthropometry: list[tuple[str, str, float, str]] = field(default_factory=list)
    anthropometry_trial: str = ""
    failures: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # against a reference population (docs/scores.md): trial_type, side, variable, gvs_deg, z
    scores: list[tuple] = field(default_factory=list)


@dataclass(frozen=True)
class Layout:
    """The lab configuration as indices into the marker array ``config.marker_names``."""

    names: tuple[str, ...]
    bodies: list[BodyIndex]
    joints: list[JointIndex]
    sides: list[SideIndex]
    pelvis_width: tuple[int, int] | None

    @classmethod
    def from_config(cls, config: LabConfig) -> "Layout":
        names = config.marker_names
        pos = {m: i for i, m in enumerate(names)}
        bodies = [BodyIndex(b.name, tuple(pos[m] for m in b.markers),
                            tuple(pos[m] for m in b.frame),  # type: ignore[arg-type]
                            tuple(pos[v] for v in config.carried_markers(b.name)))
                  for b in config.bodies]
        bpos = {b.name: i for i, b in enumerate(config.bodies)}
        joints = [JointIndex(j.name, bpos[j.reference], bpos[j.moving], j.signs)
                  for j in config.joints]
        sides = [SideIndex(s.name, tuple(pos[m] for m in config.body(s.thigh).frame),  # type: ignore
                           pos[s.greater_trochanter], pos[s.lateral_knee], pos[s.medial_knee],
                           pos[s.lateral_ankle], pos[s.medial_ankle], s.hip_offset_mm)
                 for s in config.anthropometry.sides]
        pw = config.anthropometry.pelvis_width
        return cls(names, bodies, joints, sides,
                   (pos[pw[0]], pos[pw[1]]) if pw else None)


def normalise_time(time_s: np.ndarray, values: np.ndarray, points: int = CURVE_POINTS
                   ) -> np.ndarray:
    """Resample ``values`` (time first) at ``points`` instants from the first to the last sample;
    a point falls to NaN where its nearest sample is missing."""
    t = np.asarray(time_s, dtype=float)
    return resample_between(t, values, t[0], t[-1], points)


def known_local(record: SubjectRecord, config: LabConfig, layout: Layout,
                 warnings: list[str]) -> dict[int, np.ndarray]:
    pos = {m: i for i, m in enumerate(layout.names)}
    out: dict[int, np.ndarray] = {}
    for name, (body, xyz) in record.landmarks.items():
        carrier = config.virtual_markers.get(name)
        if carrier is None:
            warnings.append(f"landmark {name!r} is not a virtual marker of lab {config.name!r}; "
                            f"ignored")
        elif carrier != body:
            warnings.append(f"landmark {name!r} was digitised on body {body!r} but lab "
                            f"{config.name!r} has it carried by {carrier!r}; ignored")
        else:
            out[pos[name]] = xyz
    return out


def _check_columns(trial: Trial, config: LabConfig, path: str) -> None:
    present = set(trial.marker_names)
    lacking = [m for m in config.body_markers if m not in present]
    if lacking:
        raise TrialError(f"marker column(s) {', '.join(lacking)} required by lab {config.name!r} "
                         f"are missing", path=path, sheet=trial.name)
    if len(trial.frame) < MIN_FRAMES:
        raise TrialError(f"only {len(trial.frame)} frame(s); at least {MIN_FRAMES} are needed",
                         path=path, sheet=trial.name)


def process_trial(trial: Trial, config: LabConfig, layout: Layout, *, path: str,
                  known_local: dict[int, np.ndarray]) -> tuple[TrialResult, np.ndarray]:
    """Preprocess and compute one trial; returns the result and the clean markers."""
    _check_columns(trial, config, path)
    raw = trial.select(layout.names)
    cutoff = config.filter.cutoff_hz if config.filter.enabled else None
    skipped = None if cutoff is None else cutoff_problem(cutoff, sample_rate_hz(trial.time_s))
    pre = preprocess(raw, trial.time_s, layout.bodies,
                     max_gap_s=config.preprocessing.max_gap_s,
                     rigidity_tol_mm=config.preprocessing.rigidity_tol_mm,
                     error_points=config.preprocessing.error_points, known_local=known_local,
                     filter_cutoff_hz=None if skipped else cutoff, filter_order=config.filter.order)
    for b in config.bodies:
        for m in b.frame:
            j = layout.names.index(m)
            if pre.originally_missing[:, j].all():
                raise TrialError(f"marker {m!r} (frame-defining, body {b.name!r}) has no valid "
                                 f"sample", path=path, sheet=trial.name, cell=f"column {m}_x")
    kin = joint_kinematics(pre.markers, trial.time_s, layout.bodies, layout.joints,
                           convention=config.convention,
                           derivative_method=config.derivatives.method)
    valid = np.isfinite(kin.angles_deg[:, :, 0]).sum(axis=0)
    if valid.max(initial=0) < MIN_FRAMES:
        raise TrialError(f"fewer than {MIN_FRAMES} valid frames: no joint can be computed in more "
                         f"than {int(valid.max(initial=0))} frame(s)", path=path, sheet=trial.name)
    in_sheet = set(trial.marker_names)
    quality = []
    for j, m in enumerate(layout.names):
        if m not in in_sheet and (pre.method[:, j] == LEFT_MISSING).all():
            continue
        quality.append((m, int(pre.originally_missing[:, j].sum()), int(pre.error_point[:, j].sum()),
                        int((pre.method[:, j] == RIGID_FIT).sum()),
                        int((pre.method[:, j] == SPLINE).sum()),
                        int((pre.method[:, j] == LEFT_MISSING).sum())))
    runs = [(layout.names[j], method, a, b)
            for j, method, a, b in fill_runs(pre.method, pre.error_point, trial.frame)]
    result = TrialResult(trial.name, trial.frame, trial.time_s, kin.angles_deg, kin.velocity_dps,
                         kin.acceleration_dps2, quality, runs)
    if skipped:
        result.unfiltered["filter"] = f"none: {skipped} of the frames"
    return result, pre.markers


def _pelvis_markers(config: LabConfig) -> tuple[str, ...]:
    """The markers whose mean is the ``[gait]`` pelvis centre: a body's markers, when
    ``gait.pelvis`` names one body, else the markers it lists."""
    g = config.gait
    assert g is not None
    bodies = {b.name: b for b in config.bodies}
    if len(g.pelvis) == 1 and g.pelvis[0] in bodies:
        return tuple(bodies[g.pelvis[0]].markers)
    return tuple(g.pelvis)


def gait_points_lacking(trial: Trial, layout: Layout, config: LabConfig) -> str | None:
    """Which ``[gait]`` point the trial does not hold at all (``gait.heel.L: marker 'LHEE' is
    not in the trial``), or None."""
    g = config.gait
    assert g is not None
    held = set(layout.names) | set(trial.marker_names)
    for key, marker in ([("pelvis", m) for m in _pelvis_markers(config)]
                        + [(f"heel.{s_}", m) for s_, m in g.heel]
                        + [(f"toe.{s_}", m) for s_, m in g.toe]):
        if marker not in held:
            return f"gait.{key}: marker {marker!r} is not in the trial"
    return None


def gait_of(trial: Trial, tr: TrialResult, clean: np.ndarray, layout: Layout, config: LabConfig,
            *, path: str, plate_events: list | None = None) -> GaitResult:
    """The gait analysis of a trial (docs/gait.md) from the lab's ``[gait]`` points: body and
    virtual markers as preprocessed, other markers of the trial gap-filled by the same spline.
    The trial holds every point (:func:`gait_points_lacking` says which it does not)."""
    g = config.gait
    assert g is not None
    pos = {m: i for i, m in enumerate(layout.names)}

    def point(marker: str) -> np.ndarray:
        if marker in pos:
            return clean[:, pos[marker]]
        return fill_gaps(trial.select((marker,)), trial.time_s,
                         max_gap_s=config.preprocessing.max_gap_s)[:, 0]

    pelvis = np.mean([point(m) for m in _pelvis_markers(config)], axis=0)
    heel = {side: point(m) for side, m in g.heel}
    toe = {side: point(m) for side, m in g.toe}
    own = file_events(trial.time_s, trial.events) if g.events == "file" else None
    try:
        result = analyse(trial.time_s, tr.angles, pelvis, heel, toe, own_events=own,
                         plate_events=plate_events)
    except GaitError as exc:
        raise TrialError(f"gait: {exc}", path=path, sheet=trial.name) from None
    names = g.segment_variables()
    if names and result.cycles:
        def rotation(body: str) -> np.ndarray:
            return technical_frame(*(clean[:, pos[m]] for m in config.body(body).frame))

        assert result.direction is not None                    # there are cycles
        frame = progression_frame(result.direction, np.array(UNIT_AXES[g.vertical], float))
        forward = np.array(UNIT_AXES[g.foot_forward], dtype=float)
        pelvis_rot = pelvis_angles(rotation(g.pelvis_body), frame) if g.pelvis_body else None
        feet = {side: foot_progression(rotation(body), frame, forward, side)
                for side, body in g.feet}
        result.segment_names = names
        result.segment_curves = segment_cycles(trial.time_s, result, names, pelvis_rot, feet)
    return result


@dataclass
class TrialOutcome:
    """One trial's part of its subject's result (:func:`subject_trial`): its kinematics, or None
    when it has none, with the one-line failures (the first says why there are no kinematics;
    with kinematics, the gait analysis or kinetics that failed) and its warnings (the sheet's
    notes, the contacts its kinetics left out)."""

    name: str
    result: TrialResult | None
    clean: np.ndarray | None
    failures: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def subject_trial(record: SubjectRecord, trial: Trial, config: LabConfig, layout: Layout, *,
                  known: dict[int, np.ndarray], path: str) -> TrialOutcome:
    """One trial of ``record`` as every caller computes it (the batch for each trial of a
    subject, the recorder for the trial it just saved): :func:`trial_kinematics` with the
    subject's info (body mass, sex). Never raises for a defect of the trial itself."""
    out = TrialOutcome(trial.name, None, None, warnings=list(trial.notes))
    try:
        tr, markers, failures = trial_kinematics(trial, config, layout, path=path,
                                                 known_local=known, info=record.info)
    except MocapError as exc:
        out.failures.append(str(exc))
        return out
    except (ValueError, np.linalg.LinAlgError) as exc:
        out.failures.append(f"{path}: sheet {trial.name!r}: cannot compute kinematics ({exc})")
        return out
    out.result, out.clean, out.failures = tr, markers, failures
    out.warnings.extend(tr.kinetics_warnings + tr.gait_warnings)
    out.warnings.extend(posture_warnings(trial.name, markers, layout, config, path))
    return out


def process_subject(record: SubjectRecord, config: LabConfig, *, path: str = "") -> SubjectResult:
    """The paper's method for every trial of a subject (:func:`subject_trial`), then its
    anatomical parameters (docs/kinematics.md section 3).

    Parameters
    ----------
    record : SubjectRecord
        The subject: from :func:`read_subject_workbook`, :func:`read_c3d_subject` or
        :func:`make_subject`.
    config : LabConfig
        The lab.
    path : str
        Where the subject came from, named in its failures and warnings.

    Returns
    -------
    SubjectResult
        Per trial its angles ``(n, joints, 3)`` in degrees with their velocities and
        accelerations, quality and fills, and its gait cycles and kinetics where the lab asks
        for them; the trials that failed, each with its one-line reason (the others stand).
    """
    layout = Layout.from_config(config)
    result = SubjectResult(record.subject_id, dict(record.info), tuple(j.name for j in config.joints),
                           failures=list(record.trial_errors))
    known = known_local(record, config, layout, result.warnings)
    clean: dict[str, np.ndarray] = {}
    source: str | None = None
    for trial in record.trials:
        done = subject_trial(record, trial, config, layout, known=known, path=path)
        result.warnings.extend(done.warnings)
        result.failures.extend((trial.name, failure) for failure in done.failures)
        if done.result is None or done.clean is None:
            continue
        result.trials.append(done.result)
        clean[trial.name] = done.clean
        if gives_anthropometry(trial.name, config, have_one=source is not None):
            source = trial.name
    if source is not None:
        result.anthropometry_trial = source
        result.anthropometry, lacking = anthropometry_of(clean[source], source, layout)
        result.warnings.extend(lacking)
    return result


def trial_kinematics(trial: Trial, config: LabConfig, layout: Layout, *, path: str,
                     known_local: dict[int, np.ndarray], info: dict | None = None
                     ) -> tuple[TrialResult, np.ndarray, list[str]]:
    """One trial's kinematics as the batch and the recorder both compute it: its angles and
    derivatives (:func:`process_trial`), for a trial type of the lab's ``[gait]`` section its
    gait analysis, and for a trial with force plates its kinetics (docs/kinetics.md, from the
    subject's ``info``: its body mass and sex). Returns the result, the clean markers, and the
    one-line failures of the gait analysis and the kinetics (the kinematics stand)."""
    tr, markers = process_trial(trial, config, layout, path=path, known_local=known_local)
    failures: list[str] = []

    def kinetics(step):
        """``step()``, its failure said as the trial's kinetics' own, one line."""
        try:
            return step()
        except MocapError as exc:
            failures.append(str(exc))
        except (ValueError, np.linalg.LinAlgError) as exc:
            failures.append(f"{path}: sheet {trial.name!r}: kinetics: cannot be computed "
                            f"({exc})")
        return None

    plates = kinetics(lambda: kinetic_plates(trial, markers, layout.names, config, where=path,
                                           max_gap_s=config.preprocessing.max_gap_s))
    if plates is not None:
        tr.kinetics_warnings = contact_warnings(plates.contacts, trial)
        if plates.unfiltered:
            tr.unfiltered["kinetics_filter"] = "unfiltered " + "; ".join(plates.unfiltered)
    if config.gait is not None and config.gait.analyses(trial.trial_type):
        lacking = gait_points_lacking(trial, layout, config)
        if lacking:
            # the points are not recorded at all (a live NDI trial streams no marker of no
            # body): the angles stand, over the trial as without [gait], and it is said
            tr.gait_warnings.append(
                f"{path}: sheet {trial.name!r}: no gait analysis: {lacking} (docs/gait.md)")
        else:
            try:
                tr.gait = gait_of(trial, tr, markers, layout, config, path=path,
                                  plate_events=plates.events() if plates is not None else None)
            except MocapError as exc:
                failures.append(str(exc))
    if plates is not None:
        tr.kinetics = kinetics(lambda: plates.dynamics(info or {}))
        if tr.kinetics is not None and tr.gait is not None:
            kinetics(lambda: kinetic_cycles(tr.kinetics, tr.gait, trial.time_s))
    return tr, markers, failures


def posture_warnings(name: str, clean: np.ndarray, layout: Layout, config: LabConfig,
                     path: str) -> list[str]:
    """The plausibility check of the legs (:mod:`..numerics.posture`) on one trial's clean
    markers, over the lab's kinetics segments: the static trial's middle frame as a standing
    one, a walk's every frame for a segment pointing up, every trial's lengths. One warning
    line each."""
    if config.kinetics is None:
        return []
    index = {m: j for j, m in enumerate(layout.names)}

    def end(points: tuple[str, ...]) -> np.ndarray | None:
        cols = [index[p] for p in points if p in index]
        return clean[:, cols].mean(axis=1) if cols and len(cols) == len(points) else None

    ends = {}
    for seg in config.kinetics.segments:
        prox, dist = end(seg.proximal), end(seg.distal)
        if prox is not None and dist is not None:
            ends[seg.name] = (seg.table, prox, dist)
    up = np.asarray(UNIT_AXES[config.gait.vertical if config.gait else "+y"], float)
    standing = name == config.anthropometry.static_trial
    walking = config.gait is not None and config.gait.analyses(trial_type(name))
    return [f"{path}: sheet {name!r}: implausible leg: {line} (docs/kinematics.md, "
            f"Plausibility)" for line in segment_problems(ends, up, standing=standing,
                                                           upright=walking)]


def gives_anthropometry(name: str, config: LabConfig, *, have_one: bool) -> bool:
    """Whether trial ``name`` gives the subject's anatomical parameters (docs/kinematics.md
    section 3): the lab's static trial does; until it comes, or for a subject without one, the
    first trial computed does (``have_one``: whether one has given them already). The batch
    applies it to a subject's trials in order, the recorder to each trial as it is saved."""
    return name == config.anthropometry.static_trial or not have_one


def anthropometry_of(clean: np.ndarray, name: str, layout: Layout) -> tuple[list, list[str]]:
    """The anatomical parameters from trial ``name``'s clean markers, and the warning naming
    those its landmarks cannot give."""
    rows = anthropometry(clean, layout.sides, layout.pelvis_width)
    lacking = sorted({p for p, _side, v, _unit in rows if not np.isfinite(v)})
    return rows, [f"trial {name!r} lacks the landmarks for {', '.join(lacking)}"] if lacking else []


def trial_summary(tr: TrialResult, joints: tuple[str, ...]) -> list[tuple]:
    """Per joint and component: peak, minimum, range and the time of the peak."""
    rows: list[tuple] = []
    for j, joint in enumerate(joints):
        for c, comp in enumerate(COMPONENTS):
            col = tr.angles[:, j, c]
            if not np.isfinite(col).any():
                rows.append((tr.name, joint, comp, None, None, None, None))
                continue
            k = int(np.nanargmax(col))
            peak, low = float(col[k]), float(np.nanmin(col))
            rows.append((tr.name, joint, comp, peak, low, peak - low, float(tr.time_s[k])))
    return rows

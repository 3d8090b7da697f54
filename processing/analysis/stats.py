"""Population statistics (docs/kinematics.md section 7, the paper's Fig. 7).

Trial type = trial name without trailing digits. Per subject, trial type, joint and component: the
peak, minimum and range over each trial, averaged over the subject's repetitions; the static trial
is left out. Across subjects: mean, sample SD (ddof = 1; NaN below two subjects) and n.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import COMPONENTS
from ..numerics.gait import cadence_steps_per_min, joint_side
from .pipeline import CURVE_POINTS, SubjectResult

MEASURES = ("peak", "min", "rom")


@dataclass
class SubjectStats:
    """What the population needs of one subject, small enough to send between processes.

    ``measures[trial_type]`` is ``(3 measures, n_joints, 3 components)``; ``curves[trial_type]`` is
    ``(101, n_joints, 3)`` and ``curves_all[trial_type]`` holds each repetition's curves.
    """

    subject_id: str
    joints: tuple[str, ...]
    measures: dict[str, np.ndarray] = field(default_factory=dict)
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    repetitions: dict[str, int] = field(default_factory=dict)
    # gait trials (docs/gait.md): per trial type, the mean curve over the subject's cycles (each
    # joint over its own side's cycles), and the mean of each spatio-temporal parameter by side
    cycle_curves: dict[str, np.ndarray] = field(default_factory=dict)
    spatiotemporal: dict[str, dict[tuple[str, str], float]] = field(default_factory=dict)
    # trials with kinetics (docs/kinetics.md): per trial type, the mean over the cycles on a
    # plate of each joint's moment components and power (101, kinetic joints, 4)
    kinetic_joints: tuple[str, ...] = ()
    kinetic_curves: dict[str, np.ndarray] = field(default_factory=dict)
    scores: list[tuple] = field(default_factory=list)       # docs/scores.md


# the spatiotemporal variables of a gait trial type, in the order population.xlsx and a reference
# population give them (one statement: the reference reads its results in these names)
SPATIOTEMPORAL = ("cadence_steps_per_min", "stride_time_s", "step_time_s", "stride_length_m",
                  "speed_m_s", "stance_pct", "double_support_pct")


def _gait_stats(out: "SubjectStats", ttype: str, trials: list) -> None:
    gaits = [tr.gait for tr in trials if tr.gait is not None and tr.gait.cycles]
    if not gaits:
        return
    joints = out.joints
    curves = np.full((101, len(joints), 3), np.nan)
    for j, joint in enumerate(joints):
        side = joint_side(joint)
        stack = [g.curves[i, :, j] for g in gaits for i, c in enumerate(g.cycles)
                 if side is None or c.side == side]
        if stack:
            curves[:, j] = _nanmean(np.stack(stack))
    out.cycle_curves[ttype] = curves
    values: dict[tuple[str, str], list[float]] = {}
    for g in gaits:
        for c, tm in zip(g.cycles, g.timings):
            for name, v in zip(SPATIOTEMPORAL, (cadence_steps_per_min(c.stride_time_s), c.stride_time_s,
                                                tm.step_time_s, c.stride_length_mm / 1000.0,
                                                c.speed_m_s, c.foot_off_pct,
                                                tm.double_support_pct)):
                values.setdefault((name, c.side), []).append(v)
    out.spatiotemporal[ttype] = {k: float(_nanmean(np.array(v)[:, None])[0])
                                 for k, v in values.items()}


def _kinetic_stats(out: "SubjectStats", ttype: str, trials: list) -> None:
    kins = [tr.kinetics for tr in trials if tr.kinetics is not None
            and tr.kinetics.cycle_curves is not None and len(tr.kinetics.cycle_curves)]
    if not kins:
        return
    joints = tuple(kins[0].moments)
    same = [k for k in kins if tuple(k.moments) == joints]
    out.kinetic_joints = joints
    out.kinetic_curves[ttype] = _nanmean(np.concatenate([k.cycle_curves for k in same]))


def _nanmean(stack: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(stack)
        total = np.where(ok, stack, 0.0).sum(axis=0)
        count = ok.sum(axis=0)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _nan_extreme(a: np.ndarray, fn) -> np.ndarray:
    ok = np.isfinite(a).any(axis=0)
    filled = np.where(np.isfinite(a), a, -np.inf if fn is np.max else np.inf)
    return np.where(ok, fn(filled, axis=0), np.nan)


def subject_stats(result: SubjectResult, *, exclude: tuple[str, ...] = ("static",)) -> SubjectStats:
    """Per trial type, the repetition-averaged measures and time-normalised curves of a subject.
    Trial types are compared without case and named in lower case (``Gait01`` and ``gait02``
    are two gait trials), as a spreadsheet compares the sheet names they become."""
    out = SubjectStats(result.subject_id, result.joints)
    groups: dict[str, list] = {}
    skip = {t.lower() for t in exclude}
    for tr in result.trials:
        kind = tr.trial_type.lower()
        if kind in skip:
            continue
        groups.setdefault(kind, []).append(tr)
    for ttype, trials in groups.items():
        per = []
        for tr in trials:
            hi = _nan_extreme(tr.angles, np.max)
            lo = _nan_extreme(tr.angles, np.min)
            per.append(np.stack([hi, lo, hi - lo]))
        out.measures[ttype] = _nanmean(np.stack(per))
        out.curves[ttype] = _nanmean(np.stack([tr.curves() for tr in trials]))
        out.repetitions[ttype] = len(trials)
        _gait_stats(out, ttype, trials)
        _kinetic_stats(out, ttype, trials)
    out.scores = list(result.scores)
    return out


def mean_sd_n(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Across axis 0, ignoring NaN: mean, sample SD (NaN when n < 2) and n."""
    ok = np.isfinite(values)
    n = ok.sum(axis=0)
    mean = _nanmean(values)
    dev = np.where(ok, values - mean, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.where(n >= 2, np.sqrt((dev ** 2).sum(axis=0) / np.maximum(n - 1, 1)), np.nan)
    return mean, sd, n


@dataclass
class Population:
    """Rows of population.xlsx and the arrays the plots draw."""

    joints: tuple[str, ...]
    trial_types: list[str]
    peak_flexion: list[tuple]
    statistics: list[tuple]
    per_subject: list[tuple]
    curves_mean: dict[str, np.ndarray]
    curves_sd: dict[str, np.ndarray]
    curves_n: dict[str, np.ndarray]
    subject_curves: dict[str, dict[str, np.ndarray]]
    cycles_mean: dict[str, np.ndarray] = field(default_factory=dict)
    cycles_sd: dict[str, np.ndarray] = field(default_factory=dict)
    cycles_n: dict[str, np.ndarray] = field(default_factory=dict)
    foot_off_pct: dict[str, dict[str, float]] = field(default_factory=dict)  # type -> side -> mean
    spatiotemporal: list[tuple] = field(default_factory=list)
    kinetic_joints: tuple[str, ...] = ()
    kinetics_mean: dict[str, np.ndarray] = field(default_factory=dict)   # (101, joints, 4)
    kinetics_sd: dict[str, np.ndarray] = field(default_factory=dict)
    kinetics_n: dict[str, np.ndarray] = field(default_factory=dict)
    scores: list[tuple] = field(default_factory=list)      # subject, then the subject's rows


def population(stats: list[SubjectStats]) -> Population:
    """Combine the subjects' statistics."""
    joints = stats[0].joints if stats else ()
    types = sorted({t for s in stats for t in s.measures})
    pop = Population(joints, types, [], [], [], {}, {}, {}, {})
    for s in sorted(stats, key=lambda s: s.subject_id):
        for t in sorted(s.measures):
            m = s.measures[t]
            for j, joint in enumerate(joints):
                for c, comp in enumerate(COMPONENTS):
                    pop.per_subject.append((s.subject_id, t, joint, comp, *(
                        float(m[k, j, c]) for k in range(3))))
    for s in sorted(stats, key=lambda s: s.subject_id):
        pop.scores += [(s.subject_id, *row) for row in s.scores]
    for t in types:
        having = [s for s in stats if t in s.measures]
        values = np.stack([s.measures[t] for s in having])
        mean, sd, n = mean_sd_n(values)
        for j, joint in enumerate(joints):
            pop.peak_flexion.append((t, joint, float(mean[0, j, 0]), float(sd[0, j, 0]),
                                     int(n[0, j, 0])))
            for c, comp in enumerate(COMPONENTS):
                for k, measure in enumerate(MEASURES):
                    pop.statistics.append((t, joint, comp, measure, float(mean[k, j, c]),
                                           float(sd[k, j, c]), int(n[k, j, c])))
        curves = np.stack([s.curves[t] for s in having])
        cm, cs, cn = mean_sd_n(curves)
        pop.curves_mean[t], pop.curves_sd[t], pop.curves_n[t] = cm, cs, cn
        pop.subject_curves[t] = {s.subject_id: s.curves[t] for s in having}
        walking = [s for s in having if t in s.cycle_curves]
        if walking:
            cm, cs, cn = mean_sd_n(np.stack([s.cycle_curves[t] for s in walking]))
            pop.cycles_mean[t], pop.cycles_sd[t], pop.cycles_n[t] = cm, cs, cn
            keys = sorted({k for s in walking for k in s.spatiotemporal[t]},
                          key=lambda k: (SPATIOTEMPORAL.index(k[0]), k[1]))
            for name, side in keys:
                v = np.array([s.spatiotemporal[t].get((name, side), np.nan) for s in walking])
                mean, sd, n = mean_sd_n(v[:, None])
                pop.spatiotemporal.append((t, name, side, float(mean[0]), float(sd[0]), int(n[0])))
                if name == "stance_pct":
                    pop.foot_off_pct.setdefault(t, {})[side] = float(mean[0])
        kinetic = [s for s in having if t in s.kinetic_curves]
        if kinetic:
            joints_k = kinetic[0].kinetic_joints
            same = [s for s in kinetic if s.kinetic_joints == joints_k]
            pop.kinetic_joints = joints_k
            km, ks, kn = mean_sd_n(np.stack([s.kinetic_curves[t] for s in same]))
            pop.kinetics_mean[t], pop.kinetics_sd[t], pop.kinetics_n[t] = km, ks, kn
    return pop


def percent_axis() -> np.ndarray:
    return np.linspace(0.0, 100.0, CURVE_POINTS)

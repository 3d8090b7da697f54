"""Population statistics (docs/kinematics.md section 7, the paper's Fig. 7).

Trial type = trial name without trailing digits. Per subject, trial type, joint and component: the
peak, minimum and range over each trial, averaged over the subject's repetitions; the static trial
is left out. Across subjects: mean, sample SD (ddof = 1; NaN below two subjects) and n.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import COMPONENTS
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
    """Per trial type, the repetition-averaged measures and time-normalised curves of a subject."""
    out = SubjectStats(result.subject_id, result.joints)
    groups: dict[str, list] = {}
    for tr in result.trials:
        if tr.trial_type in exclude:
            continue
        groups.setdefault(tr.trial_type, []).append(tr)
    for ttype, trials in groups.items():
        per = []
        for tr in trials:
            hi = _nan_extreme(tr.angles, np.max)
            lo = _nan_extreme(tr.angles, np.min)
            per.append(np.stack([hi, lo, hi - lo]))
        out.measures[ttype] = _nanmean(np.stack(per))
        out.curves[ttype] = _nanmean(np.stack([tr.curves() for tr in trials]))
        out.repetitions[ttype] = len(trials)
    return out


def _mean_sd_n(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    for t in types:
        having = [s for s in stats if t in s.measures]
        values = np.stack([s.measures[t] for s in having])
        mean, sd, n = _mean_sd_n(values)
        for j, joint in enumerate(joints):
            pop.peak_flexion.append((t, joint, float(mean[0, j, 0]), float(sd[0, j, 0]),
                                     int(n[0, j, 0])))
            for c, comp in enumerate(COMPONENTS):
                for k, measure in enumerate(MEASURES):
                    pop.statistics.append((t, joint, comp, measure, float(mean[k, j, c]),
                                           float(sd[k, j, c]), int(n[k, j, c])))
        curves = np.stack([s.curves[t] for s in having])
        cm, cs, cn = _mean_sd_n(curves)
        pop.curves_mean[t], pop.curves_sd[t], pop.curves_n[t] = cm, cs, cn
        pop.subject_curves[t] = {s.subject_id: s.curves[t] for s in having}
    return pop


def percent_axis() -> np.ndarray:
    return np.linspace(0.0, 100.0, CURVE_POINTS)

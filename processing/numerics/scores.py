"""Gait scores against a reference population (docs/scores.md): the Gait Variable Score, the
Gait Profile Score and the Movement Analysis Profile of Baker et al. (2009), *The Gait Profile
Score and Movement Analysis Profile*, Gait & Posture 30:265-269.

A curve is a variable's mean gait cycle, 101 points at 1 % steps; a score is taken at the 51
points of 2 % steps Baker uses. Pure numpy.
"""

from __future__ import annotations

import numpy as np

SCORE_POINTS = slice(0, 101, 2)          # 0, 2, ..., 100 % of the cycle: 51 points


def gvs(curve: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The Gait Variable Score (degrees) of ``curve`` against the reference mean, both
    ``(..., 101)``: the root mean square over the 51 points of their difference. NaN if either
    lacks a point."""
    d = np.asarray(curve, dtype=float)[..., SCORE_POINTS] - \
        np.asarray(reference, dtype=float)[..., SCORE_POINTS]
    return np.sqrt(np.mean(d * d, axis=-1))


def gps(scores: np.ndarray) -> np.ndarray:
    """The Gait Profile Score: the root mean square of the GVS along the last axis (Baker's
    paper; the public implementations average the GVS instead, docs/scores.md)."""
    s = np.asarray(scores, dtype=float)
    return np.sqrt(np.mean(s * s, axis=-1))


def leave_one_out(curves: np.ndarray) -> np.ndarray:
    """Each reference subject's GVS against the reference of the others: ``curves`` ``(n,
    ..., 101)`` the subjects' mean cycles, returns ``(n, ...)``."""
    c = np.asarray(curves, dtype=float)
    n = c.shape[0]
    others = (c.sum(axis=0)[None] - c) / (n - 1)
    return gvs(c, others)

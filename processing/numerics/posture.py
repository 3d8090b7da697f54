"""The plausibility of a subject's legs (docs/kinematics.md, "Plausibility"): each segment of the
lab's kinetics chain as long as a person's, and pointing the way a leg does.

A segment runs from its proximal end (the mean of its proximal points) to its distal end. In a
standing frame (the static trial's middle frame) a thigh and a shank point down, within 60
degrees of the lab's vertical (its distal end below its proximal end by half its length at
least), so the foot is below the knee and the knee below the hip. In a walk no thigh or shank
points up by more than half its length in any frame (a leg turned upside down, as a cluster
mounted turned or a landmark digitised on the wrong cluster makes it, does not pass). Other
activities (a deep squat's thigh may point up) have their lengths checked only. Pure numpy.
"""

from __future__ import annotations

import numpy as np

LENGTH_MM = {"thigh": (250.0, 650.0), "shank": (250.0, 650.0), "foot": (120.0, 400.0)}
POINTING = ("thigh", "shank")        # the segments that run down a standing leg
STANDING_DROP = 0.5                  # standing: distal below proximal by this much of the length
ANY_RISE = 0.5                       # any frame: distal above proximal by no more than this


def segment_problems(ends: dict[str, tuple[str, np.ndarray, np.ndarray]], up: np.ndarray, *,
                     standing: bool, upright: bool = True) -> list[str]:
    """One line per implausible segment: ``ends`` maps a segment's name to its table row
    (``thigh``, ``shank``, ``foot``) and its proximal and distal ends ``(n, 3)`` mm over the
    frames; ``up`` is the lab's unit vertical. ``standing`` checks the middle frame as a
    standing one; otherwise every frame is checked for a segment pointing up."""
    out = []
    up = np.asarray(up, float) / np.linalg.norm(up)
    for name, (table, prox, dist) in ends.items():
        d = np.asarray(dist, float) - np.asarray(prox, float)
        ok = np.isfinite(d).all(axis=1)
        if not ok.any():
            continue
        length = np.linalg.norm(d[ok], axis=1)
        typical = float(np.median(length))
        lo, hi = LENGTH_MM.get(table, (0.0, np.inf))
        if not lo <= typical <= hi:
            out.append(f"segment {name!r} ({table}) is {typical:.0f} mm long, outside a "
                       f"person's {lo:.0f} to {hi:.0f} mm")
            continue
        if table not in POINTING or not (standing or upright):
            continue
        drop = -(d[ok] @ up)                     # how far the distal end is below the proximal
        if standing:
            mid = drop[len(drop) // 2]
            if mid < STANDING_DROP * typical:
                out.append(f"segment {name!r} ({table}) does not point down in the standing "
                           f"frame: its distal end is {-mid:+.0f} mm above its proximal end "
                           f"(at least {STANDING_DROP * typical:.0f} mm below is a leg's)")
        else:
            worst = int(np.argmin(drop))
            if drop[worst] < -ANY_RISE * typical:
                out.append(f"segment {name!r} ({table}) points up: its distal end is "
                           f"{-drop[worst]:.0f} mm above its proximal end at frame index "
                           f"{int(np.flatnonzero(ok)[worst])}")
    return out

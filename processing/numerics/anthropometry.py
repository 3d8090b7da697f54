"""Anatomical parameters from digitised landmarks (docs/kinematics.md section 3, eqs. 1 to 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rigid import technical_frame


@dataclass(frozen=True)
class SideIndex:
    """One leg's landmarks as marker indices; ``thigh_frame`` are the thigh's frame markers."""

    name: str
    thigh_frame: tuple[int, int, int]
    greater_trochanter: int
    lateral_knee: int
    medial_knee: int
    lateral_ankle: int
    medial_ankle: int
    hip_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _mean_length(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(a - b, axis=-1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else float("nan")


def anthropometry(markers: np.ndarray, sides: list[SideIndex],
                  pelvis_width: tuple[int, int] | None = None) -> list[tuple[str, str, float, str]]:
    """Femur and tibia length, knee and ankle width per side, pelvis width.

    Hip centre = greater trochanter + R_thigh @ offset (eq. 1), knee centre = epicondyle midpoint
    (eq. 2), ankle centre = malleolus midpoint; lengths (eq. 3) are computed per frame and averaged
    over the frames where they exist.

    Returns
    -------
    list of (parameter, side, value, unit)
    """
    rows: list[tuple[str, str, float, str]] = []
    if pelvis_width is not None:
        rows.append(("pelvis_width", "", _mean_length(markers[:, pelvis_width[0]],
                                                     markers[:, pelvis_width[1]]), "mm"))
    for s in sides:
        rot = technical_frame(*(markers[:, i] for i in s.thigh_frame))
        hip = markers[:, s.greater_trochanter] + rot @ np.asarray(s.hip_offset_mm)
        knee = 0.5 * (markers[:, s.lateral_knee] + markers[:, s.medial_knee])
        ankle = 0.5 * (markers[:, s.lateral_ankle] + markers[:, s.medial_ankle])
        rows += [
            ("femur_length", s.name, _mean_length(hip, knee), "mm"),
            ("tibia_length", s.name, _mean_length(knee, ankle), "mm"),
            ("knee_width", s.name, _mean_length(markers[:, s.lateral_knee],
                                                markers[:, s.medial_knee]), "mm"),
            ("ankle_width", s.name, _mean_length(markers[:, s.lateral_ankle],
                                                 markers[:, s.medial_ankle]), "mm"),
        ]
        rows += [(f"hip_offset_{axis}", s.name, float(v), "mm")
                 for axis, v in zip("xyz", s.hip_offset_mm)]
    return rows

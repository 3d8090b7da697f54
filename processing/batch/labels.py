"""What the gait report calls things and how far its axes run (docs/report.md): each variable's
plain name with its unit, and the fixed y range gait reports draw it over.
"""

from __future__ import annotations

import re

PLAIN_SIDES = {"L": "Left", "R": "Right", "both": "Both"}

PARAMETER_NAMES = {
    "cadence_steps_per_min": "Cadence (steps/min)",
    "stride_time_s": "Stride time (s)",
    "step_time_s": "Step time (s)",
    "stride_length_m": "Stride length (m)",
    "speed_m_s": "Speed (m/s)",
    "stance_pct": "Stance (% of cycle)",
    "double_support_pct": "Double support (% of cycle)",
}

# joint or segment, component: the name clinicians read (the sign as docs/kinematics.md gives)
ANGLES = {
    ("Pelvis", "tilt"): "Pelvic tilt", ("Pelvis", "obliquity"): "Pelvic obliquity",
    ("Pelvis", "rotation"): "Pelvic rotation",
    ("Hip", "flexion"): "Hip flexion", ("Hip", "abduction"): "Hip abduction",
    ("Hip", "rotation"): "Hip rotation",
    ("Knee", "flexion"): "Knee flexion", ("Knee", "abduction"): "Knee abduction",
    ("Knee", "rotation"): "Knee rotation",
    ("Ankle", "flexion"): "Ankle dorsiflexion", ("Ankle", "abduction"): "Ankle abduction",
    ("Ankle", "rotation"): "Ankle rotation",
    ("Foot", "progression"): "Foot progression",
}

# the y range of each kinematic panel (degrees), as the common gait reports draw them; a curve
# or band beyond one widens it to the next round tick, so nothing drawn is cut off
ANGLE_RANGES = {
    "Pelvis_tilt": (-10.0, 40.0), "Pelvis_obliquity": (-20.0, 20.0),
    "Pelvis_rotation": (-30.0, 30.0),
    "Hip_flexion": (-20.0, 60.0), "Hip_abduction": (-30.0, 30.0), "Hip_rotation": (-30.0, 30.0),
    "Knee_flexion": (-15.0, 75.0), "Knee_abduction": (-30.0, 30.0),
    "Knee_rotation": (-30.0, 30.0),
    "Ankle_flexion": (-30.0, 30.0), "Ankle_abduction": (-30.0, 30.0),
    "Ankle_rotation": (-30.0, 30.0), "Foot_progression": (-30.0, 30.0),
}

# the kinetics page: each joint's flexion moment (N m/kg) and power (W/kg), mocaplab's signs
KINETIC_RANGES = {
    "Hip_moment_flexion": (-2.0, 2.0), "Knee_moment_flexion": (-1.5, 1.5),
    "Ankle_moment_flexion": (-2.0, 1.0),
    "Hip_power": (-2.0, 3.0), "Knee_power": (-3.0, 2.0), "Ankle_power": (-2.0, 5.0),
}


def _split(variable: str) -> tuple[str, str]:
    """``LHip_flexion`` -> ``Hip``, ``flexion`` (its side left off); ``Pelvis_tilt`` ->
    ``Pelvis``, ``tilt``."""
    name, _, component = variable.partition("_")
    if name[:1] in ("L", "R") and name[1:2].isupper():
        name = name[1:]
    return name, component


def angle_name(variable: str, *, unit: bool = True) -> str:
    """``LHip_flexion`` -> ``Hip flexion (deg)`` (the side is said beside it)."""
    name, component = _split(variable)
    plain = ANGLES.get((name, component))
    if plain is None:                       # a lab's own joint: its name, spaced
        plain = " ".join(p for p in re.split(r"_+", f"{name}_{component}") if p).capitalize()
    return f"{plain} (deg)" if unit else plain


def score_name(variable: str) -> str:
    """A scores row's variable: an angle's plain name, or the GPS."""
    if variable == "GPS":
        return "GPS (deg)"
    if variable == "GPS_overall":
        return "GPS, both sides (deg)"
    return angle_name(variable)


def parameter_name(parameter: str) -> str:
    return PARAMETER_NAMES.get(parameter, parameter.replace("_", " ").capitalize())


def angle_range(template: str) -> tuple[float, float] | None:
    """The fixed range of a kinematic panel (``{S}Hip_flexion`` or ``Pelvis_tilt``)."""
    return ANGLE_RANGES.get(template.replace("{S}", ""))

"""What the gait report shows of one subject (docs/report.md), as its kinematics workbook
gives it: the content that :mod:`.report` reads and :mod:`.figures` draws."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class ReportData:
    """What the report shows of one subject, read from its kinematics workbook."""

    subject: str
    source: str
    trial_type: str
    info: dict = field(default_factory=dict)
    settings: list[list[Any]] = field(default_factory=list)
    cycles: list[list[Any]] = field(default_factory=list)         # gait_cycles rows
    events: list[list[Any]] = field(default_factory=list)         # events rows
    quality: list[list[Any]] = field(default_factory=list)        # quality rows
    curves: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)   # (k, 101)
    kinetics: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    scores: list[tuple[str, str, float, float]] = field(default_factory=list)
    spatio: list[tuple[str, str, float, float, float, float]] = field(default_factory=list)
    foot_off: dict[str, float] = field(default_factory=dict)

"""A C3D file's force plates: the ``FORCE_PLATFORM`` group read into :class:`ForcePlate` records
(docs/kinetics.md).

Analog samples are taken as the file stores them and scaled here, ``(sample - ANALOG:OFFSET) *
ANALOG:SCALE * ANALOG:GEN_SCALE``, per channel. Plate types 1, 2, 3 (Kistler, 8 channels) and 4
(calibration matrix) are read. A plate that cannot be read is refused with a one-line reason
naming the file, the plate and the channel at fault; the trial's other plates, and its markers,
are still read (:func:`read_plates` returns the refusals beside the plates).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..numerics.plates import (
    CHANNELS,
    COP_POLY_TERMS,
    PlateGeometry,
    corner_problem,
    load_problem,
    origin_problem,
    plate_load,
)
from ..records import ForcePlate
from .c3dparams import UNIT_MM, listed, scalar, value

INT_LIMITS = {False: (-32768, 32767), True: (0, 65535)}   # signed, unsigned 16-bit samples
MOMENT_CHANNELS = {1: (5,), 2: (3, 4, 5), 4: (3, 4, 5)}
MOMENT_MM = {"nmm": 1.0, "nm": 1000.0, "knm": 1e6}


class PlateProblem(ValueError):
    """One plate cannot be read; the message says why in a line."""


def _unit(units: list[str], channel: int) -> str:
    raw = units[channel] if channel < len(units) else ""
    return re.sub(r"[\s.*·\-]", "", raw).lower()


def _array(params: Any, name: str) -> np.ndarray | None:
    v = value(params, "FORCE_PLATFORM", name)
    return v if isinstance(v, np.ndarray) and v.size else None


def _flat(v: np.ndarray) -> np.ndarray:
    """A parameter's numbers in the file's order (its first index running fastest)."""
    return np.asarray(v, dtype=float).ravel(order="F")


def _whole(v: float, what: str) -> int:
    """A count or number a parameter stores, refused unless it is a whole number (a NaN or an
    inf in TYPE or CHANNEL lost the subject to a ValueError)."""
    if not (math.isfinite(v) and v == int(v)):
        raise PlateProblem(f"{what} is {v:g}, not a whole number")
    return int(v)


class _Analogs:
    """The file's analog channels: how many, their names, units and scaling."""

    def __init__(self, params: Any, raw: np.ndarray, unsigned: bool) -> None:
        self.raw = raw
        self.count = raw.shape[1]
        self.labels = [s.strip() for s in listed(params, "ANALOG", "LABELS")]
        self.units = [s.strip() for s in listed(params, "ANALOG", "UNITS")]
        scale = value(params, "ANALOG", "SCALE")
        offset = value(params, "ANALOG", "OFFSET")
        self.scale = self._per_channel(scale, 1.0)
        self.offset = self._per_channel(offset, 0.0)
        general = scalar(params, "ANALOG", "GEN_SCALE")
        self.general = 1.0 if general is None else general
        self.limits = INT_LIMITS[unsigned]

    def _per_channel(self, v: Any, default: float) -> np.ndarray:
        out = np.full(self.count, default)
        if isinstance(v, np.ndarray) and v.size:
            flat = v.ravel().astype(float)[:self.count]
            out[:flat.size] = flat
        return out

    def name(self, c: int) -> str:
        label = self.labels[c] if c < len(self.labels) and self.labels[c] else "unlabelled"
        return f"analog channel {c + 1} ({label})"

    def _scaling(self, c: int) -> None:
        """Refuse a channel's scale or offset that is no finite number, naming the parameter."""
        for what, v in (("ANALOG:GEN_SCALE", self.general),
                        (f"ANALOG:SCALE entry {c + 1}", self.scale[c]),
                        (f"ANALOG:OFFSET entry {c + 1}", self.offset[c])):
            if not math.isfinite(v):
                raise PlateProblem(f"{self.name(c)}: {what} is {v:g}, not a finite number")

    def take(self, channels: list[int], integer: bool) -> np.ndarray:
        """The channels' samples scaled, refusing one that is missing or saturated, or whose
        scaling is no number or makes one that is not finite (checked on the scaled values)."""
        out = np.empty((self.raw.shape[0], len(channels)))
        for k, c in enumerate(channels):
            self._scaling(c)
            col = self.raw[:, c]
            bad = ~np.isfinite(col)
            what = "not a number"
            if integer and not bad.any():
                bad = (col <= self.limits[0]) | (col >= self.limits[1])
                what = "at the converter's limit (saturated)"
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                raise PlateProblem(f"{self.name(c)}: {int(bad.sum()):,} sample(s) {what}, the "
                                   f"first at sample {first + 1:,}")
            with np.errstate(over="ignore", invalid="ignore"):
                out[:, k] = (col - self.offset[c]) * self.scale[c] * self.general
            bad = ~np.isfinite(out[:, k])
            if bad.any():
                raise PlateProblem(f"{self.name(c)}: scaled by ANALOG:SCALE "
                                   f"{self.scale[c]:g} and ANALOG:GEN_SCALE {self.general:g}, "
                                   f"{int(bad.sum()):,} sample(s) are not finite, the first "
                                   f"at sample {int(np.flatnonzero(bad)[0]) + 1:,}")
        return out


def analog_shape(params: Any, analog_per_frame: int, path: Path) -> tuple[int, int]:
    """The file's analog channel count and samples per point frame, from ``ANALOG:USED`` and
    the header; raises :class:`PlateProblem` when they do not fit the rates."""
    used = scalar(params, "ANALOG", "USED")
    used = int(used) if used is not None else 0
    if used <= 0 or analog_per_frame <= 0:
        return 0, 0
    if analog_per_frame % used:
        raise PlateProblem(f"the header's {analog_per_frame} analog samples per frame are not a "
                           f"whole number for ANALOG:USED {used} channels")
    return used, analog_per_frame // used


def check_rates(params: Any, point_rate: float, samples_per_frame: int) -> float:
    """The analog rate, which must be the point rate times the samples per frame."""
    rate = scalar(params, "ANALOG", "RATE")
    rate = point_rate * samples_per_frame if rate is None else rate
    if not (math.isfinite(rate) and rate > 0):
        raise PlateProblem(f"ANALOG:RATE {rate!r} is not a rate")
    ratio = rate / point_rate
    if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
        raise PlateProblem(f"ANALOG:RATE {rate:g} Hz is not a whole multiple of POINT:RATE "
                           f"{point_rate:g} Hz")
    if round(ratio) != samples_per_frame:
        raise PlateProblem(f"ANALOG:RATE {rate:g} Hz is {round(ratio)} times POINT:RATE "
                           f"{point_rate:g} Hz, but each frame holds {samples_per_frame} "
                           f"samples per channel")
    return float(rate)


def _geometry(params: Any, k: int, kind: int, length_mm: float) -> PlateGeometry:
    corners = _array(params, "CORNERS")
    if corners is None or corners.size < 12 * (k + 1):
        have = 0 if corners is None else corners.size // 12
        raise PlateProblem(f"has no corners (FORCE_PLATFORM:CORNERS holds {have} plate(s))")
    c = _flat(corners)[12 * k:12 * (k + 1)].reshape(4, 3) * length_mm
    problem = corner_problem(c)
    if problem:
        raise PlateProblem(f"FORCE_PLATFORM:CORNERS are not a plate's: {problem}")
    origin = _array(params, "ORIGIN")
    if origin is None or origin.size < 3 * (k + 1):
        if kind != 1:
            raise PlateProblem("has no ORIGIN (FORCE_PLATFORM:ORIGIN), which a type "
                               f"{kind} plate needs")
        o = np.zeros(3)
    else:
        o = _flat(origin)[3 * k:3 * (k + 1)] * length_mm
    problem = origin_problem(c, o)
    if problem:
        raise PlateProblem(f"FORCE_PLATFORM:ORIGIN {problem}")
    cal = None
    if kind == 4:
        m = _array(params, "CAL_MATRIX")
        if m is None or m.ndim != 3 or m.shape[:2] != (6, 6) or m.shape[2] <= k:
            raise PlateProblem("is type 4 but FORCE_PLATFORM:CAL_MATRIX has no 6 x 6 matrix "
                               "for it")
        cal = m[:, :, k].astype(float)
        if not np.isfinite(cal).all():
            raise PlateProblem("FORCE_PLATFORM:CAL_MATRIX is not finite")
    poly = None
    if kind == 3:
        p = _array(params, "FPCOPPOLY")
        if p is not None and p.size >= COP_POLY_TERMS * (k + 1):
            poly = _flat(p)[COP_POLY_TERMS * k:COP_POLY_TERMS * (k + 1)]
    return PlateGeometry(kind, c, o, cal, poly)


def _plate(params: Any, k: int, kind: int, analogs: _Analogs, integer: bool,
           length_mm: float) -> tuple[PlateGeometry, np.ndarray,
                                      tuple[tuple[str, ...], tuple[str, ...]], dict[str, float]]:
    need = CHANNELS.get(kind)
    if need is None:
        raise PlateProblem(f"is type {kind}; mocaplab reads types 1, 2, 3 and 4")
    table = _array(params, "CHANNEL")
    if table is None:
        raise PlateProblem("has no FORCE_PLATFORM:CHANNEL")
    if table.ndim > 2:
        raise PlateProblem(f"FORCE_PLATFORM:CHANNEL has {table.ndim} dimensions (a plate's "
                           f"channels by the plates: two)")
    table = table.reshape(-1, 1) if table.ndim == 1 else table
    if table.shape[1] <= k:
        raise PlateProblem(f"has no column in FORCE_PLATFORM:CHANNEL (it lists "
                           f"{table.shape[1]} plate(s))")
    if table.shape[0] < need:
        raise PlateProblem(f"is type {kind}, which reads {need} channels, but "
                           f"FORCE_PLATFORM:CHANNEL lists {table.shape[0]}")
    numbers = [_whole(float(v), f"FORCE_PLATFORM:CHANNEL entry {j + 1}")
               for j, v in enumerate(table[:need, k])]
    for j, n in enumerate(numbers):
        if not 1 <= n <= analogs.count:
            raise PlateProblem(f"FORCE_PLATFORM:CHANNEL entry {j + 1} is analog channel {n}; "
                               f"the file has {analogs.count}")
    geometry = _geometry(params, k, kind, length_mm)
    idx = [n - 1 for n in numbers]
    samples = analogs.take(idx, integer)
    units: dict[str, float] = {}
    written = [analogs.units[i] if i < len(analogs.units) else "" for i in idx]
    if kind in MOMENT_CHANNELS:
        unit = _unit(analogs.units, idx[MOMENT_CHANNELS[kind][0]])
        units["moment_mm"] = MOMENT_MM.get(unit, length_mm)
        if unit not in MOMENT_MM and kind != 4:        # said, so that an export keeps it
            for j in MOMENT_CHANNELS[kind]:
                written[j] = "Nmm" if units["moment_mm"] == 1.0 else "Nm"
    if kind == 1:
        unit = _unit(analogs.units, idx[3])
        units["position_mm"] = UNIT_MM.get(unit, length_mm)
        if unit not in UNIT_MM:
            written[3] = written[4] = "mm" if units["position_mm"] == 1.0 else "m"
    labels = tuple(analogs.labels[i] if i < len(analogs.labels) else "" for i in idx)
    return geometry, samples, (labels, tuple(written)), units


MIN_PLATE_CHANNELS = 6     # a plate's channels: six (types 1, 2, 4), or eight (type 3)


def read_plates(params: Any, raw: np.ndarray, *, unsigned: bool, integer: bool,
                samples_per_frame: int, rate_hz: float, length_mm: float, path: Path
                ) -> tuple[tuple[ForcePlate, ...], tuple[str, ...]]:
    """The plates of ``FORCE_PLATFORM`` from the file's analog samples as stored, ``raw``
    ``(samples, channels)``, and the one-line refusal of each plate that cannot be read."""
    used = scalar(params, "FORCE_PLATFORM", "USED")
    if used is None or (math.isfinite(used) and used <= 0):
        return (), ()
    analogs = _Analogs(params, raw, unsigned)
    most = analogs.count // MIN_PLATE_CHANNELS           # what the analog channels can hold
    if not math.isfinite(used) or used != int(used) or used > most:
        # a count is checked before anything loops over it (1e9 plates grew memory without
        # bound and lost the whole batch)
        return (), (f"{path}: force plates: FORCE_PLATFORM:USED {used:g} is not a count of "
                    f"plates the file's {analogs.count} analog channel(s) can hold (at most "
                    f"{most}, {MIN_PLATE_CHANNELS} channels a plate)",)
    count = int(used)
    types = value(params, "FORCE_PLATFORM", "TYPE")
    kinds = _flat(types).tolist() if isinstance(types, np.ndarray) else []
    plates: list[ForcePlate] = []
    problems: list[str] = []
    for k in range(count):
        try:
            if k >= len(kinds):
                raise PlateProblem(f"has no type (FORCE_PLATFORM:TYPE lists {len(kinds)})")
            kind = _whole(kinds[k], f"its type (FORCE_PLATFORM:TYPE entry {k + 1})")
            geometry, samples, (labels, written), units = _plate(params, k, kind, analogs,
                                                                 integer, length_mm)
            force, moment = plate_load(geometry, samples, **units)
            problem = load_problem(force, moment)
            if problem:
                raise PlateProblem(problem)
        except PlateProblem as exc:
            problems.append(f"{path}: force plate {k + 1} {exc}" if str(exc).startswith(
                ("is ", "has ")) else f"{path}: force plate {k + 1}: {exc}")
            continue
        plates.append(ForcePlate(k + 1, geometry, force, moment, rate_hz, samples_per_frame,
                                 labels, samples, written))
    return tuple(plates), tuple(problems)

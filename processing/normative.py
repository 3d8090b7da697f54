"""Published normative gait: the mean and SD of typically developing children at their free speed
(Schwartz, Rozumalski and Trost 2008), every 2 % of the cycle, for the sagittal, coronal and
transverse angles, the sagittal moments and the powers (docs/gait.md, "The synthetic walker").

The data file (``data/schwartz2008_free.json``) names its source and licence (CC BY-SA 4.0). Its
signs are Plug-in Gait's as published: flexion, dorsiflexion, anterior tilt, adduction and
internal rotation positive; internal moments extensor and plantarflexor positive; power
generated positive.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

HARMONICS = 12                 # a periodic curve through the 51 published points


@dataclass(frozen=True)
class NormalCurve:
    """One variable's published mean and SD at :attr:`percent` (0 to 100 by 2)."""

    name: str
    percent: np.ndarray
    mean: np.ndarray
    sd: np.ndarray

    def at(self, phase: np.ndarray, deviation: np.ndarray | None = None) -> np.ndarray:
        """The mean, plus ``deviation`` SDs, at ``phase`` (cycles, any real: the curve is
        periodic), by a Fourier series fitted to the published points."""
        mean = _series(self.name, "mean", phase)
        if deviation is None:
            return mean
        return mean + np.asarray(deviation, float) * _series(self.name, "sd", phase)


@lru_cache(maxsize=1)
def _document() -> dict:
    text = resources.files("mocaplab.processing").joinpath("data/schwartz2008_free.json")
    return json.loads(text.read_text(encoding="utf-8"))


@lru_cache(maxsize=None)
def curve(name: str) -> NormalCurve:
    """The published curve ``name`` (e.g. ``knee_flexion``, ``ankle_power``)."""
    doc = _document()
    if name not in doc["curves"]:
        raise KeyError(f"no normative curve {name!r}; there are {', '.join(doc['curves'])}")
    c = doc["curves"][name]
    return NormalCurve(name, np.asarray(doc["percent"], float), np.asarray(c["mean"], float),
                       np.asarray(c["sd"], float))


@lru_cache(maxsize=None)
def _coefficients(name: str, which: str) -> np.ndarray:
    c = curve(name)
    y = c.mean if which == "mean" else c.sd
    return np.linalg.lstsq(_basis(c.percent / 100.0), y, rcond=None)[0]


def _basis(phase: np.ndarray) -> np.ndarray:
    p = 2 * np.pi * np.asarray(phase, float)[..., None] * np.arange(1, HARMONICS + 1)
    return np.concatenate([np.ones(p.shape[:-1] + (1,)), np.cos(p), np.sin(p)], axis=-1)


def _series(name: str, which: str, phase: np.ndarray) -> np.ndarray:
    return _basis(phase) @ _coefficients(name, which)

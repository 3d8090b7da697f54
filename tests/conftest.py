"""Shared fixtures: the default lab, synthetic subjects with known motion, and a leak check."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from processing.config import default_config
from processing.synthetic import make_subject


@pytest.fixture(scope="session")
def lab():
    return default_config()


@pytest.fixture(scope="session")
def clean_subject():
    """No noise, no gaps: the recovered angles must be exact."""
    return make_subject("S01", seed=11, noise_mm=0.0, gaps=False, duration_s=4.0)


@pytest.fixture(scope="session")
def gappy_subject():
    """No noise, the default occlusions: short gaps, one long gap on a frame marker, error points."""
    return make_subject("S02", seed=12, noise_mm=0.0, gaps=True, duration_s=6.0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(autouse=True)
def no_leaked_threads():
    """A test must not leave threads running."""
    before = set(threading.enumerate())
    yield
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()
              and not t.daemon]
    assert not leaked, f"test leaked threads: {leaked}"

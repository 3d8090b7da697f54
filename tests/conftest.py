"""Shared fixtures: the default lab, synthetic subjects with known motion, and a leak check."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mocaplab.processing.config import default_config
from mocaplab.processing.synthetic import make_subject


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
def daemon(tmp_path):
    """An acquisition daemon tracking the simulator's device over loop://, on ephemeral ports."""
    from mocaplab.acquisition.daemon import Daemon, DaemonSettings
    from mocaplab.acquisition.driver import Tracker, TrackerSettings
    from mocaplab.acquisition.transport import LoopTransport
    from mocaplab.simulators.device import Device, DeviceSettings
    from mocaplab.simulators.library import build_scene
    from mocaplab.simulators.session import Session

    scene = build_scene(None, None, None, None)[0]
    device = Device(scene, settings=DeviceSettings(preloaded=True))
    tracker = Tracker(LoopTransport(Session(device)), TrackerSettings(stream=False))
    d = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                       journal_dir=tmp_path / "journal")).start()
    assert d.wait_ready(10)
    yield d
    d.stop()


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

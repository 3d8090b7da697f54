"""Shared fixtures: the default lab, synthetic subjects with known motion, and a leak check.

The tests import the installed ``mocaplab`` (a plain or an editable install), never the checkout
through ``sys.path``: the repository root is taken off ``sys.path`` here, before anything of the
project is imported (``python -m pytest`` puts it there, plain ``pytest`` does not), so a test run
from the root sees what a user who installed the package sees.
"""

from __future__ import annotations

import multiprocessing.util
import os
import subprocess
import sys
import threading
import weakref
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _ROOT]

# The suite starts hundreds of Python processes (daemons, recorders, every command a test runs).
# An environment that sets PYTHONDONTWRITEBYTECODE (this team's machines do) makes each of them
# compile the project's modules from source again, 0.2 s of a core apiece: the suite writes
# the bytecode (``__pycache__``, ignored by git) once, for its workers and all they start.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

from mocaplab.shared.processes import configure_compiler  # noqa: E402

configure_compiler()     # as the mocaplab command does, before the kernels are imported

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zmq  # noqa: E402

from mocaplab.processing.config import default_config  # noqa: E402
from mocaplab.processing.synthetic import make_subject  # noqa: E402


@pytest.fixture(scope="session")
def lab():
    return default_config()


@pytest.fixture(scope="session")
def clean_subject():
    """No noise, no gaps: the recovered angles must be exact."""
    return make_subject("S01", seed=11, noise_mm=0.0, gaps=False, duration_s=4.0)


@pytest.fixture(scope="session")
def gappy_subject():
    """No noise, the default occlusions: short gaps, one long gap on a frame marker, error points.
    (Seed 13: seed 12's draws once put an error point on LSC 40 mm off that moves its distances
    to the shank's other markers by 4 mm at most, inside the 5 mm rigidity tolerance: no
    rigidity check can see it, and it turned the shank 20 degrees for a frame.)"""
    return make_subject("S02", seed=13, noise_mm=0.0, gaps=True, duration_s=6.0)


@pytest.fixture
def daemon(tmp_path):
    """An acquisition daemon tracking the simulator's device over loop://, on ephemeral ports."""
    from helpers import loop_daemon

    d = loop_daemon(tmp_path / "journal")
    assert d.wait_ready(10)
    yield d
    d.stop()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# Every ZeroMQ context made while the tests run, so that a test leaving one open is caught.
_CONTEXTS: weakref.WeakSet = weakref.WeakSet()
_context_init = zmq.Context.__init__


def _tracked_init(self, *args, **kwargs):
    _context_init(self, *args, **kwargs)
    _CONTEXTS.add(self)


zmq.Context.__init__ = _tracked_init
LEAK_GRACE_S = 5.0    # a thread that is ending is given this long to end
# Threads a library starts once for the life of the process, not for one piece of work (Dask
# distributed's offload executor, which its clients use and no client owns; pyzmq's garbage
# collector of zero-copy sends, a thread and a context of its own, started by the first such
# send in the process, whichever test makes it)
PROCESS_THREADS = ("Dask-Offload",)


def _process_wide(thread: threading.Thread) -> bool:
    return thread.name.startswith(PROCESS_THREADS) or type(thread).__name__ == \
        "GarbageCollectorThread"


def _zmq_gc_context():
    from zmq.utils.garbage import gc

    return getattr(gc, "_context", None)


def _open_sockets() -> set:
    return {s for c in list(_CONTEXTS) if not c.closed and c is not _zmq_gc_context()
            for s in list(c._sockets) if not s.closed}


@pytest.fixture(autouse=True)
def no_leaks():
    """A test must leave no thread running (daemon or not) and no ZeroMQ context or socket
    open."""
    threads_before = set(threading.enumerate())
    contexts_before = {c for c in _CONTEXTS if not c.closed}
    sockets_before = _open_sockets()
    yield
    new_threads = [t for t in threading.enumerate() if t not in threads_before
                   and not _process_wide(t)]
    for t in new_threads:
        t.join(LEAK_GRACE_S)          # waits on the thread's end, returns at once if it ended
    leaked = [t for t in new_threads if t.is_alive()]
    assert not leaked, f"test leaked threads: {leaked}"
    contexts = [c for c in _CONTEXTS if not c.closed and c not in contexts_before
                and c is not _zmq_gc_context()]
    assert not contexts, f"test left {len(contexts)} ZeroMQ context(s) open"
    sockets = _open_sockets() - sockets_before
    assert not sockets, f"test left ZeroMQ sockets open: {[s.type for s in sockets]}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """A test that starts a process, itself or through a fixture it sets up, must be marked
    ``processes``, so that ``-m 'not processes'`` runs exactly the fast, in-process tests."""
    if item.get_closest_marker("processes") is not None:
        yield
        return

    def refuse(*args, **kwargs):
        raise AssertionError(f"{item.nodeid} starts a process: mark it @pytest.mark.processes")

    patched = [(subprocess.Popen, "__init__"), (os, "fork"), (multiprocessing.util, "spawnv_passfds")]
    saved = [getattr(owner, name) for owner, name in patched]
    for owner, name in patched:
        setattr(owner, name, refuse)
    try:
        yield
    finally:
        for (owner, name), value in zip(patched, saved):
            setattr(owner, name, value)



def pytest_collection_modifyitems(config, items):
    """The tests that use one of their module's module-wide fixtures are one group for the
    parallel workers (``--dist loadgroup``, pyproject.toml): the fixture is set up once, on the
    worker that runs them all, not again on each worker that ran one of them (the demo's, a
    whole demo, was set up twice; the local Dask cluster's four times). Other tests are shared
    out one at a time."""
    for item in items:
        module = item.nodeid.split("::")[0]
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d.scope == "module" and d.baseid == module for ds in defs for d in ds):
            item.add_marker(pytest.mark.xdist_group(module))


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: two workers a core. Many tests wait on real time (a replay at its frame
    rate, a tracker's outage, a browser's page) with their core idle; more workers fill it. On
    a 2-core machine the suite took 362 to 374 s with two workers, 311 s with three, 290 s with
    four, and 329 s with six (measured 2026-12-24 and 25)."""
    return 2 * (os.cpu_count() or 1)

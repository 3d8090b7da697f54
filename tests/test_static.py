"""The package passes its linter (ruff) and its type checker (mypy), both clean, from the
suite itself, so CI runs them (it runs the suite)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("processing", "acquisition", "simulators")

pytestmark = pytest.mark.processes


def test_ruff_finds_nothing():
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr


def _installed_layout(where: Path) -> Path:
    """``mocaplab/`` with its layer folders inside it, as an install lays them out (in the
    repository they sit beside it): symbolic links, so mypy reads the checkout's own files."""
    pkg = where / "mocaplab"
    shutil.rmtree(pkg, ignore_errors=True)         # made again: a module added since is seen
    pkg.mkdir(parents=True)
    for entry in (ROOT / "mocaplab").iterdir():
        if entry.name != "__pycache__":
            os.symlink(entry, pkg / entry.name)
    for layer in LAYERS:
        os.symlink(ROOT / layer, pkg / layer)
    return pkg


def test_mypy_finds_nothing():
    """In ``build/`` (ignored by git), the layout and mypy's cache kept from run to run: a
    checkout's first run checks everything (15 s of a core), the next ones only what changed."""
    where = ROOT / "build" / "mypy"
    _installed_layout(where)
    done = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--cache-dir", str(where / "cache"), "mocaplab"],
                          capture_output=True, text=True, timeout=600, cwd=where)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Success: no issues found" in done.stdout


def test_the_package_says_it_is_typed():
    assert (ROOT / "mocaplab" / "py.typed").is_file()

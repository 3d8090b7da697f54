"""A plain install (``pip install .``) puts exactly one top-level package, ``mocaplab``, into
site-packages; from another folder ``mocaplab.processing`` imports and ``processing`` does not;
the package data and the commands come along."""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]
CHECK = r"""
import importlib, json, sys
from importlib import metadata
out = {}
for name in ("mocaplab.processing", "mocaplab.acquisition.tracker.driver", "mocaplab.simulators.device",
             "mocaplab.shared.names"):
    out[name] = importlib.import_module(name).__file__
for name in ("processing", "acquisition", "simulators"):
    try:
        importlib.import_module(name)
        out[name] = "imported"
    except ImportError:
        out[name] = None
from mocaplab.processing.config import default_config
out["lab"] = default_config().name
out["commands"] = sorted(ep.value for ep in metadata.entry_points(group="mocaplab.commands"))
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the source tree (the checkout is left as it is)."""
    src = tmp_path_factory.mktemp("tree") / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
        ".hypothesis", "demo", "results", "sample-data"))
    return src


@pytest.fixture(scope="module")
def wheel(tmp_path_factory, source) -> Path:
    """A wheel built from the copy of the source tree."""
    work = tmp_path_factory.mktemp("build")
    src = source
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--no-index", "-q", "-w", str(work / "dist"), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (found,) = (work / "dist").glob("mocaplab-*.whl")
    return found


def test_the_wheel_holds_one_top_level_package(wheel):
    with zipfile.ZipFile(wheel) as zf:
        top = {name.split("/", 1)[0] for name in zf.namelist()}
        names = zf.namelist()
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"mocaplab"}, top
    assert "mocaplab/processing/labs/paper.toml" in names
    assert "mocaplab/simulators/device/replay.py" in names


@pytest.fixture(scope="module")
def site(wheel, tmp_path_factory) -> Path:
    """The wheel installed into an empty folder."""
    site = tmp_path_factory.mktemp("installed") / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                           "--target", str(site), str(wheel)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return site


def test_installed_package_imports_from_another_folder(site, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run([sys.executable, "-c", CHECK], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for name in ("mocaplab.processing", "mocaplab.acquisition.tracker.driver",
                 "mocaplab.simulators.device", "mocaplab.shared.names"):
        assert Path(out[name]).is_relative_to(site), (name, out[name])
    assert out["processing"] is out["acquisition"] is out["simulators"] is None
    assert out["lab"] == "paper"
    assert "mocaplab.processing.cli.batch:batch_command" in out["commands"]


def test_commands_work_from_the_repository_root_after_a_plain_install(site, source):
    """From the root of a checkout, ``python -m mocaplab`` finds the checkout's ``mocaplab/``
    folder before the installed package; its layers sit beside it, not in it. The README's demo
    failed that way after ``pip install .`` (the simulator it starts could not import
    ``mocaplab.simulators``). Both the checkout run in place and ``-P`` (the installed package,
    what the chain launcher uses for the processes it starts) must work there."""
    env = {**os.environ, "PYTHONPATH": str(site)}
    for flags, where in (([], source), (["-P"], site)):
        proc = subprocess.run([sys.executable, *flags, "-c",
                               "import mocaplab.simulators.device as d, mocaplab.processing as p; "
                               "print(d.__file__); print(p.__file__)"],
                              cwd=source, env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert all(Path(line).is_relative_to(where) for line in proc.stdout.split()), proc.stdout
        proc = subprocess.run([sys.executable, *flags, "-m", "mocaplab", "simulate", "--help"],
                              cwd=source, env=env, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0 and "usage: mocaplab simulate" in proc.stdout, proc.stderr

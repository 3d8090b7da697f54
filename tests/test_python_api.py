"""The front door for scientists (docs/python.md): the curated names of ``mocaplab``, each
documented with numpydoc sections, loaded on first use, and the docs page's own code, run."""

import ast
import contextlib
import inspect
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mocaplab

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "python.md"


def test_every_public_name_is_there_and_is_what_its_module_holds():
    import importlib

    for name, module in mocaplab._PUBLIC.items():
        assert getattr(mocaplab, name) is getattr(importlib.import_module(module), name), name
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        mocaplab.nothing  # noqa: B018


def test_type_checkers_see_the_same_names():
    """The ``TYPE_CHECKING`` imports and the lazy table state one API."""
    tree = ast.parse((ROOT / "mocaplab" / "__init__.py").read_text())
    typed = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            for imp in node.body:
                typed |= {a.name: imp.module for a in imp.names}
    assert typed == mocaplab._PUBLIC


@pytest.mark.parametrize("name", sorted(n for n in mocaplab._PUBLIC
                                        if inspect.isfunction(getattr(mocaplab, n))))
def test_each_public_function_says_its_parameters_returns_and_raises(name):
    doc = inspect.getdoc(getattr(mocaplab, name)) or ""
    params = [p for p in inspect.signature(getattr(mocaplab, name)).parameters]
    sections = re.findall(r"^(\w+)\n-+$", doc, re.M)
    assert "Returns" in sections, name
    if params:
        assert "Parameters" in sections, name
        for p in params:                       # every parameter is described
            assert re.search(rf"^{p}\b|, {p}\b", doc, re.M), (name, p)
    if "raise " in inspect.getsource(getattr(mocaplab, name)):
        assert "Raises" in sections, name


@pytest.mark.processes
def test_importing_mocaplab_loads_no_layer():
    """``import mocaplab`` (the command line's first step) loads none of the libraries the
    names need until one is asked for."""
    code = ("import sys, mocaplab; print(sorted(m for m in ('numpy', 'scipy', "
            "'mocaplab.processing') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "[]", done.stdout + done.stderr


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", PAGE.read_text(), re.S)


def test_the_pages_code_runs_and_recovers_the_known_motion(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    scope: dict = {}
    blocks = _blocks()
    assert len(blocks) == 3
    with contextlib.redirect_stdout(out):
        for code in blocks:
            exec(compile(code, str(PAGE), "exec"), scope)
    printed = out.getvalue()
    error = float(re.search(r"largest error against the known motion: (\S+) deg", printed)[1])
    assert error < 1e-6                              # a clean subject: exact to rounding
    peak = float(re.search(r"peak right knee flexion (\S+) deg", printed)[1])
    assert peak == pytest.approx(np.nanmax(scope["truth"]), abs=0.05)
    assert "failures: none" in printed and "1 subject(s)" in printed
    assert (tmp_path / "results" / "population.xlsx").is_file()


def test_importing_the_kernels_sets_nothing_process_wide():
    """The compiler's option is set by an explicit call (the command dispatcher, a Dask worker's
    preload, a script), never as a side effect of an import: no statement at the top of
    kernels.py calls anything."""
    from mocaplab.shared import processes

    tree = ast.parse((ROOT / "processing" / "numerics" / "kernels.py").read_text())
    calls = [n.lineno for n in tree.body if isinstance(n, ast.Expr) and isinstance(n.value, ast.Call)]
    assert calls == []
    assert processes.configure_compiler() is True and processes.configure_compiler() is True


def test_the_dispatcher_sets_the_option_before_it_loads_a_command():
    from mocaplab import __main__ as dispatcher

    body = inspect.getsource(dispatcher.main)
    assert body.index("configure_compiler()") < body.index("entry.load()")


@pytest.mark.processes
def test_the_option_is_set_before_numba_is_imported_by_a_command():
    """Run as the command runs: the option is made while numba is not yet imported (made
    after, it would be silently without effect)."""
    code = ("import sys\n"
            "from mocaplab.shared import processes\n"
            "real = processes.configure_compiler\n"
            "def watched():\n"
            "    print('numba loaded first' if 'numba' in sys.modules else 'in time')\n"
            "    return real()\n"
            "processes.configure_compiler = watched\n"
            "import mocaplab.__main__ as d\n"
            "d.configure_compiler = watched\n"
            "d.main(['lab'])\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.startswith("in time"), done.stdout[:200] + done.stderr


@pytest.mark.processes
def test_processes_starting_together_compile_a_kernel_once(tmp_path):
    """On a cold cache, two processes calling the same kernel at the same moment: one compiles
    it, the other waits for that compile and loads what it saved (numba's own counts of each
    process's cache misses and hits). Without the kernel's lock both would compile it."""
    script = (
        "import sys\n"
        "import numpy as np\n"
        "from mocaplab.processing.numerics import kernels\n"
        "print('ready', flush=True)\n"
        "sys.stdin.readline()\n"
        "kernels.median_step(np.arange(5.0))\n"
        "d = kernels.median_step\n"
        "print(sum(d._cache_misses.values()), sum(d._cache_hits.values()), flush=True)\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "ready"
        for p in procs:                      # both go at once: the compile takes a second
            p.stdin.write("go\n")
            p.stdin.flush()
        counts = sorted(tuple(int(n) for n in p.stdout.readline().split()) for p in procs)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert counts == [(0, 1), (1, 0)]
    assert list(tmp_path.rglob("kernels.median_step-*.nbi.lock"))

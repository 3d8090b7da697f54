"""The layer directions, checked on the import statements themselves (relative imports resolved).

Each layer and subpackage states what of mocaplab it *may* import (an allow-list, so a new import
that breaks the architecture fails here at once), and what outside libraries it must not:

- ``mocaplab.shared`` is the leaf every layer may import; it imports nothing of the project
  but itself;
- ``processing`` imports no other layer; inside it, ``numerics`` (pure numpy) sits on the lab
  configuration alone, ``analysis`` on the numerics and the data model (``records``), ``formats``
  on those, and the ``batch`` runner and the command line on everything of ``processing``;
- in ``acquisition``, ``protocol`` (the Combined API and the frame type) imports nothing else of the
  project, the ``tracker`` driver the protocol, the ``bus`` (messages, schema, sockets, client, the
  journal and the frame-row buffer) only the protocol; each
  service (daemon, recorder, monitor, dashboard, lsl: one folder each) imports the bus, the
  tracker, the protocol, ``processing`` and its own folder, never another service;
- ``simulators`` may import ``processing`` and, of ``acquisition``, only ``protocol``;
- no layer imports the demo, the chain launcher or the command dispatcher, which sit above them.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"mocaplab.processing": ROOT / "processing", "mocaplab.acquisition": ROOT / "acquisition",
            "mocaplab.simulators": ROOT / "simulators"}
ABOVE_THE_LAYERS = {"mocaplab.demo", "mocaplab.chain", "mocaplab.__main__"}

SERVICES = ("daemon", "recorder", "monitor", "dashboard", "lsl")
P = "mocaplab.processing"
A = "mocaplab.acquisition"
C = "mocaplab.shared"
# unit -> what of mocaplab its modules may import (a name or anything below it); the unit of a
# module is the longest key its name starts with
ALLOWED = {
    C: {C},
    P: {C},                                          # the package itself
    f"{P}.errors": {C},
    f"{P}.config": {C, f"{P}.errors"},
    f"{P}.records": {C},
    f"{P}.numerics": {C, f"{P}.config", f"{P}.errors", f"{P}.numerics"},
    f"{P}.analysis": {C, f"{P}.config", f"{P}.errors", f"{P}.records", f"{P}.numerics", f"{P}.analysis"},
    f"{P}.formats": {C, f"{P}.config", f"{P}.errors", f"{P}.records", f"{P}.numerics", f"{P}.analysis",
                     f"{P}.formats"},
    f"{P}.normative": {C},                            # published data, read
    f"{P}.body": {C, f"{P}.config", f"{P}.numerics"},
    f"{P}.walker": {C, f"{P}.records", f"{P}.numerics", f"{P}.normative", f"{P}.body"},
    f"{P}.synthetic": {C, f"{P}.config", f"{P}.records", f"{P}.numerics", f"{P}.body",
                       f"{P}.walker"},
    f"{P}.batch": {C, P},
    f"{P}.cli": {C, P},
    A: {C},
    f"{A}.protocol": {C, f"{A}.protocol"},
    f"{A}.tracker": {C, f"{A}.protocol", f"{A}.tracker"},
    f"{A}.bus": {C, f"{A}.protocol", f"{A}.bus"},
    f"{A}.services": {C},                            # the package itself: a docstring
    **{f"{A}.services.{s}": {C, P, f"{A}.protocol", f"{A}.tracker", f"{A}.bus", f"{A}.services.{s}"}
       for s in SERVICES},
    f"{A}.cli": {C, P, A},
    "mocaplab.simulators": {C, P, f"{A}.protocol", "mocaplab.simulators"},
}
# outside libraries a unit must not import
FORBIDDEN = {
    C: {"zmq", "serial", "numpy"},
    P: {"zmq", "serial"},
    f"{A}.protocol": {"zmq", "serial", "socket"},
    f"{P}.numerics": {"matplotlib", "openpyxl", "python_calamine", "csv", "os", "io"},
}


def unit_of(module: str) -> str:
    return max((u for u in ALLOWED if module == u or module.startswith(u + ".")), key=len)


def module_files(package: str) -> dict[str, Path]:
    """Module name -> file, for a layer package or the leaf module."""
    base = PACKAGES[package] if package in PACKAGES else ROOT / "mocaplab" / "shared"
    out = {}
    for f in sorted(base.rglob("*.py")):
        rel = f.relative_to(base).with_suffix("").parts
        name = ".".join((package, *rel))
        out[name.removesuffix(".__init__")] = f
    return out


def imports(module: str, path: Path) -> set[str]:
    """Absolute names of everything ``path`` imports (``from . import x`` resolved against
    ``module``)."""
    is_package = path.name == "__init__.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".")
                base = parts[:len(parts) - node.level + (1 if is_package else 0)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            names.add(prefix)
            names |= {f"{prefix}.{a.name}" for a in node.names}
    return names


def test_the_leaf_module_exists():
    assert module_files(C)[f"{C}.names"].is_file()


def all_modules() -> dict[str, Path]:
    files = module_files(C)
    for package in PACKAGES:
        files |= module_files(package)
    return files


@pytest.mark.parametrize("module", sorted(all_modules()))
def test_a_module_imports_only_what_its_unit_allows(module):
    f = all_modules()[module]
    unit = unit_of(module)
    may = ALLOWED[unit] | {unit}
    banned = set().union(*(libs for u, libs in FORBIDDEN.items() if unit == u or unit.startswith(u + ".")))
    for name in imports(module, f):
        top = name.split(".")[0]
        if name.startswith("mocaplab"):
            assert name not in ABOVE_THE_LAYERS, f"{f} imports {name}, which sits above the layers"
            assert any(name == m or name.startswith(m + ".") for m in may), \
                f"{f} ({unit}) imports {name}; it may import {sorted(may)}"
        assert top not in banned, f"{f} ({unit}) imports {name}"


def test_the_allow_list_refuses_what_it_should():
    """The simulator importing the driver, processing importing the bus: both are refused."""
    assert unit_of("mocaplab.simulators.device.replay") == "mocaplab.simulators"
    sim = ALLOWED[unit_of("mocaplab.simulators.server")]
    assert not any("mocaplab.acquisition.tracker.driver".startswith(m) for m in sim)
    assert not any("mocaplab.acquisition.bus.messages".startswith(m) for m in ALLOWED[f"{P}.batch"])
    assert any("mocaplab.acquisition.protocol.codec".startswith(m) for m in sim)
    # the monitor reaching into the recorder (a service importing another) is refused
    monitor = ALLOWED[unit_of("mocaplab.acquisition.services.monitor.service")]
    assert not any("mocaplab.acquisition.services.recorder.capture".startswith(m) for m in monitor)
    assert any("mocaplab.acquisition.bus.rows".startswith(m) for m in monitor)


def test_every_service_folder_is_a_unit():
    """A new service folder is declared here (an undeclared one would fall to the services
    package's unit, which allows nothing)."""
    folders = {p.name for p in (ROOT / "acquisition" / "services").iterdir()
               if p.is_dir() and (p / "__init__.py").is_file()}
    assert folders == set(SERVICES)


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_imports_inside_a_layer_are_relative(package):
    for f in module_files(package).values():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                assert not node.module.startswith(package), f"{f}: absolute import of {node.module}"


def test_the_resolver_sees_relative_imports():
    """The checks above are only as good as the resolution of ``from .. import``."""
    f = ROOT / "acquisition" / "services" / "recorder" / "service.py"
    names = imports("mocaplab.acquisition.services.recorder.service", f)
    assert "mocaplab.acquisition.bus.messages" in names


def test_numeric_modules_do_no_io_or_plotting():
    for mod in ("angles", "rigid", "preprocess", "signal", "kinematics", "anthropometry", "gait"):
        names = imports(f"mocaplab.processing.numerics.{mod}", ROOT / "processing" / "numerics" / f"{mod}.py")
        assert not names & {"matplotlib", "openpyxl", "python_calamine", "csv", "os", "io"}, mod


def test_every_tracker_backend_is_what_the_daemon_depends_on():
    """The daemon depends on the TrackerBackend protocol; NDI's driver and QTM's backend both
    implement every member of it (a backend missing one fails here, not at a lab's first trial),
    and each says what it is in the same shape."""
    import inspect

    from mocaplab.acquisition.services.daemon.service import Daemon
    from mocaplab.acquisition.tracker.backend import TrackerBackend, TrackerIdentity
    from mocaplab.acquisition.tracker.driver import Tracker
    from mocaplab.acquisition.tracker.qtm import QtmTracker
    from mocaplab.acquisition.tracker.transport import LoopTransport

    assert "TrackerBackend" in str(inspect.signature(Daemon.__init__).parameters["tracker"])
    ndi = Tracker(LoopTransport(None))
    qtm = QtmTracker("qtm://127.0.0.1:22223")
    for backend in (ndi, qtm):
        assert isinstance(backend, TrackerBackend), type(backend).__name__
        assert isinstance(backend.identity(), TrackerIdentity)
    ndi.version = {"type": "Polaris Vega Control Firmware", "NDI S/N": "P9-01234",
                   "Freeze Tag": "Polaris Vega 009.000.003"}
    assert ndi.identity() == TrackerIdentity("NDI", "Polaris Vega", "P9-01234",
                                             "Polaris Vega 009.000.003")
    assert qtm.identity().manufacturer == "Qualisys"


def test_no_import_cycle():
    """No module imports itself through others (imports at any depth, deferred ones included,
    counted: a cycle is a design knot even where Python happens to resolve it)."""
    modules = all_modules()
    graph = {}
    for name, path in modules.items():
        targets = set()
        for imported in imports(name, path):
            # ``from pkg import mod`` names the module pkg.mod; a name inside a module is its module
            while imported and imported not in modules:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                targets.add(imported)
        graph[name] = targets
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph) or [])}"


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` (as the path that closes it), or None: depth-first, three colours."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


COMMAND_MODULES = sorted([*(ROOT / "acquisition" / "cli").glob("*.py"), *(ROOT / "processing" / "cli").glob("*.py"),
                          ROOT / "simulators" / "cli.py", ROOT / "mocaplab" / "demo.py",
                          ROOT / "mocaplab" / "__main__.py"])
MAX_COMMAND_FUNCTION = 60


def longest_functions(path: Path) -> list[tuple[int, str]]:
    return sorted(((n.end_lineno - n.lineno + 1, n.name)
                   for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                   if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)), reverse=True)


@pytest.mark.parametrize("path", COMMAND_MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_function_of_a_command_is_longer_than_a_screen(path):
    """The commands follow one shape: a parser, then small steps (open, serve, summarise), each
    under 60 lines; a command's module holds one command (two for trial and status)."""
    long = [(n, name) for n, name in longest_functions(path) if n > MAX_COMMAND_FUNCTION]
    assert not long, f"{path}: {long}"
    commands = [name for _, name in longest_functions(path) if name.endswith("_command")]
    assert len(commands) <= (2 if path.name == "trial.py" else 1), commands


def test_the_length_rule_sees_a_long_function(tmp_path):
    f = tmp_path / "long.py"
    f.write_text("def f():\n" + "    x = 1\n" * 70)
    assert longest_functions(f)[0] == (71, "f")


def test_the_whole_exception_tree_is_in_one_module():
    """Every public exception class of the package is declared in mocaplab/shared/errors.py
    (the tree is read in one place); a private one (a module's own signal, ``_Name``) or a
    ValueError that never leaves its module may live where it is used."""
    tree_module = ROOT / "mocaplab" / "shared" / "errors.py"
    tree = {n.name for n in ast.parse(tree_module.read_text()).body if isinstance(n, ast.ClassDef)}
    assert {"MocapError", "ConfigError", "DataFileError", "BusError", "DeviceError"} <= tree
    for path in all_modules().values():
        if path == tree_module:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                bases = {b.id for b in node.bases if isinstance(b, ast.Name)}
                assert not bases & (tree | {"Exception"}), \
                    f"{path}: exception {node.name} belongs in mocaplab/shared/errors.py"


# public names the package itself does not call, on purpose: the Dask workers' preload hook,
# what the benchmarks drive (a reply's refusal, the general BX parser, a C3D's plates alone), and
# the numpy statements the tests hold the compiled kinetics to (the commands are entry points)
CALLED_FROM_OUTSIDE = {"dask_setup", "is_refusal", "parse_bx", "read_c3d_plates", "inertia_tensor",
                       "angular_velocity"}


def test_no_code_is_there_for_the_tests_alone():
    """A public function or class of the package is used by the package (or is a command, or
    listed above with its reason): code only the tests call moves to the tests or goes."""
    import collections
    import re

    texts = {path: path.read_text(encoding="utf-8") for path in all_modules().values()}
    words = collections.Counter(re.findall(r"\w+", "\n".join(texts.values())
                                           + (ROOT / "pyproject.toml").read_text()))
    idle = []
    for path, text in texts.items():
        for node in ast.parse(text).body:
            if isinstance(node, ast.FunctionDef | ast.ClassDef) and not node.name.startswith("_"):
                name = node.name
                if name.endswith("_command") or name in CALLED_FROM_OUTSIDE:
                    continue
                if words[name] <= 1:
                    idle.append(f"{path.relative_to(ROOT)}: {name}")
    assert not idle, idle

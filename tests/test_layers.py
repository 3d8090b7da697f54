"""The layer directions, checked on the import statements themselves (relative imports resolved).

``mocaplab.common`` is the leaf every layer may import; ``processing`` is pure and imports no other
layer; ``acquisition`` may import ``processing``; ``simulators`` may import the codec, frame and error
modules of ``acquisition`` but never its driver, bus or daemon; no layer imports the demo, the chain
launcher or the command dispatcher, which sit above all of them.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"mocaplab.processing": ROOT / "processing", "mocaplab.acquisition": ROOT / "acquisition",
            "mocaplab.simulators": ROOT / "simulators"}
ABOVE_THE_LAYERS = {"mocaplab.demo", "mocaplab.chain", "mocaplab.__main__"}
FORBIDDEN = {
    "mocaplab.common": {"mocaplab.processing", "mocaplab.acquisition", "mocaplab.simulators",
                        "zmq", "serial", "numpy"} | ABOVE_THE_LAYERS,
    "mocaplab.processing": {"mocaplab.acquisition", "mocaplab.simulators", "zmq", "serial"}
    | ABOVE_THE_LAYERS,
    "mocaplab.acquisition": {"mocaplab.simulators"} | ABOVE_THE_LAYERS,
    "mocaplab.simulators": {"mocaplab.acquisition.tracker.driver", "mocaplab.acquisition.services.daemon",
                            "mocaplab.acquisition.bus.messages", "mocaplab.acquisition.services.recorder",
                            "mocaplab.acquisition.services.monitor"} | ABOVE_THE_LAYERS,
}


def module_files(package: str) -> dict[str, Path]:
    """Module name -> file, for a layer package or the leaf module."""
    if package == "mocaplab.common":
        return {package: ROOT / "mocaplab" / "common.py"}
    base = PACKAGES[package]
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
    assert module_files("mocaplab.common")["mocaplab.common"].is_file()


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_imports(package):
    files = module_files(package)
    assert files
    for module, f in files.items():
        for name in imports(module, f):
            for bad in FORBIDDEN[package]:
                assert not (name == bad or name.startswith(bad + ".")), f"{f} imports {name}"


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_imports_inside_a_layer_are_relative(package):
    for f in module_files(package).values():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                assert not node.module.startswith(package), f"{f}: absolute import of {node.module}"


def test_the_resolver_sees_relative_imports():
    """The checks above are only as good as the resolution of ``from .. import``."""
    f = ROOT / "acquisition" / "services" / "recorder.py"
    names = imports("mocaplab.acquisition.services.recorder", f)
    assert "mocaplab.acquisition.bus.messages" in names


def test_numeric_modules_do_no_io_or_plotting():
    for mod in ("angles", "rigid", "preprocess", "signal", "kinematics", "anthropometry", "gait"):
        names = imports(f"mocaplab.processing.numerics.{mod}", ROOT / "processing" / "numerics" / f"{mod}.py")
        assert not names & {"matplotlib", "openpyxl", "python_calamine", "csv", "os", "io"}, mod

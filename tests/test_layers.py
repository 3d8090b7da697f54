"""The layer directions of docs/style.md, checked on the import statements themselves."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "processing": {"acquisition", "simulators", "zmq", "serial"},
    "simulators": {"acquisition.driver", "acquisition.daemon", "acquisition.bus"},
}


def imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_imports(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files or package == "simulators"
    for f in files:
        for name in imports(f):
            for bad in FORBIDDEN[package]:
                assert not (name == bad or name.startswith(bad + ".")), f"{f} imports {name}"


def test_numeric_modules_do_no_io_or_plotting():
    for mod in ("angles", "rigid", "preprocess", "signal", "kinematics", "anthropometry", "stats"):
        names = imports(ROOT / "processing" / f"{mod}.py")
        assert not names & {"matplotlib", "openpyxl", "python_calamine", "csv", "os", "io"}, mod

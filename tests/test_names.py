"""Names with one meaning (docs/names.md): no public class, function or constant is defined at the
top of two modules of the package, unless it is listed here with why."""

import ast
import collections
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("acquisition", "processing", "simulators", "mocaplab")
# name -> why it is defined more than once
ALLOWED = {
    "main": "a module run as a program (the dispatcher, the batch's reaper process)",
    # a compiled kernel keeps the name of the numpy function it speeds up, which is its oracle
    "gradient_weights": "kernel and its numpy statement",
    "loaded_runs": "kernel and its numpy statement",
    "point_speeds": "kernel and its numpy statement",
    "spline_derivatives": "kernel and its numpy statement",
}


def _definitions() -> dict[str, list[str]]:
    found = collections.defaultdict(list)
    for layer in LAYERS:
        for path in sorted((ROOT / layer).rglob("*.py")):
            for node in ast.parse(path.read_text()).body:
                names = []
                if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                    names = [node.name]
                elif isinstance(node, ast.Assign):
                    names = [t.id for t in node.targets if isinstance(t, ast.Name)]
                elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                    names = [node.target.id]
                for name in names:
                    if not name.startswith("_") and (name[0].isupper() or callable_name(node)):
                        found[name].append(str(path.relative_to(ROOT)))
    return found


def callable_name(node: ast.AST) -> bool:
    return isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))


def test_each_public_name_has_one_home():
    twice = {name: where for name, where in _definitions().items()
             if len(where) > 1 and name not in ALLOWED}
    assert twice == {}


def test_no_name_shadows_a_builtin():
    import builtins

    shadowing = {name: where for name, where in _definitions().items() if hasattr(builtins, name)}
    assert shadowing == {}


def test_every_allowed_repeat_is_still_a_repeat():
    """The allow-list does not outlive the repeats it excuses."""
    defs = _definitions()
    assert [n for n in ALLOWED if len(defs.get(n, ())) < 2] == []


def test_a_case_clash_names_what_clashes():
    """Issue 39, item 25: ``LOOP01`` beside ``loop05`` used to be said to differ only in case
    from ``loop05``; it is its trial type that does."""
    from mocaplab.shared.names import case_clash, clash_reason

    assert case_clash("LOOP01", ["loop05"]) == "loop05"
    assert clash_reason("LOOP01", "loop05") == (
        "is of trial type 'LOOP', which differs only in case from the type 'loop' of 'loop05'")
    assert clash_reason("GAIT01", "gait01") == "differs only in case from 'gait01'"

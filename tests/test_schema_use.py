"""Every message that is not a frame has one statement, ``acquisition/bus/schema.py``: no other
module of the live side builds a request dict, names an event by a string, or reads a reply's
field by key; the page's JavaScript names only commands, fields and events the schema declares."""

import ast
import re
from pathlib import Path

import msgspec
import pytest

import mocaplab
import mocaplab.acquisition
from mocaplab.acquisition.bus import schema
from mocaplab.acquisition.bus.schema import REQUEST_TYPES, ControlCommand, EventName

PACKAGE = Path(mocaplab.__file__).resolve().parent
ROOT = Path(__file__).resolve().parents[1]
SCHEMA_FILE = Path(schema.__file__).resolve()
CLIENT = SCHEMA_FILE.with_name("client.py")
# the layers that speak to the daemon (processing and the simulators never do, by the layer rule)
ACQUISITION = Path(mocaplab.acquisition.__file__).resolve().parent
SPEAKERS = [ACQUISITION, PACKAGE / "chain.py", PACKAGE / "demo.py", ROOT / "bench"]
EVENT_NAMES = {e.value for e in EventName}
REPLY_KEYS = {"ok", "error"}            # what only the schema's reply decoding may look at


def _sources() -> list[Path]:
    files = []
    for where in SPEAKERS:
        files += [where] if where.suffix == ".py" else sorted(where.rglob("*.py"))
    return [f for f in files if f.resolve() != SCHEMA_FILE]


def _breaches(path: Path) -> list[str]:
    """What ``path`` says about messages that only the schema may say."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Dict):
            for key in node.keys:
                if isinstance(key, ast.Constant) and key.value == "cmd":
                    found.append(f"{path.name}:{node.lineno}: a request dict")
        elif isinstance(node, ast.Constant) and node.value in EVENT_NAMES:
            found.append(f"{path.name}:{node.lineno}: the event name {node.value!r}")
        elif path.resolve() != CLIENT and _reads_reply_key(node):
            found.append(f"{path.name}:{node.lineno}: a reply read by key")
    return found


def _reads_reply_key(node: ast.AST) -> bool:
    if (isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Load)
            and isinstance(node.slice, ast.Constant)):
        return node.slice.value in REPLY_KEYS or node.slice.value == "cmd"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args:
        first = node.args[0]
        return (node.func.attr == "get" and isinstance(first, ast.Constant)
                and (first.value in REPLY_KEYS or first.value == "cmd"))
    return False


def test_no_request_dict_event_name_or_reply_key_outside_the_schema():
    sources = _sources()
    assert len(sources) > 30                      # the scan reaches the live side
    breaches = [b for f in sources for b in _breaches(f)]
    assert breaches == []


def test_the_scan_finds_what_it_forbids(tmp_path):
    """The scan itself can fail: each forbidden form, written once, is found."""
    bad = tmp_path / "bad.py"
    bad.write_text('sock.send_json({"cmd": "status"})\n'
                   'if h.get("event") == "trial_stop":\n    pass\n'
                   'ok = answer["ok"]\nwhy = answer.get("error")\n')
    assert len(_breaches(bad)) == 4


def _page() -> str:
    return (ACQUISITION / "services" / "dashboard" / "static" / "dashboard.js").read_text()


def test_the_pages_requests_are_the_schemas():
    """Every request the page sends names a declared command and only fields that command
    takes (a typo here would be refused by the daemon at the operator's click)."""
    page = _page()
    fields_of = {ControlCommand(t.__struct_config__.tag): {f.encode_name for f in msgspec.structs.fields(t)}
                 for t in REQUEST_TYPES}
    sent = re.findall(r"send\(\{\s*cmd:\s*\"(\w+)\"((?:,\s*\w+:[^,}]*?(?:\([^)]*\))?)*)\s*\}\)",
                      page)
    assert len(sent) >= 5, sent
    for cmd, rest in sent:
        assert cmd in set(ControlCommand), cmd
        keys = set(re.findall(r",\s*(\w+):", rest))
        assert keys <= fields_of[ControlCommand(cmd)], (cmd, keys)
    compared = re.findall(r"\.cmd\s*===?\s*\"(\w+)\"", page)
    assert compared and set(compared) <= set(ControlCommand)


def test_the_pages_event_names_are_the_schemas():
    page = _page()
    named = re.findall(r"\.event\s*===?\s*\"(\w+)\"", page)
    for group in re.findall(r"\[([^\]]*)\]\.includes\(\w+\.event\)", page):
        named += re.findall(r"\"(\w+)\"", group)
    assert len(named) >= 4, named
    unknown = set(named) - EVENT_NAMES
    assert unknown == set(), unknown


@pytest.mark.parametrize("kind", REQUEST_TYPES, ids=lambda k: k.__name__)
def test_each_request_type_answers_its_own_command(kind):
    """The tag a request type is sent under is its command, and each command has one type."""
    tag = kind.__struct_config__.tag
    assert tag in set(ControlCommand)
    assert [t for t in REQUEST_TYPES if t.__struct_config__.tag == tag] == [kind]

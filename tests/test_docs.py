"""The documentation stands alone: nothing refers outside the repository, and every document and
section that the code, the README or the docs name exists."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = {".git", ".venv", "build", "dist", "__pycache__", ".pytest_cache", ".hypothesis"}
DOC_REF = re.compile(r"docs/([\w.-]+\.md)(?:\s*,?\s*sections?\s+(\d+(?:\.\d+)?)"
                     r"(?:\s+(?:to|and)\s+(\d+(?:\.\d+)?))?)?")
OUTSIDE = re.compile(r"\.\.[/\\]shared|shared[/\\]docs")   # the team's folder beside the repository
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def text_files():
    for path in sorted(ROOT.rglob("*")):
        if any(part in SKIP or part.endswith(".egg-info") for part in path.relative_to(ROOT).parts):
            continue
        if path.is_file() and path.suffix in (".py", ".md", ".toml", ".txt") or path.name == "run":
            yield path


def headings(doc: Path) -> set[str]:
    """Section numbers of a document's headings (``## 4.`` or ``### 4.4 ...``)."""
    return set(re.findall(r"^#+\s+(\d+(?:\.\d+)?)[.\s]", doc.read_text(encoding="utf-8"), re.M))


def test_nothing_refers_outside_the_repository():
    outside = [f"{p.relative_to(ROOT)}:{n}" for p in text_files()
               for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
               if OUTSIDE.search(line)]
    assert not outside, outside


def test_every_named_document_and_section_exists():
    missing = []
    for path in text_files():
        if path == Path(__file__):
            continue
        for m in DOC_REF.finditer(path.read_text(encoding="utf-8")):
            doc = ROOT / "docs" / m.group(1)
            if not doc.is_file():
                missing.append(f"{path.relative_to(ROOT)}: docs/{m.group(1)}")
                continue
            found = headings(doc)
            for section in (m.group(2), m.group(3)):
                if section and section not in found:
                    missing.append(f"{path.relative_to(ROOT)}: docs/{m.group(1)} section {section}")
    assert not missing, missing


@pytest.mark.parametrize("doc", ["README.md", *sorted(p.name for p in (ROOT / "docs").glob("*.md"))])
def test_relative_links_resolve(doc):
    path = ROOT / doc if doc == "README.md" else ROOT / "docs" / doc
    broken = [target for target in LINK.findall(path.read_text(encoding="utf-8"))
              if "://" not in target and not (path.parent / target).exists()]
    assert not broken, f"{doc}: {broken}"


def test_the_reference_finds_a_section():
    """The checks above are only as good as the pattern."""
    m = DOC_REF.search("see docs/kinematics.md sections 4 to 6")
    assert m.groups() == ("kinematics.md", "4", "6")
    assert {"2", "2.1", "5.5"} <= headings(ROOT / "docs" / "combined-api.md")

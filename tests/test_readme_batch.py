"""The README's batch recipes, run as a newcomer types them (issue 41, item 1): each shell block
verbatim, in order, in a folder with the virtual environment at ``.venv``, and what the text
says each gives opened and checked."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from python_calamine import CalamineWorkbook

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.processes


def batch_blocks() -> list[str]:
    """The shell blocks between the README's opening commands and its 'What is here'."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    part = text[text.index("The batch alone"):text.index("## What is here")]
    return [b.strip() for b in re.findall(r"```sh\n(.*?)```", part, re.S)]


def run_blocks(blocks: list[str], folder: Path) -> None:
    """Each block in ``folder`` as a newcomer types it, the virtual environment at ``.venv``."""
    (folder / ".venv").symlink_to(Path(sys.prefix))          # the venv these tests run in
    for block in blocks:
        run = subprocess.run(["bash", "-c", block], cwd=folder, capture_output=True,
                             text=True, timeout=600)
        assert run.returncode == 0, (block, run.stderr[-3000:])


def test_the_readme_has_its_three_batch_recipes():
    blocks = batch_blocks()
    assert len(blocks) == 3, blocks
    assert [b.split()[1] for b in blocks] == ["sample", "reference", "sample"]


def test_the_readmes_batch_reference_and_report_recipes_work_as_written(tmp_path):
    run_blocks(batch_blocks()[:2], tmp_path)
    # the batch: every subject's kinematics and the population, with its gait cycles (the
    # default lab analyses its gait trials)
    results = tmp_path / "results"
    assert len(list(results.glob("S*_kinematics.xlsx"))) == 6
    sheets = CalamineWorkbook.from_path(str(results / "population.xlsx")).sheet_names
    assert {"cycles_gait", "spatiotemporal", "curves_gait"} <= set(sheets)
    # the reference of those six, and every subject scored with its report
    ref = json.loads((tmp_path / "ref.json").read_text())
    assert ref["trial_type"] == "gait" and len(ref["subjects"]) == 6
    reports = tmp_path / "scored" / "reports"
    assert len(list(reports.glob("*_report.html"))) == 6
    assert len(list(reports.glob("*_report.pdf"))) == 6
    scores = CalamineWorkbook.from_path(str(tmp_path / "scored" / "population.xlsx"))
    rows = scores.get_sheet_by_name("scores").to_python()
    assert {r[0] for r in rows[1:]} == {f"S{i:03d}" for i in range(1, 7)}


def test_the_readmes_force_plate_recipe_works_as_written(tmp_path):
    run_blocks(batch_blocks()[2:], tmp_path)
    # the plates: moments and powers per gait cycle, and the kinetics table
    c3d = tmp_path / "results-c3d"
    header = CalamineWorkbook.from_path(str(c3d / "population.xlsx")).get_sheet_by_name(
        "cycles_gait").to_python()[0]
    assert "RKnee_moment_flexion_mean" in header and "RKnee_power_mean" in header
    assert (c3d / "kinetics.csv").stat().st_size > 0

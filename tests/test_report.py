"""The clinical gait report (docs/report.md): the HTML opened from a file in headless Chromium
with no console error and no network request, every figure present; the PDF rendered page by
page with poppler's pdftoppm, each page drawn, the page count as designed; the batch's
``--reference`` writes every subject's report."""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.batch.report import PAGES_WITH_KINETICS, PAGES_WITHOUT_KINETICS
from mocaplab.processing.cli.reference import reference_command
from mocaplab.processing.cli.report import report_command
from mocaplab.processing.config import Gait, default_config
from mocaplab.processing.formats.books import write_kinematics_workbook
from mocaplab.processing.synthetic import make_subject

pytestmark = pytest.mark.processes          # Chromium, its driver and pdftoppm are processes
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "report"
# every chart text's size as the browser draws it: its font size times its SVG's scale
TEXT_PX = ("return [...document.querySelectorAll('figure svg')].flatMap(svg => {"
           "const k = svg.getBoundingClientRect().width / svg.viewBox.baseVal.width;"
           "return [...svg.querySelectorAll('text')].map(t => "
           "parseFloat(t.getAttribute('font-size')) * k)})")
LAB = replace(default_config(), gait=Gait(pelvis=("Pelvis",), pelvis_body="Pelvis",
                                           feet=(("L", "LFoot"), ("R", "RFoot"))))


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """Six typical walkers' reference and the report of a seventh, who walked over plates."""
    root = tmp_path_factory.mktemp("report")
    (root / "typical").mkdir()
    for i in range(6):
        s = make_subject(f"T{i:02d}", seed=40 + i, activities=("gait",), duration_s=4.0)
        write_kinematics_workbook(root / "typical" / f"T{i:02d}_kinematics.xlsx",
                                  process_subject(s.record, LAB, path="t"), LAB, "test")
    s = make_subject("P01", seed=77, activities=("gait",), duration_s=5.0, plates=True)
    book = root / "P01_kinematics.xlsx"
    write_kinematics_workbook(book, process_subject(s.record, LAB, path="p"), LAB, "test")
    assert reference_command(["build", str(root / "typical"), "--out", str(root / "ref.json")]) == 0
    assert report_command([str(book), "--reference", str(root / "ref.json"), "--out",
                           str(root / "out")]) == 0
    return root / "out"


def test_the_html_report_opens_offline_in_chromium_with_every_figure(reported, tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        pytest.skip("needs Debian's chromium and chromium-driver (.ci/run installs them)")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 f"--user-data-dir={tmp_path / 'chromium'}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(driver_path), options=options)
    try:
        page = reported / "P01_report.html"
        driver.get(page.as_uri())
        figures = driver.execute_script(
            "return [...document.querySelectorAll('figure[data-figure]')].map(f => "
            "[f.dataset.figure, f.querySelectorAll('svg polyline').length, "
            "f.querySelectorAll('svg rect[fill]:not([fill=\"none\"])').length, "
            "f.getBoundingClientRect().height])")
        assert [f[0] for f in figures] == ["map", "kinematics", "kinetics"]
        (_, _, bars, _), (_, curves, _, _), (_, kinetic, _, _) = figures
        assert bars >= 19 and curves > 50 and kinetic >= 12    # the MAP's bars, the cycles
        assert all(f[3] > 200 for f in figures)                 # each drawn, not collapsed
        tables = driver.execute_script("return document.querySelectorAll('table').length")
        assert tables == 6      # subject, spatio-temporal, scores, events, quality, settings
        # read at its natural size: at a wide and a narrow window the charts fill the page's
        # width, no text of theirs is under 11 px, and nothing runs off the side
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        for width in (1400, 800):
            driver.set_window_size(width, 2400)
            sizes = driver.execute_script(TEXT_PX)
            assert len(sizes) > 100 and min(sizes) >= 11.0, (width, min(sizes))
            fill = driver.execute_script(
                "const body = document.body.getBoundingClientRect().width;"
                "return [...document.querySelectorAll('figure svg')].map(s => "
                "s.getBoundingClientRect().width / body)")
            assert min(fill) > 0.85, (width, fill)
            assert driver.execute_script(
                "return document.documentElement.scrollWidth <= window.innerWidth")
            driver.save_screenshot(str(ARTIFACTS / f"report-{width}.png"))
        text = driver.execute_script("return document.body.innerText")
        for plain in ("Cadence (steps/min)", "Hip flexion (deg)", "GVS, Gait Variable Score",
                      "GPS, Gait Profile Score", "MAP, Movement Analysis Profile", "z: how many",
                      "n = 6", "flexor (at the ankle dorsiflexor) moments positive"):
            assert plain in text, plain
        assert "cadence_steps_per_min" not in text and "LHip_flexion" not in text
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        requests = [json.loads(e["message"])["message"] for e in driver.get_log("performance")]
        urls = {m["params"]["request"]["url"] for m in requests     # the page's own requests
                if m["method"] == "Network.requestWillBeSent"
                and m["params"].get("documentURL") == page.as_uri()}
        assert urls == {page.as_uri()}, f"the report fetched {urls - {page.as_uri()}}"
    finally:
        driver.quit()


def test_the_pdf_report_renders_page_by_page(reported, tmp_path):
    if shutil.which("pdftoppm") is None:
        pytest.skip("needs poppler's pdftoppm (Debian's poppler-utils; .ci/run installs it)")
    subprocess.run(["pdftoppm", "-r", "40", "-png", str(reported / "P01_report.pdf"),
                    str(tmp_path / "page")], check=True, timeout=120)
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) == PAGES_WITH_KINETICS == PAGES_WITHOUT_KINETICS + 1
    from matplotlib.image import imread

    for p in pages:
        img = imread(p)
        dark = img[..., :3].mean(axis=2) < 0.9
        ink = dark.mean()                                    # the share of the page drawn on
        assert ink > 0.01, f"{p.name} is blank"
        assert np.unique(img.reshape(-1, img.shape[-1]), axis=0).shape[0] > 10
        # no page more than half empty: its drawing runs past the middle of the page
        rows = np.flatnonzero(dark.any(axis=1))
        assert rows[-1] > 0.5 * dark.shape[0], f"{p.name} ends at {rows[-1] / dark.shape[0]:.0%}"


@pytest.mark.parametrize("where", ["a file", "below a file", "below a missing folder"])
def test_an_output_that_cannot_be_a_folder_is_one_line_and_status_2(reported, tmp_path, capsys,
                                                                    where):
    """Issue 39, item 12: ``report --out FILE`` (or ``FILE/sub``) and ``reference build --out
    FILE/r.json`` (or a missing parent) said so in a traceback; now in one line, exit 2."""
    root = reported.parent
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = {"a file": blocker, "below a file": blocker / "sub",
           "below a missing folder": tmp_path / "missing" / "sub"}[where]
    book, ref = root / "P01_kinematics.xlsx", root / "ref.json"
    if where != "below a missing folder":          # a missing folder is made for a report
        assert report_command([str(book), "--reference", str(ref), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "cannot make the report folder" in err, err
    target = out / "r.json" if where != "a file" else blocker / "r.json"
    assert reference_command(["build", str(root / "typical"), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write the reference" in err and "Traceback" not in err, err


def test_text_from_a_workbook_cannot_escape_its_place_in_the_report(reported, tmp_path):
    """Issue 39, items 19 and 20: control characters (BEL, ESC from ``_x0007_`` cells) reached
    the report's HTML raw and a right-to-left override was kept; a workbook named
    ``S1\\n_kinematics.xlsx`` gave ``S1\\n_report.html``. Every text the report shows is on one
    line with no bidi control, and a subject that is no subject id gets no report files."""
    from mocaplab.processing.batch.report import report_data, write_report
    from mocaplab.processing.formats.reference import read_reference
    from mocaplab.shared.errors import DataFileError

    root = reported.parent
    ref = read_reference(root / "ref.json")
    data = report_data(root / "P01_kinematics.xlsx", ref)
    data.settings.append(["note", "ring\x07 escape\x1b[31m \u202eevil\u2066"])
    html_path, pdf_path = write_report(data, ref, tmp_path / "out")
    page = html_path.read_text(encoding="utf-8")
    assert not any(c in page for c in "\x07\x1b\u202e\u2066")
    assert "ring\\x07 escape\\x1b[31m \\u202eevil\\u2066" in page
    assert pdf_path.stat().st_size > 0
    odd = tmp_path / "S1\n_kinematics.xlsx"
    shutil.copy(root / "P01_kinematics.xlsx", odd)
    data = report_data(odd, ref)
    with pytest.raises(DataFileError, match="is not a subject id"):
        write_report(data, ref, tmp_path / "odd")
    assert not (tmp_path / "odd").exists() or not any((tmp_path / "odd").iterdir())

"""The dashboard's saved walk against a reference population (``mocaplab dashboard
--reference``, docs/dashboard.md): once a walking trial is saved, each scored variable's mean
cycle of each side over the reference's band, and the trial's GVS and GPS, equal to what the
batch scores for the same subject; on the page in headless Chromium, the charts and the GPS."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest

from mocaplab.acquisition.services.dashboard.saved import saved_cycles
from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import Gait, default_config
from mocaplab.processing.formats.books import write_kinematics_workbook
from mocaplab.processing.formats.reference import build_reference, score_subject
from mocaplab.processing.synthetic import make_subject

LAB = replace(default_config(), gait=Gait(pelvis=("Pelvis",), pelvis_body="Pelvis",
                                           feet=(("L", "LFoot"), ("R", "RFoot"))))


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """Five typical walkers' reference, and a sixth subject's kinematics workbook as the
    recorder leaves it in its folder, with the batch's own scores of that subject."""
    root = tmp_path_factory.mktemp("dashref")
    (root / "typical").mkdir()
    books = []
    for i in range(5):
        s = make_subject(f"T{i:02d}", seed=60 + i, activities=("gait",), duration_s=4.0)
        books.append(root / "typical" / f"T{i:02d}_kinematics.xlsx")
        write_kinematics_workbook(books[-1], process_subject(s.record, LAB, path="t"), LAB, "t")
    ref, _ = build_reference(books, trial_type="gait", lab=LAB.name)
    (root / "recordings").mkdir()
    s = make_subject("S01", seed=91, activities=("gait", "squat"), duration_s=4.0)
    result = process_subject(s.record, LAB, path="s")
    write_kinematics_workbook(root / "recordings" / "S01_kinematics.xlsx", result, LAB, "t")
    score_subject(result, ref, where="s")
    assert result.scores, result.failures
    return root, ref, result


def test_a_saved_walk_is_scored_as_the_batch_scores_it(scored):
    root, ref, result = scored
    m = saved_cycles(root / "recordings", "S01", "gait01", ref)
    assert m["type"] == "trial_cycles" and m["error"] is None
    want = {(side, v): (g, z) for _, side, v, g, z in result.scores}
    assert len(m["scores"]) == len(want)
    for row in m["scores"]:
        g, z = want[(row["side"], row["variable"])]
        assert row["gvs_deg"] == round(g, 3)
        assert (row["z"] is None and not np.isfinite(z)) or row["z"] == round(z, 3)
    assert m["gps"] == {"L": round(want[("L", "GPS")][0], 3), "R": round(want[("R", "GPS")][0], 3),
                        "overall": round(want[("both", "GPS_overall")][0], 3)}
    for side in ("L", "R"):
        assert list(m["sides"][side]) == ref.scored(side)
        for v, shown in m["sides"][side].items():
            mean, sd, _ = ref.curves[(v, side)]
            np.testing.assert_allclose(np.array(shown["mean"], dtype=float), mean, atol=5e-4)
            np.testing.assert_allclose(np.array(shown["sd"], dtype=float), sd, atol=5e-4)
            assert len(shown["curve"]) == len(mean)


def test_other_trials_and_unsaved_ones_have_no_scored_view(scored, tmp_path):
    root, ref, _ = scored
    assert saved_cycles(root / "recordings", "S01", "squat01", ref) is None   # not a walk
    assert saved_cycles(root / "recordings", "S02", "gait01", ref) is None    # not written yet
    assert saved_cycles(root / "recordings", "S01", "gait02", ref) is None    # no such trial
    narrow = replace(ref, gps_variables=ref.gps_variables + ("{S}Wrist_flexion",))
    m = saved_cycles(root / "recordings", "S01", "gait01", narrow)
    assert m["gps"] is None and "no L cycle gives variable 'LWrist_flexion'" in m["error"]
    assert m["sides"]["L"]["LWrist_flexion"]["curve"] is None


def test_a_bad_reference_or_no_recordings_is_refused_in_one_line(tmp_path, capsys):
    from mocaplab.acquisition.cli.dashboard import dashboard_command

    bad = tmp_path / "ref.json"
    bad.write_text("{not json")
    assert dashboard_command(["--reference", str(bad), "--recordings", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ref.json" in err
    assert dashboard_command(["--reference", str(bad)]) == 2
    assert "give --recordings DIR too" in capsys.readouterr().err


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.processes
@pytest.mark.skipif(CHROMIUM is None or shutil.which("chromedriver") is None,
                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")
def test_the_page_shows_a_saved_walk_against_the_reference_with_its_gps(scored, tmp_path):
    from test_dashboard_page import check_page, open_page, until

    from helpers import control_request

    root, ref, result = scored
    with open_page(tmp_path, recordings=root / "recordings", reference=ref) as (driver, chain):
        until(driver, "window.mocaplab && window.mocaplab.connected && window.mocaplab.lab",
              "the feed open")
        # the recorder's word that the walk is saved: the daemon publishes trial_saved
        assert control_request(chain.daemon, {"cmd": "saved", "subject": "S01",
                                              "trial": "gait01", "frames": 400})["ok"]
        until(driver, "window.mocaplab.scoredTrial === 'gait01'", "the scored walk shown", 60)
        gps = driver.execute_script("return window.mocaplab.gps")
        want = {v: g for _, side, v, g, _ in result.scores if v.startswith("GPS")}
        assert gps["overall"] == pytest.approx(want["GPS_overall"], abs=1e-3)
        shown = driver.find_element("id", "scored-gps").text
        assert f"overall {want['GPS_overall']:.1f} deg" in shown
        charts = driver.execute_script(
            "return [...document.querySelectorAll('#scored-charts .chart')]"
            ".map(c => c.dataset.variable)")
        assert len(charts) == len(ref.gps_variables)
        assert driver.execute_script(
            "return document.querySelectorAll('#scored-charts canvas').length") == len(charts)
        driver.execute_script("document.getElementById('scored').scrollIntoView()")  # the shot
        check_page(driver, "test_the_page_shows_a_saved_walk_against_the_reference")

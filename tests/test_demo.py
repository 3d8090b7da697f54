"""``mocaplab demo`` end to end: simulator, daemon, recorder and monitor as separate processes.

The recorded trial must come back equal to the synthetic original that the simulator replayed
(same markers within BX float precision, missing samples still missing), the digitised landmarks
equal the synthetic ones, the recorder's kinematics workbook equal ``mocaplab batch`` on the same
workbook, and no process may be left behind.
"""

import os
import re
import signal
import subprocess
import sys
import urllib.request

import numpy as np
import pytest

from mocaplab.processing.config import default_config
from mocaplab.processing.formats.workbook import read_subject_workbook

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """One demo, with --web: once the session is over its page stays up, saying so, until the
    user presses Ctrl-C (it once vanished with the demo's end); the page is fetched then, and
    the Ctrl-C sent. ``proc.page_served`` says whether the page answered."""
    out = tmp_path_factory.mktemp("demo") / "run"
    popen = subprocess.Popen([sys.executable, "-m", "mocaplab", "demo", "--out", str(out),
                              "--subjects", "1", "--activities", "gait", "--seconds", "2.5",
                              "--web"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    head, page, served = [], None, False
    try:
        for line in popen.stdout:
            head.append(line)
            if "the dashboard stays up on " in line:
                page = re.search(r"stays up on (http://\S+) ", line).group(1)
                with urllib.request.urlopen(page, timeout=10) as reply:
                    served = reply.status == 200 and b"mocaplab live" in reply.read()
                popen.send_signal(signal.SIGINT)             # what Ctrl-C sends
                break
        rest, err = popen.communicate(timeout=240)
    finally:
        if popen.poll() is None:
            popen.kill()
            popen.communicate()
    proc = subprocess.CompletedProcess(popen.args, popen.returncode, "".join(head) + rest, err)
    proc.page, proc.page_served = page, served
    return out, proc


def test_demo_runs_and_leaves_no_process(demo):
    out, proc = demo
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "every process stopped cleanly" in proc.stdout
    # a walk over NDI carries no heel or toe marker: the default lab's gait analysis is said
    # skipped, never a failure (it once made the README's demo end with every subject failed)
    assert "1 subject(s): 1 succeeded, 0 with failures" in proc.stdout + proc.stderr
    pids = [int(p) for p in re.findall(r"pid (\d+)", proc.stdout)]
    assert len(pids) == 5                                      # the four and the dashboard
    trials = re.findall(r"frames (\d+)-(\d+), live angles on (\d+) of them", proc.stdout)
    assert len(trials) == 2                                     # static and gait01
    for first, last, live in trials:                            # the monitor had every frame's
        assert int(live) == int(last) - int(first) + 1
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert "12 of 12 landmarks digitised" in proc.stdout
    # both subscriber classes reported to the daemon, and neither lost a bus message
    assert re.search(r"lost by monitor 0 of [1-9]\d*, recorder 0 of [1-9]\d*", proc.stdout)
    for path in ("results/population.xlsx", "results/results.csv", "results/plots",
                 "recordings/S01.xlsx", "recordings/S01_kinematics.xlsx"):
        assert (out / path).exists(), path


def test_recorded_trial_equals_the_replayed_original(demo):
    out, _ = demo
    cfg = default_config()
    source = read_subject_workbook(out / "source" / "S01.xlsx")
    recorded = read_subject_workbook(out / "recordings" / "S01.xlsx")
    assert [t.name for t in recorded.trials] == ["static", "gait01"]
    for name, (body, xyz) in source.landmarks.items():
        got_body, got = recorded.landmarks[name]
        assert got_body == body
        np.testing.assert_allclose(got, xyz, atol=0.05)       # fitted from noisy markers
    original = source.trials[1].select(cfg.body_markers)
    trial = recorded.trials[1]
    assert np.all(np.diff(trial.frame) == 1)                   # no frame lost on the way
    markers = trial.select(cfg.body_markers)
    # The subject stood still on the first frame while recording started, then moved: the
    # recording is that frame repeated, then the original from its next frame on.
    step = np.nanmax(np.abs(markers - original[0]), axis=(1, 2))
    held = int(np.argmax(step > 1e-3))
    assert held >= 1
    np.testing.assert_allclose(markers[:held], np.broadcast_to(original[0], markers[:held].shape),
                               atol=1e-3, equal_nan=True)
    expected = original[1:1 + len(markers) - held]
    assert len(expected) == len(markers) - held > 0.9 * (len(original) - 1) - 30
    moving = markers[held:]
    np.testing.assert_array_equal(np.isnan(moving), np.isnan(expected))   # still missing
    np.testing.assert_allclose(moving, expected, atol=1e-3, equal_nan=True)  # float32 of BX
    np.testing.assert_allclose(trial.time_s - trial.time_s[0],
                               np.arange(len(trial.frame)) / 100.0, atol=1e-9)


def test_live_kinematics_equal_the_batch(demo):
    """The recorder's kinematics workbook, built trial by trial as each was saved, is the one
    the batch writes for the same recordings, sheet for sheet and cell for cell; the subject's
    details registered before its session (its body mass) reach the batch's subjects."""
    from helpers import assert_same_workbooks, workbook_cells

    out, _ = demo
    live = out / "recordings" / "S01_kinematics.xlsx"
    assert_same_workbooks(live, out / "results" / "S01_kinematics.xlsx")
    assert "gait01" in workbook_cells(live)
    source = read_subject_workbook(out / "source" / "S01.xlsx")
    recorded = read_subject_workbook(out / "recordings" / "S01.xlsx")
    assert recorded.info == source.info and source.info["mass_kg"] > 0


def test_demo_never_clears_a_folder_it_did_not_write(tmp_path, capsys):
    from mocaplab.demo import demo_command

    (tmp_path / "thesis.docx").write_text("precious")
    assert demo_command(["--out", str(tmp_path)]) == 2
    assert "not a demo folder" in capsys.readouterr().err
    assert (tmp_path / "thesis.docx").read_text() == "precious"


def test_the_web_demo_keeps_its_dashboard_up_until_ctrl_c(demo):
    import urllib.error

    _, proc = demo
    assert proc.page and proc.page_served, proc.stdout
    assert "press Ctrl-C" in proc.stdout and "dashboard stopped" in proc.stdout
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(proc.page, timeout=5)

"""The dashboard's page in headless Chromium (Debian's ``chromium`` and ``chromium-driver``, which
``.ci/run`` installs when missing): live curves of every joint of the lab, the current values,
the session controls that reach the daemon, the landmark list, and a plain banner when the feed
stops. Text from the feed is shown as text, never run as HTML."""

from __future__ import annotations

import contextlib
import shutil
import time
from pathlib import Path

import pytest

from mocaplab.processing.config import default_config

from helpers import DashboardChain, running_recorder
from helpers import control_request as request

webdriver = pytest.importorskip("selenium.webdriver")
pytestmark = pytest.mark.processes              # Chromium and its driver are processes
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
if CHROMIUM is None or DRIVER is None:
    pytest.skip("headless Chromium tests need Debian's chromium and chromium-driver "
                "(.ci/run installs them)", allow_module_level=True)


ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "dashboard"


@pytest.fixture(scope="module")
def shared_page(tmp_path_factory):
    """One chain and one browser for the tests that leave the chain running as they found it
    (each opens the page afresh): a chain and a Chromium started for each cost a core about
    5 s apiece."""
    with open_page(tmp_path_factory.mktemp("page")) as opened:
        yield opened


@pytest.fixture
def page(shared_page, request):
    """The page opened afresh in the shared headless Chromium. Afterwards its screenshot is
    kept in ``test-artifacts/dashboard/<test>.png``, and the browser must have logged no
    error."""
    driver, chain = shared_page
    driver.get(chain_url(chain))
    yield driver, chain
    check_page(driver, request.node.name)


@pytest.fixture
def own_page(tmp_path, request):
    """The page on a chain of its own, for a test that stops part of it."""
    with open_page(tmp_path) as opened:
        yield opened
        check_page(opened[0], request.node.name)


def chain_url(chain) -> str:
    host, port = chain.dash.address
    return f"http://{host}:{port}/"


def check_page(driver, name: str) -> None:
    """The page's screenshot kept; no error in the browser's log since the last look."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(ARTIFACTS / f"{name}.png"))
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, f"the page logged errors: {errors}"


@contextlib.contextmanager
def open_page(tmp_path, **dashboard):
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    chain = DashboardChain(tmp_path, **dashboard)
    options = Options()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1400,1000", f"--user-data-dir={tmp_path / 'chromium'}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    try:
        driver.get(chain_url(chain))
        yield driver, chain
    finally:
        driver.quit()
        chain.close()


def until(driver, script: str, what: str, timeout_s: float = 30.0):
    """Wait on the page's own state (``window.mocaplab``) until ``script`` is truthy."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = driver.execute_script(f"return {script};")
        if value:
            return value
        time.sleep(0.1)       # each look is a round trip through the driver to the page
    raise AssertionError(f"{what} within {timeout_s:g} s "
                         f"(page state {driver.execute_script('return JSON.stringify(window.mocaplab)')})")


def press(driver, selector: str, timeout_s: float = 30.0) -> None:
    """Press the page's button ``selector`` once it is enabled, as its click handler sees a
    press. (Selenium's pointer click lands where the button was when it was found: under a
    loaded machine the page could re-lay itself out in between and the press fell on the next
    button, or on a button still disabled by an older reply.)"""
    until(driver, f"(b => b && !b.disabled)(document.querySelector({selector!r}))",
          f"{selector} enabled", timeout_s)
    driver.execute_script(f"document.querySelector({selector!r}).click()")


def test_the_page_draws_every_joint_live(page):
    driver, _ = page
    until(driver, "window.mocaplab && window.mocaplab.frames > 60 && window.mocaplab.draws > 10",
          "angles drawn")
    joints = [j.name for j in default_config().joints]
    charts = driver.execute_script(
        "return [...document.querySelectorAll('.chart')].map(c => c.dataset.joint)")
    assert charts == joints
    canvases = driver.execute_script("return document.querySelectorAll('.chart canvas').length")
    assert canvases == len(joints)
    # The built-in gait trial hides a foot marker for a while each pass, and the live angles of
    # that joint are then blank ("-"): wait for a frame that shows every joint (not a snapshot).
    values = "[...document.querySelectorAll('#values tbody tr')].map(r => r.cells[1].textContent)"
    cells = until(driver, f"(v => v.length === {len(joints)} && v.every(c => c !== '-') && v)({values})",
                  "a value for every joint")
    assert len(cells) == len(joints) and all(c != "-" and float(c) == float(c) for c in cells)
    first = driver.execute_script("return window.mocaplab.lastFrame")
    until(driver, f"window.mocaplab.lastFrame > {first}", "the frame number growing")
    assert "tracker up" in driver.find_element("id", "health").text
    assert not driver.find_element("id", "stopped").is_displayed()
    # one time axis: every chart shows the same last 10 s of the device clock
    axes = driver.execute_script(
        "return [...document.querySelectorAll('.chart')].map(c => [c.plot.scales.x.min, "
        "c.plot.scales.x.max])")
    assert len({tuple(a) for a in axes}) == 1 and abs(axes[0][1] - axes[0][0] - 10) < 1e-6


def test_the_landmark_list_and_its_capture_buttons(page):
    """Before any trial on the shared chain (the tests run in the file's order): the daemon has
    no subject yet, so the count is the lab's alone."""
    driver, _ = page
    until(driver, "window.mocaplab && window.mocaplab.lab", "the lab received")
    names = driver.execute_script(
        "return [...document.querySelectorAll('#landmarks li')].map(li => li.dataset.landmark)")
    assert names == list(default_config().virtual_markers)
    assert driver.find_element("id", "landmark-progress").text == f"0 of {len(names)}"
    buttons = driver.find_elements("css selector", "#landmarks li button")
    assert len(buttons) == len(names)
    press(driver, "#landmarks li button")  # no subject typed: refused, said in plain words
    until(driver, "document.getElementById('reply').textContent.includes('not a valid subject')",
          "the capture refused without a subject")


def test_the_walking_panel_shows_cadence_and_step_time_from_the_strikes(page):
    """Each strike the monitor finds reaches the page (every one, not decimated like the
    angles); the page gives the step time and the cadence of the last four steps."""
    driver, chain = page
    until(driver, "window.mocaplab && window.mocaplab.connected && window.mocaplab.lab",
          "the feed open")
    step = 0.55
    for k, side in enumerate("RLRLR"):
        chain.loop.call_soon_threadsafe(chain.dash._broadcast, {
            "type": "strike", "side": side, "frame": 100 + 55 * k, "t_device_s": 1.0 + step * k})
    until(driver, "window.mocaplab.strikes.length === 5", "the five strikes")
    assert abs(driver.execute_script("return window.mocaplab.stepTime") - step) < 1e-9
    assert abs(driver.execute_script("return window.mocaplab.cadence") - 60 / step) < 1e-6
    assert driver.find_element("id", "walking").text == \
        "cadence 109 steps/min, last step 0.55 s (5 strikes)"



def test_the_last_cycle_of_a_foot_is_drawn_from_its_two_strikes(page):
    """At each strike, the foot's last complete cycle (from its previous strike) is drawn: each
    of that side's joints' flexion at 101 points, interpolated in the curves the page holds."""
    import numpy as np

    driver, chain = page
    until(driver, "window.mocaplab && window.mocaplab.axis && "
                  "window.mocaplab.axis[1] - window.mocaplab.axis[0] === 10 && "
                  "window.mocaplab.frames > 450", "4.5 s of curves")
    newest = driver.execute_script("return window.mocaplab.axis[1]")
    t0, t1 = newest - 4.0, newest - 2.9
    for side, t in (("R", t0), ("L", t0 + 0.55), ("R", t1)):
        chain.loop.call_soon_threadsafe(chain.dash._broadcast, {
            "type": "strike", "side": side, "frame": 0, "t_device_s": t})
    cycle = until(driver, "window.mocaplab.cycle && window.mocaplab.cycle.side === 'R' && "
                          "window.mocaplab.cycle", "the right foot's cycle")
    assert sorted(cycle["curves"]) == ["RAnkle", "RHip", "RKnee"]
    t, flexion = driver.execute_script(
        "const d = document.querySelector('#charts .chart[data-joint=\"RKnee\"]').plot.data;"
        "return [d[0], d[1]];")
    t, flexion = np.array(t, float), np.array([np.nan if v is None else v for v in flexion])
    want = np.interp(t0 + (t1 - t0) * np.arange(101) / 100, t, flexion)
    got = np.array([np.nan if v is None else v for v in cycle["curves"]["RKnee"]])
    ok = np.isfinite(got) & np.isfinite(want)
    assert ok.sum() > 90
    np.testing.assert_allclose(got[ok], want[ok], atol=1e-9)
    assert driver.execute_script("return document.querySelectorAll('#cycle-charts canvas').length") == 3
    assert not driver.find_element("id", "cycle").get_attribute("hidden")


def test_a_trial_started_and_stopped_on_the_page_is_saved_by_the_recorder(page, tmp_path):
    from mocaplab.processing.formats.workbook import read_subject_workbook

    driver, chain = page
    until(driver, "window.mocaplab && window.mocaplab.connected && window.mocaplab.lab",
          "the feed open")
    with running_recorder(chain.daemon, tmp_path / "recordings") as recorder:
        driver.find_element("id", "subject").send_keys("P1")
        driver.find_element("id", "trial").send_keys("walk01")
        press(driver, "#start")
        until(driver,
              "document.getElementById('trial-state').textContent === 'recording P1 / walk01'",
              "the trial shown recording")
        start = driver.execute_script("return window.mocaplab.lastFrame")
        until(driver, f"window.mocaplab.lastFrame > {start} + 30", "frames of the trial")
        press(driver, "#stop")
        until(driver, "document.getElementById('trial-state').textContent === "
                      "'no trial recording'", "the trial shown stopped")
        recorder.saved_count(1)
    (trial,) = read_subject_workbook(tmp_path / "recordings" / "P1.xlsx").trials
    assert trial.name == "walk01" and len(trial.frame) > 30
    press(driver, "#stop")               # the daemon's refusal, said
    until(driver, "document.getElementById('reply').textContent.includes('no trial is recording')",
          "the daemon's refusal shown")


def test_a_hostile_name_is_refused_and_shown_as_text(page):
    driver, _ = page
    until(driver, "window.mocaplab && window.mocaplab.connected", "the feed open")
    driver.find_element("id", "subject").send_keys("<img src=x onerror=window.pwned=1>")
    driver.find_element("id", "trial").send_keys("walk01")
    press(driver, "#start")
    text = until(driver, "document.getElementById('reply').textContent.includes('refused') && "
                         "document.getElementById('reply').textContent", "the refusal shown")
    assert "<img src=x onerror=window.pwned=1>" in text and "not a valid subject id" in text
    assert driver.execute_script("return document.querySelectorAll('#reply img').length") == 0
    assert driver.execute_script("return window.pwned === undefined")


def test_a_stopped_feed_is_shown_plainly(own_page):
    driver, chain = own_page
    until(driver, "window.mocaplab && window.mocaplab.frames > 20", "angles arriving")
    assert not driver.find_element("id", "stopped").is_displayed()
    chain.stop_monitor.set()                   # the monitor stops: no more angles
    until(driver, "window.mocaplab.stopped", "the page saying the feed stopped")
    assert driver.find_element("id", "stopped").is_displayed()
    assert "The feed has stopped" in driver.find_element("id", "stopped").text


def test_a_saved_trial_is_shown_beside_the_populations_band(tmp_path):
    from mocaplab.processing.cli.batch import batch_command
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    cohort = tmp_path / "cohort"
    cohort.mkdir()
    for i in range(2):
        s = make_subject(f"C{i}", seed=80 + i, duration_s=3.0, activities=("gait",))
        write_subject_workbook(cohort / f"C{i}.xlsx", s.record)
    assert batch_command([str(cohort), "--out", str(tmp_path / "results"), "--quiet",
                          "--no-plots", "--jobs", "1"]) == 0
    recordings = tmp_path / "recordings"
    with open_page(tmp_path, recordings=recordings, results=tmp_path / "results") as (driver, chain), \
            running_recorder(chain.daemon, recordings,
                             control=chain.daemon.control_endpoint) as recorder:
        until(driver, "window.mocaplab && window.mocaplab.connected && window.mocaplab.lab",
              "the feed open")
        driver.find_element("id", "subject").send_keys("P2")
        driver.find_element("id", "trial").send_keys("gait01")
        press(driver, "#start")
        until(driver, "document.getElementById('trial-state').textContent.startsWith('recording')",
              "the trial recording")
        start = driver.execute_script("return window.mocaplab.lastFrame")
        # longer than the built-in walk's 1.5 s gap of a frame-defining marker (RFA): a trial
        # inside it has no kinematics, so no curves to show
        until(driver, f"window.mocaplab.lastFrame > {start} + 250", "frames of the trial")
        press(driver, "#stop")
        recorder.saved_count(1)
        until(driver, "window.mocaplab.savedTrial === 'gait01'", "the saved trial shown", 60)
        joints = driver.execute_script(
            "return [...document.querySelectorAll('#saved-charts .chart')].map(c => c.dataset.joint)")
        assert joints == [j.name for j in default_config().joints]
        assert "population mean +- SD of gait" in driver.find_element("id", "saved-bands").text
        assert driver.execute_script("return document.querySelectorAll('#saved-charts canvas').length") \
            == len(joints)
        check_page(driver, "test_a_saved_trial_is_shown_beside_the_populations_band")


def test_the_session_protocol_and_landmarks_come_from_the_daemon(page):
    """The page shows the subject's protocol as the daemon counts it and starts the next trial
    with one button; the landmark count is the daemon's (digitised here through the control
    socket, not on the page); legends show the latest values with the pointer away; the charts
    fill their panels."""
    driver, chain = page
    until(driver, "window.mocaplab && window.mocaplab.connected && window.mocaplab.lab",
          "the feed open")
    assert driver.find_element("id", "subject").get_attribute("placeholder").startswith("e.g.")
    driver.find_element("id", "subject").send_keys("P5")
    until(driver, "window.mocaplab.protocol && window.mocaplab.protocol.subject === 'P5'",
          "the protocol of P5")
    items = driver.execute_script("return [...document.querySelectorAll('#protocol li')].map(li => li.dataset.trial)")
    assert items[:2] == ["static", "squat01"] and len(items) == 10
    assert "P5: 0 of 10 done, next static" in driver.find_element("id", "protocol-progress").text
    press(driver, "#next")
    until(driver, "document.getElementById('trial-state').textContent === 'recording P5 / static'",
          "the protocol's first trial recording")
    until(driver, "document.getElementById('protocol-progress').textContent.includes('next squat01')",
          "the protocol moved on")
    press(driver, "#stop")
    until(driver, "document.getElementById('trial-state').textContent === 'no trial recording'",
          "the trial stopped")
    device = chain.daemon.tracker.transport.peer.device
    device.replay.aim("VRASIS")
    assert request(chain.daemon, {"cmd": "digitize", "subject": "P5", "landmark": "VRASIS"})["ok"]
    until(driver, "document.getElementById('landmark-progress').textContent === '1 of 12 (P5)'",
          "the daemon's landmark count")
    legend = driver.execute_script(
        "return [...document.querySelectorAll('#charts .chart')][0].querySelector('.u-legend .u-series:nth-child(2) .u-value').textContent")
    assert legend not in ("--", "") and float(legend) == float(legend)
    widths = driver.execute_script(
        "return [...document.querySelectorAll('#charts .chart')].map(c => [c.clientWidth, c.querySelector('canvas').clientWidth])")
    assert all(canvas >= 0.9 * (box - 16) for box, canvas in widths), widths

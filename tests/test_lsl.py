"""Lab Streaming Layer: the MoCap and Angles streams, read by a pylsl inlet, equal what the bus and
the monitor sent, with the channel metadata of the XDF MoCap conventions, stamps on the LSL clock
within a millisecond or so of the device's frame times, and a gap (not repeats) across a dropped
tracker link.

LSL finds streams by multicast and broadcast on the network, so every LSL step runs in
``tests/lsl_probe.py`` inside a network namespace this test makes (``unshare -n``, loopback
only), with an ``lsl_api.cfg`` that keeps resolution on this machine. A machine where the
namespace cannot be made skips the test, saying why; it never runs outside one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mocaplab.processing.config import default_config

pytest.importorskip("pylsl")
pytestmark = pytest.mark.processes
PROBE = Path(__file__).with_name("lsl_probe.py")
LSL_CFG = "[lab]\nResolveScope = machine\nKnownPeers = {127.0.0.1}\n"


def namespace_reason() -> str | None:
    """Why a network namespace of our own cannot be made here, or None."""
    if shutil.which("unshare") is None:
        return "no unshare command (util-linux)"
    try:
        done = subprocess.run(["unshare", "-n", "true"], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare -n failed: {exc}"
    if done.returncode != 0:
        return f"unshare -n refused ({done.stderr.decode(errors='replace').strip()}); needs root"
    return None


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    reason = namespace_reason()
    if reason:
        pytest.skip(f"LSL tests run only inside a network namespace of their own: {reason}")
    cfg = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    cfg.write_text(LSL_CFG)
    env = {**os.environ, "LSLAPICFG": str(cfg)}
    done = subprocess.run(["unshare", "-n", sys.executable, str(PROBE)], capture_output=True,
                          text=True, env=env, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


def expected_sample(frame: dict, config) -> np.ndarray:
    """A bus frame as the MoCap stream's channels, computed here from the layout's rule."""
    values = []
    for b in config.bodies:
        body = frame["bodies"].get(b.name)
        if body is None or not body["visible"]:
            values += [np.nan] * 7
        else:
            values += [v / 1000.0 for v in body["t"]] + list(body["q"])
    for b in config.bodies:
        body = frame["bodies"].get(b.name)
        markers = np.full((len(b.markers), 3), np.nan)
        if body is not None and body["m"]:
            m = np.array(body["m"], dtype=float).reshape(-1, 3)[:len(b.markers)]
            markers[:len(m)] = m / 1000.0
        values += markers.ravel().tolist()
    return np.array(values, dtype=np.float32)


def aligned(samples: list, expected: list[np.ndarray]) -> int:
    """The index of the bus frame the first LSL sample is."""
    first = np.array(samples[0][0], dtype=np.float32)
    for i, e in enumerate(expected):
        if np.array_equal(first, e, equal_nan=True):
            return i
    raise AssertionError("the first LSL sample is no frame the bus carried")


def test_the_mocap_stream_says_what_it_carries(probe):
    config = default_config()
    info = probe["info"]
    assert info["type"] == "MoCap" and info["name"] == "mocaplab"
    assert info["rate"] == pytest.approx(probe["device"]["rate_hz"])
    assert info["format"] == 1                                     # cf_float32
    assert info["source_id"] == "mocaplab-P9-SIM01"                # the tracker's serial number
    desc = ET.fromstring(info["xml"]).find("desc")
    channels = [{k: ch.findtext(k) for k in ("label", "type", "unit", "object")}
                for ch in desc.find("channels")]
    want = []
    for b in config.bodies:
        want += [{"label": f"{b.name}_Position{a}", "type": f"Position{a}", "unit": "meters",
                  "object": b.name} for a in "XYZ"]
        want += [{"label": f"{b.name}_Orientation{a}", "type": f"Orientation{a}",
                  "unit": "normalized", "object": b.name} for a in "ABCD"]
    for b in config.bodies:
        for m in b.markers:
            want += [{"label": f"{m}_Position{a}", "type": f"Position{a}", "unit": "meters",
                      "object": m} for a in "XYZ"]
    assert channels == want and info["count"] == len(want)
    acquisition = desc.find("acquisition")
    assert acquisition.findtext("manufacturer") == "NDI"
    assert acquisition.findtext("model") == "Polaris Vega"
    assert acquisition.findtext("serial_number") == "P9-SIM01"
    assert desc.find("clock_mapping").findtext("method")


def test_mocap_samples_are_the_bus_frames_stamped_by_the_device_clock(probe):
    config = default_config()
    bus = probe["bus"]
    expected = [expected_sample(f, config) for f in bus]
    start = aligned(probe["lsl"], expected)
    # the probe reads LSL, then the bus: its last LSL chunk may hold frames the bus had not yet
    # handed over when it stopped, which are then not compared
    samples = probe["lsl"][:len(bus) - start]
    assert len(samples) >= 300
    for k, (values, _) in enumerate(samples):       # every frame once, in order, gap included
        assert np.array_equal(np.array(values, dtype=np.float32), expected[start + k],
                              equal_nan=True), f"LSL sample {k} is not bus frame {start + k}"
    frames = np.array([f["frame"] for f in bus[start:start + len(samples)]])
    stamps = np.array([t for _, t in samples])
    assert np.all(np.diff(stamps) > 0)
    gaps = np.flatnonzero(np.diff(frames) > 1)
    assert len(gaps) == 1, "the dropped link leaves one gap in the frames"
    # the device's frame n is at t0 + n / rate on the monotonic clock, which is LSL's clock
    truth = probe["device"]["t0"] + frames / probe["device"]["rate_hz"]
    error = stamps - truth
    assert np.all(error > -1e-3) and np.percentile(error, 50) < 2e-3 and error.max() < 10e-3, \
        f"stamp error p50 {np.median(error) * 1e3:.3f} ms, max {error.max() * 1e3:.3f} ms"
    step = np.diff(stamps)[gaps[0]]                  # the gap is in the stamps, as long
    assert step == pytest.approx(np.diff(frames)[gaps[0]] / probe["device"]["rate_hz"],
                                 abs=2e-3)


def test_the_angles_stream_equals_the_monitors_angles(probe):
    config = default_config()
    info = probe["angles_info"]
    assert info["type"] == "Angles"
    assert info["rate"] == pytest.approx(probe["device"]["rate_hz"], rel=1e-6)
    desc = ET.fromstring(info["xml"]).find("desc")
    labels = [ch.findtext("label") for ch in desc.find("channels")]
    assert labels == [f"{j.name}_{c}" for j in config.joints
                      for c in ("flexion", "abduction", "rotation")]
    assert {ch.findtext("unit") for ch in desc.find("channels")} == {"degrees"}
    published = [np.array(a["values"], dtype=np.float32) for a in probe["angles"]]
    samples = probe["lsl_angles"]
    first = np.array(samples[0][0], dtype=np.float32)
    start = next(i for i, p in enumerate(published) if np.array_equal(p, first, equal_nan=True))
    samples = samples[:len(published) - start]      # as for the frames: what both have seen
    assert len(samples) >= 300
    for k, (values, _) in enumerate(samples):
        assert np.array_equal(np.array(values, dtype=np.float32), published[start + k],
                              equal_nan=True), f"LSL angles {k} are not the monitor's"
    frames = np.array([a["frame"] for a in probe["angles"][start:start + len(samples)]])
    stamps = np.array([t for _, t in samples])
    assert np.all(np.diff(stamps) > 0)
    error = stamps - (probe["device"]["t0"] + frames / probe["device"]["rate_hz"])
    assert np.all(error > -1e-3) and np.percentile(error, 50) < 3e-3


def test_without_pylsl_the_commands_say_how_to_get_it(monkeypatch, capsys):
    from mocaplab.acquisition.cli.acquire import acquire_command
    from mocaplab.acquisition.cli.monitor import monitor_command

    monkeypatch.setitem(sys.modules, "pylsl", None)
    assert acquire_command(["--tracker", "tcp://127.0.0.1:1", "--lsl"]) == 2
    assert "pip install 'mocaplab[lsl]'" in capsys.readouterr().err
    assert monitor_command(["--lsl", "--no-view", "--control", "none", "--publish",
                            "none"]) == 2
    assert "pip install 'mocaplab[lsl]'" in capsys.readouterr().err

"""The LSL clock mapping on its own (no LSL traffic): device times to stamps on the host clock,
against a device clock whose drift and a link whose latencies are known."""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from mocaplab.acquisition.services.lsl.outlets import ClockMap, pylsl
from mocaplab.shared.errors import ConfigError


def run(clock: ClockMap, t_device: np.ndarray, truth: np.ndarray, latency: np.ndarray):
    return np.array([clock.stamp(d, t + lat) for d, t, lat in zip(t_device, truth, latency)])


def test_the_mapping_follows_a_drifting_device_clock_through_jittery_arrivals():
    rng = np.random.default_rng(3)
    rate, seconds, drift = 400.0, 180.0, 80e-6          # the device clock runs 80 ppm fast
    n = int(rate * seconds)
    t_device = np.arange(n) / rate
    truth = 5000.0 + t_device / (1 + drift)             # when each frame really was, host clock
    # a link of 0.3 ms at least, exponential jitter, and a 40 ms stall now and then
    latency = 0.3e-3 + rng.exponential(0.4e-3, n)
    latency[rng.random(n) < 0.001] += 0.040
    stamps = run(ClockMap(), t_device, truth, latency)
    error = stamps - truth
    assert np.all(np.diff(stamps) > 0)
    late = error[int(70 * rate):]                        # once the slope is fitted (60 s)
    assert np.all(late >= 0.3e-3 - 1e-5), "a stamp before the frame's earliest possible arrival"
    assert np.median(late) < 0.45e-3 and late.max() < 0.8e-3
    # stamping by arrival would have carried the jitter and the stalls
    assert (latency[int(70 * rate):]).max() > 0.04


def test_a_restarted_device_clock_starts_a_new_fit_and_stamps_still_increase():
    clock = ClockMap()
    a = run(clock, np.arange(400) / 400.0, 100.0 + np.arange(400) / 400.0, np.full(400, 1e-3))
    assert clock.fits == 1
    # the tracker rebooted: its clock starts again from 0, 2 s later on the host
    b = run(clock, np.arange(400) / 400.0, 103.0 + np.arange(400) / 400.0, np.full(400, 1e-3))
    assert clock.fits == 2
    stamps = np.concatenate([a, b])
    assert np.all(np.diff(stamps) > 0)
    assert b[0] == pytest.approx(103.001, abs=1e-6)      # the gap is in the stamps
    assert clock.error()["fits"] == 2


def test_an_unloadable_liblsl_is_one_clear_refusal(monkeypatch):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "pylsl":
            raise RuntimeError("LSL binary library file was not found")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ConfigError, match="pylsl cannot load liblsl"):
        pylsl()

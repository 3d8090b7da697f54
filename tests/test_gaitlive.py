"""Foot strikes found live (issue 26, part 4, first half): on the synthetic walker, each strike
the live rule confirms is the batch's event of the same foot within 50 ms (in fact a frame),
and every batch strike after the first window is found live."""

from __future__ import annotations

import numpy as np
import pytest

from mocaplab.acquisition.services.monitor.strikes import LiveStrikes
from mocaplab.processing.numerics.gait import FOOT_STRIKE, detect_events

from test_gait import RATE, walk


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 0, -1), (1, 0, 1)])
def test_live_strikes_are_the_batchs(direction):
    t, pelvis, heel, toe, truth = walk(direction, seconds=12.0)
    batch = [e for e in detect_events(t, pelvis, heel, toe) if e.event == FOOT_STRIKE]
    live = LiveStrikes()
    found = []
    for i in range(len(t)):
        found += live(i, float(t[i]), pelvis[i], {s: heel[s][i] for s in heel})
    assert len(found) >= 12
    for s in found:
        near = [e for e in batch if e.side == s.side and abs(e.time_s - s.t_device_s) <= 0.05]
        assert near, s
        assert abs(near[0].time_s - s.t_device_s) <= 1.0 / RATE + 1e-9
    # every batch strike once the live window is full (3 s) is found live
    for e in batch:
        if e.time_s > LiveStrikes.WINDOW_S + 0.5 and e.time_s < t[-1] - 0.5:
            assert any(s.side == e.side and abs(s.t_device_s - e.time_s) <= 0.05 for s in found), e


def test_no_strike_without_walking_or_with_the_heel_unseen():
    t = np.arange(600) / RATE
    still = np.tile([0.0, 950.0, 0.0], (len(t), 1))
    heel = still + np.outer(np.cos(2 * np.pi * t), [300.0, 0, 0])   # a swinging heel, no travel
    live = LiveStrikes()
    assert not [s for i in range(len(t)) for s in live(i, t[i], still[i], {"R": heel[i]})]
    tw, pelvis, heels, _, _ = walk((1, 0, 0), seconds=8.0)
    live = LiveStrikes()
    unseen = {"R": np.full(3, np.nan)}
    assert not [s for i in range(len(tw)) for s in live(i, tw[i], pelvis[i], unseen)]


def test_the_monitor_publishes_the_strikes_of_a_walking_subject():
    """The wiring: a lab whose [gait] points are among its markers (the ankles' virtual markers
    stand in for heels here); the monitor's strikes are the batch rule's on the same points."""
    from mocaplab.acquisition.bus.angles import decode_angles
    from mocaplab.acquisition.bus.sockets import Subscriber
    from mocaplab.acquisition.services.monitor.service import Monitor
    from mocaplab.processing.config import default_config, parse_config

    from test_posing import frame_message

    lab = parse_config('[gait]\npelvis = "Pelvis"\nheel = { L = "VLLAnkle", R = "VRLAnkle" }\n'
                       'toe = { L = "VLMAnkle", R = "VRMAnkle" }\n', source="lab.toml",
                       base=default_config())
    walk_trial, batch = walk_and_strikes(lab, seed=3)
    mon = Monitor("tcp://127.0.0.1:9", lab, publish="tcp://127.0.0.1:*")
    sub = Subscriber(mon.publisher.endpoint, ("angles.".encode(),), context=mon.subscriber.context)
    try:
        assert mon.gait is not None
        published = []
        for i in range(len(walk_trial.frame)):
            mon.handle(frame_message(walk_trial, i, lab, i + 1))
        while (got := sub.receive(timeout_s=0.5)) is not None:
            published += decode_angles(got.parts).strikes
    finally:
        sub.close()
        mon.close()
    found = set(published) | set(mon.strikes)      # the view keeps the last 16
    assert set(mon.strikes) <= found
    assert_the_batchs(found, batch)


def test_labelled_heels_off_the_bodies_give_live_strikes():
    """A gait lab's heels are no markers of its bodies; where the tracker labels them (QTM's
    named points), the monitor finds the strikes the batch finds on them."""
    from mocaplab.acquisition.services.monitor.service import Monitor
    from mocaplab.processing.config import default_config, parse_config

    from test_posing import frame_message

    lab = parse_config('[gait]\npelvis = "Pelvis"\n', source="lab.toml", base=default_config())
    assert {"LHEE", "RHEE"} <= set(lab.point_names)
    walk_trial, batch = walk_and_strikes(lab, seed=5)
    mon = Monitor("tcp://127.0.0.1:9", lab, publish="tcp://127.0.0.1:*")
    try:
        assert mon.gait is not None
        found = set()
        for i in range(len(walk_trial.frame)):
            mon.handle(frame_message(walk_trial, i, lab, i + 1, points=True))
            found |= set(mon.strikes)
    finally:
        mon.close()
    assert_the_batchs(found, batch)


def walk_and_strikes(lab, seed: int):
    """A noise-free synthetic walk of 12 s, and the batch's foot strikes on ``lab``'s pelvis and
    heels."""
    from mocaplab.processing.synthetic import make_subject

    s = make_subject(f"W{seed}", seed=seed, duration_s=12.0, activities=("gait",), noise_mm=0.0,
                     gaps=False)
    walk_trial = s.record.trials[1]
    col = {m: k for k, m in enumerate(walk_trial.marker_names)}
    pelvis = walk_trial.markers[:, [col[m] for m in lab.body("Pelvis").markers]].mean(axis=1)
    heel = {side: walk_trial.markers[:, col[m]] for side, m in lab.gait.heel}
    toe = {side: walk_trial.markers[:, col[m]] for side, m in lab.gait.toe}
    return walk_trial, [e for e in detect_events(walk_trial.time_s, pelvis, heel, toe)
                        if e.event == FOOT_STRIKE]


def assert_the_batchs(found, batch) -> None:
    """At least 12 live strikes, each the batch's strike of the same foot within 50 ms (but for
    a stride the batch leaves out, cut by the trial's start)."""
    assert len(found) >= 12
    first = min(e.time_s for e in batch)
    for side, _frame, t in found:
        if t >= first - 0.05:
            assert any(e.side == side and abs(e.time_s - t) <= 0.05 for e in batch), (side, t)


def test_strikes_go_on_after_the_device_clock_starts_again():
    """Issue 39, item 2 for the monitor: a tracker that rebooted counts its frames and its clock
    from 0 again; its times are older than the last ones seen, so the windows, the direction
    and the last strike's time held on to the old count and no strike came until the new
    clock passed the old one. A clock that goes back is a new count: strikes go on."""
    t, pelvis, heel, toe, truth = walk((1, 0, 0), seconds=12.0)
    live = LiveStrikes()
    for i in range(len(t)):                                  # a first walk, 12 s...
        live(i, float(t[i]) + 100.0, pelvis[i], {s: heel[s][i] for s in heel})
    found = []
    for i in range(len(t)):                                  # ...then the tracker restarted
        found += live(i, float(t[i]), pelvis[i], {s: heel[s][i] for s in heel})
    batch = [e for e in detect_events(t, pelvis, heel, toe) if e.event == FOOT_STRIKE]
    late = [e for e in batch if LiveStrikes.WINDOW_S + 0.5 < e.time_s < t[-1] - 0.5]
    assert late and all(any(s.side == e.side and abs(s.t_device_s - e.time_s) <= 0.05
                            for s in found) for e in late)

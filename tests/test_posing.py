"""Live angles wherever the tracker could pose the bodies (issue 26, part 1): a body is posed
from any three of its markers, its cluster geometry learnt before the trial, so an occluded
marker no longer blanks the live curve. Checked against the synthetic subject's analytic angles."""

from __future__ import annotations

import numpy as np
import pytest

from mocaplab.acquisition.bus.angles import decode_angles, encode_angles
from mocaplab.acquisition.bus.messages import TOPIC_FRAME, encode_frame, encode_frames, header_of
from mocaplab.acquisition.bus.sockets import Received
from mocaplab.acquisition.protocol.frame import BodyState, Frame, FrameBlock
from mocaplab.acquisition.services.monitor.service import Monitor
from mocaplab.processing.analysis.pipeline import Layout
from mocaplab.processing.config import default_config
from mocaplab.processing.numerics.preprocess import pose_from_three, reference_geometries
from mocaplab.processing.synthetic import make_subject


def frame_message(trial, i: int | range, cfg, seq: int, *, points: bool = False) -> Received:
    """Frame ``i`` of ``trial`` (or the frames of a range, as one message) as the daemon
    publishes it: each lab body with its markers in the lab's order (NaN where occluded), the
    virtual markers by name; with ``points``, also the lab's points off the bodies by name, as
    a tracker that labels markers (QTM) sends them."""
    if isinstance(i, range):
        (block,) = FrameBlock.of([frame_message(trial, k, cfg, seq, points=points).frame
                                  for k in i])
        parts = encode_frames(block, seq)
        return Received(TOPIC_FRAME, seq, header_of(parts), parts=parts)
    col = {m: k for k, m in enumerate(trial.marker_names)}
    bodies = []
    for h, b in enumerate(cfg.bodies):
        markers = trial.markers[i, [col[m] for m in b.markers]]
        bodies.append(BodyState(b.name, h + 1, "visible", np.array([1.0, 0, 0, 0]),
                                np.zeros(3), 0.1, 0x31, markers))
    named = tuple(cfg.virtual_markers) + (cfg.point_names if points else ())
    virtual = {v: trial.markers[i, col[v]] for v in named if v in col}
    frame = Frame(int(trial.frame[i]), float(trial.time_s[i]), 1_000 * i, 1_700_000_000 * 10**9,
                  tuple(bodies), np.empty((0, 3)), 0, False, virtual)
    parts = encode_frame(frame, seq)
    return Received(TOPIC_FRAME, seq, header_of(parts), frame, parts=parts)


@pytest.fixture(scope="module")
def occluded():
    """A noise-free squat with occlusions: on each body short gaps of one marker at a time,
    some overlapping on two markers (that body then shows two: no pose), and a 1 s gap on the
    right thigh's frame origin (its spare seen throughout)."""
    cfg = default_config()
    s = make_subject("P01", seed=4, duration_s=8.0, activities=("squat",), noise_mm=0.0,
                     gaps=False)
    static, squat = s.record.trials[0], s.record.trials[1]
    m = squat.markers.copy()
    col = {name: k for k, name in enumerate(squat.marker_names)}
    rng = np.random.default_rng(7)
    for b in cfg.bodies:
        for _ in range(6):
            start = int(rng.integers(0, len(m) - 20))
            m[start:start + int(rng.integers(3, 15)), col[rng.choice(b.markers)]] = np.nan
    m[300:400, col["RTA"]] = np.nan                      # 1 s at 100 Hz
    import dataclasses

    return cfg, static, dataclasses.replace(squat, markers=m), s.truth[squat.name]


def live_angles(cfg, static, squat, block: int):
    """The monitor's angles of every frame of ``squat`` (after ``static``), fed in messages of
    ``block`` frames, and the bodies it said were posed from fewer markers, per message."""
    mon = Monitor("tcp://127.0.0.1:9", cfg)        # fed by hand: no message comes over the bus
    try:
        seq = 0
        for i in range(len(static.frame)):         # before the trial: the geometry is learnt
            seq += 1
            mon.handle(frame_message(static, i, cfg, seq))
        assert sorted(mon.posing.known()) == sorted(b.name for b in cfg.bodies)
        live, reduced = [], []
        for start in range(0, len(squat.frame), block):
            frames = range(start, min(start + block, len(squat.frame)))
            ang = mon.handle(frame_message(squat, frames if block > 1 else start, cfg, seq + 1))
            seq += len(frames)
            assert ang.shape[0] == len(frames)
            live.append(ang)
            reduced += [mon.reduced] * len(frames)
    finally:
        mon.close()
    return np.concatenate(live), reduced


def test_live_angles_in_blocks_are_the_angles_frame_by_frame(occluded):
    """At high rates the daemon publishes several frames per message: the angles of each frame
    do not depend on the frames it came with."""
    cfg, static, squat, _ = occluded
    one, _ = live_angles(cfg, static, squat, 1)
    seven, _ = live_angles(cfg, static, squat, 7)
    np.testing.assert_allclose(seven, one, atol=1e-9, equal_nan=True)


def test_live_angles_survive_occlusion_and_equal_the_truth(occluded):
    cfg, static, squat, truth = occluded
    live, reduced = live_angles(cfg, static, squat, 1)          # (n, joints, 3)
    col = {name: k for k, name in enumerate(squat.marker_names)}
    shows = {b.name: np.isfinite(squat.markers[:, [col[x] for x in b.markers], 0]).sum(axis=1)
             for b in cfg.bodies}
    posable = np.stack([(shows[j.reference] >= 3) & (shows[j.moving] >= 3) for j in cfg.joints],
                       axis=1)                                  # (n, joints)
    assert posable.mean() > 0.9 and (~posable).any()            # the occlusions are real
    has = np.isfinite(live).all(axis=2)
    assert has[posable].mean() >= 0.999, has[posable].mean()
    err = np.abs(live - truth)[posable & has]
    assert err.max() < 0.01, err.max()
    # what the monitor says: the right thigh was posed from three during its origin's gap
    assert all("RThigh" in reduced[i] for i in range(300, 400) if shows["RThigh"][i] == 3)
    assert not any(reduced[i] for i in range(len(reduced))
                   if all(shows[b.name][i] == len(b.markers) for b in cfg.bodies))


def test_before_the_tracker_could_it_does_not_guess(occluded):
    """A frame where a body shows two markers gets no pose, and a body never seen whole has no
    geometry, so nothing is invented."""
    cfg, static, squat, _ = occluded
    layout = Layout.from_config(cfg)
    body = layout.bodies[0]
    geom = reference_geometries(static.markers[:60], [body], [np.ones(
        len(body.markers) + len(body.virtual), dtype=bool)])[0]
    frame = static.markers[70:71].copy()
    frame[0, list(body.markers[:2])] = np.nan
    filled, reduced = pose_from_three(frame, [body], [geom], tol_mm=5.0)
    assert np.isnan(filled[0, list(body.markers[:2])]).all() and not reduced.any()
    frame[0, body.markers[1]] = static.markers[70, body.markers[1]]      # three again
    filled, reduced = pose_from_three(frame, [body], [geom], tol_mm=5.0)
    np.testing.assert_allclose(filled[0, body.markers[0]], static.markers[70, body.markers[0]],
                               atol=1e-6)
    assert reduced[0, 0]
    filled, reduced = pose_from_three(frame, [body], [None], tol_mm=5.0)
    assert np.isnan(filled[0, body.markers[0]]).all() and not reduced.any()


def test_the_angles_message_says_which_bodies_were_posed_from_fewer_markers():
    parts = encode_angles(3, 10, 0.1, 5, ["RKnee"], ["flexion", "abduction", "rotation"],
                          np.zeros((1, 3)), ("RThigh",))
    assert decode_angles(parts).reduced == ("RThigh",)
    older = encode_angles(3, 10, 0.1, 5, ["RKnee"], ["flexion", "abduction", "rotation"],
                          np.zeros((1, 3)))
    assert decode_angles(older).reduced == ()


@pytest.mark.processes
def test_the_live_chain_poses_through_occlusion(occluded, tmp_path):
    """The whole chain as processes (the simulator replaying the occluded squat at 800 Hz, the
    daemon, the monitor): the monitor's published angles of every frame where the tracker could
    pose the bodies equal the analytic truth of that scene frame."""
    from mocaplab.acquisition.bus.sockets import Subscriber
    from mocaplab.chain import Chain
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.records import SubjectRecord

    cfg, static, squat, truth = occluded
    book = tmp_path / "P01.xlsx"
    write_subject_workbook(book, SubjectRecord("P01", trials=[squat]))
    n = len(squat.frame)
    col = {name: k for k, name in enumerate(squat.marker_names)}
    shows = {b.name: np.isfinite(squat.markers[:, [col[x] for x in b.markers], 0]).sum(axis=1)
             for b in cfg.bodies}
    posable = np.stack([(shows[j.reference] >= 3) & (shows[j.moving] >= 3) for j in cfg.joints],
                       axis=1)
    with Chain(tmp_path / "run", parts=("simulate", "acquire", "monitor"), args={
            "simulate": ["--workbook", str(book), "--trial", squat.name, "--speed", "8"]}) as chain:
        sub = Subscriber(chain.angles, (b"angles.",), context=None, hwm=100_000)
        try:
            got: dict[int, np.ndarray] = {}
            first = None
            while first is None or len(got) < n + n // 4:
                msg = sub.receive(timeout_s=30)
                assert msg is not None, "no angles from the monitor"
                angles = decode_angles(msg.parts)
                for number, values in zip(angles.frame.tolist(), angles.values):
                    first = number if first is None else first
                    if number >= first + n:            # the first pass learns the geometry
                        got[number] = values
        finally:
            sub.close()
    frames = np.array(sorted(got))
    live = np.stack([got[k] for k in frames])
    scene = frames % n                                 # the replay loops from frame 0 at power-up
    where = posable[scene]
    has = np.isfinite(live).all(axis=2)
    assert has[where].mean() >= 0.999, has[where].mean()
    err = np.abs(live - truth[scene])[where & has]
    assert err.max() < 0.01, err.max()

"""The usual mistakes of a lab operator, each met by a one-line message that names the fix: a
tracker address without its scheme, a trial started while the link is not tracking, a tracker
with no tools, a second recorder on a folder, names that are not the lab's."""

import numpy as np
import pytest

from mocaplab.chain import Child

from helpers import control_request as request
from helpers import running_recorder


@pytest.mark.parametrize("command", ["acquire", "track"])
def test_a_tracker_address_without_its_scheme_suggests_tcp(command, capsys, tmp_path):
    from mocaplab.acquisition.cli.acquire import acquire_command
    from mocaplab.acquisition.cli.track import track_command

    if command == "acquire":
        status = acquire_command(["--tracker", "127.0.0.1:8765", "--journal", str(tmp_path),
                                  "--bus", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*"])
    else:
        status = track_command(["127.0.0.1:8765", "--frames", "1"])
    err = capsys.readouterr().err.strip()
    assert status != 0
    assert "tcp://127.0.0.1:8765" in err and "No such file" not in err and "\n" not in err


def test_a_trial_does_not_start_while_the_link_is_recovering(daemon):
    daemon.tracker.recovering = True          # what the driver says while it rebuilds the link
    try:
        refused = request(daemon, {"cmd": "start_trial", "subject": "G1", "trial": "gait01"})
    finally:
        daemon.tracker.recovering = False
    assert not refused["ok"] and "recovering" in refused["error"] and "link up" in refused["error"]
    assert daemon.trials.current is None
    assert request(daemon, {"cmd": "start_trial", "subject": "G1", "trial": "gait01"})["ok"]
    assert request(daemon, {"cmd": "stop_trial"})["ok"]


def test_names_that_are_not_the_labs_are_refused_with_the_valid_ones(daemon):
    from mocaplab.processing.config import default_config

    bad = request(daemon, {"cmd": "digitize", "subject": "G2", "landmark": "VRKnee"})
    assert not bad["ok"] and all(name in bad["error"] for name in default_config().virtual_markers)
    no_trial = request(daemon, {"cmd": "start_trial", "subject": "G2"})
    assert not no_trial["ok"] and "names no trial" in no_trial["error"] and "None" not in no_trial["error"]


def test_a_second_recorder_on_a_folder_refuses_to_start(daemon, tmp_path, capsys):
    from mocaplab.acquisition.cli.record import record_command

    out = tmp_path / "out"
    with running_recorder(daemon, out):
        status = record_command(["--out", str(out), "--bus", daemon.publisher.endpoint,
                                 "--control", "none"])
        err = capsys.readouterr().err.strip()
        assert status == 2 and "another recorder" in err and "\n" not in err
    # once the first has stopped, the folder is free again
    with running_recorder(daemon, out):
        pass


@pytest.mark.processes
def test_a_tracker_without_tools_is_reported_by_the_simulator_and_the_daemon(tmp_path):
    sim = Child("simulate", ["simulate", "--listen", "127.0.0.1:0"], tmp_path / "logs")
    acq = None
    try:
        tracker = sim.wait_announcement("ready", 60)["tracker"]
        assert any("no tools in the ports" in line and "--preload" in line for line in sim.lines)
        acq = Child("acquire", ["acquire", "--tracker", tracker, "--bus", "tcp://127.0.0.1:*",
                                "--control", "tcp://127.0.0.1:*", "--journal", str(tmp_path / "j")],
                    tmp_path / "logs")
        ready = acq.wait_announcement("ready", 60)
        assert ready["tools"] == []
        assert any(line.startswith("warning: the tracker reports no tools") and "--tools" in line
                   for line in acq.lines)
    finally:
        if acq is not None:
            assert acq.stop(30) == 0
        assert sim.stop(30) == 0


def aimed(daemon, device, landmark: str) -> None:
    """The simulated pointer onto ``landmark``, and the first frame the device made after it
    published: frames already on their way (at the old spot) are out before a capture starts."""
    from helpers import receive

    device.replay.aim(landmark)
    made = device.replay.frame_number()
    receive(daemon.publisher.endpoint, context=daemon.context,
            until=lambda m: m.frame.frame_number > made)


def test_a_landmark_captured_where_another_is_or_out_of_reach_is_refused(daemon):
    """The operator captured VRASIS, then VLASIS without moving the pointer: VLASIS was saved at
    VRASIS's coordinates. Now it is refused with the distance; pointed at, it is taken."""
    from mocaplab.acquisition.services.daemon.landmarks import Capture, check_plausible
    from mocaplab.processing.config import Pointer
    from mocaplab.shared.errors import RequestError

    device = daemon.tracker.transport.peer.device
    aimed(daemon, device, "VRASIS")
    first = request(daemon, {"cmd": "digitize", "subject": "G3", "landmark": "VRASIS"})
    assert first["ok"], first
    same = request(daemon, {"cmd": "digitize", "subject": "G3", "landmark": "VLASIS"})
    assert not same["ok"] and "from VRASIS" in same["error"] and "min_separation_mm" in same["error"]
    gap = float(same["error"].split(" mm from VRASIS")[0].rsplit(" ", 1)[1])
    assert gap < 1.0                                    # the same spot, to the pointer's noise
    again = request(daemon, {"cmd": "digitize", "subject": "G3", "landmark": "VRASIS"})
    assert again["ok"]                                  # the same landmark again replaces it
    aimed(daemon, device, "VLASIS")
    taken = request(daemon, {"cmd": "digitize", "subject": "G3", "landmark": "VLASIS"})
    assert taken["ok"], taken
    far = Capture("VRASIS", "Pelvis", (900.0, 600.0, 0.0), 10, 0.1)
    with pytest.raises(RequestError, match="1082 mm from the origin of Pelvis"):
        check_plausible(far, {}, Pointer(max_reach_mm=1000.0))


def _pointer_frames(tips_mm: list[tuple[float, float, float]]):
    """Frames of a pointer (identity rotation, its tip at -150 mm along y) over a still carrier
    at the origin, the tip at each of ``tips_mm`` in turn."""
    from mocaplab.acquisition.protocol.frame import BodyState, Frame

    one = np.array([1.0, 0.0, 0.0, 0.0])
    carrier = BodyState("RShank", 2, "visible", one, np.zeros(3), 0.1, 0, np.empty((0, 3)))
    return [Frame(i, i / 60, i, i, (BodyState("Pointer", 1, "visible", one,
                                              np.array(tip) + [0.0, 150.0, 0.0], 0.1, 0,
                                              np.empty((0, 3))), carrier))
            for i, tip in enumerate(tips_mm)]


def test_a_capture_leaves_out_the_frames_before_the_tip_came_to_rest():
    """Frames already on their way when the capture was asked show the pointer on the last
    landmark (66 mm away, as the README's live test once met on a loaded machine): the rest
    that follows is the capture, averaged over its own frames; a rest shorter than half the
    window is refused, with how far the tip moved."""
    from mocaplab.acquisition.services.daemon.landmarks import capture
    from mocaplab.processing.config import Pointer
    from mocaplab.shared.errors import NotStill

    pointer = Pointer()
    rest = [(10.0, 20.0 + 0.2 * (i % 2), 30.0) for i in range(20)]
    got = capture(_pointer_frames([(76.0, 20.0, 30.0)] * 8 + rest), pointer, "VRMAnkle",
                  "RShank")
    assert got.frames == 20
    assert np.allclose(got.xyz_mm, (10.0, 20.1, 30.0)) and got.spread_mm == pytest.approx(0.1)
    with pytest.raises(NotStill, match=r"moved 3\d\.\d\d mm relative to RShank"):
        capture(_pointer_frames([(76.0, 20.0, 30.0)] * 21 + rest), pointer, "VRMAnkle",
                "RShank")

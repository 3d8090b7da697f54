"""Each live process started before the one it needs waits for it, says so, and works once it is
there (issue 26, part 3): a daemon before its tracker, a recorder and a monitor before their
daemon. Every wait is on an event (a JSON line, a log line, a status), never a sleep."""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

import pytest

from mocaplab.chain import Child
from mocaplab.shared.addresses import LOOPBACK_ANY

from helpers import request_to as request
from helpers import trial_written

pytestmark = pytest.mark.processes

WAIT_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ask(control: str, payload: dict) -> dict:
    import zmq

    ctx = zmq.Context()
    try:
        return request(ctx, control, payload, timeout_s=10)
    finally:
        ctx.destroy(linger=0)


def wait_for_log(child: Child, text: str, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in child.log_path.read_text(errors="replace"):
        assert child.proc.poll() is None, f"{child.name} exited: {child.log_path.read_text()}"
        assert time.monotonic() < deadline, f"{child.name} never logged {text!r}"
        time.sleep(0.05)


def record_a_trial(control: str, recorder: Child, name: str) -> dict:
    """Start a trial, let the daemon stream 50 frames into it, stop it; the recorder's save."""
    assert ask(control, {"cmd": "start_trial", "subject": "S01", "trial": name})["ok"]
    first = ask(control, {"cmd": "status"})["frames"]
    deadline = time.monotonic() + WAIT_S
    while ask(control, {"cmd": "status"})["frames"] < first + 50:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert ask(control, {"cmd": "stop_trial"})["ok"]
    return trial_written(recorder, WAIT_S, trial=name)


def stop_all(*children: Child) -> dict[str, int]:
    return {c.name: c.stop(20.0) for c in reversed(children)}


def test_a_daemon_started_before_its_tracker_waits_then_streams(tmp_path):
    logs = tmp_path / "logs"
    port = free_port()
    acquire = Child("acquire", ["acquire", "--tracker", f"tcp://127.0.0.1:{port}", "--bus",
                                LOOPBACK_ANY, "--control", LOOPBACK_ANY, "--journal",
                                str(tmp_path / "journal")], logs)
    children = [acquire]
    try:
        waiting = acquire.wait_announcement("waiting", WAIT_S)
        assert ask(waiting["control"], {"cmd": "status"})["link"] == "waiting"
        assert any("link: waiting for the tracker" in line for line in acquire.lines)
        recorder = Child("record", ["record", "--out", str(tmp_path / "rec"), "--bus",
                                    waiting["bus"], "--control", waiting["control"],
                                    "--no-kinematics"], logs)
        children.append(recorder)
        recorder.wait_announcement("ready", WAIT_S)
        # the tracker comes last, on the address the daemon was given
        simulator = Child("simulate", ["simulate", "--listen", f"127.0.0.1:{port}",
                                       "--preload"], logs)
        children.insert(0, simulator)
        ready = acquire.wait_announcement("ready", WAIT_S)
        assert ready["bus"] == waiting["bus"] and ready["tools"]
        assert ask(waiting["control"], {"cmd": "status"})["link"] == "up"
        saved = record_a_trial(waiting["control"], recorder, "gait01")
        assert saved["frames"] >= 50
    finally:
        statuses = stop_all(*children)
    assert statuses == {c.name: 0 for c in children}, statuses


def test_a_recorder_and_a_monitor_started_before_their_daemon_wait_and_say_so(tmp_path):
    logs = tmp_path / "logs"
    bus, control = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    recorder = Child("record", ["record", "--out", str(tmp_path / "rec"), "--bus", bus,
                                "--control", control, "--no-kinematics"], logs)
    monitor = Child("monitor", ["monitor", "--bus", bus, "--control", control, "--publish",
                                LOOPBACK_ANY, "--no-view"], logs)
    children = [recorder, monitor]
    try:
        recorder.wait_announcement("ready", WAIT_S)
        monitor.wait_announcement("ready", WAIT_S)
        wait_for_log(recorder, "waiting for the acquisition daemon")
        wait_for_log(monitor, "waiting for the acquisition daemon")
        simulator = Child("simulate", ["simulate", "--listen", "127.0.0.1:0", "--preload"], logs)
        children.insert(0, simulator)
        tracker = simulator.wait_announcement("ready", WAIT_S)["tracker"]
        acquire = Child("acquire", ["acquire", "--tracker", tracker, "--bus", bus, "--control",
                                    control, "--journal", str(tmp_path / "journal")], logs)
        children.insert(1, acquire)
        acquire.wait_announcement("ready", WAIT_S)
        wait_for_log(recorder, "heard from")
        wait_for_log(monitor, "heard from")
        saved = record_a_trial(control, recorder, "squat01")
        assert saved["frames"] >= 50
    finally:
        statuses = stop_all(*children)
    assert statuses == {c.name: 0 for c in children}, statuses


@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_waiting_daemon_stops_cleanly(tmp_path, how):
    acquire = Child("acquire", ["acquire", "--tracker", f"tcp://127.0.0.1:{free_port()}",
                                "--bus", LOOPBACK_ANY, "--control", LOOPBACK_ANY, "--journal",
                                str(tmp_path / "journal")], tmp_path / "logs")
    try:
        acquire.wait_announcement("waiting", WAIT_S)
        wait_for_log(acquire, "trying again")
        acquire.proc.send_signal(how)
        assert acquire.proc.wait(timeout=20) == 0
        assert "acquisition stopped" in acquire.lines[-1]
        assert "Traceback" not in Path(acquire.log_path).read_text()
    finally:
        acquire.stop(10.0)


def test_a_malformed_tracker_address_still_fails_at_once(tmp_path):
    acquire = Child("acquire", ["acquire", "--tracker", "127.0.0.1:8765", "--bus", LOOPBACK_ANY,
                                "--control", LOOPBACK_ANY, "--journal", str(tmp_path / "j")],
                    tmp_path / "logs")
    try:
        assert acquire.proc.wait(timeout=30) == 2
        assert "tcp://127.0.0.1:8765" in acquire.log_path.read_text()
    finally:
        acquire.stop(10.0)

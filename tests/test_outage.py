"""The daemon never gives up on its tracker (issue 39, item 1). A tracker away for longer than the
driver's recovery window (``reconnect_s``, 30 s in a lab; here 0.3 s so that the suite can wait
past it) used to kill the daemon's reader: the next reconnect wrote to the closed socket and the
``OSError`` it raised was caught by nobody, so the link said "down" for ever. Now any outage, of
any length, ends in tracking again by itself, the gap flagged.

Outages are given in units of the recovery window, as the issue's 5, 40 and 120 s are of the lab's
30 s: shorter than it (the driver's own recovery), past it (the daemon's reader takes over), and
past it with the tracker rebooted (a new device on the same address, counting from 0). Each waits
on the daemon's own state (its link), never on the clock."""

from __future__ import annotations

import pytest

from helpers import tracker_settings, wait_for

WINDOW_S = 0.3




@pytest.mark.parametrize("outage", ["within the window", "past the window", "past it, rebooted"])
def test_a_tracker_away_for_any_time_is_tracked_again(tmp_path, outage):
    from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
    from mocaplab.acquisition.tracker.driver import Tracker
    from mocaplab.simulators.device import Device, DeviceSettings
    from mocaplab.simulators.library import build_scene
    from mocaplab.simulators.server import TcpServer

    scene = build_scene(None, None, None, None)[0]
    counts = {name: len(g) for name, g in zip(scene.names, scene.geometry)}
    first = Device(scene, settings=DeviceSettings(preloaded=True))
    server = TcpServer(first, "127.0.0.1", 0).start()
    host, port = server.address
    tracker = Tracker.open(server.url, tracker_settings(
        stream=False, marker_counts=counts, reconnect_s=WINDOW_S, backoff_s=(0.02, 0.1),
        timeout_s=0.5))
    daemon = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                            journal_dir=tmp_path / "journal")).start()
    replacement = None
    try:
        assert daemon.wait_ready(30)
        before = wait_for(lambda: daemon.status().frames > 10 and daemon.status().frames,
                          "tracking")
        server.stop()                                       # the tracker goes away
        if outage == "within the window":
            wait_for(lambda: daemon.tracker.recovering, "recovering")
        else:                                               # the driver gives up; the daemon not
            wait_for(lambda: daemon.status().link == "down", "down")
        # the same device, counting on, or one rebooted: counting from 0 again
        device = Device(scene, settings=DeviceSettings(preloaded=True)) \
            if outage == "past it, rebooted" else first
        replacement = TcpServer(device, host, port).start()
        after = wait_for(lambda: (s := daemon.status()).link == "up" and s.frames > before + 20
                         and s, "tracking again")
        assert after.reconnects >= 1
        assert daemon.events is not None and not daemon.stopping.is_set()
    finally:
        daemon.stop()
        for s in (server, replacement):
            if s is not None:
                s.stop()


def test_a_tracker_that_connects_then_fails_is_tried_ever_less_often(tmp_path):
    """Issue 39, item 16: a QTM server whose packets cannot be parsed took every connection and
    failed it at once; the back-off started again at each successful connect, so the daemon
    reconnected three times a second and logged each. It starts again only once frames come:
    the waits between attempts double up to the longest."""
    import threading

    from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
    from mocaplab.acquisition.tracker.backend import TrackerSettings, TrackerStats
    from mocaplab.shared.errors import TransportError

    class Flaky:                                   # connects, then its first read fails
        settings = TrackerSettings(backoff_s=(0.01, 0.08))
        stats = TrackerStats()
        rate_hz, waiting, recovering, slots = 100.0, False, False, {}

        def connect(self): pass
        def load_tools(self): pass
        def start(self): pass
        def read_blocks(self, **_): raise TransportError("a packet that is not QTM's")
        def interrupt(self): pass
        def close(self): pass
        def set_landmarks(self, _): pass
        def identity(self): return None

    class Waits(threading.Event):                  # the daemon's stop event, noting each wait
        def __init__(self):
            super().__init__()
            self.waits: list[float] = []

        def wait(self, timeout=None):
            if threading.current_thread().name == "daemon-reader" and timeout is not None:
                self.waits.append(timeout)
                if len(self.waits) >= 6:
                    self.set()
            return super().wait(timeout)

    daemon = Daemon(Flaky(), DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                            journal_dir=tmp_path / "journal"))
    daemon.stopping = Waits()
    daemon.start()
    try:
        wait_for(lambda: len(daemon.stopping.waits) >= 6, "six attempts", 30)
    finally:
        daemon.stop()
    assert daemon.stopping.waits[:5] == [0.01, 0.02, 0.04, 0.08, 0.08]

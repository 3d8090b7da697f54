"""Live angles equal the batch angles of the same frames, and go out on the angles. topic."""

import json
import threading

import numpy as np

from mocaplab.acquisition.bus.angles import decode_angles
from mocaplab.acquisition.bus.messages import TOPIC_ANGLES
from mocaplab.acquisition.bus.sockets import Subscriber
from mocaplab.acquisition.services.monitor.service import Monitor
from mocaplab.acquisition.services.recorder.service import Recorder
from mocaplab.processing.analysis.pipeline import process_subject
from mocaplab.processing.config import default_config
from mocaplab.processing.formats.workbook import read_subject_workbook

from helpers import control_request as request
from helpers import frames


class CollectingMonitor(Monitor):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.by_frame = {}

    def handle(self, msg):
        ang = super().handle(msg)
        if ang is not None:
            first = msg.header["frame"]
            for i, a in enumerate(ang):              # a message holds consecutive frames
                self.by_frame[first + i] = a
        return ang


def test_live_angles_equal_batch_angles(daemon, tmp_path):
    cfg = default_config()
    saved = threading.Event()
    rec = Recorder(daemon.publisher.endpoint, tmp_path / "out", cfg, context=daemon.context,
                   kinematics=False, on_saved=lambda *_: saved.set())
    mon = CollectingMonitor(daemon.publisher.endpoint, cfg, publish="tcp://127.0.0.1:*")
    angles_sub = Subscriber(mon.publisher.endpoint, (TOPIC_ANGLES,))
    stop = threading.Event()
    threads = [threading.Thread(target=rec.run, args=(stop,)),
               threading.Thread(target=mon.run, args=(stop,))]
    for t in threads:
        t.start()
    try:
        for sub in (rec.subscriber, mon.subscriber):      # both subscriptions are live
            assert sub.joined.wait(10)
        assert request(daemon, {"cmd": "start_trial", "subject": "S08", "trial": "gait01"})["ok"]
        frames(daemon.publisher.endpoint, 80, context=daemon.context)
        assert request(daemon, {"cmd": "stop_trial"})["ok"]
        assert saved.wait(30), "the recorder did not save the trial"
        published = angles_sub.receive(timeout_s=5)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=30)
            assert not t.is_alive()
        angles_sub.close()
        mon.close()
        rec.subscriber.sock.close(linger=0)
    assert published is not None
    assert published.header["joints"] == [j.name for j in cfg.joints]
    got = decode_angles(published.parts)
    assert got.values.shape == (published.header["n"], len(cfg.joints), 3)
    assert json.loads(published.parts[1])["v"] == 2

    record = read_subject_workbook(tmp_path / "out" / "S08.xlsx")
    trial = [t for t in record.trials if t.name == "gait01"][0]
    batch = [t for t in process_subject(record, cfg).trials if t.name == "gait01"][0]
    body_cols = [trial.marker_names.index(m) for m in cfg.body_markers]
    complete = np.isfinite(trial.markers[:, body_cols]).all(axis=(1, 2))
    # Frames the batch changed (an error point removed and rebuilt, a gap filled) differ from
    # the raw frames the monitor sees by design; every other complete frame must agree.
    body_markers = set(cfg.body_markers)
    touched = {n for marker, _, first, last in batch.runs if marker in body_markers
               for n in range(first, last + 1)}
    compared = 0
    for k, number in enumerate(trial.frame):
        if complete[k] and int(number) in mon.by_frame and int(number) not in touched:
            np.testing.assert_allclose(mon.by_frame[int(number)], batch.angles[k], atol=1e-9,
                                       rtol=0)
            compared += 1
    assert compared > 20


def test_terminal_view_shows_link_angles_and_warnings(daemon):
    """The view an operator reads: link and rate on top, a row per joint with one decimal, a
    dash where an angle is unknown, the warnings below; a silent daemon is said to be silent."""
    from rich.console import Console

    from mocaplab.acquisition.bus.sockets import Received

    cfg = default_config()
    mon = Monitor(daemon.publisher.endpoint, cfg)
    try:
        frame = daemon.recent.blocks[-1].frames()[-1]
        angles = np.arange(len(cfg.joints) * 3, dtype=float).reshape(-1, 3) * 1.25 - 7.0
        angles[1, 2] = np.nan
        mon.handle(Received(b"status.", 1, {"link": "up"}))
        mon.last = (frame.frame_number, angles)
        mon.warnings.append("3 frame(s) lost on the bus before frame 99")

        def render():
            console = Console(record=True, width=120, color_system=None)
            console.print(mon.view())
            return console.export_text()

        text = render()
        assert text.splitlines()[0].startswith("link up")
        assert f"frame {frame.frame_number}" in text
        cells = [[c.strip() for c in line.split("│")[1:-1]] for line in text.splitlines()
                 if line.startswith("│")]
        rows = {c[0]: c[1:] for c in cells if c and c[0] in {j.name for j in cfg.joints}}
        assert list(rows) == [j.name for j in cfg.joints]
        assert rows[cfg.joints[0].name] == ["-7.0", "-5.8", "-4.5"]       # -5.75: half to even
        assert rows[cfg.joints[1].name] == ["-3.2", "-2.0", "-"]
        assert "3 frame(s) lost on the bus before frame 99" in text
        mon.status_at -= 10
        assert "no word from the daemon for 10 s" in render()
    finally:
        mon.close()

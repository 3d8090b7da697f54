"""The live monitor: joint angles of every frame, with the batch stage's own functions.

The frames of each message (several at high rates) are computed together. Each frame's
markers (the lab's marker row, read straight from the message's buffers) have a
body's missing markers rebuilt where three remain (:mod:`.posing`, the batch's rigid fit), then go
through :func:`mocaplab.processing.numerics.kinematics.joint_angles_cm` with the same lab
configuration as ``mocaplab batch``, so on frames with complete data the live angles are the batch
angles, and an occluded marker does not blank them.
They are published as ``angles.`` messages (:mod:`..bus.angles`) and shown in a terminal view.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from mocaplab.processing.analysis.pipeline import Layout
from mocaplab.processing.config import COMPONENTS, LabConfig
from mocaplab.processing.numerics.kinematics import joint_angles_cm
from mocaplab.shared.errors import BusError

from ...bus.angles import encode_angles
from ...bus.messages import TOPIC_ANGLES, TOPIC_FRAME, TOPIC_STATUS, decode_frames
from ...bus.rows import FrameRows
from ...bus.sockets import PeerWatch, Publisher, Received, Subscriber
from .posing import LivePosing
from .strikes import LiveStrikes

log = logging.getLogger(__name__)


def live_gait(config: LabConfig):
    """``(LiveStrikes, pelvis marker rows, heel row by side)`` when the lab's ``[gait]`` section
    names points the live frames may carry (the lab's markers or virtual markers, or its points
    off the bodies, which a tracker that labels markers names: QTM), else None. Rows are
    :class:`FrameRows`': the lab's markers, then its points."""
    g = config.gait
    if g is None:
        return None
    pos = {m: i for i, m in enumerate(config.marker_names + config.point_names)}
    bodies = {b.name: b for b in config.bodies}
    members = bodies[g.pelvis[0]].markers if len(g.pelvis) == 1 and g.pelvis[0] in bodies \
        else g.pelvis
    if not all(m in pos for m in members) or not all(m in pos for _, m in g.heel):
        log.info("gait: the [gait] points are not all among the lab's markers; no live strikes")
        return None
    return (LiveStrikes(tuple(side for side, _ in g.heel)),
            np.array([pos[m] for m in members], dtype=np.intp),
            {side: pos[m] for side, m in g.heel})


class Monitor:
    def __init__(self, bus: str, config: LabConfig, *, publish: str | None = None,
                 context=None, control: str | None = None, curve=None) -> None:
        self.config = config
        self.layout = Layout.from_config(config)
        self.joint_names = [j.name for j in self.layout.joints]
        self.components = list(COMPONENTS)
        self.subscriber = Subscriber(bus, (TOPIC_FRAME, TOPIC_STATUS), context=context,
                                     curve=curve,      # this client's keys, for a keyed daemon
                                     decode_frames=False)
        # a frame message straight to the lab's marker row
        self.rows = FrameRows(config.marker_names + config.point_names, config.markers_by_body)
        # bodies posed from any three of their markers, as the tracker poses a tool
        self.posing = LivePosing(self.layout, tol_mm=config.preprocessing.rigidity_tol_mm)
        self.reduced: tuple[str, ...] = ()      # the last frame's bodies posed from fewer
        self.gait = live_gait(config)           # foot strikes, with a [gait] section
        self.strikes: deque = deque(maxlen=16)  # the last ones found (side, frame, t_device_s)
        self.publisher = Publisher(publish, context=self.subscriber.context) if publish else None
        # an AngleStream (monitor --lsl), given every frame's angles
        self.lsl: Callable[[int, float, np.ndarray], None] | None = None
        self.last: tuple[int, np.ndarray] | None = None     # frame number, its angles
        self.status: dict = {}
        self.status_at: float | None = None      # when the last status came (monotonic s)
        self.watch = PeerWatch("the acquisition daemon", bus)
        self.arrivals: deque[tuple[float, int]] = deque(maxlen=200)   # (when, frames)
        self.warnings: deque[str] = deque(maxlen=5)
        self.reporter = None
        if control:
            from ...bus.client import Reporter

            self.reporter = Reporter(self.subscriber.context, control, "monitor", curve=curve)

    def angles(self, markers: np.ndarray) -> np.ndarray:
        """Joint angles ``(n, joints, 3)`` in degrees of frames' lab markers ``(n, k, 3)``."""
        cm = joint_angles_cm(markers, self.layout.bodies, self.layout.joints,
                             convention=self.config.convention, unwrap=False)
        return cm.transpose(2, 0, 1)

    def handle(self, msg: Received) -> np.ndarray | None:
        """One bus message; for a frame message, the angles ``(n, joints, 3)`` of its frames."""
        if msg.topic == TOPIC_STATUS:
            self.status = msg.header
            self.status_at = time.monotonic()
            return None
        if msg.topic != TOPIC_FRAME:
            return None
        _, block = decode_frames(msg.parts, msg.header)
        numbers = block.frame_number
        if msg.lost:
            self.warnings.append(f"{msg.lost} frame(s) lost on the bus before frame "
                                 f"{int(numbers[0])}")
        rows = self.rows.rows(block)
        markers, self.reduced = self.posing.block(rows.reshape(len(block), -1, 3))
        ang = self.angles(markers)
        found: tuple = ()
        if self.gait is not None:
            strikes, pelvis, heels = self.gait
            centre = markers[:, pelvis].mean(axis=1)
            for i, (number, t) in enumerate(zip(numbers.tolist(), block.t_device_s.tolist())):
                found += tuple((k.side, k.frame, k.t_device_s) for k in strikes(
                    number, t, centre[i], {side: markers[i, j] for side, j in heels.items()}))
            self.strikes.extend(found)
        self.last = (int(numbers[-1]), ang[-1])
        if self.lsl is not None:
            for number, t, a in zip(numbers.tolist(), block.t_device_s.tolist(), ang):
                self.lsl(number, t, a)
        self.arrivals.append((time.monotonic(), len(block)))
        if self.publisher is not None:
            self.publisher.send(encode_angles(
                self.publisher.next_seq(TOPIC_ANGLES, len(block)), numbers, block.t_device_s,
                block.t_host_ns, self.joint_names, self.components, ang, self.reduced, found))
        return ang

    def rate_hz(self) -> float:
        """Frames a second over the last messages."""
        a = self.arrivals
        if len(a) < 2 or a[-1][0] <= a[0][0]:
            return 0.0
        return sum(n for _, n in list(a)[1:]) / (a[-1][0] - a[0][0])

    SILENT_S = 3.0        # the daemon sends a status every second; this long without one is news

    def view(self):
        """The terminal view: one row per joint, big enough to read across the room."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        link = self.status.get("link", "waiting for the acquisition daemon")
        silent = None if self.status_at is None else time.monotonic() - self.status_at
        if silent is not None and silent > self.SILENT_S:
            link = f"unknown: no word from the daemon for {silent:.0f} s"
        head = Text(f"link {link}   {self.rate_hz():6.1f} Hz   "
                    f"frame {self.last[0] if self.last else '-'}",
                    style="bold green" if link == "up" else "bold red")
        table = Table(expand=True)
        table.add_column("joint", style="bold")
        for c in COMPONENTS:
            table.add_column(f"{c} (deg)", justify="right")
        if self.last is not None:
            for j, joint in enumerate(self.layout.joints):
                vals = self.last[1][j]
                table.add_row(joint.name, *("   -" if not np.isfinite(v) else f"{v:8.1f}"
                                            for v in vals))
        parts = [head, table]
        if self.reduced:
            parts.append(Text(f"posed from fewer markers than they have: "
                              f"{', '.join(self.reduced)}", style="yellow"))
        parts += [Text(w, style="yellow") for w in self.warnings]
        return Group(*parts)

    def step(self) -> None:
        """Take the next bus message (waiting at most 0.1 s) and report losses when due."""
        msg = self.subscriber.receive(timeout_s=0.1)
        if msg is None:
            self.watch.tick()
        else:
            self.watch.heard()
            try:
                self.handle(msg)
            except (BusError, KeyError, TypeError, ValueError) as exc:   # one bad message
                self.warnings.append(f"a frame message could not be read: {exc}")
        if self.reporter is not None:
            self.reporter.tick(self.subscriber)

    def run(self, stop: threading.Event, *, live: bool = False) -> None:
        if not live:
            while not stop.is_set():
                self.step()
            return
        from rich.live import Live

        with Live(self.view(), refresh_per_second=10, screen=False) as screen:
            last_draw = 0.0
            while not stop.is_set():
                self.step()
                if time.monotonic() - last_draw > 0.1:
                    screen.update(self.view())
                    last_draw = time.monotonic()

    def close(self) -> None:
        if self.reporter is not None:
            self.reporter.close()
        if self.publisher is not None:
            self.publisher.sock.close(linger=0)
        self.subscriber.close()

"""Lab Streaming Layer outlets: the tracker's frames (type ``MoCap``) and the joint angles (type
``Angles``), stamped on the LSL clock from the device's own frame times (docs/lsl.md).

The stamps come from :class:`ClockMap`: the device clock mapped onto ``local_clock()`` by a
straight line. Its slope is the least-squares fit of arrival times against device times over the
connection (so the device clock's drift against the host's is followed, not accumulated); its
offset is the lower envelope of the arrivals over the last seconds (a frame arrives late by the
link's latency, never early, so the earliest arrivals say best where the device clock lies). A
gap in the frames is a gap in the stream; a restarted tracker (its clock starts again) starts a
new fit, and the outlets stay.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from mocaplab.shared.errors import ConfigError

from ...tracker.backend import TrackerBackend, TrackerIdentity

STREAM_TYPE_FRAMES = "MoCap"        # exactly: resolvers match on it (some bridges write "Mocap")
STREAM_TYPE_ANGLES = "Angles"
ENVELOPE_S = 5.0                    # the lower envelope is taken over this long
MIN_SPAN_S = 60.0                   # below this span of device time, the slope is taken as 1
# (a clock's drift is tens of ppm: over the envelope's 5 s, well under a millisecond, while a
# slope fitted over a few seconds of jittery arrivals is off by hundreds of ppm)
REFIT_S = 0.5                       # the slope and the envelope are recomputed this often


def pylsl():
    """The pylsl module, or a :class:`ConfigError` saying how to get it."""
    try:
        import pylsl as module
    except ImportError:
        raise ConfigError("--lsl needs pylsl, which is not installed: "
                          "pip install 'mocaplab[lsl]'") from None
    except (OSError, RuntimeError) as exc:         # pylsl found, liblsl not loadable
        raise ConfigError(f"--lsl: pylsl cannot load liblsl ({exc})") from None
    return module


class ClockMap:
    """Device seconds to LSL seconds: ``stamp = arrival-envelope offset + slope * t_device``."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.x0 = self.y0 = 0.0
        self.sx = self.sy = self.sxx = self.sxy = 0.0
        self.recent: deque[tuple[float, float]] = deque()
        self.b, self.offset, self.refit_at = 1.0, math.inf, -math.inf
        self.last_x = -math.inf
        self.last_stamp = -math.inf
        self.fits = getattr(self, "fits", 0) + 1
        self.residuals: deque[float] = deque(maxlen=10_000)

    @property
    def slope(self) -> float:
        span = self.last_x if self.n else 0.0
        var = self.sxx - self.sx * self.sx / self.n if self.n > 1 else 0.0
        if span < MIN_SPAN_S or var <= 0:
            return 1.0
        return (self.sxy - self.sx * self.sy / self.n) / var

    def stamp(self, t_device: float, arrival: float) -> float:
        """The LSL time of a frame of device time ``t_device`` that arrived at ``arrival`` (both
        seconds); a device clock that goes back (a restarted tracker) starts a new fit."""
        if self.n and t_device - self.x0 <= self.last_x:
            self.reset()
        if self.n == 0:
            self.x0, self.y0 = t_device, arrival
        x, y = t_device - self.x0, arrival - self.y0
        self.n += 1
        self.sx += x
        self.sy += y
        self.sxx += x * x
        self.sxy += x * y
        self.last_x = x
        self.recent.append((x, y))
        while self.recent and x - self.recent[0][0] > ENVELOPE_S:
            self.recent.popleft()
        if x >= self.refit_at:        # the slope anew, and the envelope without what expired
            self.b = self.slope
            xs, ys = np.array(self.recent).T
            self.offset = float(np.min(ys - self.b * xs))
            self.refit_at = x + REFIT_S
        else:
            self.offset = min(self.offset, y - self.b * x)
        stamp = self.y0 + self.offset + self.b * x
        if stamp <= self.last_stamp:                 # strictly increasing, whatever the fit did
            stamp = math.nextafter(self.last_stamp, math.inf)
        self.last_stamp = stamp
        self.residuals.append(arrival - stamp)
        return stamp

    def error(self) -> dict[str, float]:
        """How late frames arrived after their stamps (s): what the mapping absorbed."""
        if not self.residuals:
            return {}
        r = np.asarray(self.residuals)
        return {"p50_s": float(np.median(r)), "p99_s": float(np.percentile(r, 99)),
                "slope": self.slope, "fits": self.fits}


def _channel(channels, label: str, kind: str, unit: str, obj: str) -> None:
    ch = channels.append_child("channel")
    ch.append_child_value("label", label)
    ch.append_child_value("type", kind)
    ch.append_child_value("unit", unit)
    ch.append_child_value("object", obj)


def frame_layout(config) -> list[tuple[str, str, str, str]]:
    """The MoCap stream's channels ``(label, type, unit, object)``: per body of the lab its
    position (m) and orientation quaternion (A the real part), then each body's markers."""
    out = []
    for b in config.bodies:
        out += [(f"{b.name}_Position{a}", f"Position{a}", "meters", b.name) for a in "XYZ"]
        out += [(f"{b.name}_Orientation{a}", f"Orientation{a}", "normalized", b.name)
                for a in "ABCD"]
    for b in config.bodies:
        for m in b.markers:
            out += [(f"{m}_Position{a}", f"Position{a}", "meters", m) for a in "XYZ"]
    return out


class FrameOutlet:
    """The tracker's frames as one LSL stream of type ``MoCap``."""

    def __init__(self, name: str, config, *, rate_hz: float, identity: TrackerIdentity) -> None:
        lsl = pylsl()
        self.config = config
        self.bodies = [b.name for b in config.bodies]
        self.markers = [len(b.markers) for b in config.bodies]
        layout = frame_layout(config)
        info = lsl.StreamInfo(name, STREAM_TYPE_FRAMES, len(layout), float(rate_hz),
                              lsl.cf_float32, f"mocaplab-{identity.serial_number}")
        desc = info.desc()
        channels = desc.append_child("channels")
        for label, kind, unit, obj in layout:
            _channel(channels, label, kind, unit, obj)
        acq = desc.append_child("acquisition")
        acq.append_child_value("manufacturer", identity.manufacturer)
        acq.append_child_value("model", identity.model)
        acq.append_child_value("serial_number", identity.serial_number)
        if identity.firmware:
            acq.append_child_value("firmware", identity.firmware)
        _clock_doc(desc)
        self.outlet = lsl.StreamOutlet(info)
        self.clock = ClockMap()
        self.width = len(layout)
        self.index = {n: i for i, n in enumerate(self.bodies)}
        starts, k = [], 7 * len(self.bodies)
        for n in self.markers:
            starts.append(k)
            k += 3 * n
        self.marker_start = starts

    def sample(self, frame) -> np.ndarray:
        """One frame as the stream's sample: metres, NaN for a missing body or marker."""
        out = np.full(self.width, np.nan, dtype=np.float32)
        for body in frame.bodies:
            i = self.index.get(body.name)
            if i is None:
                continue
            if body.visible:
                out[7 * i:7 * i + 3] = np.asarray(body.translation_mm) / 1000.0
                out[7 * i + 3:7 * i + 7] = body.quaternion
            n = min(self.markers[i], len(body.markers_mm))
            if n:
                start = self.marker_start[i]
                out[start:start + 3 * n] = np.asarray(body.markers_mm[:n]).ravel() / 1000.0
        return out

    def push(self, frame, arrival_s: float) -> float:
        stamp = self.clock.stamp(frame.t_device_s, arrival_s)
        self.outlet.push_sample(self.sample(frame), stamp)
        return stamp


class AngleOutlet:
    """The monitor's joint angles as one LSL stream of type ``Angles`` (degrees)."""

    def __init__(self, name: str, joints: list[str], components: list[str], *,
                 rate_hz: float, source_id: str) -> None:
        lsl = pylsl()
        labels = [f"{j}_{c}" for j in joints for c in components]
        info = lsl.StreamInfo(name, STREAM_TYPE_ANGLES, len(labels), float(rate_hz),
                              lsl.cf_float32, source_id)
        desc = info.desc()
        channels = desc.append_child("channels")
        for j in joints:
            for c in components:
                _channel(channels, f"{j}_{c}", "Angle", "degrees", j)
        _clock_doc(desc)
        self.outlet = lsl.StreamOutlet(info)
        self.clock = ClockMap()

    def push(self, angles: np.ndarray, t_device_s: float, arrival_s: float) -> float:
        stamp = self.clock.stamp(t_device_s, arrival_s)
        self.outlet.push_sample(np.asarray(angles, dtype=np.float32).ravel(), stamp)
        return stamp


def _clock_doc(desc: Any) -> None:
    clock = desc.append_child("clock_mapping")
    clock.append_child_value("method", "device frame time mapped onto local_clock(): slope by "
                             "least squares over the connection, offset by the lower envelope "
                             f"of arrivals over {ENVELOPE_S:g} s")
    clock.append_child_value("error", "stamps are later than the device frame times by the "
                             "link's minimum latency: measured p50 0.21 ms, p99 0.23 ms over "
                             "TCP loopback at 400 Hz (mocaplab bench/lsl_clock.py)")
    clock.append_child_value("documentation", "mocaplab docs/lsl.md")


class FrameStream:
    """``mocaplab acquire --lsl``: the daemon's frame sink. The outlet is made at the first
    frame, when the tracker has said what it is (model, serial number, rate); a restarted
    tracker keeps it."""

    def __init__(self, name: str, config, tracker: TrackerBackend) -> None:
        pylsl()                       # a missing pylsl is said at start, not at the first frame
        self.name, self.config, self.tracker = name, config, tracker
        self.outlet: FrameOutlet | None = None

    def __call__(self, frame) -> None:
        if self.outlet is None:
            self.outlet = FrameOutlet(self.name, self.config, rate_hz=self.tracker.rate_hz,
                                      identity=self.tracker.identity())
        self.outlet.push(frame, frame.t_host_ns / 1e9)   # CLOCK_MONOTONIC, LSL's local_clock


class AngleStream:
    """``mocaplab monitor --lsl``: the joint angles of every frame. The nominal rate is the
    tracker's, from its first two frames' device times; the first frame waits for the second."""

    def __init__(self, name: str, joints: list[str], components: list[str]) -> None:
        self.lsl = pylsl()
        self.name, self.joints, self.components = name, joints, components
        self.outlet: AngleOutlet | None = None
        self.first: tuple[int, float, np.ndarray, float] | None = None

    def __call__(self, frame_number: int, t_device_s: float, angles: np.ndarray) -> None:
        arrival = self.lsl.local_clock()
        if self.outlet is None:
            if self.first is None or frame_number <= self.first[0]:
                self.first = (frame_number, t_device_s, angles, arrival)
                return
            n0, t0, a0, arr0 = self.first
            rate = (frame_number - n0) / (t_device_s - t0) if t_device_s > t0 else 0.0
            self.outlet = AngleOutlet(self.name, self.joints, self.components,
                                      rate_hz=rate, source_id=f"mocaplab-angles-{self.name}")
            self.outlet.push(a0, t0, arr0)
        self.outlet.push(angles, t_device_s, arrival)

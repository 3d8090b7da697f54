"""What the acquisition daemon depends on of a tracker: the :class:`TrackerBackend` protocol,
which NDI's driver (:class:`.driver.Tracker`) and Qualisys QTM's (:class:`.qtm.QtmTracker`)
implement, and the settings every backend reads (:class:`TrackerSettings`), with one part per
backend for what only that backend reads (:class:`NdiSettings`, :class:`QtmSettings`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from ..protocol.frame import FrameBlock
from .channel import TrackerStats

DEFAULT_OPTIONS = 0x080B          # transforms, tool and marker info, markers, out-of-volume data


@dataclass
class NdiSettings:
    """What only the NDI Combined API driver reads."""

    tools: Sequence[str | Path] = ()          # tool definition files to load
    serials: dict[str, str] = field(default_factory=dict)  # tool serial number -> body name
    baudrate: int = 115200
    reply_options: int = DEFAULT_OPTIONS
    priority: str = "D"
    init_timeout_s: float = 5.0               # a Vega's first INIT may take ~5 s (Plus)
    retries: int = 3
    use_tx: bool | None = None                # None: decide from the firmware's freeze tag
    break_reply_s: float = 7.0                # wait for RESET after a serial break (ndicapi: 7 s)
    stream: bool | None = None                # None: STREAM where the API offers it (G.003+)


@dataclass
class QtmSettings:
    """What only the Qualisys QTM backend reads."""

    # points off the bodies the lab reads (heel, toe), which QTM labels
    points: tuple[str, ...] = ()


@dataclass
class TrackerSettings:
    """What every backend reads, and each backend's own part."""

    names: Sequence[str] = ()                 # body names for the tools, in order
    marker_counts: dict[str, int] = field(default_factory=dict)
    # body -> its markers' names (a tracker that labels markers reports them by these)
    body_markers: dict[str, tuple[str, ...]] = field(default_factory=dict)
    landmarks: Mapping[str, tuple[str, Sequence[float]]] = field(default_factory=dict)
    # virtual marker -> (carrying body, position in the body's frame, mm): reported every frame
    timeout_s: float = 5.0
    reconnect_s: float = 30.0                 # how long to keep trying to recover a lost tracker
    backoff_s: tuple[float, float] = (0.1, 2.0)  # first and longest wait between attempts
    ndi: NdiSettings = field(default_factory=NdiSettings)
    qtm: QtmSettings = field(default_factory=QtmSettings)


@dataclass(frozen=True)
class TrackerIdentity:
    """What a tracker says it is, for the streams that describe their source (LSL)."""

    manufacturer: str
    model: str
    serial_number: str = "unknown"
    firmware: str = ""


class Backoff:
    """Waits between attempts that double from ``first`` to ``longest``, and the attempts that
    failed since the last success."""

    def __init__(self, first: float, longest: float) -> None:
        self.first, self.longest = first, longest
        self.wait, self.failures = first, 0

    def failed(self) -> float:
        """How long to wait before the next attempt (the one after waits twice as long)."""
        wait, self.failures = self.wait, self.failures + 1
        self.wait = min(self.longest, self.wait * 2)
        return wait

    def succeeded(self) -> int:
        """Start again from the first wait; how many attempts had failed."""
        failures, self.wait, self.failures = self.failures, self.first, 0
        return failures


@runtime_checkable
class TrackerBackend(Protocol):
    """A tracker as the acquisition daemon drives it: connect, load the tools, start, then read
    blocks of frames until interrupted or closed. Reading recovers a lost link within
    ``settings.reconnect_s`` (``recovering`` meanwhile) and raises past it; ``waiting`` says no
    link was ever made."""

    settings: TrackerSettings
    stats: TrackerStats
    rate_hz: float
    waiting: bool
    recovering: bool

    def identity(self) -> TrackerIdentity:
        """What the tracker said it is when it connected."""
        ...

    def connect(self) -> None: ...

    def load_tools(self) -> None: ...

    def start(self) -> None: ...

    def read_blocks(self, *, timeout_s: float | None = None) -> list[FrameBlock]: ...

    def set_landmarks(self, marks: Mapping[str, tuple[str, Sequence[float]]]) -> None: ...

    def interrupt(self) -> None: ...

    def close(self) -> None: ...

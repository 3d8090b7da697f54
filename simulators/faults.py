"""Injectable faults: each an option of ``mocaplab simulate --fault NAME=VALUE`` and a field of
:class:`Faults`. All randomness comes from one seeded generator, so a run is repeatable.

| fault | effect, as a client sees it |
| --- | --- |
| ``delay=S`` | every reply is sent S seconds late |
| ``jitter=S`` | plus a uniform random 0..S seconds |
| ``corrupt=N`` | every N-th reply has a wrong CRC |
| ``drop=N`` | every N-th reply is never sent |
| ``truncate=N`` | every N-th reply is cut short (its second half is never sent) |
| ``disconnect=N`` | the connection is closed after N tracking frames |
| ``accept_after=S`` | after such a disconnection, new connections are refused for S seconds |
| ``reboot=N`` | after N tracking frames the device reboots: an unsolicited ``RESET``, power-up state |
| ``occlusion=P`` | each marker sample is additionally lost with probability P |
| ``noise=MM`` | Gaussian noise of that SD is added to every marker coordinate |
| ``seed=K`` | the seed of all of the above |

A disconnection or a reboot can also be asked for at a moment of the client's choosing:
``SET Sim.Fault=disconnect`` (or ``reboot``), from any connection, fires after the next tracking
frame served (``accept_after`` applies as above).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class Faults:
    delay: float = 0.0
    jitter: float = 0.0
    corrupt: int = 0
    drop: int = 0
    truncate: int = 0
    disconnect: int = 0
    accept_after: float = 0.0
    reboot: int = 0
    occlusion: float = 0.0
    noise: float = 0.0
    seed: int = 0

    @classmethod
    def parse(cls, specs: list[str]) -> "Faults":
        """From ``NAME=VALUE`` items (each may hold several, comma-separated)."""
        known = {f.name: f.type for f in fields(cls)}
        values: dict[str, float | int] = {}
        for spec in specs:
            for item in filter(None, (s.strip() for s in spec.split(","))):
                name, sep, raw = item.partition("=")
                name = name.strip().replace("-", "_")
                if not sep or name not in known:
                    raise ValueError(f"fault {item!r}: use NAME=VALUE with NAME one of "
                                     f"{', '.join(known)}")
                try:
                    value = int(raw) if known[name] in (int, "int") else float(raw)
                except ValueError:
                    raise ValueError(f"fault {item!r}: {raw!r} is not a number") from None
                if value < 0 or (name == "occlusion" and value > 1):
                    raise ValueError(f"fault {item!r}: out of range")
                values[name] = value
        return cls(**values)  # type: ignore[arg-type]


class FaultState:
    """Counters and the random generator of one simulator run."""

    def __init__(self, faults: Faults) -> None:
        self.faults = faults
        self.rng = np.random.default_rng(faults.seed)
        self.replies = 0
        self.frames = 0

    def reply(self, data: bytes) -> tuple[bytes, float]:
        """The bytes to send for one reply (maybe damaged or empty) and how late to send them."""
        f = self.faults
        self.replies += 1
        n = self.replies
        late = f.delay + (float(self.rng.uniform(0, f.jitter)) if f.jitter else 0.0)
        if f.drop and n % f.drop == 0:
            return b"", late
        if f.truncate and n % f.truncate == 0 and len(data) > 2:
            return data[:len(data) // 2], late
        if f.corrupt and n % f.corrupt == 0 and len(data) > 2:
            damaged = bytearray(data)
            damaged[-2] ^= 0x01   # the last CRC character (ASCII) or CRC byte (binary)
            if data.endswith(b"\r"):
                damaged[-2] = ord("0") if data[-2:-1] != b"0" else ord("1")
            return bytes(damaged), late
        return data, late

    def frame_served(self) -> tuple[bool, bool]:
        """Count a tracking frame; returns (disconnect now, reboot now)."""
        self.frames += 1
        f = self.faults
        return (bool(f.disconnect) and self.frames % f.disconnect == 0,
                bool(f.reboot) and self.frames % f.reboot == 0)

    def damage_markers(self, markers: np.ndarray) -> np.ndarray:
        """Extra occlusion and noise on recorded markers ``(n, k, 3)`` (a copy)."""
        f = self.faults
        out = np.array(markers, dtype=float, copy=True)
        if f.noise:
            out += self.rng.normal(0.0, f.noise, out.shape)
        if f.occlusion:
            lost = self.rng.random(out.shape[:2]) < f.occlusion
            out[lost] = np.nan
        return out

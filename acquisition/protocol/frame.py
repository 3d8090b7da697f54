"""The one frame type of mocaplab: what the driver makes, the bus carries, the recorder writes and
the simulator replays.

Units are in the names: millimetres, seconds, nanoseconds. Missing values are NaN; rotations are
both a quaternion ``(q0, qx, qy, qz)`` and its matrix (columns = body axes in tracker coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

VISIBLE = "visible"
MISSING = "missing"
DISABLED = "disabled"


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` ``(q0, qx, qy, qz)``, which
    need not be normalised (TX rounds them); NaN in, NaN out."""
    q = np.asarray(q, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` ``(q0, qx, qy, qz)`` with q0 >= 0 of rotation matrices."""
    r = np.asarray(r, dtype=float)
    xyzw = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat()
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(r.shape[:-2] + (4,))


@dataclass(frozen=True)
class BodyState:
    """A rigid body (tool) in one frame."""

    name: str
    handle: int
    status: str
    quaternion: np.ndarray          # (4,) q0, qx, qy, qz; NaN when not visible
    translation_mm: np.ndarray      # (3,)
    fit_error_mm: float
    port_status: int
    markers_mm: np.ndarray          # (n, 3), NaN for missing markers
    out_of_volume: bool = False

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation matrix (NaN when not visible)."""
        return quaternion_to_matrix(self.quaternion)

    @property
    def visible(self) -> bool:
        return self.status == VISIBLE


@dataclass(frozen=True)
class Frame:
    """One tracker frame.

    ``frame_number`` is the device's counter, ``t_device_s`` the device time from that counter and
    the frame rate, ``t_host_ns`` the host's monotonic clock and ``t_wall_ns`` its wall clock at
    reception. ``gap`` marks the first frame after a lost link or a device reset.
    """

    frame_number: int
    t_device_s: float
    t_host_ns: int
    t_wall_ns: int
    bodies: tuple[BodyState, ...]
    strays_mm: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    system_status: int = 0
    gap: bool = False
    virtual_mm: dict[str, np.ndarray] = field(default_factory=dict)

    def body(self, name: str) -> BodyState:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    def to_record(self) -> dict:
        """A JSON-ready view (NaN becomes None): what ``mocaplab track --json`` prints."""

        def arr(a: np.ndarray):
            return [None if not np.isfinite(v) else round(float(v), 4) for v in np.ravel(a)] \
                if a.ndim == 1 else [arr(row) for row in a]

        return {
            "frame": self.frame_number, "t_device_s": self.t_device_s, "gap": self.gap,
            "system_status": self.system_status,
            "bodies": [{"name": b.name, "status": b.status, "quaternion": arr(b.quaternion),
                        "translation_mm": arr(b.translation_mm),
                        "error_mm": None if not np.isfinite(b.fit_error_mm)
                        else round(b.fit_error_mm, 4),
                        "markers_mm": arr(b.markers_mm)} for b in self.bodies],
        }

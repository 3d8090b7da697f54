"""The one frame type of mocaplab: what the driver makes, the bus carries, the recorder writes and
the simulator replays.

Units are in the names: millimetres, seconds, nanoseconds. Missing values are NaN; rotations are
both a quaternion ``(q0, qx, qy, qz)`` and its matrix (columns = body axes in tracker coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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
    from scipy.spatial.transform import Rotation  # here: the frames' readers never need it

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


STATUSES = (VISIBLE, MISSING, DISABLED)       # a body's status as a code: its index here
_CODE = {s: i for i, s in enumerate(STATUSES)}
FRAME_INTS = 6          # frame, t_host_ns, t_wall_ns, system_status, gap, n_strays
POSE = 8                # q0 qx qy qz tx ty tz error_mm


PLATE_VALUES = 6        # per analog sample: force x y z (N), moment x y z (N mm), lab axes


@dataclass(frozen=True)
class PlateLayout:
    """A force plate whose analog samples the frames carry (a tracker that streams its plates,
    as QTM does): its number, its samples per frame, its analog rate and its corners (four
    times x y z, lab mm). Each sample is the force on the plate and its moment about the
    plate's surface centre, in lab axes (:data:`PLATE_VALUES`); a frame's samples start at the
    frame's instant."""

    number: int
    samples_per_frame: int
    rate_hz: float
    corners_mm: tuple[float, ...]

    @property
    def n_floats(self) -> int:
        return PLATE_VALUES * self.samples_per_frame


@dataclass(frozen=True)
class FrameLayout:
    """What the frames of a :class:`FrameBlock` share: the bodies in tool order (name, port
    handle, number of markers), the names of the virtual markers and the force plates."""

    names: tuple[str, ...]
    handles: tuple[int, ...]
    n_markers: tuple[int, ...]
    virtual: tuple[str, ...] = ()
    plates: tuple[PlateLayout, ...] = ()

    @property
    def n_ints(self) -> int:
        return FRAME_INTS + 3 * len(self.names)

    @property
    def n_point_floats(self) -> int:
        """The floats of a frame before its plates' samples."""
        return 1 + POSE * len(self.names) + 3 * sum(self.n_markers) + 3 * len(self.virtual)

    @property
    def n_floats(self) -> int:
        return self.n_point_floats + sum(p.n_floats for p in self.plates)

    @classmethod
    def of(cls, frame: Frame) -> "FrameLayout":
        return cls(tuple(b.name for b in frame.bodies), tuple(b.handle for b in frame.bodies),
                   tuple(len(b.markers_mm) for b in frame.bodies), tuple(frame.virtual_mm))


@dataclass(frozen=True)
class FrameBlock:
    """Consecutive frames of one :class:`FrameLayout`, column by column, in two arrays: what the
    driver reads at high rates, one bus message carries and the recorder and the monitor
    compute on, with no Python object per frame. :meth:`frames` gives each as a :class:`Frame`.

    ``ints`` ``(n, 6 + 3 * bodies)`` int64: frame number, ``t_host_ns``, ``t_wall_ns``, system
    status, gap (0/1), number of strays, then each body's status code (the index in
    :data:`STATUSES`), each body's port status, each body's out-of-volume flag (0/1).
    ``floats`` ``(n, 1 + 8 * bodies + 3 * markers + 3 * virtual)`` float64: ``t_device_s``,
    each body's pose (q0 qx qy qz tx ty tz, error in mm), the bodies' markers in body order,
    the virtual markers, then the plates' samples (:class:`PlateLayout`). ``strays_mm``
    ``(total, 3)``: the frames' strays one after the other. A :class:`Frame` (one frame as
    objects) leaves the plates' samples out: they are read from the block.
    """

    layout: FrameLayout
    ints: np.ndarray
    floats: np.ndarray
    strays_mm: np.ndarray

    def __len__(self) -> int:
        return len(self.ints)

    # --- columns (views) --------------------------------------------------------------------

    @property
    def frame_number(self) -> np.ndarray:
        return self.ints[:, 0]

    @property
    def t_host_ns(self) -> np.ndarray:
        return self.ints[:, 1]

    @property
    def t_device_s(self) -> np.ndarray:
        return self.floats[:, 0]

    @property
    def status(self) -> np.ndarray:
        """``(n, bodies)`` status codes (0 visible, 1 missing, 2 disabled)."""
        b = len(self.layout.names)
        return self.ints[:, FRAME_INTS:FRAME_INTS + b]

    @property
    def pose(self) -> np.ndarray:
        """``(n, bodies, 8)``: q0 qx qy qz, tx ty tz (mm), fit error (mm)."""
        b = len(self.layout.names)
        return self.floats[:, 1:1 + POSE * b].reshape(len(self), b, POSE)

    def marker_values(self) -> np.ndarray:
        """``(n, 3 * (markers + virtual))``: every marker's x y z, the bodies' then the virtual
        ones, as one row per frame."""
        return self.floats[:, 1 + POSE * len(self.layout.names):self.layout.n_point_floats]

    def plate_values(self) -> np.ndarray:
        """``(n, plates' floats)``: each plate's samples of the frame, ``PLATE_VALUES`` a sample,
        plate after plate (:class:`PlateLayout`), one row per frame."""
        return self.floats[:, self.layout.n_point_floats:]

    # --- frames -----------------------------------------------------------------------------

    def frames(self) -> list[Frame]:
        lay = self.layout
        b = len(lay.names)
        pose = self.pose
        m_at = 1 + POSE * b
        markers = self.floats[:, m_at:m_at + 3 * sum(lay.n_markers)].reshape(len(self), -1, 3)
        virtual = self.floats[:, m_at + 3 * sum(lay.n_markers):lay.n_point_floats].reshape(
            len(self), -1, 3)
        counts = self.ints[:, 5]
        ends = np.cumsum(counts)
        out = []
        for i, row in enumerate(self.ints.tolist()):
            bodies = []
            at = 0
            for j, (name, handle, n) in enumerate(zip(lay.names, lay.handles, lay.n_markers)):
                p = pose[i, j]
                bodies.append(BodyState(name, handle, STATUSES[row[FRAME_INTS + j]], p[:4].copy(),
                                        p[4:7].copy(), float(p[7]), row[FRAME_INTS + b + j],
                                        markers[i, at:at + n].copy(),
                                        bool(row[FRAME_INTS + 2 * b + j])))
                at += n
            out.append(Frame(row[0], float(self.floats[i, 0]), row[1], row[2], tuple(bodies),
                             self.strays_mm[ends[i] - counts[i]:ends[i]].copy(), row[3],
                             bool(row[4]), dict(zip(lay.virtual, virtual[i].copy()))))
        return out

    def rows(self, keep: np.ndarray | slice) -> "FrameBlock":
        """The frames ``keep`` selects (a boolean mask or a slice), in order, as a block."""
        ints, floats = self.ints[keep], self.floats[keep]
        counts = self.ints[:, 5]
        if self.strays_mm.size:
            owner = np.repeat(np.arange(len(self)), counts)
            chosen = np.zeros(len(self), dtype=bool)
            chosen[keep] = True
            strays = self.strays_mm[chosen[owner]]
        else:
            strays = self.strays_mm
        return FrameBlock(self.layout, ints, floats, strays)

    @classmethod
    def of(cls, frames: list[Frame] | tuple[Frame, ...]) -> list["FrameBlock"]:
        """Frames as blocks, a new block wherever the layout changes."""
        out: list[FrameBlock] = []
        run: list[Frame] = []
        layout: FrameLayout | None = None
        for f in frames:
            lay = FrameLayout.of(f)
            if layout is not None and lay != layout:
                out.append(cls._of_one_layout(layout, run))
                run = []
            layout = lay
            run.append(f)
        if run:
            assert layout is not None
            out.append(cls._of_one_layout(layout, run))
        return out

    @classmethod
    def _of_one_layout(cls, lay: FrameLayout, frames: list[Frame]) -> "FrameBlock":
        n, b = len(frames), len(lay.names)
        ints = np.empty((n, lay.n_ints), dtype=np.int64)
        floats = np.empty((n, lay.n_floats))
        for i, f in enumerate(frames):
            ints[i, :FRAME_INTS] = (f.frame_number, f.t_host_ns, f.t_wall_ns, f.system_status,
                                    int(f.gap), len(f.strays_mm))
            floats[i, 0] = f.t_device_s
            at = 1 + POSE * b
            for j, body in enumerate(f.bodies):
                ints[i, FRAME_INTS + j] = _CODE[body.status]
                ints[i, FRAME_INTS + b + j] = body.port_status
                ints[i, FRAME_INTS + 2 * b + j] = int(body.out_of_volume)
                p = floats[i, 1 + POSE * j:1 + POSE * (j + 1)]
                p[:4], p[4:7], p[7] = body.quaternion, body.translation_mm, body.fit_error_mm
                k = 3 * len(body.markers_mm)
                floats[i, at:at + k] = np.ravel(body.markers_mm)
                at += k
            for name in lay.virtual:
                floats[i, at:at + 3] = f.virtual_mm[name]
                at += 3
        strays = np.concatenate([np.asarray(f.strays_mm, dtype=float).reshape(-1, 3)
                                 for f in frames])
        return cls(lay, ints, floats, strays)

"""The simulator as an NDI Aurora (docs/aurora.md): the replayed trial's markers as wired
electromagnetic sensors.

An Aurora has no markers to see, only sensors wired to its ports: four ports, two 5-DOF sensors
on each. mocaplab's Aurora lab puts a 5-DOF sensor where each of the lab's markers would be (a
5-DOF sensor is a point with a direction, so the lab's bodies are made from the sensors as from
markers); eight sensors pose two bodies of four markers (a knee), or fewer bodies. The scene of a
trial becomes one "tool" per sensor of the bodies chosen:

- its position is the marker's, missing where the marker is (a sensor out of the field);
- its direction is the z axis of the body carrying the marker (the lab's z where that body is
  not posed), and the quaternion reported is the shortest turn from the tracker's z axis to that
  direction: a 5-DOF sensor has no roll, so ``qz`` is always 0;
- it reports no markers (option 0x0008 gives none).

The trial is sampled at the Aurora's rate (:data:`AURORA_RATE_HZ`, or lower): the frame shown at
frame counter ``k`` is the trial's frame nearest to ``k / rate`` seconds, so the subject moves in
real time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mocaplab.acquisition.protocol.frame import quaternion_to_matrix

from .scene import Scene

AURORA_RATE_HZ = 40.0          # the Aurora's measurement rate with several sensors
CHANNELS_PER_PORT = 2          # a dual 5-DOF tool: two sensors on one port, the second found late
PORTS = 4                      # the control unit's tool ports
MAX_SENSORS = PORTS * CHANNELS_PER_PORT


def roll_free_quaternion(direction: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` of the shortest turns from the z axis to the unit ``direction``
    ``(..., 3)``: the pose of a 5-DOF sensor, which has no roll (``qz`` = 0). NaN in, NaN out;
    a direction straight down turns about x."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    w = 1.0 + d[..., 2]
    q = np.stack([w, -d[..., 1], d[..., 0], np.zeros_like(w)], axis=-1)
    down = w < 1e-12
    q[down] = (0.0, 1.0, 0.0, 0.0)
    with np.errstate(invalid="ignore"):
        return q / np.linalg.norm(q, axis=-1, keepdims=True)


def sampled(n_frames: int, rate_hz: float, to_hz: float) -> np.ndarray:
    """Indices of the frames of an ``n_frames`` trial at ``rate_hz`` nearest to the instants of
    a ``to_hz`` sampling (all of them when the trial is not faster)."""
    if rate_hz <= to_hz:
        return np.arange(n_frames)
    count = int(np.floor((n_frames - 1) * to_hz / rate_hz)) + 1
    return np.minimum(np.rint(np.arange(count) * rate_hz / to_hz).astype(int), n_frames - 1)


def aurora_scene(scene: Scene, body_markers: Mapping[str, Sequence[str]],
                 bodies: Sequence[str] = (), rate_hz: float = AURORA_RATE_HZ) -> Scene:
    """The sensors of ``scene`` (see the module's doc): one per marker of the ``bodies`` chosen
    (default: every body of the scene), named as the lab names the markers (``body_markers``,
    body -> its markers in order). An Aurora wires at most :data:`MAX_SENSORS`; more is refused."""
    chosen = list(bodies) or list(scene.names)
    unknown = [b for b in chosen if b not in scene.names]
    if unknown:
        raise ValueError(f"no body {unknown[0]!r} in the trial (bodies: "
                         f"{', '.join(scene.names)})")
    names = [m for b in chosen for m in body_markers[b]]
    if len(names) > MAX_SENSORS:
        raise ValueError(f"an Aurora wires at most {MAX_SENSORS} sensors ({PORTS} ports, "
                         f"{CHANNELS_PER_PORT} 5-DOF sensors each); the bodies "
                         f"{', '.join(chosen)} have {len(names)} markers: choose fewer bodies "
                         f"(--bodies A,B)")
    rate = min(rate_hz, scene.rate_hz)
    keep = sampled(scene.n_frames, scene.rate_hz, rate)
    n = len(keep)
    positions, directions = [], []
    for name in chosen:
        b = scene.names.index(name)
        z = quaternion_to_matrix(scene.quaternion[keep, b])[:, :, 2]          # (n, 3)
        z[~np.isfinite(z).all(axis=1)] = (0.0, 0.0, 1.0)
        pts = scene.markers_mm[b][keep]                                        # (n, m, 3)
        if pts.shape[1] != len(body_markers[name]):
            raise ValueError(f"body {name!r} has {pts.shape[1]} markers in the trial, "
                             f"{len(body_markers[name])} in the lab")
        positions.append(pts)
        directions.append(np.broadcast_to(z[:, None], pts.shape))
    xyz = np.concatenate(positions, axis=1)
    direction = np.concatenate(directions, axis=1)
    seen = np.isfinite(xyz).all(axis=2)
    quat = np.full((n, xyz.shape[1], 4), np.nan)
    quat[seen] = roll_free_quaternion(direction[seen])
    trans = np.where(seen[..., None], xyz, np.nan)
    rms = np.where(seen, 0.0, np.nan)
    empty = np.empty((n, 0, 3))
    return Scene(tuple(names), float(rate), tuple(np.empty((0, 3)) for _ in names),
                 quat, trans, rms, tuple(empty for _ in names))

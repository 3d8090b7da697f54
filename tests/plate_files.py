"""Force plate C3D files for the tests: a plate's channels made from a known load by the
statics of its sensors, for each C3D plate type, and a file holding them written with ezc3d as
another program would write it."""

from __future__ import annotations

import struct

import ezc3d
import numpy as np

RATE, PER_FRAME, FRAMES = 100.0, 10, 12
W, L = 400.0, 600.0                      # plate width (lab X) and length (lab Y), mm
ROT = np.column_stack([(1.0, 0, 0), (0, -1.0, 0), (0, 0, -1.0)])   # plate axes: z down
CENTRE = np.array([300.0, 500.0, 0.0])    # surface centre, lab mm (Z up)


def corners(centre=None, rot=ROT):
    """C3D order: corner 1 in the plate's +x+y quadrant, then -x+y, -x-y, +x-y."""
    centre = CENTRE if centre is None else centre
    quad = np.array([(W / 2, L / 2, 0), (-W / 2, L / 2, 0), (-W / 2, -L / 2, 0),
                     (W / 2, -L / 2, 0)])
    return centre + quad @ rot.T


def known_load(m, rng):
    """A subject's load on the plate: force (m, 3) N at a point (m, 3) of the surface, and a
    free moment (m,) N mm about the vertical."""
    t = np.linspace(0, 1, m)
    force = np.column_stack([40 * np.sin(3 * t), -25 + 10 * t, -(600 + 200 * np.sin(2 * t))])
    point = CENTRE + np.column_stack([120 * t - 60, 200 * np.cos(2 * t), 0 * t])
    free = 3000 * np.sin(5 * t) + rng.normal(0, 1, m)
    return force, point, free


def moment_about(point, force, free, at):
    """The load's moment about ``at`` in the lab: (P - A) x F plus the free moment."""
    return np.cross(point - at, force) + free[:, None] * np.array([0, 0, 1.0])


def channels(kind, force, point, free, origin, cal=None, centre=None):
    """The plate's channels for the load, from its sensors' statics (plate axes)."""
    CENTRE_ = CENTRE if centre is None else centre
    f = force @ ROT
    if kind == 1:
        p = (point - CENTRE_) @ ROT
        return np.column_stack([f, p[:, :2], free * -1.0])   # Tz about the plate's z (down)
    if kind in (2, 4):
        # ORIGIN from the centre to the sensor (z > 0, below the surface: the C3D manual's
        # way) or from the sensor to the centre (z < 0, the way other exporters write it)
        sensor = CENTRE_ + ROT @ origin if origin[2] > 0 else CENTRE_ - ROT @ origin
        ms = moment_about(point, force, free, sensor) @ ROT
        fm = np.column_stack([f, ms])
        return fm @ np.linalg.inv(cal).T if kind == 4 else fm
    a, b, z0 = origin                                           # Kistler: sensors at +-a, +-b
    mc = moment_about(point, force, free, CENTRE_ - ROT @ np.array([0, 0, z0])) @ ROT
    # vertical sensor forces: sum Fz, b(1+2-3-4) = Mx, a(2+3-1-4) = My, 1-2+3-4 = 0
    eq = np.array([[1, 1, 1, 1], [b, b, -b, -b], [-a, a, a, -a], [1, -1, 1, -1]], float)
    fz = np.linalg.solve(eq, np.vstack([f[:, 2], mc[:, 0], mc[:, 1], 0 * f[:, 2]])).T
    dx = mc[:, 2] / b                                             # fx34 - fx12, fy14 = fy23
    return np.column_stack([(f[:, 0] - dx) / 2, (f[:, 0] + dx) / 2, f[:, 1] / 2, f[:, 1] / 2,
                            fz])


def int_parameter(c, name, values, group="FORCE_PLATFORM"):
    """An integer parameter, as C3D writers store CHANNEL, TYPE and USED."""
    p = ezc3d.ezc3d.Parameter(name)
    v = np.asarray(values)
    p.set(ezc3d.ezc3d.VecInt([int(x) for x in v.ravel(order="F")]), list(v.shape))
    c["parameters"].add_parameter(group, p)


def plate_c3d(path, plates, *, rate=RATE, analog_rate=RATE * PER_FRAME, frames=FRAMES,
              extra=None, scale=1.0, labels=("HEEL",), points=None, mass_kg=None):
    """A C3D with markers (``points`` ``(frames, labels, 3)`` mm; one still marker when None)
    and the plates ``(kind, corners, origin, channels, cal)``, written with ezc3d as another
    program would."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    if points is None:
        points = np.tile([100.0, 200.0, 50.0], (frames, 1, 1))
    pts = np.ones((4, len(labels), frames))
    pts[:3] = np.moveaxis(points, (0, 1, 2), (2, 1, 0))
    c["data"]["points"] = pts
    if mass_kg is not None:
        c.add_parameter("PROCESSING", "Bodymass", float(mass_kg))
    c.add_parameter("POINT", "UNITS", ["mm"])
    cols = np.concatenate([p[3] for p in plates], axis=1)
    c["parameters"]["ANALOG"]["RATE"]["value"] = [analog_rate]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(f"ch{i + 1}" for i in range(cols.shape[1]))
    c["parameters"]["ANALOG"]["SCALE"]["value"] = [scale] * cols.shape[1]
    c["data"]["analogs"] = cols.T[None]          # ezc3d stores them divided by the scale
    units = []
    for kind, *_ in plates:
        units += {1: ["N"] * 3 + ["mm"] * 2 + ["Nmm"], 3: ["N"] * 8}.get(kind, ["N"] * 3 + ["Nmm"] * 3)
    c.add_parameter("ANALOG", "UNITS", units)
    n = len(plates)
    width = max(len(p[3][0]) for p in plates)
    table = np.zeros((width, n))
    start = 1
    for k, p in enumerate(plates):
        table[:p[3].shape[1], k] = np.arange(start, start + p[3].shape[1])
        start += p[3].shape[1]
    int_parameter(c, "USED", np.array([n]))
    int_parameter(c, "TYPE", np.array([p[0] for p in plates]))
    int_parameter(c, "ZERO", np.array([0, 0]))
    c.add_parameter("FORCE_PLATFORM", "CORNERS", np.stack([p[1].T for p in plates], axis=2))
    c.add_parameter("FORCE_PLATFORM", "ORIGIN", np.stack([p[2] for p in plates], axis=1))
    int_parameter(c, "CHANNEL", table)
    cal = np.stack([p[4] if p[4] is not None else np.eye(6) for p in plates], axis=2)
    c.add_parameter("FORCE_PLATFORM", "CAL_MATRIX", cal)
    for fn in extra or ():
        fn(c)
    c.write(str(path))
    return path


def patch_parameter(path, group, name, values):
    """Overwrite a parameter's numbers in place, as a hostile or broken writer would store them
    (ezc3d refuses to write most such values). Found by walking the parameter section's records
    (an Intel file, as ezc3d writes it), independently of mocaplab's own reader."""
    raw = bytearray(path.read_bytes())
    at = (raw[0] - 1) * 512 + 4
    groups, hit = {}, None
    while True:
        n, ident = struct.unpack_from("bb", raw, at)
        if n == 0:
            break
        label = raw[at + 2:at + 2 + abs(n)].decode()
        (offset,) = struct.unpack_from("<h", raw, at + 2 + abs(n))
        body = at + 4 + abs(n)
        if ident < 0:
            groups[-ident] = label
        elif (groups.get(ident), label) == (group, name):
            code, ndims = struct.unpack_from("bB", raw, body)
            hit = (code, body + 2 + ndims)
        if offset <= 0:
            break
        at = at + 2 + abs(n) + offset
    assert hit is not None, f"{group}:{name} is not in {path}"
    code, first = hit
    fmt = {1: "<b", 2: "<h", 4: "<f"}[code]
    for i, v in enumerate(values):
        struct.pack_into(fmt, raw, first + i * struct.calcsize(fmt), v)
    path.write_bytes(bytes(raw))
    return path

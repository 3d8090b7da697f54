"""One trial's kinetics (docs/kinetics.md): its plates per frame, the contacts assigned to the
feet, and each leg's joint moments and powers by inverse dynamics, normalised by body mass.

A trial without plates has no kinetics and nothing is said; a trial with plates whose kinetics
cannot be computed (no body mass, no valid contact, a plate that could not be read, a segment
point the trial lacks) raises :class:`KineticsError`, one line, and its angles still stand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocaplab.shared.errors import KineticsError

from ..config import COMPONENTS, RESOLUTIONS, Kinetics, LabConfig
from ..numerics import kernels
from ..numerics.contacts import (
    Contact,
    assign_contacts,
    foot_loads,
    gradient_weights,
    loaded_runs,
    over_unloaded,
    point_speeds,
    standing,
)
from ..numerics.dynamics import DE_LEVA_1996, G
from ..numerics.gait import FOOT_OFF, FOOT_STRIKE, UNIT_AXES, GaitEvent
from ..numerics.plates import MAX_TILT_DEG, frame_samples, level_problem
from ..numerics.preprocess import fill_gaps
from ..numerics.signal import cutoff_applies, cutoff_problem, lowpass, sample_rate_hz
from ..records import ForcePlate, Trial

FORCE_PLATE = "force_plate"
EVENT_REACH_S = 0.2      # a contact's events are looked for this far outside its loaded frames
AXIS = {"x": 0, "y": 1, "z": 2}
NO_POINTS = np.empty((0, 0, 3))   # no extra points (the kernels' second points array)



@dataclass
class KineticsResult:
    """A trial's kinetics, per frame: per joint (the lab's names) the internal moment ``(n, 3)``
    N m/kg (flexion, abduction, rotation) and the power ``(n,)`` W/kg; per side the ground
    reaction ``(n, 3)`` N/kg (0 without a valid contact) and the centre of pressure ``(n, 3)`` mm
    (NaN without one); the contacts as judged."""

    moments: dict[str, np.ndarray] = field(default_factory=dict)
    powers: dict[str, np.ndarray] = field(default_factory=dict)
    grf: dict[str, np.ndarray] = field(default_factory=dict)
    cop: dict[str, np.ndarray] = field(default_factory=dict)
    contacts: list[Contact] = field(default_factory=list)
    sides: tuple[str, ...] = ()
    joint_sides: dict[str, str] = field(default_factory=dict)
    # per gait cycle whose stance is a contact (kinetic_cycles), its curves (k, 101, joints,
    # 4): the three moment components, then the power; the joints in the order of ``moments``
    # (the kinetics chain's, not the lab's joint order)
    cycle_curves: np.ndarray | None = None
    # the kinetics filters a rate left out (the markers', a plate's): why, one line each
    unfiltered: list[str] = field(default_factory=list)

    def columns(self) -> list[str]:
        cols = [f"{j}_moment_{c}" for j in self.moments for c in COMPONENTS]
        cols += [f"{j}_power" for j in self.powers]
        cols += [f"{s}_grf_{a}" for s in self.sides for a in "xyz"]
        cols += [f"{s}_cop_{a}" for s in self.sides for a in "xyz"]
        return cols

    def matrix(self) -> np.ndarray:
        parts = [*self.moments.values(), *(p[:, None] for p in self.powers.values()),
                 *(self.grf[s] for s in self.sides), *(self.cop[s] for s in self.sides)]
        return np.column_stack(parts) if parts else np.empty((0, 0))


@dataclass(frozen=True)
class LegChain:
    """One side's chain, foot first: each segment with the lab joint that moves its body."""

    side: str
    segments: tuple          # config.Segment, foot, shank, thigh
    joints: tuple            # config.Joint, ankle, knee, hip
    pelvis: str              # the top joint's reference body


def chains(k: Kinetics, config: LabConfig) -> list[LegChain]:
    by_body = {s.body: s for s in k.segments}
    out = []
    for side, foot in k.feet:
        segs, joints = [k.segment(foot)], []
        while True:
            joint = next(j for j in config.joints if j.moving == segs[-1].body)
            joints.append(joint)
            above = by_body.get(joint.reference)
            if above is None or len(segs) == 3:
                break
            segs.append(above)
        if len(segs) != 3:
            raise KineticsError(f"kinetics: side {side}'s chain has {len(segs)} segment(s); "
                                f"inverse dynamics needs foot, shank and thigh")
        out.append(LegChain(side, tuple(segs), tuple(joints), joints[-1].reference))
    return out


def _female(info: dict) -> bool:
    """Whether subject info says female (the table's rows differ by sex; male otherwise)."""
    return str(info.get("sex", "")).strip().lower() in ("f", "female", "w")


def table_row(table: str, info: dict) -> str:
    """The de Leva row of a segment's ``table`` (``foot`` by the subject's sex)."""
    if table in DE_LEVA_1996:
        return table
    return f"{'female' if _female(info) else 'male'}_{table}"


def body_mass(info: dict, where: str) -> float:
    given = info.get("mass_kg")
    try:
        mass = float(given)  # type: ignore[arg-type]  # None or text is refused here
    except (TypeError, ValueError):
        raise KineticsError(f"{where}: kinetics: the subject has no body mass (subject info "
                            f"mass_kg)") from None
    if not 10.0 <= mass <= 400.0:
        raise KineticsError(f"{where}: kinetics: body mass {mass:g} kg (subject info mass_kg) "
                            f"is not a person's (10 to 400 kg)")
    return mass


def lab_vertical(k: Kinetics, trial: Trial, feet_points: list[np.ndarray]
                 ) -> tuple[np.ndarray, dict[int, str]]:
    """The lab's vertical and the plates refused for not lying in its floor (their index in
    ``trial.plates`` and why: :func:`.plates.level_problem`).

    The vertical is the lab file's, or (``up = "auto"``) the normal most plates share within
    :data:`.plates.MAX_TILT_DEG`, on the side the feet's points (each side's ``(n, k, 3)``) are on
    average: a plate whose normal disagrees with the others' never decides it."""
    normals = [p.geometry.axes[:, 2] for p in trial.plates]
    if k.up != "auto":
        up = np.array(UNIT_AXES[k.up], dtype=float)
    else:
        near = np.cos(np.radians(MAX_TILT_DEG))
        agree = [[j for j, m in enumerate(normals) if abs(float(n @ m)) >= near]
                 for n in normals]
        # the largest group; between groups as large, the one nearer a lab axis (a lab's
        # vertical is one of its axes, and a plate laid level is level in it)
        group = max(agree, key=lambda g: (len(g), float(np.abs(normals[g[0]]).max())))
        ref = normals[group[0]]
        normal = sum(normals[j] * np.sign(normals[j] @ ref) for j in group)
        normal = np.ascontiguousarray(normal / np.linalg.norm(normal), dtype=np.float64)
        centre = sum(trial.plates[j].geometry.centre for j in group) / len(group)
        total, seen = 0.0, 0
        for points in feet_points:
            _, height, count = kernels.along_sums(
                np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3), normal)
            total, seen = total + height, seen + count
        above = total / seen - centre @ normal if seen else np.nan
        up = normal if not above < 0 else -normal
    refused = {j: why for j, n in enumerate(normals) if (why := level_problem(n, up))}
    return up, refused


@dataclass(frozen=True)
class FramePlate:
    """One plate per frame: the force it measured (unfiltered: what contacts and events are
    judged on), and filtered by the kinetics low-pass (what the dynamics apply): force, centre
    of pressure and free moment."""

    plate: ForcePlate
    measured: np.ndarray
    force: np.ndarray
    cop: np.ndarray
    free: np.ndarray


MIN_LOAD_N = 1e-3        # a filtered load's centre of pressure, inside a contact, down to this


WINDOW_S = 0.5           # the force filter runs over each contact and this long either side


def _windows(normal: np.ndarray, threshold: float, pad: int, n: int) -> list[tuple[int, int]]:
    """Frame ranges ``[a, b)`` around each loaded run, merged where they touch."""
    out: list[list[int]] = []
    for a, b in loaded_runs(normal, threshold):
        a, b = max(0, a - pad), min(n, b + pad)
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def _frame_plates(trial: Trial, k: Kinetics, n: int, rate: float) -> list[FramePlate]:
    """Each plate per frame (:class:`FramePlate`). The load is filtered at the analog rate over
    each contact with :data:`WINDOW_S` either side (elsewhere no load is applied, so none is
    filtered), then taken at each frame's instant; its centre of pressure and free moment
    inside those frames."""
    out = []
    for p in trial.plates:
        spf, arate = p.samples_per_frame, p.rate_hz
        measured = frame_samples(p.force, spf)[:n]
        if len(measured) < n:
            raise KineticsError(f"kinetics: force plate {p.number} holds {len(measured)} frames "
                                f"of the trial's {n}")
        geometry = p.geometry
        normal = measured @ geometry.axes[:, 2]
        force, moment = np.zeros((n, 3)), np.zeros((n, 3))
        cop, free = np.zeros((n, 3)), np.zeros((n, 3))
        poly = np.empty(0) if geometry.kind != 3 or geometry.cop_poly is None else \
            np.ascontiguousarray(geometry.cop_poly, dtype=np.float64)
        frame = kernels.PlateFrame(geometry.axes, geometry.centre, poly)
        loads = kernels.PlateLoads(force, moment, cop, free)
        filtered = cutoff_applies(k.cutoff_hz, arate)
        for a, b in _windows(normal, k.threshold_n, int(np.ceil(WINDOW_S * rate)), n):
            f_win, m_win = p.force[a * spf:b * spf], p.moment[a * spf:b * spf]
            if filtered:                        # the six channels side by side, in one pass
                both = np.empty((len(f_win), 6))
                both[:, :3], both[:, 3:] = f_win, m_win
                both = lowpass(both, arate, cutoff_hz=k.cutoff_hz)
                f_win, m_win = both[:, :3], both[:, 3:]      # views: the pass reads strides
            # the contacts are the measured force's; inside one, the filtered load's point is
            # taken down to a near-zero load (the filter smooths the contact's first frames)
            kernels.plate_frames(np.asarray(f_win, dtype=np.float64),
                                 np.asarray(m_win, dtype=np.float64), spf, frame, MIN_LOAD_N, a,
                                 loads)
        out.append(FramePlate(p, measured, force, cop, free))
    return out


def component_axes(convention: str) -> np.ndarray:
    """The body axes (0 x, 1 y, 2 z) a joint moment's flexion, abduction and rotation are
    taken along, as the angle convention names them: paper x, z, y; Cardan ``abc`` a, b, c
    (:func:`kernels.resolve_moments` resolves them in the frame ``kinetics.resolution`` picks)."""
    seq = "xzy" if convention == "paper" else convention.split(":", 1)[1]
    return np.array([AXIS[a] for a in seq], dtype=np.intp)


@dataclass(frozen=True)
class _Places:
    """Where the compiled passes find the points they read, as places in the points array
    given them, those past its last in the extra points array: each side's foot points
    (heel, toe, ankle), the segments' ends (proximal, then distal) as groups, and each body's
    frame markers."""

    index: dict[str, int]
    feet: tuple[tuple[np.ndarray, np.ndarray], ...]
    ends: np.ndarray
    counts: np.ndarray
    frames: np.ndarray

    @staticmethod
    def of(index: dict[str, int], chains: list[LegChain], segs: list, frames: list
           ) -> _Places:
        return _Places(
            index, tuple(_groups(index, [c.segments[0].proximal, c.segments[0].distal,
                                  c.segments[1].distal]) for c in chains),
            *_groups(index, [seg.proximal for seg in segs] + [seg.distal for seg in segs]),
            np.array([[index[m] for m in f] for f in frames], dtype=np.intp))


@dataclass(frozen=True)
class _Plan:
    """What a lab file and a layout of points fix about every trial's kinetics, worked out once
    for all the trials that share them (a batch's hundreds): the chains, where each point the
    kinetics read comes from and its place in the stack, and the index arrays the compiled
    passes take."""

    chains: tuple[LegChain, ...]
    sides: tuple[str, ...]
    take: np.ndarray                 # the stack's points from the clean markers: their column,
    into: np.ndarray                 # and their place
    raw_take: np.ndarray             # the points from the trial's own markers (heel, toe...)
    raw_into: np.ndarray
    stacked: _Places                 # the points' places in the stack (filtered)
    direct: _Places                  # in the clean markers, then the trial's own (unfiltered)
    body: np.ndarray                 # each segment's body, and the body above it
    above: np.ndarray
    axes: kernels.MomentAxes         # the frame each joint's moment is resolved in
    joints: tuple
    tables: dict[bool, np.ndarray]   # female? -> the segments' table rows (mass as a fraction)


def _groups(index: dict[str, int], groups: list[tuple[str, ...]]) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' form of point groups: each group's points' places in the stack
    ``(len(groups), most)`` and their counts."""
    ends = np.zeros((len(groups), max(len(g) for g in groups)), dtype=np.intp)
    for e, g in enumerate(groups):
        ends[e, :len(g)] = [index[m] for m in g]
    return ends, np.array([len(g) for g in groups], dtype=np.intp)


def _make_plan(config: LabConfig, names: tuple[str, ...], marker_names: tuple[str, ...],
               where: str) -> _Plan:
    """The :class:`_Plan` of a lab, the clean markers' ``names`` and the trial's own
    ``marker_names``; refused in one line naming a point the chains read that neither holds."""
    k = config.kinetics
    assert k is not None
    chain_list = chains(k, config)
    needed: list[str] = []
    for chain in chain_list:
        for seg in chain.segments:
            needed += [*seg.proximal, *seg.distal, *config.body(seg.body).frame]
        needed += list(config.body(chain.pelvis).frame)
    needed = list(dict.fromkeys(needed))
    pos = {m: i for i, m in enumerate(names)}
    raw = {m: i for i, m in enumerate(marker_names)}
    for m in needed:
        if m not in pos and m not in raw:
            raise KineticsError(f"{where}: kinetics: point {m!r} is not in the trial")
    index = {m: i for i, m in enumerate(needed)}
    mine = [m for m in needed if m in pos]
    others = [m for m in needed if m not in pos]
    segs = [seg for chain in chain_list for seg in chain.segments]     # foot, shank, thigh
    bodies = list(dict.fromkeys([seg.body for seg in segs]
                                + [chain.pelvis for chain in chain_list]))
    joints = tuple(j for chain in chain_list for j in chain.joints)

    def intp(values: list[int]) -> np.ndarray:
        return np.array(values, dtype=np.intp)

    frames = [config.body(b).frame for b in bodies]
    if any(m not in pos for f in frames for m in f):     # a body's markers are always clean
        raise KineticsError(f"{where}: kinetics: a body's frame marker is not a clean marker")
    # unfiltered, the passes read the clean markers where they are, the trial's own after them
    at = {m: pos[m] for m in mine} | {m: len(names) + j for j, m in enumerate(others)}
    tables = {}
    for female in (False, True):
        info = {"sex": "female" if female else "male"}
        rows = [DE_LEVA_1996[table_row(seg.table, info)] for seg in segs]
        tables[female] = np.array([[r.mass, r.com, *r.radii] for r in rows])
    return _Plan(
        tuple(chain_list), tuple(c.side for c in chain_list),
        intp([pos[m] for m in mine]), intp([index[m] for m in mine]),
        intp([raw[m] for m in others]), intp([index[m] for m in others]),
        _Places.of(index, chain_list, segs, frames), _Places.of(at, chain_list, segs, frames),
        intp([bodies.index(seg.body) for seg in segs]),
        intp([bodies.index(b) for chain in chain_list
              for b in (chain.segments[1].body, chain.segments[2].body, chain.pelvis)]),
        kernels.MomentAxes(RESOLUTIONS.index(k.resolution), component_axes(config.convention),
                           np.array([j.signs for j in joints], dtype=np.float64)),
        joints, tables)


_PLANS: dict[tuple, tuple[LabConfig, _Plan]] = {}
PLANS_KEPT = 32


def _plan(config: LabConfig, names: tuple[str, ...], trial: Trial, where: str) -> _Plan:
    """The :class:`_Plan` of a lab and layout, from those kept (keyed by the lab's identity: a
    lab file is read once per batch) or made."""
    key = (id(config), names, trial.marker_names)
    kept = _PLANS.get(key)
    if kept is not None and kept[0] is config:
        return kept[1]
    plan = _make_plan(config, names, trial.marker_names,
                      f"{where}: sheet {trial.name!r}")
    if len(_PLANS) >= PLANS_KEPT:
        _PLANS.clear()
    _PLANS[key] = (config, plan)
    return plan


class TrialPlates:
    """What a trial's plates say before any dynamics: the markers the kinetics read (filtered),
    each plate per frame, the contacts judged and each foot's load. Made once per trial and
    shared by the gait events and the inverse dynamics."""

    def __init__(self, trial: Trial, clean: np.ndarray, names: tuple[str, ...],
                 config: LabConfig, *, where: str, max_gap_s: float) -> None:
        k = config.kinetics
        assert k is not None
        if trial.plate_errors:
            raise KineticsError(f"kinetics: {trial.plate_errors[0]}")
        self.trial, self.config, self.k, self.where = trial, config, k, where
        self.n = n = len(trial.frame)
        self.rate = sample_rate_hz(trial.time_s)
        self.plates = _frame_plates(trial, k, n, self.rate)
        plan = self.plan = _plan(config, names, trial, where)
        self._gather(np.ascontiguousarray(clean, dtype=np.float64), max_gap_s)
        feet = {}
        for chain, (ends, counts) in zip(plan.chains, self._at.feet):
            feet[chain.side] = points = np.empty((n, len(counts), 3))
            kernels.group_means(self._points, self._extra, ends, counts, 1.0, points)
        self.up, refused = lab_vertical(k, trial, list(feet.values()))
        by_hand = dict(k.assign).get(trial.name)
        hand = dict(enumerate(by_hand)) if by_hand else None
        weights = gradient_weights(trial.time_s)
        speeds = {side: point_speeds(p, trial.time_s, weights=weights)
                  for side, p in feet.items()}
        normals = [fp.measured @ self.up for fp in self.plates]   # each plate's, measured
        contacts = assign_contacts([fp.plate.geometry for fp in self.plates], normals, feet,
                                   trial.time_s, up=self.up, threshold_n=k.threshold_n,
                                   height_mm=k.contact_height_mm,
                                   speed_mm_s=k.contact_speed_mm_s, by_hand=hand,
                                   refused=refused, speeds=speeds)
        self.chains, self.sides = plan.chains, plan.sides
        self.ground = np.zeros((n, len(self.sides), 3, 3))    # each foot's, N, mm, N mm
        self.loads, self.contacts = foot_loads(
            contacts, [fp.force for fp in self.plates], [fp.cop for fp in self.plates],
            [fp.free for fp in self.plates], self.sides, n, up=self.up, out=self.ground)
        self.unknown = self._unknown(feet, speeds, normals, refused)

    def _unknown(self, feet: dict[str, np.ndarray], speeds: dict[str, np.ndarray],
                 normals: list[np.ndarray], refused: dict[int, str]) -> dict[str, np.ndarray]:
        """Each side's frames ``(n,)`` whose foot's load is unknown: it stands on the floor
        (low and slow, :func:`.contacts.standing`) but bears no load a plate measured, and is
        not over a plate that measures it bears none; off the plates, or on a plate whose
        contact is left out. Its side's kinetics there are blank, never a swing's."""
        k, up = self.k, self.up
        read = [j for j in range(len(self.plates)) if j not in refused] or \
            list(range(len(self.plates)))
        floor = float(np.mean([self.plates[j].plate.geometry.centre @ up for j in read]))
        out = {}
        for side in self.sides:
            points = feet[side]
            unknown = standing(points, speeds[side], up, floor, height_mm=k.contact_height_mm,
                               speed_mm_s=k.contact_speed_mm_s) & ~self.loads[side].loaded
            for j in read:
                unknown &= ~over_unloaded(points, self.plates[j].plate.geometry, up, normals[j],
                                          threshold_n=k.threshold_n,
                                          height_mm=k.contact_height_mm)
            out[side] = unknown
        return out

    def _gather(self, clean: np.ndarray, max_gap_s: float) -> None:
        """Every point the chains read (the segments' ends and their bodies' frame markers),
        those of no body (the trial's own markers) gap-filled. Filtered by the kinetics
        low-pass, all of them side by side in one ``(n, P, 3)`` array; unfiltered, the clean
        markers where they are and the trial's own in a second array, where the passes read
        them (:class:`_Places`)."""
        plan = self.plan
        cut = self.k.cutoff_hz
        problem = cutoff_problem(cut, self.rate)
        filtered = problem is None
        self.unfiltered = [] if filtered else [f"markers: {problem} of the frames"]
        self.unfiltered += [f"force plate {fp.plate.number}: {why} of its samples"
                            for fp in self.plates
                            if (why := cutoff_problem(cut, fp.plate.rate_hz)) is not None]
        own = np.empty((self.n, len(plan.stacked.index) if filtered else len(plan.raw_take), 3))
        into = plan.raw_into if filtered else np.arange(len(plan.raw_take))
        markers = np.ascontiguousarray(self.trial.markers, dtype=np.float64)
        if len(plan.raw_take) and kernels.gather_clean(markers, plan.raw_take, own, into):
            filled = fill_gaps(markers[:, plan.raw_take], self.trial.time_s, max_gap_s=max_gap_s)
            kernels.gather_points(filled, np.arange(len(plan.raw_take)), own, into)
        if filtered:
            kernels.gather_points(clean, plan.take, own, plan.into)
            self._points, self._extra = lowpass(own, self.rate, cutoff_hz=cut), NO_POINTS
            self._at = plan.stacked
        else:
            self._points, self._extra, self._at = clean, own, plan.direct

    def point(self, name: str) -> np.ndarray:
        """Point ``name`` ``(n, 3)`` mm as the kinetics read it (gap-filled, filtered)."""
        i, first = self._at.index[name], self._points.shape[1]
        return self._points[:, i] if i < first else self._extra[:, i - first]

    def events(self) -> list[GaitEvent]:
        """A foot strike and a foot off for each contact applied to a foot (source
        ``force_plate``): where the plate's measured normal force last rises through
        ``kinetics.event_threshold_n`` before the contact, and first falls through it after,
        within :data:`EVENT_REACH_S` of the contact's edges; its time interpolated between the
        two analog samples around the crossing, its row the frame nearest that time."""
        out = []
        t = self.trial.time_s
        for c in self.contacts:
            if c.side is None:
                continue
            plate = self.trial.plates[c.plate]
            normal = np.abs(plate.force @ self.up)              # as measured
            spf, rate = plate.samples_per_frame, plate.rate_hz
            reach = int(EVENT_REACH_S * rate)
            thr = self.k.event_threshold_n
            for kind, row in ((FOOT_STRIKE, c.start), (FOOT_OFF, c.end)):
                if not 0 < row < self.n:            # a contact cut by the trial (by hand)
                    continue
                if kind == FOOT_STRIKE:
                    edge = row * spf                # the first loaded frame's sample
                    sample = _crossing(normal, max(0, edge - reach), edge, thr, rising=True)
                else:
                    edge = (row - 1) * spf          # the last loaded frame's sample
                    sample = _crossing(normal, edge, min(len(normal) - 1, edge + reach), thr,
                                       rising=False)
                if sample is None:
                    sample = float(edge)
                when = t[0] + sample / rate
                i = int(np.clip(np.rint((when - t[0]) * self.rate), 0, self.n - 1))
                out.append(GaitEvent(c.side, kind, i, float(when), FORCE_PLATE))
        return sorted(out, key=lambda e: (e.time_s, e.side, e.event))

    def dynamics(self, info: dict) -> KineticsResult:
        """The joint moments and powers of each side (see the module's doc), every side,
        segment and body at once: the bodies' rotations and their derivatives in one pass
        each, Newton-Euler over both legs in one compiled pass."""
        trial = self.trial
        if not any(c.side for c in self.contacts):
            raise KineticsError(f"{self.where}: sheet {trial.name!r}: kinetics: no valid contact ("
                                + ("; ".join(f"plate {trial.plates[c.plate].number} frames "
                                             f"{int(trial.frame[c.start])}-"
                                             f"{int(trial.frame[c.end - 1])}: {c.reason}"
                                             for c in self.contacts) or "no plate is loaded")
                                + ")")
        mass = body_mass(info, self.where)
        plan, n = self.plan, self.n
        table = plan.tables[_female(info)] * np.array([mass, 1.0, 1.0, 1.0, 1.0])
        nq = len(plan.joints)
        moment, power = np.empty((n, nq, 3)), np.empty((n, nq))
        at = self._at
        kernels.leg_kinetics(
            kernels.Samples(np.ascontiguousarray(trial.time_s, dtype=np.float64), self._points,
                            self._extra),
            kernels.Legs(at.ends, at.counts, at.frames, plan.body, plan.above, table),
            self.ground, -G * self.up, mass, plan.axes, kernels.LegLoads(moment, power))
        result = KineticsResult(contacts=self.contacts, sides=self.sides,
                                unfiltered=list(self.unfiltered))
        for i, j in enumerate(plan.joints):
            result.moments[j.name] = moment[:, i]
            result.powers[j.name] = power[:, i]
            result.joint_sides[j.name] = self.chains[i // 3].side
        grf, cop = np.empty((n, len(self.sides), 3)), np.empty((n, len(self.sides), 3))
        kernels.foot_results(self.ground,
                             np.column_stack([self.loads[side].loaded for side in self.sides]),
                             mass, grf, cop)
        for i, side in enumerate(self.sides):
            grf[self.unknown[side], i] = np.nan
            result.grf[side], result.cop[side] = grf[:, i], cop[:, i]
        for j in result.moments:
            unknown = self.unknown[result.joint_sides[j]]
            result.moments[j][unknown] = np.nan
            result.powers[j][unknown] = np.nan
        return result


def _crossing(normal: np.ndarray, lo: int, hi: int, threshold: float, *, rising: bool
              ) -> float | None:
    """The fractional analog sample in ``[lo, hi]`` where ``normal`` crosses ``threshold``:
    the last rising crossing (a strike, searched back from the contact), or the first falling
    one (an off, searched on from it); None if there is none."""
    seg = normal[lo:hi + 1]
    above = seg >= threshold
    steps = np.flatnonzero(above[1:] & ~above[:-1]) if rising else \
        np.flatnonzero(above[:-1] & ~above[1:])
    if not len(steps):
        return None
    j = int(steps[-1] if rising else steps[0])
    a, b = seg[j], seg[j + 1]
    return lo + j + (threshold - a) / (b - a)


def kinetic_plates(trial: Trial, clean: np.ndarray, names: tuple[str, ...], config: LabConfig, *,
                 where: str, max_gap_s: float) -> TrialPlates | None:
    """A trial's :class:`TrialPlates`, or None for a trial without plates or a lab without
    kinetics."""
    if config.kinetics is None or (not trial.plates and not trial.plate_errors):
        return None
    return TrialPlates(trial, clean, names, config, where=where, max_gap_s=max_gap_s)


def kinetic_cycles(kin: KineticsResult, gait, time_s: np.ndarray) -> None:
    """The gait cycles whose stance is a contact applied to their foot (the contact begins
    within a frame of the cycle's foot strike and ends before its next), and their moment and
    power curves over the cycle, each joint on its own side's cycles (NaN on the other's)."""
    from ..numerics.gait import normalise_cycle

    joints = list(kin.moments)
    values = np.concatenate([np.stack([kin.moments[j] for j in joints], axis=1),
                             np.stack([kin.powers[j] for j in joints], axis=1)[:, :, None]],
                            axis=2)                                       # (n, J, 4)
    curves = []
    for c in gait.cycles:
        if not any(k.side == c.side and abs(k.start - c.start) <= 1 and k.end <= c.end
                   for k in kin.contacts):
            continue
        curve = normalise_cycle(time_s, values, c)
        for j, joint in enumerate(joints):
            if kin.joint_sides.get(joint) != c.side:
                curve[:, j] = np.nan
        curves.append(curve)
    kin.cycle_curves = np.stack(curves) if curves else np.empty((0, 101, len(joints), 4))


def contact_warnings(contacts: list[Contact], trial: Trial) -> list[str]:
    """One warning per contact left out: trial, plate, frames and reason."""
    return [f"trial {trial.name!r}: force plate {trial.plates[c.plate].number}, frames "
            f"{int(trial.frame[c.start])}-{int(trial.frame[c.end - 1])}: {c.reason}; its load is "
            f"left out of the kinetics" for c in contacts if c.side is None]

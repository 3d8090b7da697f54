"""One trial's kinetics (docs/kinetics.md): its plates per frame, the contacts assigned to the
feet, and each leg's joint moments and powers by inverse dynamics, normalised by body mass.

A trial without plates has no kinetics and nothing is said; a trial with plates whose kinetics
cannot be computed (no body mass, no valid contact, a plate that could not be read, a segment
point the trial lacks) raises :class:`KineticsError`, one line, and its angles still stand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import COMPONENTS, CONVENTIONS, Kinetics, LabConfig
from ..errors import MocapError
from ..numerics.contacts import Contact, assign_contacts, foot_loads
from ..numerics.dynamics import DE_LEVA_1996, G, SegmentMotion, angular_velocity, inertia_tensor, leg_dynamics
from ..numerics.plates import centre_of_pressure, frame_samples
from ..numerics.preprocess import fill_gaps
from ..numerics.rigid import technical_frame
from ..numerics.signal import derivatives, lowpass, sample_rate_hz
from ..records import Trial

JOINT_ORDER = ("ankle", "knee", "hip")
AXIS = {"x": 0, "y": 1, "z": 2}
UP = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1),
      "-z": (0, 0, -1)}


class KineticsError(MocapError, ValueError):
    """A trial's kinetics cannot be computed; the message says why in one line."""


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
class Chain:
    """One side's chain, foot first: each segment with the lab joint that moves its body."""

    side: str
    segments: tuple          # config.Segment, foot, shank, thigh
    joints: tuple            # config.Joint, ankle, knee, hip
    pelvis: str              # the top joint's reference body


def chains(k: Kinetics, config: LabConfig) -> list[Chain]:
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
        out.append(Chain(side, tuple(segs), tuple(joints), joints[-1].reference))
    return out


def table_row(table: str, info: dict) -> str:
    """The de Leva row of a segment's ``table`` (``foot`` by the subject's sex)."""
    if table in DE_LEVA_1996:
        return table
    sex = str(info.get("sex", "")).strip().lower()
    return f"{'female' if sex in ('f', 'female', 'w') else 'male'}_{table}"


def body_mass(info: dict, where: str) -> float:
    mass = info.get("mass_kg")
    try:
        mass = float(mass)
    except (TypeError, ValueError):
        raise KineticsError(f"{where}: kinetics: the subject has no body mass (subject info "
                            f"mass_kg)") from None
    if not 10.0 <= mass <= 400.0:
        raise KineticsError(f"{where}: kinetics: body mass {mass:g} kg (subject info mass_kg) "
                            f"is not a person's (10 to 400 kg)")
    return mass


def lab_up(k: Kinetics, trial: Trial, feet_points: np.ndarray) -> np.ndarray:
    """The lab's vertical: the lab file's, or the plates' normal on the side the feet are."""
    if k.up != "auto":
        return np.array(UP[k.up], dtype=float)
    normal = np.mean([p.geometry.axes[:, 2] for p in trial.plates], axis=0)
    normal /= np.linalg.norm(normal)
    centre = np.mean([p.geometry.centre for p in trial.plates], axis=0)
    above = np.nanmean((feet_points.reshape(-1, 3) - centre) @ normal)
    return normal if not above < 0 else -normal


def _frame_plates(trial: Trial, k: Kinetics, n: int):
    """Each plate's force, moment, centre of pressure and free moment per frame, after the
    kinetics low-pass at the analog rate."""
    out = []
    for p in trial.plates:
        rate = p.rate_hz
        both = np.column_stack([p.force, p.moment])
        if k.cutoff_hz < rate / 2.5:
            both = lowpass(both, rate, cutoff_hz=k.cutoff_hz)
        frames = frame_samples(both, p.samples_per_frame)[:n]
        if len(frames) < n:
            raise KineticsError(f"kinetics: force plate {p.number} holds {len(frames)} frames "
                                f"of the trial's {n}")
        cop, free = centre_of_pressure(p.geometry, frames[:, :3], frames[:, 3:],
                                       threshold_n=k.threshold_n)
        out.append((p, frames[:, :3], cop, free))
    return out


def _resolve(moment: np.ndarray, r_ref: np.ndarray, r_body: np.ndarray, convention: str,
             resolution: str, signs: tuple[float, float, float]) -> np.ndarray:
    """A joint moment's components (flexion, abduction, rotation) along the joint's axes as
    the angle convention names them (paper: x flexion, z abduction, y rotation; Cardan abc: a,
    b, c), in the distal body's frame, the proximal body's, or the joint's own axes (the
    reference's first, the floating one, the body's third)."""
    seq = "xzy" if convention == "paper" else convention.split(":", 1)[1]
    ia, ib, ic = (AXIS[a] for a in seq)
    if resolution == "joint":
        e1, e3 = r_ref[:, :, ia], r_body[:, :, ic]
        e2 = np.cross(e3, e1)
        e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
        axes = (e1, e2, e3)
    else:
        frame = r_body if resolution == "distal" else r_ref
        axes = (frame[:, :, ia], frame[:, :, ib], frame[:, :, ic])
    comps = np.column_stack([np.einsum("ni,ni->n", moment, e) for e in axes])
    return comps * np.asarray(signs)


def trial_kinetics(trial: Trial, clean: np.ndarray, names: tuple[str, ...], config: LabConfig,
                   info: dict, *, where: str, max_gap_s: float) -> KineticsResult | None:
    """The trial's kinetics, or None for a trial without plates (see the module's doc)."""
    k = config.kinetics
    if k is None or (not trial.plates and not trial.plate_errors):
        return None
    if trial.plate_errors:
        raise KineticsError(f"kinetics: {trial.plate_errors[0]}")
    mass = body_mass(info, where)
    assert config.convention in CONVENTIONS
    n = len(trial.frame)
    rate = sample_rate_hz(trial.time_s)
    pos = {m: i for i, m in enumerate(names)}
    cache: dict[str, np.ndarray] = {}

    def point(m: str) -> np.ndarray:
        if m not in cache:
            if m in pos:
                raw = clean[:, pos[m]]
            elif m in trial.marker_names:
                raw = fill_gaps(trial.select((m,)), trial.time_s, max_gap_s=max_gap_s)[:, 0]
            else:
                raise KineticsError(f"{where}: sheet {trial.name!r}: kinetics: point {m!r} is "
                                    f"not in the trial")
            cache[m] = lowpass(raw, rate, cutoff_hz=k.cutoff_hz) if k.cutoff_hz < rate / 2.5 \
                else raw
        return cache[m]

    def mean_point(ms: tuple[str, ...]) -> np.ndarray:
        return np.mean([point(m) for m in ms], axis=0)

    rotations: dict[str, np.ndarray] = {}

    def rotation(body: str) -> np.ndarray:
        if body not in rotations:
            b = config.body(body)
            rotations[body] = technical_frame(*(point(m) for m in b.frame))
        return rotations[body]

    plates = _frame_plates(trial, k, n)
    sides_chains = chains(k, config)
    feet = {c.side: np.stack([mean_point(c.segments[0].proximal), mean_point(c.segments[0].distal),
                              mean_point(c.segments[1].distal)], axis=1)
            for c in sides_chains}
    up = lab_up(k, trial, np.concatenate(list(feet.values()), axis=1))
    by_hand = dict(k.assign).get(trial.name)
    hand = {i: s for i, s in enumerate(by_hand)} if by_hand else None
    contacts = assign_contacts([p.geometry for p, *_ in plates],
                               [f @ up for _, f, _, _ in plates], feet, trial.time_s, up=up,
                               threshold_n=k.threshold_n, height_mm=k.contact_height_mm,
                               speed_mm_s=k.contact_speed_mm_s, by_hand=hand)
    sides = tuple(c.side for c in sides_chains)
    loads, contacts = foot_loads(contacts, [f for _, f, _, _ in plates],
                                 [c for _, _, c, _ in plates], [t for *_, t in plates], sides, n,
                                 up=up)
    if not any(c.side for c in contacts):
        raise KineticsError(f"{where}: sheet {trial.name!r}: kinetics: no valid contact (" + (
            "; ".join(f"plate {trial.plates[c.plate].number} frames {int(trial.frame[c.start])}-"
                      f"{int(trial.frame[c.end - 1])}: {c.reason}" for c in contacts)
            or "no plate is loaded") + ")")
    gravity = -G * up
    result = KineticsResult(contacts=contacts, sides=sides)
    pelvis_cache: dict[str, np.ndarray] = {}
    for chain in sides_chains:
        motions = []
        for seg in chain.segments:
            prox, dist = mean_point(seg.proximal) / 1000.0, mean_point(seg.distal) / 1000.0
            axis = prox - dist
            length = np.linalg.norm(axis, axis=1)
            params = DE_LEVA_1996[table_row(seg.table, info)]
            m = params.mass * mass
            com = prox + params.com * (dist - prox)
            _, com_acc = derivatives(com, trial.time_s)
            omega, alpha = angular_velocity(rotation(seg.body), trial.time_s)
            inertia = inertia_tensor(m, length, params.radii, axis / length[:, None])
            motions.append((seg, SegmentMotion(m, com, com_acc, inertia, omega, alpha, prox,
                                               dist)))
        (foot_seg, foot), (_, shank), (_, thigh) = motions
        # the joints are where the segments meet: ankle at the shank's distal end, knee at the
        # thigh's, hip at the thigh's proximal end
        foot = SegmentMotion(foot.mass, foot.com, foot.com_acceleration, foot.inertia, foot.omega,
                             foot.alpha, shank.distal, shank.distal)
        shank = SegmentMotion(shank.mass, shank.com, shank.com_acceleration, shank.inertia,
                              shank.omega, shank.alpha, thigh.distal, shank.distal)
        if chain.pelvis not in pelvis_cache:
            pelvis_cache[chain.pelvis] = angular_velocity(rotation(chain.pelvis), trial.time_s)[0]
        load = loads[chain.side]
        out = leg_dynamics(foot, shank, thigh, load.force, load.cop / 1000.0,
                           load.free_moment / 1000.0, pelvis_cache[chain.pelvis], gravity=gravity)
        for name, joint in zip(JOINT_ORDER, chain.joints):
            comps = _resolve(out[name].moment, rotation(joint.reference), rotation(joint.moving),
                             config.convention, k.resolution, joint.signs)
            result.moments[joint.name] = comps / mass
            result.powers[joint.name] = out[name].power / mass
        result.grf[chain.side] = load.force / mass
        cop = load.cop.copy()
        cop[~load.loaded] = np.nan
        result.cop[chain.side] = cop
    return result


def contact_warnings(result: KineticsResult, trial: Trial) -> list[str]:
    """One warning per contact left out: trial, plate, frames and reason."""
    return [f"trial {trial.name!r}: force plate {trial.plates[c.plate].number}, frames "
            f"{int(trial.frame[c.start])}-{int(trial.frame[c.end - 1])}: {c.reason}; its load is "
            f"left out of the kinetics" for c in result.contacts if c.side is None]

"""Lab configuration: marker sets, rigid bodies, joints and processing settings, read from TOML.

The paper's lab ships as ``processing/labs/paper.toml`` and is the default. A lab file that
defines no ``[bodies]`` keeps the default marker set (bodies, virtual markers, joints, anthropometry)
and changes only the settings it names; a file that defines bodies must define its joints too. Every
error names the file and the key at fault.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, get_type_hints

from mocaplab.shared.errors import ConfigError
from mocaplab.shared.names import TRIAL_NAME_RULE, TRIAL_TYPE_RULE, is_trial_name, is_trial_type

CARDAN_SEQUENCES = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")
CONVENTIONS = ("paper",) + tuple(f"cardan:{s}" for s in CARDAN_SEQUENCES)
COMPONENTS = ("flexion", "abduction", "rotation")
DERIVATIVE_METHODS = ("spline", "central")
MAX_GAP_S = 60.0          # preprocessing.max_gap_s: from 0 (no spline fill) to a minute
MAX_FILTER_ORDER = 12     # filter.order: even, 2 to 12 (beyond, the filter pads more than trials hold)
NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}")
DEFAULT_LAB = "paper.toml"


MIN_CUTOFF_HZ = 0.01   # a filter's lowest cut-off: a 100 s period, far below any movement
MAX_LAB_NAME = 64
RESOLUTIONS = ("distal", "proximal", "joint")
GAIT_EVENTS = ("file", "detect")
AXIS_CHOICES = ("+x", "-x", "+y", "-y", "+z", "-z")
UP_AXES = ("auto",) + AXIS_CHOICES
GAIT_SIDES = ("L", "R")


@dataclass(frozen=True)
class Rule:
    """What a lab-file setting takes, declared beside its field (:func:`setting`) and checked by
    the one loader (:func:`read_settings`): a number's range (``low_open``: above ``low``, not
    at it), a word's choices, an even whole number, a name's pattern, a vector's bound."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    choices: tuple[str, ...] = ()
    even: bool = False
    pattern: re.Pattern | None = None
    what: str = ""                       # what a value matching ``pattern`` is, for the error
    bound: float = 1000.0                # a vector's components, within +-bound


def setting(default: Any, **rule: Any) -> Any:
    """A lab-file setting: its default and its :class:`Rule`, declared once on the field."""
    return field(default=default, metadata={"rule": Rule(**rule)})


@dataclass(frozen=True)
class Body:
    """A rigid body (marker cluster): its markers and the three that build its technical frame."""

    name: str
    markers: tuple[str, ...]
    frame: tuple[str, str, str]


@dataclass(frozen=True)
class Joint:
    """``moving`` relative to ``reference``; ``signs`` multiply (flexion, abduction, rotation)."""

    name: str
    reference: str
    moving: str
    signs: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Side:
    """The landmarks of one leg used for the anatomical parameters (docs/kinematics.md section 3)."""

    name: str
    thigh: str
    greater_trochanter: str
    lateral_knee: str
    medial_knee: str
    lateral_ankle: str
    medial_ankle: str
    hip_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Anthropometry:
    static_trial: str = "static"
    pelvis_width: tuple[str, str] | None = None
    sides: tuple[Side, ...] = ()


@dataclass(frozen=True)
class Preprocessing:
    """``[preprocessing]``: gap filling and error points."""

    max_gap_s: float = setting(0.2, low=0.0, high=MAX_GAP_S)
    rigidity_tol_mm: float = setting(5.0, low=0.001, high=1000.0)
    error_points: bool = setting(True)


@dataclass(frozen=True)
class Filter:
    """``[filter]``: the zero-lag low-pass on marker coordinates; a trial whose frame rate is
    too low for the cut-off is left unfiltered, and says so (numerics.signal.cutoff_problem)."""

    enabled: bool = setting(False)
    cutoff_hz: float = setting(6.0, low=MIN_CUTOFF_HZ, high=1000.0)
    order: int = setting(4, low=2, high=MAX_FILTER_ORDER, even=True)


@dataclass(frozen=True)
class Derivatives:
    """``[derivatives]``: how angles are differentiated."""

    method: str = setting("spline", choices=DERIVATIVE_METHODS)


@dataclass(frozen=True)
class Limits:
    """``[limits]``: the largest workbook read or written."""

    max_workbook_mb: float = setting(500.0, low=1.0, high=100_000.0)


@dataclass(frozen=True)
class Pointer:
    """The digitising pointer: its tool name, its tip in the tool's frame (mm), and the still
    window a capture is averaged over, refused if the tip moves more than the tolerance."""

    name: str = setting("Pointer", pattern=NAME_RE, what="a valid tool name")
    tip_mm: tuple[float, float, float] = setting((0.0, -150.0, 0.0))
    still_s: float = setting(0.5, low=0.01, high=10.0)
    tolerance_mm: float = setting(1.0, low=0.001, high=100.0)
    # a capture closer to another landmark of its body is refused, and one farther from its
    # body's origin
    min_separation_mm: float = setting(10.0, low=0.0, high=1000.0)
    max_reach_mm: float = setting(1000.0, low=1.0, high=5000.0)


@dataclass(frozen=True)
class TrialProtocol:
    """The lab file's ``[session]``: the trials a subject goes through, in order, as
    ``(trial type, count)`` steps (docs/live.md, "Session protocol")."""

    steps: tuple[tuple[str, int], ...] = ()

    def names(self, static_trial: str) -> tuple[str, ...]:
        """Every trial name of the protocol, in order: a type's trials numbered ``01``,
        ``02``...; the lab's static trial, once, named as it is (``static``)."""
        out: list[str] = []
        for kind, count in self.steps:
            if kind == static_trial and count == 1:
                out.append(kind)
            else:
                out += [f"{kind}{k:02d}" for k in range(1, count + 1)]
        return tuple(out)


@dataclass(frozen=True)
class Gait:
    """The lab file's ``[gait]`` section: which trials are gait, where their events come from,
    and the points event detection reads (docs/gait.md)."""

    trial_types: tuple[str, ...] = ("gait",)
    # "file" (the trial's own, else detect) or "detect"
    events: str = setting("file", choices=GAIT_EVENTS)
    heel: tuple[tuple[str, str], ...] = (("L", "LHEE"), ("R", "RHEE"))
    toe: tuple[tuple[str, str], ...] = (("L", "LTOE"), ("R", "RTOE"))
    pelvis: tuple[str, ...] = ("LASI", "RASI", "LPSI", "RPSI")   # markers, or one body's name
    # segment angles against the lab and the progression (docs/gait.md): the lab's vertical,
    # the pelvis body, each side's foot body and the foot body's forward axis
    vertical: str = setting("+y", choices=AXIS_CHOICES)
    pelvis_body: str | None = None
    feet: tuple[tuple[str, str], ...] = ()
    foot_forward: str = setting("-z", choices=AXIS_CHOICES)

    def analyses(self, trial_type: str) -> bool:
        """Whether trials of ``trial_type`` are gait trials of this lab (``trial_types``, any
        case)."""
        return trial_type.lower() in {t.lower() for t in self.trial_types}

    def segment_variables(self) -> tuple[str, ...]:
        """The segment angles' curve names, in their order."""
        out: tuple[str, ...] = ()
        if self.pelvis_body:
            out += tuple(f"Pelvis_{a}" for a in PELVIS_ANGLES)
        return out + tuple(f"{side}Foot_progression" for side, _ in self.feet)


@dataclass(frozen=True)
class Segment:
    """A segment of the kinetics chain (docs/kinetics.md): the body that carries it, its ends
    as the anthropometric table defines them (each the mean of its points: markers or virtual
    markers), and the table's row."""

    name: str
    body: str
    proximal: tuple[str, ...]
    distal: tuple[str, ...]
    table: str


@dataclass(frozen=True)
class Kinetics:
    """The lab file's ``[kinetics]`` section: the segments, each side's foot, the contact
    rule, the filter of markers and forces, and the frame moments are resolved in."""

    segments: tuple[Segment, ...]
    feet: tuple[tuple[str, str], ...]          # (side, foot segment)
    threshold_n: float = setting(20.0, low=1.0, high=1000.0)
    event_threshold_n: float = setting(10.0, low=0.1, high=1000.0)
    contact_height_mm: float = setting(80.0, low=1.0, high=1000.0)
    contact_speed_mm_s: float = setting(500.0, low=1.0, high=10_000.0)
    cutoff_hz: float = setting(6.0, low=MIN_CUTOFF_HZ, high=1000.0)
    resolution: str = setting("distal", choices=RESOLUTIONS)
    up: str = setting("auto", choices=UP_AXES)
    assign: tuple[tuple[str, tuple[str, ...]], ...] = ()   # (trial, side per plate)

    def segment(self, name: str) -> Segment:
        return next(s for s in self.segments if s.name == name)


# the rows of the segment table (numerics.dynamics.DE_LEVA_1996 holds their numbers)
SEGMENT_ROWS = ("male_thigh", "male_shank", "male_foot", "female_thigh", "female_shank",
                "female_foot")
PELVIS_ANGLES = ("tilt", "obliquity", "rotation")


@dataclass(frozen=True)
class LabConfig:
    """A whole lab: what is measured and how it is processed."""

    name: str
    bodies: tuple[Body, ...]
    virtual_markers: dict[str, str]
    joints: tuple[Joint, ...]
    convention: str = "paper"
    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    filter: Filter = field(default_factory=Filter)
    derivatives: Derivatives = field(default_factory=Derivatives)
    limits: Limits = field(default_factory=Limits)
    anthropometry: Anthropometry = field(default_factory=Anthropometry)
    pointer: Pointer = field(default_factory=Pointer)
    gait: Gait | None = None                     # None: no gait analysis
    kinetics: Kinetics | None = None             # None: no kinetics
    session: TrialProtocol = field(default_factory=TrialProtocol)   # no steps: no protocol
    source: str = "<built-in>"

    @property
    def body_markers(self) -> tuple[str, ...]:
        """Markers of the rigid bodies, in configuration order."""
        return tuple(m for b in self.bodies for m in b.markers)

    @property
    def marker_names(self) -> tuple[str, ...]:
        """Every marker a trial may hold: body markers, then virtual markers."""
        return self.body_markers + tuple(self.virtual_markers)

    @property
    def point_names(self) -> tuple[str, ...]:
        """The points the lab reads that are neither body nor virtual markers (a gait lab's heel
        and toe markers, the kinetics chain's points): recorded from a tracker that names them
        (QTM's labelled markers)."""
        names: list[str] = []
        if self.gait is not None:
            names += [m for _, m in self.gait.heel + self.gait.toe] + list(self.gait.pelvis)
        if self.kinetics is not None:
            names += [m for s in self.kinetics.segments for m in s.proximal + s.distal]
        known = set(self.marker_names) | {b.name for b in self.bodies}
        return tuple(dict.fromkeys(n for n in names if n not in known))

    @property
    def markers_by_body(self) -> dict[str, tuple[str, ...]]:
        """Each rigid body's name -> its markers, in the tracker's order."""
        return {b.name: b.markers for b in self.bodies}

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    def carried_markers(self, body: str) -> tuple[str, ...]:
        """Virtual markers carried by ``body``."""
        return tuple(v for v, b in self.virtual_markers.items() if b == body)

    def with_convention(self, convention: str) -> "LabConfig":
        return replace(self, convention=check_convention(convention, "convention"))


def check_convention(value: Any, key: str) -> str:
    if not isinstance(value, str) or value not in CONVENTIONS:
        raise ConfigError(f"{key}: {value!r} is not a convention; use one of {', '.join(CONVENTIONS)}")
    return value


class _TableReader:
    """Typed access to a TOML table, with errors that name the file and the dotted key."""

    def __init__(self, source: str, table: dict[str, Any], prefix: str = "") -> None:
        self.source = source
        self.table = table
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def fail(self, name: str, reason: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)}: {reason}")

    def get(self, name: str, kind: type | tuple[type, ...], default: Any) -> Any:
        self.used.add(name)
        if name not in self.table:
            return default
        value = self.table[name]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and kind is not bool:
            raise self.fail(name, f"expected {getattr(kind, '__name__', kind)}, got a boolean")
        if not isinstance(value, kind):
            kname = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise self.fail(name, f"expected {kname}, got {type(value).__name__} {value!r}")
        return value

    def number(self, name: str, default: float, low: float, high: float, *,
               low_open: bool = False) -> float:
        """A finite number in ``[low, high]`` (``(low, high]`` with ``low_open``): every number of
        a lab file has a documented range, and ``inf``, ``nan`` or a huge value is refused here,
        naming the key, rather than failing deep inside a batch."""
        value = self.get(name, float, default)
        low_ok = value > low if low_open else value >= low
        if not (math.isfinite(value) and low_ok and value <= high):
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
            raise self.fail(name, f"must be a finite number in {interval}, got {value!r}")
        return value

    def sub(self, name: str) -> "_TableReader":
        table = self.get(name, dict, {})
        return _TableReader(self.source, table, f"{self.key(name)}.")

    def names(self, name: str, count: int | None = None, default: Any = None) -> tuple[str, ...]:
        value = self.get(name, list, default)
        if value is None:
            raise self.fail(name, "is required")
        if count is not None and len(value) != count:
            raise self.fail(name, f"must list exactly {count} names, got {len(value)}")
        for v in value:
            if not isinstance(v, str) or not NAME_RE.fullmatch(v):
                raise self.fail(name, f"{v!r} is not a valid name (letter, then letters, digits, _)")
        return tuple(value)

    def vector(self, name: str, default: tuple[float, float, float], *,
               bound: float = 1000.0) -> tuple[float, float, float]:
        value = self.get(name, list, list(default))
        if len(value) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and abs(v) <= bound for v in value):
            raise self.fail(name, f"must be three finite numbers within +-{bound:g}, got "
                                  f"{value!r}")
        return tuple(float(v) for v in value)  # type: ignore[return-value]

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key" + (
                f" (known: {', '.join(sorted(self.used))})" if self.used else ""))


def read_settings(r: _TableReader, cls: type, base: Any) -> dict[str, Any]:
    """Every field of ``cls`` declared with a :func:`setting`, read from ``r`` by its type and
    checked by its rule; a key the file does not give keeps ``base``'s value. The one loader of
    the lab file's settings: each error names the file and the key."""
    hints = get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in fields(cls):
        rule: Rule | None = f.metadata.get("rule")
        if rule is None:
            continue                       # read by its section's own code (tables, lists)
        kind, current = hints[f.name], getattr(base, f.name)
        low = -math.inf if rule.low is None else rule.low
        high = math.inf if rule.high is None else rule.high
        if kind is float:
            value: Any = r.number(f.name, current, low, high, low_open=rule.low_open)
        elif kind is int:
            value = r.get(f.name, int, current)
            if not (low <= value <= high and (value % 2 == 0 or not rule.even)):
                even = "an even number" if rule.even else "a whole number"
                raise r.fail(f.name, f"must be {even} from {low:g} to {high:g}, got {value!r}")
        elif kind is bool:
            value = r.get(f.name, bool, current)
        elif kind is str:
            value = r.get(f.name, str, current)
            if rule.choices and value not in rule.choices:
                raise r.fail(f.name, f"{value!r} is not one of {', '.join(rule.choices)}")
            if rule.pattern is not None and not rule.pattern.fullmatch(value):
                raise r.fail(f.name, f"{value!r} is not {rule.what}")
        else:                              # a point or offset: three numbers
            value = r.vector(f.name, current, bound=rule.bound)
        out[f.name] = value
    return out


def read_section(r: _TableReader, key: str, cls: type, base: Any) -> Any:
    """The section ``[key]`` of settings only: ``base`` with what the file gives."""
    s_r = r.sub(key)
    out = replace(base, **read_settings(s_r, cls, base))
    s_r.finish()
    return out


def _settings(r: _TableReader, base: LabConfig) -> dict[str, Any]:
    convention = r.get("convention", str, base.convention)
    try:
        check_convention(convention, "convention")
    except ConfigError as exc:
        raise ConfigError(f"{r.source}: {exc}") from None
    return dict(convention=convention,
                preprocessing=read_section(r, "preprocessing", Preprocessing, base.preprocessing),
                filter=read_section(r, "filter", Filter, base.filter),
                derivatives=read_section(r, "derivatives", Derivatives, base.derivatives),
                limits=read_section(r, "limits", Limits, base.limits),
                pointer=read_section(r, "pointer", Pointer, base.pointer),
                gait=_gait(r, base.gait), session=_session(r, base.session))


def _points(reader: _TableReader, key: str) -> tuple[str, ...]:
    raw = reader.get(key, (list, str), None)
    if raw is None:
        raise reader.fail(key, "is required (a marker, or a list of markers whose mean it is)")
    names = (raw,) if isinstance(raw, str) else tuple(raw)
    if not names or len(names) > 8:
        raise reader.fail(key, "must name 1 to 8 markers")
    for m in names:
        if not isinstance(m, str) or not NAME_RE.fullmatch(m):
            raise reader.fail(key, f"{m!r} is not a valid marker name")
    return names


def _kinetics(r: _TableReader, base: Kinetics | None, bodies: tuple[Body, ...],
              joints: tuple[Joint, ...], gait: Gait | None) -> Kinetics | None:
    """``[kinetics]``; absent, the base lab's (None: no kinetics). Segment points may be
    markers of no body (a heel or toe marker of the trials, as ``[gait]``'s)."""
    if "kinetics" not in r.table:
        r.used.add("kinetics")
        return base
    k_r = r.sub("kinetics")
    default = base
    body_names = {b.name for b in bodies}
    segments: list[Segment] = []
    if "segments" in k_r.table or default is None:
        s_r = k_r.sub("segments")
        for name in list(s_r.table):
            if not NAME_RE.fullmatch(name):
                raise s_r.fail(name, "is not a valid segment name")
            g_r = s_r.sub(name)
            body = g_r.get("body", str, None)
            if body not in body_names:
                raise g_r.fail("body", f"body {body!r} is not defined in [bodies]")
            table = g_r.get("table", str, None)
            generic = {row.split("_", 1)[1] for row in SEGMENT_ROWS}
            if table not in SEGMENT_ROWS and table not in generic:
                raise g_r.fail("table", f"{table!r} is not a row of the table; use one of "
                                        f"{', '.join(sorted(generic))} (by the subject's sex) "
                                        f"or {', '.join(SEGMENT_ROWS)}")
            segments.append(Segment(name, body, _points(g_r, "proximal"),
                                    _points(g_r, "distal"), table))
            g_r.finish()
        if not segments:
            raise k_r.fail("segments", "kinetics needs at least one segment")
    else:
        k_r.used.add("segments")
        segments = list(default.segments)
    seg_names = {s.name for s in segments}
    feet_raw = k_r.get("feet", dict, None if default is None else dict(default.feet))
    if feet_raw is None:
        raise k_r.fail("feet", "is required (each side's foot segment, e.g. { L = \"LFoot\" })")
    feet = []
    for side, seg in feet_raw.items():
        if side not in GAIT_SIDES:
            raise k_r.fail("feet", f"side {side!r} is not one of {', '.join(GAIT_SIDES)}")
        if seg not in seg_names:
            raise k_r.fail("feet", f"foot segment {seg!r} is not in [kinetics.segments]")
        feet.append((side, seg))
    d = default or Kinetics((), ())
    assign = []
    a_r = k_r.sub("assign")
    for trial in list(a_r.table):
        sides = a_r.get(trial, list, None)
        if not is_trial_name(trial):
            raise a_r.fail(trial, f"is not a trial name ({TRIAL_NAME_RULE})")
        if not sides or any(s not in (*GAIT_SIDES, "none") for s in sides):
            raise a_r.fail(trial, "must list, per plate in the file's order, L, R or none")
        assign.append((trial, tuple(sides)))
    a_r.finish()
    out = replace(d, segments=tuple(segments), feet=tuple(feet), assign=tuple(assign),
                  **read_settings(k_r, Kinetics, d))
    k_r.finish()
    _check_chains(k_r, out, bodies, joints)
    return out


def _check_chains(k_r: _TableReader, k: Kinetics, bodies: tuple[Body, ...],
                  joints: tuple[Joint, ...]) -> None:
    """Each foot's chain must climb the lab's joints: a joint moves each segment's body, and
    its reference is the next segment's body (or, at the top, a body of no segment); the chain
    is three segments (foot, shank, thigh), each on a body of its own and of some length."""
    if not k.feet:
        raise k_r.fail("feet", "names no foot (each side's foot segment, e.g. { L = \"LFoot\" })")
    by_body: dict[str, Segment] = {}
    for one in k.segments:
        other = by_body.setdefault(one.body, one)
        if other is not one:
            raise k_r.fail("segments", f"segments {other.name!r} and {one.name!r} are both "
                                       f"carried by body {one.body!r}: each segment needs a body "
                                       f"of its own")
        if set(one.proximal) == set(one.distal):
            raise k_r.fail("segments", f"segment {one.name!r} runs from {list(one.proximal)} to "
                                       f"the same points: it has no length")
    for side, foot in k.feet:
        seg: Segment | None = k.segment(foot)
        seen = set()
        while seg is not None:
            if seg.name in seen:
                raise k_r.fail("segments", f"the chain from {foot!r} loops at {seg.name!r}")
            seen.add(seg.name)
            joint = next((j for j in joints if j.moving == seg.body), None)
            if joint is None:
                raise k_r.fail("segments", f"no joint of the lab moves body {seg.body!r} "
                                           f"(segment {seg.name!r}, side {side})")
            seg = by_body.get(joint.reference)
        if len(seen) != 3:
            raise k_r.fail("segments", f"the chain from {foot!r} (side {side}) has {len(seen)} "
                                       f"segment(s); the kinetics take three: foot, shank and "
                                       f"thigh, each moved by a joint of the lab")


MAX_SESSION_COUNT = 99   # a step's trials, numbered 01 to 99


def _session(r: _TableReader, base: TrialProtocol) -> TrialProtocol:
    """``[session]``; absent, the base lab's."""
    if "session" not in r.table:
        r.used.add("session")
        return base
    s_r = r.sub("session")
    raw = s_r.get("trials", list, None)
    if raw is None:
        raise s_r.fail("trials", "is required (a list of {type = ..., count = ...})")
    steps: list[tuple[str, int]] = []
    for i, item in enumerate(raw):
        where = f"trials[{i}]"
        if not isinstance(item, dict):
            raise s_r.fail(where, "must be a table such as { type = \"gait\", count = 5 }")
        t_r = _TableReader(s_r.source, item, f"{s_r.key(where)}.")
        kind = t_r.get("type", str, None)
        if not is_trial_type(kind):
            raise t_r.fail("type", f"{kind!r} is not a trial type ({TRIAL_TYPE_RULE})")
        count = t_r.get("count", int, 1)
        if not 1 <= count <= MAX_SESSION_COUNT:
            raise t_r.fail("count", f"must be a whole number from 1 to {MAX_SESSION_COUNT}, "
                                    f"got {count!r}")
        twice = next((k for k, _ in steps if k.casefold() == kind.casefold()), None)
        if twice is not None:
            same = "listed twice" if twice == kind else f"the same as {twice!r} but for case"
            raise t_r.fail("type", f"{kind!r} is {same}; give each trial type once (a "
                                   f"workbook's sheets and a population's are one per type, "
                                   f"whatever the case)")
        t_r.finish()
        steps.append((kind, count))
    s_r.finish()
    return TrialProtocol(tuple(steps))


def _gait(r: _TableReader, base: Gait | None) -> Gait | None:
    """``[gait]``; absent, the base lab's (None: no gait analysis)."""
    if "gait" not in r.table:
        r.used.add("gait")
        return base
    g_r = r.sub("gait")
    if not g_r.get("enabled", bool, True):       # the default lab's gait analysis, turned off
        g_r.finish()
        return None
    default = base or Gait()
    types = g_r.names("trial_types", default=list(default.trial_types))
    if not types:
        raise g_r.fail("trial_types", "must list at least one trial type (enabled = false turns "
                                      "gait analysis off)")
    for t in types:
        if not is_trial_type(t):
            raise g_r.fail("trial_types", f"{t!r} is not a trial type ({TRIAL_TYPE_RULE})")

    def sides(key: str, fallback: tuple[tuple[str, str], ...]) -> tuple[tuple[str, str], ...]:
        if key not in g_r.table:
            g_r.used.add(key)
            return fallback
        s_r = g_r.sub(key)
        out = []
        for side in GAIT_SIDES:
            name = s_r.get(side, str, None)
            if name is None:
                raise s_r.fail(side, "is required (the marker of that side)")
            if not NAME_RE.fullmatch(name):
                raise s_r.fail(side, f"{name!r} is not a valid marker name")
            out.append((side, name))
        s_r.finish()
        return tuple(out)

    heel, toe = sides("heel", default.heel), sides("toe", default.toe)
    raw = g_r.get("pelvis", (list, str), list(default.pelvis))
    pelvis = (raw,) if isinstance(raw, str) else tuple(raw)
    if not pelvis or any(not isinstance(m, str) or not NAME_RE.fullmatch(m) for m in pelvis):
        raise g_r.fail("pelvis", "must be a body's name or a list of marker names")
    pelvis_body, feet = default.pelvis_body, default.feet
    if "segments" in g_r.table:
        s_r = g_r.sub("segments")
        pelvis_body = s_r.get("pelvis", str, None)
        feet = tuple((side, s_r.get(side, str, None)) for side in GAIT_SIDES
                     if side in s_r.table)
        for key, name in (("pelvis", pelvis_body), *feet):
            if name is not None and not NAME_RE.fullmatch(name):
                raise s_r.fail(key, f"{name!r} is not a body's name")
        s_r.finish()
    else:
        g_r.used.add("segments")
    out = replace(default, trial_types=tuple(types), heel=heel, toe=toe, pelvis=pelvis,
                  pelvis_body=pelvis_body, feet=feet, **read_settings(g_r, Gait, default))
    g_r.finish()
    return out


def _marker_set(r: _TableReader) -> dict[str, Any]:
    bodies_r = r.sub("bodies")
    bodies: list[Body] = []
    seen: dict[str, str] = {}
    for name in list(bodies_r.table):
        if not NAME_RE.fullmatch(name):
            raise bodies_r.fail(name, "is not a valid body name")
        b_r = bodies_r.sub(name)
        markers = b_r.names("markers")
        if len(markers) < 3:
            raise b_r.fail("markers", f"a rigid body needs at least 3 markers, got {len(markers)}")
        frame = b_r.names("frame", count=3, default=list(markers[:3]))
        for m in frame:
            if m not in markers:
                raise b_r.fail("frame", f"{m!r} is not one of the body's markers {list(markers)}")
        if len(set(frame)) != 3:
            raise b_r.fail("frame", "origin, x-axis and plane markers must be three different markers")
        for m in markers:
            if m in seen:
                raise b_r.fail("markers", f"marker {m!r} already belongs to body {seen[m]!r}")
            seen[m] = name
        b_r.finish()
        bodies.append(Body(name, markers, frame))  # type: ignore[arg-type]
    if not bodies:
        raise r.fail("bodies", "a lab configuration needs at least one rigid body")
    body_names = {b.name for b in bodies}

    v_r = r.sub("virtual_markers")
    virtual: dict[str, str] = {}
    for vname in list(v_r.table):
        carrier = v_r.get(vname, str, None)
        if not NAME_RE.fullmatch(vname):
            raise v_r.fail(vname, "is not a valid marker name")
        if vname in seen:
            raise v_r.fail(vname, f"already a marker of body {seen[vname]!r}")
        if carrier not in body_names:
            raise v_r.fail(vname, f"carrying body {carrier!r} is not defined in [bodies]")
        virtual[vname] = carrier
    v_r.finish()

    j_r = r.sub("joints")
    joints: list[Joint] = []
    for jname in list(j_r.table):
        if not NAME_RE.fullmatch(jname):
            raise j_r.fail(jname, "is not a valid joint name")
        jj = j_r.sub(jname)
        ref = jj.get("reference", str, None)
        mov = jj.get("moving", str, None)
        for key, val in (("reference", ref), ("moving", mov)):
            if val is None:
                raise jj.fail(key, "is required")
            if val not in body_names:
                raise jj.fail(key, f"body {val!r} is not defined in [bodies]")
        if ref == mov:
            raise jj.fail("moving", "must differ from the reference body")
        signs = jj.vector("signs", (1.0, 1.0, 1.0))
        if any(s not in (1.0, -1.0) for s in signs):
            raise jj.fail("signs", f"each sign must be 1 or -1, got {list(signs)}")
        jj.finish()
        joints.append(Joint(jname, ref, mov, signs))
    if not joints:
        raise r.fail("joints", "a lab configuration with bodies needs at least one joint")

    a_r = r.sub("anthropometry")
    all_markers = set(seen) | set(virtual)

    def landmark(reader: _TableReader, key: str) -> str:
        value = reader.get(key, str, None)
        if value is None:
            raise reader.fail(key, "is required")
        if value not in all_markers:
            raise reader.fail(key, f"marker {value!r} is not defined in the lab")
        return value

    pelvis = None
    if "pelvis_width" in a_r.table:
        pelvis = a_r.names("pelvis_width", count=2)
        for m in pelvis:
            if m not in all_markers:
                raise a_r.fail("pelvis_width", f"marker {m!r} is not defined in the lab")
    sides_r = a_r.sub("sides")
    sides: list[Side] = []
    for sname in list(sides_r.table):
        s_r = sides_r.sub(sname)
        thigh = s_r.get("thigh", str, None)
        if thigh not in body_names:
            raise s_r.fail("thigh", f"body {thigh!r} is not defined in [bodies]")
        sides.append(Side(
            name=sname, thigh=thigh,
            greater_trochanter=landmark(s_r, "greater_trochanter"),
            lateral_knee=landmark(s_r, "lateral_knee"), medial_knee=landmark(s_r, "medial_knee"),
            lateral_ankle=landmark(s_r, "lateral_ankle"), medial_ankle=landmark(s_r, "medial_ankle"),
            hip_offset_mm=s_r.vector("hip_offset_mm", (0.0, 0.0, 0.0)),
        ))
        s_r.finish()
    anthro = Anthropometry(static_trial=a_r.get("static_trial", str, "static"),
                           pelvis_width=pelvis, sides=tuple(sides))  # type: ignore[arg-type]
    a_r.finish()
    return dict(bodies=tuple(bodies), virtual_markers=virtual, joints=tuple(joints),
                anthropometry=anthro)


def parse_config(text: str, *, source: str, base: LabConfig | None = None) -> LabConfig:
    """Parse a lab configuration from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        What to call it in error messages (usually the file path).
    base : LabConfig, optional
        Where settings and, if the text defines no bodies, the marker set come from. Without it the
        text must define a whole lab.
    """
    try:
        table = tomllib.loads(text)
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply to be a lab file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    r = _TableReader(source, table)
    name = r.get("name", str, base.name if base else Path(source).stem)
    if not 1 <= len(name) <= MAX_LAB_NAME or not name.isprintable() or name != name.strip():
        raise r.fail("name", f"must be 1 to {MAX_LAB_NAME} printable characters without "
                             f"leading or trailing space, got {name!r}")
    if "bodies" in table or base is None:
        marker_set = _marker_set(r)
    else:
        for key in ("virtual_markers", "joints", "anthropometry"):
            if key in table:
                raise r.fail(key, "can only be given together with [bodies] (a whole marker set)")
        marker_set = dict(bodies=base.bodies, virtual_markers=base.virtual_markers,
                          joints=base.joints, anthropometry=base.anthropometry)
    settings_base = base or LabConfig(name=name, bodies=(), virtual_markers={}, joints=())
    own_set = "bodies" in table or base is None
    if own_set and base is not None:
        # [gait] and [kinetics] name the marker set's bodies and points: a lab of its own
        # marker set states its own (the default lab's would name bodies it may not have)
        settings_base = replace(settings_base, gait=None)
    settings = _settings(r, settings_base)
    kinetics_base = None if own_set or base is None else base.kinetics
    settings["kinetics"] = _kinetics(r, kinetics_base, marker_set["bodies"], marker_set["joints"],
                                     settings["gait"])
    gait = settings["gait"]
    if gait is not None:
        names = {b.name for b in marker_set["bodies"]}
        given = table.get("gait", {}).get("pelvis") if isinstance(table.get("gait"), dict) else None
        if isinstance(given, str) and given not in names:
            raise ConfigError(f"{source}: gait.pelvis: body {given!r} is not defined in [bodies] "
                              f"(one name is a body; a list names the markers whose mean it is)")
        for key, body in (("pelvis", gait.pelvis_body), *gait.feet):
            if body is not None and body not in names:
                raise ConfigError(f"{source}: gait.segments.{key}: body {body!r} is not "
                                  f"defined in [bodies]")
    r.finish()
    return LabConfig(name=name, source=source, **marker_set, **settings)


def default_config() -> LabConfig:
    """The paper's lab (docs/kinematics.md section 1).

    Returns
    -------
    LabConfig
        Its marker set, four-marker clusters, joints, angle convention and filters, as
        ``mocaplab lab`` prints them.
    """
    text = resources.files(__package__).joinpath("labs", DEFAULT_LAB).read_text(encoding="utf-8")
    return parse_config(text, source=f"<built-in {DEFAULT_LAB}>")


def default_config_text() -> str:
    return resources.files(__package__).joinpath("labs", DEFAULT_LAB).read_text(encoding="utf-8")


def load_config(path: str | Path | None) -> LabConfig:
    """A lab file, read over the default lab.

    Parameters
    ----------
    path : str, Path or None
        A TOML lab file (``mocaplab lab`` prints the template); ``None`` gives the default lab.

    Returns
    -------
    LabConfig
        The lab: what the file states, the default lab's values for the rest.

    Raises
    ------
    ConfigError
        For a file that cannot be read, is not TOML, or holds a key or value the lab does not
        take; the message names the file and the key at fault.
    """
    base = default_config()
    if path is None:
        return base
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read lab configuration: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    return parse_config(text, source=str(p), base=base)

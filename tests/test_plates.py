"""Force plates of C3D files: each type's channels made from a known load by the statics of its
sensors, written as another program would write them, read back to that load; ezc3d's own plate
extraction agrees; bad plates are one-line refusals and the trial's markers still read."""

from __future__ import annotations

import struct
import subprocess
import sys

import ezc3d
import numpy as np
import pytest
from plate_files import (
    CENTRE,
    FRAMES,
    PER_FRAME,
    RATE,
    channels,
    corners,
    int_parameter,
    known_load,
    moment_about,
    patch_parameter,
    plate_c3d,
)

from mocaplab.processing.formats.c3d import read_c3d, read_c3d_plates, write_c3d
from mocaplab.processing.formats.c3dplates import PlateProblem, _Analogs
from mocaplab.processing.numerics.plates import centre_of_pressure, frame_samples
from mocaplab.shared.errors import C3DError

pytestmark = pytest.mark.processes       # C3D files are read in a reader process

def kinds_case(rng):
    m = FRAMES * PER_FRAME
    force, point, free = known_load(m, rng)
    cal = np.eye(6) + rng.normal(0, 0.05, (6, 6))
    origins = {1: np.zeros(3), 2: np.array([1.5, -2.0, 38.0]), 3: np.array([210.0, 260.0, -41.0]),
               4: np.array([-1.0, 0.5, -35.0])}
    plates = [(k, corners(), origins[k], channels(k, force, point, free, origins[k], cal),
               cal if k == 4 else None) for k in (1, 2, 3, 4)]
    return plates, force, point, free


def test_each_plate_type_reads_to_the_load_that_made_its_channels(tmp_path, rng):
    plates, force, point, free = kinds_case(rng)
    path = plate_c3d(tmp_path / "walk01.c3d", plates, scale=0.25)
    _, trial = read_c3d(path)
    assert trial.plate_errors == ()
    assert [p.geometry.kind for p in trial.plates] == [1, 2, 3, 4]
    for p in trial.plates:
        assert p.rate_hz == RATE * PER_FRAME and p.samples_per_frame == PER_FRAME
        # to the float32 of the file's samples: 1e-7 of a value
        np.testing.assert_allclose(p.force, force, rtol=0, atol=1e-3)
        np.testing.assert_allclose(p.moment, moment_about(point, force, free, CENTRE), rtol=0,
                                   atol=0.1)
        cop, tz = centre_of_pressure(p.geometry, p.force, p.moment, threshold_n=20.0)
        np.testing.assert_allclose(cop, point, rtol=0, atol=1e-3)
        np.testing.assert_allclose(tz, free[:, None] * [0, 0, 1.0], rtol=0, atol=0.1)


def test_ezc3d_extracts_the_same_plates(tmp_path, rng):
    plates, force, point, free = kinds_case(rng)
    path = plate_c3d(tmp_path / "walk01.c3d", plates)
    ours, refused = read_c3d_plates(path)
    assert refused == ()
    theirs = ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"]
    for p, e in zip(ours, theirs):
        np.testing.assert_allclose(p.force, e["force"].T, atol=1e-9)
        sign = -1.0 if p.geometry.kind == 1 else 1.0       # ezc3d's type 1 moment: F x P - Tz
        np.testing.assert_allclose(p.moment, sign * e["moment"].T, atol=1e-6)
        cop, tz = centre_of_pressure(p.geometry, p.force, p.moment, threshold_n=20.0)
        np.testing.assert_allclose(cop, e["center_of_pressure"].T, atol=1e-9)
        np.testing.assert_allclose(tz @ p.geometry.axes[:, 2], e["Tz"].T @ p.geometry.axes[:, 2],
                                   atol=1e-6)


def test_centre_of_pressure_is_missing_below_the_threshold_never_divided_by_zero():
    plates, force, point, free = kinds_case(np.random.default_rng(3))
    kind, c, origin, ch, cal = plates[1]
    from mocaplab.processing.numerics.plates import PlateGeometry, plate_load
    g = PlateGeometry(kind, c, origin)
    scale = np.linspace(0, 1, len(ch))[:, None]      # the load grows from nothing
    f, m = plate_load(g, ch * scale)
    with np.errstate(all="raise"):
        cop, tz = centre_of_pressure(g, f, m, threshold_n=50.0)
    loaded = np.abs(f[:, 2]) >= 50.0
    assert np.isnan(cop[~loaded]).all() and np.isnan(tz[~loaded]).all()
    np.testing.assert_allclose(cop[loaded], point[loaded], atol=1e-9)


def test_the_compiled_plate_frames_are_the_centre_of_pressure_of_each_frames_sample():
    """kernels.plate_frames (what the kinetics use per frame) against the numpy statement:
    centre_of_pressure of frame_samples, for each plate type (type 3 with its correction
    polynomial), over a load that grows from nothing and a stretch of NaN; 0 where that is
    missing, and written from row ``first`` on."""
    from mocaplab.processing.numerics import kernels
    from mocaplab.processing.numerics.plates import PlateGeometry, plate_load
    plates, *_ = kinds_case(np.random.default_rng(5))
    poly = np.array([2e-7, -1e-6, 3e-3, -4e-8, 5e-6, -2e-3, 1e-7, 2e-6, -1e-3, 3e-8, -4e-6, 2e-3])
    for kind, c, origin, ch, cal in plates:
        g = PlateGeometry(kind, c, origin, cal, poly if kind == 3 else None)
        ramp = np.linspace(0, 1, len(ch))[:, None]       # the load grows from nothing
        f, m = plate_load(g, ch * ramp)
        f[40:47] = np.nan
        rows, first = len(f) // PER_FRAME, 3
        out = [np.full((rows + 5, 3), 7.0) for _ in range(4)]
        kernels.plate_frames(f, m, PER_FRAME,
                             kernels.PlateFrame(g.axes, g.centre, poly if kind == 3 else np.empty(0)),
                             50.0, first, kernels.PlateLoads(*out))
        with np.errstate(invalid="ignore"):
            cop, free = centre_of_pressure(g, frame_samples(f, PER_FRAME),
                                           frame_samples(m, PER_FRAME), threshold_n=50.0)
        assert np.isnan(cop).any() and not np.isnan(cop).all()
        here = slice(first, first + rows)
        np.testing.assert_array_equal(out[0][here], frame_samples(f, PER_FRAME))
        np.testing.assert_array_equal(out[1][here], frame_samples(m, PER_FRAME))
        np.testing.assert_allclose(out[2][here], np.nan_to_num(cop), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(out[3][here], np.nan_to_num(free), rtol=1e-12, atol=1e-7)
        assert (out[2][:first] == 7.0).all() and (out[2][first + rows:] == 7.0).all()


def test_a_frames_value_is_its_first_analog_sample():
    samples = np.arange(30.0).reshape(-1, 1)            # 3 frames of 10 samples
    assert frame_samples(samples, 10).ravel().tolist() == [0.0, 10.0, 20.0]


def test_analog_samples_are_scaled_offset_and_saturation_refused():
    params = {"ANALOG": {"LABELS": {"value": ["Fx", "Fz"]},
                         "SCALE": {"value": np.array([0.5, 2.0])},
                         "OFFSET": {"value": np.array([-100.0, 2048.0])},
                         "GEN_SCALE": {"value": np.array([3.0])}}}
    raw = np.array([[0.0, 2048.0], [100.0, 3048.0]])
    a = _Analogs(params, raw, unsigned=False)
    # (sample - offset) * scale * general scale, the offset kept signed
    assert a.take([0, 1], integer=True).tolist() == [[150.0, 0.0], [300.0, 6000.0]]
    a = _Analogs(params, np.array([[0.0, 32767.0], [1.0, 2.0]]), unsigned=False)
    with pytest.raises(PlateProblem, match=r"analog channel 2 \(Fz\): 1 sample\(s\) at the "
                                           r"converter's limit \(saturated\), the first at sample 1"):
        a.take([0, 1], integer=True)
    a = _Analogs(params, np.array([[np.nan, 1.0]]), unsigned=False)
    with pytest.raises(PlateProblem, match=r"analog channel 1 \(Fx\): 1 sample\(s\) not a number"):
        a.take([0, 1], integer=False)
    # issue 39, item 10: the check runs on the scaled values too (a finite scale can overflow)
    a = _Analogs(params, np.array([[1.0, 1.0], [1.0, 1e308]]), unsigned=False)
    with pytest.raises(PlateProblem, match=r"analog channel 2 \(Fz\): scaled by ANALOG:SCALE 2 "
                                           r"and ANALOG:GEN_SCALE 3, 1 sample\(s\) are not "
                                           r"finite, the first at sample 2"):
        a.take([0, 1], integer=False)


def _set(group, name, value):
    return lambda c: c.add_parameter(group, name, value)


def _bad_channel_count(c):
    int_parameter(c, "TYPE", np.array([3]))


@pytest.mark.parametrize("plate_kind, extra, analog_rate, message", [
    (2, [_bad_channel_count], None, "force plate 1 is type 3, which reads 8 channels, but "
                                    "FORCE_PLATFORM:CHANNEL lists 6"),
    (4, [_set("FORCE_PLATFORM", "CAL_MATRIX", np.zeros((0,)))], None,
     "force plate 1 is type 4 but FORCE_PLATFORM:CAL_MATRIX has no 6 x 6 matrix for it"),
    (2, [_set("FORCE_PLATFORM", "CORNERS", np.zeros((0,)))], None,
     "force plate 1 has no corners (FORCE_PLATFORM:CORNERS holds 0 plate(s))"),
    (2, [_set("FORCE_PLATFORM", "CORNERS", np.zeros((3, 4, 1)))], None,
     "force plate 1: FORCE_PLATFORM:CORNERS are not a plate's: its sides are 0, 0, 0, 0 mm"),
    (2, [lambda c: int_parameter(c, "CHANNEL", np.array([[1], [2], [3], [4], [5], [9]]))], None,
     "force plate 1: FORCE_PLATFORM:CHANNEL entry 6 is analog channel 9; the file has 6"),
    (2, [], 950.0, "force plates: ANALOG:RATE 950 Hz is not a whole multiple of POINT:RATE "
                   "100 Hz"),
    # issue 39, item 3: a count stored as a float looped over 1e9 plates, memory without bound
    (2, [lambda c: c.add_parameter("FORCE_PLATFORM", "USED", np.array([1e9]))], None,
     "force plates: FORCE_PLATFORM:USED 1e+09 is not a count of plates the file's 6 analog "
     "channel(s) can hold (at most 1, 6 channels a plate)"),
    (2, [lambda c: c.add_parameter("FORCE_PLATFORM", "USED", np.array([1.5]))], None,
     "force plates: FORCE_PLATFORM:USED 1.5 is not a count"),
])
def test_a_bad_plate_is_a_one_line_refusal_and_the_markers_still_read(tmp_path, rng, plate_kind,
                                                                         extra, analog_rate,
                                                                         message):
    plates, *_ = kinds_case(rng)
    kind, c, origin, ch, cal = plates[plate_kind - 1]
    path = plate_c3d(tmp_path / "walk01.c3d", [(kind, c, origin, ch, cal)], extra=extra)
    if analog_rate:                          # ezc3d writes no such file: ANALOG:RATE patched
        raw = path.read_bytes()
        data_start = (struct.unpack_from("<H", raw, 16)[0] - 1) * 512
        head = raw[:data_start]
        assert head.count(struct.pack("<f", RATE * PER_FRAME)) == 1
        path.write_bytes(head.replace(struct.pack("<f", RATE * PER_FRAME),
                                      struct.pack("<f", analog_rate)) + raw[data_start:])
    _, trial = read_c3d(path)
    assert trial.plates == ()
    assert len(trial.plate_errors) == 1 and "\n" not in trial.plate_errors[0]
    assert trial.plate_errors[0].startswith(f"{path}: {message}")
    assert np.isfinite(trial.markers).all()              # the trial itself is read


def test_an_exported_c3d_keeps_its_plates_and_their_analog_channels(tmp_path, rng):
    plates, force, point, free = kinds_case(rng)
    source = plate_c3d(tmp_path / "walk01.c3d", plates)
    _, trial = read_c3d(source)
    out = tmp_path / "out" / "walk01.c3d"
    out.parent.mkdir()
    write_c3d(out, trial, rate_hz=RATE)
    theirs, ours = ezc3d.c3d(str(source)), ezc3d.c3d(str(out))
    np.testing.assert_allclose(ours["data"]["analogs"], theirs["data"]["analogs"], rtol=1e-6)
    for key in ("TYPE", "CHANNEL"):
        assert (np.asarray(ours["parameters"]["FORCE_PLATFORM"][key]["value"]) ==
                np.asarray(theirs["parameters"]["FORCE_PLATFORM"][key]["value"])).all()
    _, again = read_c3d(out)
    assert again.plate_errors == ()
    for a, b in zip(again.plates, trial.plates):
        np.testing.assert_allclose(a.force, b.force, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(a.moment, b.moment, rtol=1e-6, atol=1e-3)
        np.testing.assert_allclose(a.geometry.corners, b.geometry.corners, atol=1e-4)


def _ezc3d_fails(path):
    """Whether ezc3d itself fails on the file (in a process of its own: it may crash)."""
    run = subprocess.run([sys.executable, "-c", "import ezc3d, sys; ezc3d.c3d(sys.argv[1])",
                          str(path)], capture_output=True, text=True, timeout=60)
    return run.returncode != 0


# issue 39, item 18: counts and rates that ezc3d trusts to size what it allocates; before, each
# lost the whole trial with ezc3d's internals as the message ("vector::_M_default_append")
@pytest.mark.parametrize("group, name, values, plate_message", [
    ("ANALOG", "RATE", [float("nan")], "ANALOG:RATE nan is not a rate"),
    ("ANALOG", "RATE", [-1000.0], "ANALOG:RATE -1000 is not a rate"),
    ("ANALOG", "USED", [-6], "ANALOG:USED -6 is not a count of channels"),
    ("ANALOG", "USED", [32767], "ANALOG:USED 32767 channels do not fit the header's 60 analog "
                               "samples a frame"),
], ids=["rate-nan", "rate-negative", "used-negative", "used-32767"])
def test_analog_claims_ezc3d_chokes_on_refuse_the_plates_and_the_markers_still_read(
        tmp_path, rng, group, name, values, plate_message):
    plates, *_ = kinds_case(rng)
    points = rng.normal(500.0, 100.0, (FRAMES, 3, 3))
    good = plate_c3d(tmp_path / "good.c3d", [plates[1]], labels=("HEEL", "TOE", "ANK"),
                     points=points)
    path = tmp_path / "walk01.c3d"
    path.write_bytes(good.read_bytes())
    patch_parameter(path, group, name, values)
    assert _ezc3d_fails(path)                              # what the file did before
    _, trial = read_c3d(path)
    assert trial.plates == () and trial.plate_errors == (f"{path}: force plates: {plate_message}",)
    np.testing.assert_allclose(trial.markers, points, rtol=1e-6)   # read by the header's layout
    assert read_c3d_plates(path)[1] == trial.plate_errors


@pytest.mark.parametrize("how, message", [
    (("POINT", "USED", [32767]), "POINT:USED 32767 is not a count of the points the header's "
                                 "frames hold (1)"),
    (("POINT", "USED", [-1]), "POINT:USED -1 is not a count of the points the header's frames "
                              "hold (1)"),
    (("POINT", "RATE", [float("nan")]), "point rate (POINT:RATE): nan Hz is outside the frame "
                                        "rates mocaplab takes (0.1 to 100,000 Hz)"),
    ("first byte 0", "not a valid C3D file: its parameters start at block 0 (its first byte; "
                     "the header is block 1)"),
], ids=["points-32767", "points-negative", "point-rate-nan", "first-byte-0"])
def test_point_claims_ezc3d_chokes_on_refuse_the_trial_naming_the_parameter(tmp_path, rng, how,
                                                                          message):
    plates, *_ = kinds_case(rng)
    path = plate_c3d(tmp_path / "walk01.c3d", [plates[1]])
    if how == "first byte 0":
        path.write_bytes(b"\0" + path.read_bytes()[1:])
    else:
        patch_parameter(path, *how)
        assert _ezc3d_fails(path)
    with pytest.raises(C3DError) as err:
        read_c3d(path)
    assert str(err.value) == f"{path}: {message}"


def test_a_patched_parameter_is_what_ezc3d_reads(tmp_path, rng):
    """The tests' patcher changes the parameter it names and nothing else."""
    plates, *_ = kinds_case(rng)
    path = plate_c3d(tmp_path / "walk01.c3d", [plates[1]])
    patch_parameter(path, "FORCE_PLATFORM", "ORIGIN", [7.0, 8.0, 9.0])
    c = ezc3d.c3d(str(path))
    assert c["parameters"]["FORCE_PLATFORM"]["ORIGIN"]["value"].ravel().tolist() == [7, 8, 9]
    assert c["parameters"]["ANALOG"]["RATE"]["value"].tolist() == [RATE * PER_FRAME]


def test_mocaplabs_parameter_reader_agrees_with_ezc3d(tmp_path, rng):
    """Every number ezc3d reads from a file's parameter section, mocaplab's own reader (the one
    that checks the counts before ezc3d sees them) reads the same, in the same shape."""
    from mocaplab.processing.formats.c3dsection import read_parameters

    plates, *_ = kinds_case(rng)
    path = plate_c3d(tmp_path / "walk01.c3d", plates, labels=("HEEL", "TOE"),
                     points=rng.normal(0, 100, (FRAMES, 2, 3)), mass_kg=64.5)
    raw = path.read_bytes()
    ours = read_parameters(raw, (raw[0] - 1) * 512)
    compared = 0
    for group, params in ezc3d.c3d(str(path))["parameters"].items():
        for name, p in params.items():
            v = p.get("value") if isinstance(p, dict) else None
            if name == "__METADATA__" or not isinstance(v, np.ndarray) or not v.size:
                continue
            np.testing.assert_allclose(ours[group][name]["value"], v, rtol=1e-7,
                                       err_msg=f"{group}:{name}")
            compared += 1
    assert compared >= 20
    assert [s.strip() for s in ours["POINT"]["LABELS"]["value"]] == ["HEEL", "TOE"]


def _one_huge_sample(plates):
    kind, c, origin, ch, cal = plates[1]
    ch = ch.copy()
    ch[37, 2] = 1e30                                 # one Fz sample of 1e30 N
    return kind, c, origin, ch, cal


# issue 39, items 9 and 10: a scale or origin beyond any plate wrote moments up to 6e38 N m/kg
# as results (exit 0); a NaN or inf scale passed the raw samples' check and silently dropped
# the plate. Patched after writing: ezc3d divides what it writes by the scale it is given.
@pytest.mark.parametrize("kind, patch, message", [
    (2, ("ANALOG", "SCALE", [float("nan")] * 6),
     "analog channel 1 (ch1): ANALOG:SCALE entry 1 is nan, not a finite number"),
    (2, ("ANALOG", "GEN_SCALE", [float("inf")]),
     "analog channel 1 (ch1): ANALOG:GEN_SCALE is inf, not a finite number"),
    # the first sample's force is (0, -25, -600) N, 600.5 N, times the scale
    (2, ("ANALOG", "SCALE", [1e30] * 6), "its force reaches 6.01e+32 N at sample 1, beyond any "
                                         "plate's range (20 kN)"),
    (2, ("ANALOG", "GEN_SCALE", [1e38]), "its force reaches 6.01e+40 N at sample 1"),
    (2, ("FORCE_PLATFORM", "ORIGIN", [0.0, 0.0, 1e12]),
     "FORCE_PLATFORM:ORIGIN is 1e+12 mm from the surface centre, farther than the plate is "
     "across (721.11 mm)"),
    (4, "cal x 1e30", "its force reaches"),
    (2, "one sample", "its force reaches 1e+30 N at sample 38, beyond any plate's range (20 kN)"),
    (2, "moment", "its moment about its centre reaches 5.12e+06 N mm at sample 1, beyond any "
                  "plate's range (5 kN m)"),
], ids=["scale-nan", "gen-scale-inf", "scale-1e30", "gen-scale-1e38", "origin-1e12",
        "calibration-1e30", "fz-1e30", "moment-5.1kNm"])
def test_a_load_no_plate_measures_is_refused_naming_why(tmp_path, rng, kind, patch, message):
    plates, *_ = kinds_case(rng)
    plate = plates[kind - 1]
    if patch == "cal x 1e30":
        plate = plate[:4] + (plate[4] * 1e30,)
    elif patch == "one sample":
        plate = _one_huge_sample(plates)
    elif patch == "moment":                      # 6.4 kN at the centre, 0.8 m off it: 5.12 kN m
        ch = np.zeros((FRAMES * PER_FRAME, 6))
        ch[:, 2], ch[:, 4] = 6400.0, 6400.0 * 800.0
        plate = (2, plate[1], np.array([0.0, 0.0, -1.0]), ch, None)
    path = plate_c3d(tmp_path / "walk01.c3d", [plate])
    if isinstance(patch, tuple):
        patch_parameter(path, *patch)
    _, trial = read_c3d(path)
    assert trial.plates == ()
    assert len(trial.plate_errors) == 1 and "\n" not in trial.plate_errors[0]
    assert trial.plate_errors[0].startswith(f"{path}: force plate 1: {message}")


def test_a_workbook_plates_load_no_plate_measures_is_refused_and_the_trial_read():
    from mocaplab.processing.formats.loads import QUANTITIES, sheet_plates

    header = [f"FP1_{q}_s0" for q in QUANTITIES]
    values = np.tile([10.0, 0.0, 700.0, 0.0, 0.0, 0.0], (5, 1))
    meta = {"plates_walk01": '[{"number": 1, "rate_hz": 100, "samples_per_frame": 1, '
                             '"corners_mm": [200,300,0, -200,300,0, -200,-300,0, 200,-300,0]}]'}
    plates, problems = sheet_plates("walk01", header, values, meta)
    assert len(plates) == 1 and problems == ()
    values[3, 2] = 1e30
    plates, problems = sheet_plates("walk01", header, values, meta)
    assert plates == () and problems == (
        "force plate 1 (columns FP1_...): its force reaches 1e+30 N at sample 4, beyond any "
        "plate's range (20 kN)",)


def test_an_event_count_that_is_no_count_reads_the_events_the_file_holds(tmp_path, rng):
    """EVENT:USED stored as NaN raised a ValueError out of the reader (the subject lost)."""
    plates, *_ = kinds_case(rng)

    def events(c):
        c.add_parameter("EVENT", "USED", np.array([np.nan]))
        c.add_parameter("EVENT", "TIMES", np.array([[0.0, 0.0], [0.01, 0.05]]))
        c.add_parameter("EVENT", "LABELS", ["Foot Strike", "Foot Off"])

    path = plate_c3d(tmp_path / "walk01.c3d", [plates[1]], extra=[events])
    _, trial = read_c3d(path)
    assert [(e.label, round(e.time_s, 6)) for e in trial.events] == [("Foot Strike", 0.01),
                                                                      ("Foot Off", 0.05)]

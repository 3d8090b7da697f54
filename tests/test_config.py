"""Lab configuration files: the default lab, overrides, and errors that name the key."""

import re

import pytest

from mocaplab.processing.config import ConfigError, default_config, load_config, parse_config


def test_default_lab_is_the_papers(lab):
    assert [b.name for b in lab.bodies] == ["Pelvis", "RThigh", "RShank", "RFoot", "LThigh",
                                            "LShank", "LFoot"]
    assert lab.body("Pelvis").markers == ("PA", "PB", "PC", "PD")
    assert lab.body("Pelvis").frame == ("PA", "PB", "PC")
    assert len(lab.virtual_markers) == 12 and lab.virtual_markers["VRLAnkle"] == "RShank"
    assert [(j.name, j.reference, j.moving) for j in lab.joints][:3] == [
        ("RHip", "Pelvis", "RThigh"), ("RKnee", "RThigh", "RShank"), ("RAnkle", "RShank", "RFoot")]
    assert lab.convention == "paper" and lab.preprocessing.max_gap_s == 0.2
    assert lab.anthropometry.sides[0].hip_offset_mm == (0.0, 0.0, 0.0)


def test_settings_only_file_keeps_the_marker_set(tmp_path):
    path = tmp_path / "tuned.toml"
    path.write_text('convention = "cardan:xzy"\n[preprocessing]\nmax_gap_s = 0.1\n'
                    '[filter]\nenabled = true\ncutoff_hz = 8\n')
    cfg = load_config(path)
    assert cfg.convention == "cardan:xzy" and cfg.preprocessing.max_gap_s == 0.1
    assert cfg.filter.enabled and cfg.filter.cutoff_hz == 8.0
    assert cfg.bodies == default_config().bodies


@pytest.mark.parametrize("text,key,reason", [
    ("[preprocessing]\nmax_gap = 0.1\n", "preprocessing.max_gap", "unknown key"),
    ("[preprocessing]\nmax_gap_s = 'long'\n", "preprocessing.max_gap_s", "expected float"),
    ("[preprocessing]\nrigidity_tol_mm = -1\n", "preprocessing.rigidity_tol_mm", "[0.001, 1000]"),
    # numbers that once crashed a batch, hung it or lied (every one refused, naming the key)
    ("[preprocessing]\nmax_gap_s = inf\n", "preprocessing.max_gap_s", "finite number in [0, 60]"),
    ("[preprocessing]\nmax_gap_s = nan\n", "preprocessing.max_gap_s", "finite number"),
    ("[preprocessing]\nmax_gap_s = -0.1\n", "preprocessing.max_gap_s", "[0, 60]"),
    ("[filter]\norder = 100000000\n", "filter.order", "from 2 to 12"),
    ("[filter]\norder = 400\n", "filter.order", "from 2 to 12"),
    ("[filter]\ncutoff_hz = inf\n", "filter.cutoff_hz", "finite number"),
    ("[limits]\nmax_workbook_mb = nan\n", "limits.max_workbook_mb", "finite number"),
    ("[pointer]\ntip_mm = [0, nan, 0]\n", "pointer.tip_mm", "three finite numbers"),
    ("[pointer]\nstill_s = 1e9\n", "pointer.still_s", "[0.01, 10]"),
    ("[filter]\norder = 3\n", "filter.order", "even"),
    # issue 28: a vanishing cut-off passed lab --check; a control character in the name cost
    # every subject's population.xlsx
    ("[filter]\ncutoff_hz = 1e-300\n", "filter.cutoff_hz", "[0.01, 1000]"),
    ('name = "lab\\u0001x"\n', "name", "printable"),
    ('name = "two\\nlines"\n', "name", "printable"),
    ("[derivatives]\nmethod = 'magic'\n", "derivatives.method", "not one of"),
    ("convention = 'euler'\n", "convention", "not a convention"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\nframe = ['a1', 'a2', 'zz']\n",
     "bodies.A.frame", "'zz' is not one of the body's markers"),
    ("[bodies.A]\nmarkers = ['a1', 'a2']\n", "bodies.A.markers", "at least 3"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\n[bodies.B]\nmarkers = ['a1', 'b2', 'b3']\n",
     "bodies.B.markers", "already belongs to body 'A'"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\n[joints.J]\nreference = 'A'\nmoving = 'Q'\n",
     "joints.J.moving", "'Q' is not defined"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\n[joints.J]\nreference = 'A'\nmoving = 'A'\n",
     "joints.J.moving", "must differ"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\n", "joints", "at least one joint"),
    ("[bodies.A]\nmarkers = ['a1', 'a2', 'a3']\n[bodies.B]\nmarkers = ['b1', 'b2', 'b3']\n"
     "[joints.J]\nreference = 'A'\nmoving = 'B'\nsigns = [1, 2, 1]\n", "joints.J.signs", "1 or -1"),
    ("[bodies.A]\nmarkers = ['a1', 'a 2', 'a3']\n", "bodies.A.markers", "not a valid name"),
    ("[joints.J]\nreference = 'Pelvis'\nmoving = 'RThigh'\n", "joints",
     "only be given together with [bodies]"),
    # the kinetics section (docs/kinetics.md section 5), over the default lab's
    ("[kinetics]\nthreshold_n = 0\n", "kinetics.threshold_n", "[1, 1000]"),
    ("[kinetics]\nresolution = 'global'\n", "kinetics.resolution", "not one of distal"),
    ("[kinetics]\nup = 'z'\n", "kinetics.up", "not one of auto"),
    ("[kinetics]\nfeet = { X = 'LFoot' }\n", "kinetics.feet", "side 'X'"),
    ("[kinetics]\nfeet = { L = 'Hand' }\n", "kinetics.feet", "'Hand' is not in [kinetics.segments]"),
    ("[kinetics]\nthreshhold_n = 5\n", "kinetics.threshhold_n", "unknown key"),
    ("[kinetics.assign]\ngait01 = ['L', 'up']\n", "kinetics.assign.gait01", "L, R or none"),
    ("[kinetics.segments.LFoot]\nbody = 'LFoot'\nproximal = 'LHEE'\ndistal = 'LTOE'\n"
     "table = 'arm'\n", "kinetics.segments.LFoot.table", "'arm' is not a row"),
    ("[kinetics.segments.LFoot]\nbody = 'Nose'\nproximal = 'LHEE'\ndistal = 'LTOE'\n"
     "table = 'foot'\n", "kinetics.segments.LFoot.body", "'Nose' is not defined"),
    ("[kinetics.segments.LFoot]\nbody = 'LFoot'\nproximal = ['LHEE', 'a b']\ndistal = 'LTOE'\n"
     "table = 'foot'\n", "kinetics.segments.LFoot.proximal", "'a b' is not a valid marker"),
    ("[kinetics]\nfeet = { L = 'LFoot' }\n[kinetics.segments.LFoot]\nbody = 'Pelvis'\n"
     "proximal = 'LHEE'\ndistal = 'LTOE'\ntable = 'foot'\n", "kinetics.segments",
     "no joint of the lab moves body 'Pelvis'"),
])
def test_bad_file_names_the_key(tmp_path, text, key, reason):
    path = tmp_path / "lab.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and key in msg and reason in msg, msg


def test_invalid_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("convention = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.toml")


def test_whole_lab_without_base():
    cfg = parse_config("[bodies.A]\nmarkers = ['a1','a2','a3','a4']\n[bodies.B]\n"
                       "markers = ['b1','b2','b3']\n[joints.J]\nreference = 'A'\nmoving = 'B'\n",
                       source="x.toml")
    assert cfg.marker_names == ("a1", "a2", "a3", "a4", "b1", "b2", "b3")
    assert cfg.body("A").frame == ("a1", "a2", "a3")


def test_a_deeply_nested_lab_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_config(path)


def test_a_session_protocol_names_its_trials():
    lab = parse_config('[session]\ntrials = [{ type = "static" }, { type = "gait", count = 5 }]\n',
                       source="lab.toml", base=default_config())
    assert lab.session.names(lab.anthropometry.static_trial) == (
        "static", "gait01", "gait02", "gait03", "gait04", "gait05")
    assert default_config().session.names("static")[:2] == ("static", "squat01")


@pytest.mark.parametrize("trials, key, reason", [
    ('[{ type = "gait", count = 0 }]', "session.trials[0].count", "from 1 to 99"),
    ('[{ type = "gait01" }]', "session.trials[0].type", "not a trial type"),
    ('[{ type = "gait" }, { type = "gait" }]', "session.trials[1].type", "listed twice"),
    ('[{ type = "gait", n = 2 }]', "session.trials[0].n", "unknown key"),
    ('["gait"]', "session.trials[0]", "must be a table"),
])
def test_a_bad_session_protocol_names_the_key(trials, key, reason):
    with pytest.raises(ConfigError, match=rf"lab.toml: {re.escape(key)}: .*{reason}"):
        parse_config(f"[session]\ntrials = {trials}\n", source="lab.toml", base=default_config())

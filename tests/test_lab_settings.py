"""The lab file's settings are declared once, beside their fields (``config.setting``), and read
by one loader: every declared setting, whatever section it is in, takes a value inside its rule
and refuses one outside it with the file and the dotted key named. The cases are made from the
declarations themselves, so a setting added later is covered without a new test."""

from __future__ import annotations

import dataclasses
import re
import typing

import pytest

from mocaplab.processing import config as lab
from mocaplab.shared.errors import ConfigError

SECTIONS = {"preprocessing": lab.Preprocessing, "filter": lab.Filter,
            "derivatives": lab.Derivatives, "limits": lab.Limits, "pointer": lab.Pointer,
            "gait": lab.Gait}


def declared():
    for key, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            rule = f.metadata.get("rule")
            if rule is not None:
                yield key, f.name, hints[f.name], rule


def toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml(v) for v in value) + "]"
    return repr(value)


def good_and_bad(kind, rule):
    """A value the rule takes and values it refuses, by the kind of the field."""
    if kind is float:
        bad = [rule.high * 2 + 1, float("nan"), "6"]
        if rule.low is not None:
            bad.append(rule.low - 1)
        return rule.high, bad
    if kind is int:
        return int(rule.high), [int(rule.high) + 2, 3 if rule.even else int(rule.low) - 1, 2.5]
    if kind is bool:
        return True, ["yes", 1]
    if kind is str:
        if rule.choices:
            return rule.choices[-1], ["no-such-choice", 3]
        return "Wand2", ["2bad name", ""]
    return (1.0, 2.0, 3.0), [[1.0, 2.0], [rule.bound * 2, 0.0, 0.0], ["a", 0, 0]]


def parse(section: str, key: str, value) -> lab.LabConfig:
    text = f"[{section}]\n{key} = {toml(value)}\n".replace("nan", "nan")
    return lab.parse_config(text, source="lab.toml", base=lab.default_config())


CASES = list(declared())


def test_the_declarations_cover_the_sections():
    keys = {(s, k) for s, k, _, _ in CASES}
    assert {("filter", "cutoff_hz"), ("filter", "order"), ("pointer", "tip_mm"),
            ("derivatives", "method"), ("gait", "vertical")} <= keys
    assert len(CASES) >= 15


@pytest.mark.parametrize("section,key,kind,rule", CASES, ids=[f"{s}.{k}" for s, k, _, _ in CASES])
def test_a_setting_takes_what_its_rule_allows_and_refuses_the_rest(section, key, kind, rule):
    good, bad = good_and_bad(kind, rule)
    got = getattr(getattr(parse(section, key, good), section), key)
    assert got == (tuple(good) if isinstance(good, tuple) else good)
    for value in bad:
        with pytest.raises(ConfigError, match=rf"^lab\.toml: {section}\.{key}: "):
            parse(section, key, value)


def test_an_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"lab\.toml: filter\.cutof_hz: unknown key"):
        lab.parse_config("[filter]\ncutof_hz = 6\n", source="lab.toml", base=lab.default_config())


def test_a_key_left_out_keeps_the_base_labs_value():
    base = lab.default_config()
    got = lab.parse_config("[filter]\nenabled = true\n", source="lab.toml", base=base)
    assert got.filter == dataclasses.replace(base.filter, enabled=True)


@pytest.mark.parametrize("text,key", [
    ('[gait]\ntrial_types = ["gait", "walk_"]\n', "gait.trial_types"),
    ('[gait]\ntrial_types = ["a_very_long_trial_type_name_x"]\n', "gait.trial_types"),
    ('[session]\ntrials = [{ type = "gait9" }]\n', "session.trials[0].type"),
])
def test_trial_types_follow_the_one_rule(text, key):
    """The lab file's trial types are refused by the rule the workbooks use (shared.names):
    ending in a letter, at most the 24 characters a population sheet leaves."""
    from mocaplab.shared.names import TRIAL_TYPE_RULE

    with pytest.raises(ConfigError, match=rf"lab\.toml: {re.escape(key)}: .*") as err:
        lab.parse_config(text, source="lab.toml", base=lab.default_config())
    assert TRIAL_TYPE_RULE in str(err.value)


@pytest.mark.parametrize("text,key,why", [
    ("[gait]\ntrial_types = []\n", "gait.trial_types", "at least one"),
    ('[gait]\npelvis = "Nobody"\n', "gait.pelvis", "'Nobody' is not defined in [bodies]"),
    ('[session]\ntrials = [{ type = "gait" }, { type = "GAIT" }]\n', "session.trials[1].type",
     "the same as 'gait' but for case"),
], ids=["no gait trial type", "a pelvis body the lab has not", "gait and GAIT"])
def test_gait_and_session_keys_that_cannot_work_are_refused(text, key, why):
    """Issue 39, item 22: each passed ``lab --check`` and failed later (no gait trial ever, a
    pelvis of no body, a protocol that never finishes)."""
    with pytest.raises(ConfigError, match=rf"lab\.toml: {re.escape(key)}: .*{re.escape(why)}"):
        lab.parse_config(text, source="lab.toml", base=lab.default_config())


def test_a_pelvis_of_markers_or_of_a_body_is_taken():
    base = lab.default_config()
    assert lab.parse_config('[gait]\npelvis = "Pelvis"\n', source="l", base=base).gait.pelvis == ("Pelvis",)
    assert lab.parse_config('[gait]\npelvis = ["LASI", "RASI"]\n', source="l",
                            base=base).gait.pelvis == ("LASI", "RASI")


def _kinetics_lab(change: str) -> str:
    """The paper lab's [kinetics] with one thing changed (a TOML fragment over it)."""
    from importlib import resources

    text = resources.files("mocaplab.processing").joinpath("labs", "paper.toml").read_text()
    kinetics = text[text.index("[kinetics]"):]
    head = kinetics[:kinetics.index("[kinetics.segments")]
    segments = kinetics[len(head):]
    return {"feet": head.replace('feet = { L = "LFoot", R = "RFoot" }', "feet = {}") + segments,
            "shared body": head + segments.replace('body = "RShank"', 'body = "RThigh"', 1),
            "no length": head + segments.replace('distal = ["VRLAnkle", "VRMAnkle"]',
                                                 'distal = ["VRMKnee", "VRLKnee"]', 1),
            "foot on the thigh": head.replace('feet = { L = "LFoot", R = "RFoot" }',
                                              'feet = { L = "LFoot", R = "RThigh" }') + segments,
            }[change]


@pytest.mark.parametrize("change,why", [
    ("feet", "kinetics.feet: names no foot"),
    ("shared body", "'RShank' and 'RThigh' are both carried by body 'RThigh'"),
    ("no length", "segment 'RShank' runs from"),
    ("foot on the thigh", "the chain from 'RThigh' (side R) has 1 segment(s)"),
])
def test_kinetics_chains_that_cannot_be_solved_are_refused_at_load(change, why):
    """Issue 39, item 11: segments on each other's bodies (moments off by 7.8 N m/kg), a segment
    of no length (every value blank), ``feet = {}`` and a foot on the thigh's body all passed
    ``lab --check``; each is refused naming the segment."""
    text = 'name = "k"\n' + _kinetics_lab(change)
    with pytest.raises(ConfigError, match=re.escape(why)):
        lab.parse_config(text, source="lab.toml", base=lab.default_config())


def test_the_paper_labs_kinetics_still_load():
    assert lab.default_config().kinetics is not None

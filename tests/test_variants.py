"""The variant registry: nested dotted overrides, variants registered from outside the package
(in code and from a TOML file), importable factories, and the protection of the built-ins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trackers import variants as V
from trackers.fusion.agent import FusionAgent
from trackers.perception.agent import LocalAgent

ANGLES = np.linspace(-np.pi, np.pi, 360, endpoint=False)


def test_builtins_carry_their_names_and_cannot_be_replaced():
    assert {"local", "dkcf", "dkcf-adaptive"} <= V.BUILTIN_VARIANTS
    for name in V.BUILTIN_VARIANTS:
        assert V.VARIANTS[name].name == name
        with pytest.raises(ValueError, match="built in"):
            V.register_variant(name, V.VARIANTS["dkcf"])
    with pytest.raises(TypeError):
        V.VARIANTS["x"] = V.VARIANTS["dkcf"]  # the registry view is read-only


def test_nested_overrides_reach_nested_configs():
    cfg = V.configure("dkcf", {"consensus.limits.max_age": 2.5, "detector.eps": 0.25,
                               "consensus.association.gate_probability": 0.95})
    assert cfg.consensus.limits.max_age == 2.5 and cfg.detector.eps == 0.25
    assert cfg.consensus.association.gate_probability == 0.95
    assert cfg.consensus.rule == "dkcf" and cfg.name == "dkcf"
    base = V.VARIANTS["dkcf"].consensus.limits
    assert dataclasses.replace(base, max_age=2.5) == cfg.consensus.limits
    with pytest.raises(ValueError, match="MessageLimits has no field 'nope'"):
        V.configure("dkcf", {"consensus.limits.nope": 1})
    with pytest.raises(ValueError, match="not a config with fields"):
        V.configure("dkcf", {"consensus.rule.x": 1})
    with pytest.raises(ValueError, match="expected"):
        V.configure("dkcf", {"detector..eps": 1})


def test_register_a_variant_from_a_base_and_build_its_agent():
    cfg = V.register_variant("dkcf-wide", {"base": "dkcf", "detector": {"eps": 0.35},
                                           "description": "wider DBSCAN"})
    assert cfg.name == "dkcf-wide" and V.VARIANTS["dkcf-wide"] is cfg
    assert cfg.detector.eps == 0.35 and cfg.description == "wider DBSCAN"
    assert "dkcf-wide" in V.variant_names()
    agent = V.make_agent("dkcf-wide", "robot_0", beam_angles=ANGLES, range_max=8.0)
    assert isinstance(agent, FusionAgent) and agent._local.detector_config.eps == 0.35
    with pytest.raises(ValueError, match="already registered"):
        V.register_variant("dkcf-wide", {"base": "dkcf"})
    V.register_variant("dkcf-wide", {"base": "local"}, replace=True)
    assert V.VARIANTS["dkcf-wide"].factory is LocalAgent


@pytest.mark.parametrize(("name", "table", "match"), [
    ("a b", {"base": "dkcf"}, "letters, digits"),
    ("x,y", {"base": "dkcf"}, "letters, digits"),
    ("ok", {"base": "nope"}, "'base' must name"),
    ("ok", {}, "'base' must name"),
    ("ok", {"base": "dkcf", "detector": {"nope": 1}}, "DetectorConfig has no field"),
    ("ok", {"base": "dkcf", "detector": {"eps": -1.0}}, "ok"),
    ("ok", {"base": "dkcf", "factory": "no_such_module:X"}, "cannot import factory"),
    ("ok", {"base": "dkcf", "factory": "math:pi"}, "not callable"),
])
def test_bad_registrations_name_the_variant(name, table, match):
    with pytest.raises(ValueError, match=match):
        V.register_variant(name, table)
    assert name not in V.VARIANTS


def test_a_custom_factory_by_import_path():
    cfg = V.register_variant("mine", {"base": "local",
                                      "factory": "trackers.perception.agent:LocalAgent"})
    assert cfg.factory is LocalAgent
    assert V.factory_path(LocalAgent) == "trackers.perception.agent:LocalAgent"
    assert V.import_factory(V.factory_path(FusionAgent)) is FusionAgent
    with pytest.raises(ValueError, match="cannot be imported back"):
        V.factory_path(lambda *a, **k: None)


def test_variants_file_registers_every_table(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('''
[dkcf-slow]
base = "dkcf"
description = "messages kept for 2 s"
"detector.eps" = 0.25

[dkcf-slow.consensus.limits]
max_age = 2.0

[dkcf-slow-ci]
base = "dkcf-slow"
"consensus.rule" = "ci"
''')
    assert V.load_variants_file(path) == ["dkcf-slow", "dkcf-slow-ci"]
    slow, ci = V.VARIANTS["dkcf-slow"], V.VARIANTS["dkcf-slow-ci"]
    assert slow.detector.eps == 0.25 and slow.consensus.limits.max_age == 2.0
    assert ci.consensus.rule == "ci" and ci.consensus.limits.max_age == 2.0
    assert slow.description == "messages kept for 2 s"


def test_a_bad_variants_file_registers_nothing(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[good]\nbase = "dkcf"\n\n[bad]\nbase = "dkcf"\n"tracker.nope" = 1\n')
    with pytest.raises(ValueError, match=r"bad\.toml: variant 'bad'"):
        V.load_variants_file(path)
    assert "good" not in V.VARIANTS
    path.write_bytes(b"\xff\xfe not toml")
    with pytest.raises(ValueError, match="invalid TOML"):
        V.load_variants_file(path)
    with pytest.raises(ValueError, match="cannot read"):
        V.load_variants_file(tmp_path / "missing.toml")
    path.write_text('name = "x"\n')
    with pytest.raises(ValueError, match="must be a \\[variant\\] table"):
        V.load_variants_file(path)


def test_the_team_reaches_factories_that_take_it():
    """The fusion agent gets the team (a stranger's message is then rejected); a factory
    without a ``team`` keyword is built as before."""
    from trackers.fusion.messages import make_message
    from trackers.tracks import TrackSet

    team = ("robot_0", "robot_1")
    agent = V.make_agent("dkcf", "robot_0", beam_angles=ANGLES, range_max=8.0, team=team)
    agent.observe_detections(0.0, np.zeros((0, 2)), np.zeros((0, 2, 2)), 0.1)
    stranger = make_message("robot_9", 0.0, 0.1, TrackSet.empty(), np.zeros(0, np.int64),
                            np.zeros((0, 2)), np.zeros((0, 2, 2)))
    agent.fuse([stranger], 0.0)
    assert agent.stats["messages_rejected_unknown_sender"] == 1
    local = V.make_agent("local", "robot_0", beam_angles=ANGLES, range_max=8.0, team=team)
    assert isinstance(local, LocalAgent)


def test_the_variants_page_names_every_builtin_and_its_toml_loads(tmp_path):
    """docs/variants.md cannot fall behind the registry: its table lists exactly the built-in
    variants, and its TOML example registers."""
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "variants.md").read_text()
    section = page.split("## The registered variants", 1)[1].split("\n## ", 1)[0]
    listed = set(re.findall(r"^\| `([^`]+)` \|", section, re.MULTILINE))
    assert listed == set(V.BUILTIN_VARIANTS)
    toml = re.search(r"```toml\n(.*?)```", page, re.S).group(1)
    path = tmp_path / "v.toml"
    path.write_text(toml)
    names = V.load_variants_file(path)
    assert V.VARIANTS[names[-1]].consensus.limits.max_age == 2.0


CONFIGURED = [
    ("dkcf", {"detector.eps": 0.25, "consensus.limits.max_age": 2.0,
              "consensus.association.gate_probability": 0.95}),
    ("dkcf-adaptive", {"aligner.prior": None, "aligner.prior_std": (0.3, 0.05),
                       "weights.tau": 0.1, "tracker.max_misses": 9}),
    ("local", {"detector": V.VARIANTS["local"].detector.__class__(eps=0.2,
                                                                  cylinder_radius=0.1)}),
]


@pytest.mark.parametrize("name", sorted(V.BUILTIN_VARIANTS))
def test_every_builtin_round_trips_through_json_data(name):
    import json

    cfg = V.VARIANTS[name]
    data = V.variant_to_data(cfg)
    assert data["factory"] == V.factory_path(cfg.factory) and data["name"] == name
    assert V.variant_from_data(json.loads(json.dumps(data))) == cfg


@pytest.mark.parametrize(("base", "overrides"), CONFIGURED)
def test_configured_variants_round_trip_through_json_data(base, overrides):
    import json

    V.register_variant("rt-custom", {"base": base, "description": "mine"})
    cfg = V.configure("rt-custom", overrides)
    data = json.loads(json.dumps(V.variant_to_data(cfg)))
    back = V.variant_from_data(data)
    assert back == cfg and back.name == "rt-custom" and back.description == "mine"
    if base == "dkcf-adaptive":  # tuples are lists in the data, tuples again when rebuilt
        assert data["parts"]["aligner"]["fields"]["prior_std"] == [0.3, 0.05]
        assert back.aligner.prior_std == (0.3, 0.05)
        assert data["parts"]["consensus"]["fields"]["limits"]["type"] == (
            "trackers.fusion.messages:MessageLimits")


def test_variant_data_that_cannot_be_written_names_the_field():
    from trackers.perception.static_map import StaticMap

    with pytest.raises(ValueError, match="factory"):
        V.variant_to_data(dataclasses.replace(V.VARIANTS["local"], factory=lambda *a, **k: 0))
    walls = np.array([[[1.0, 1.0], [-1.0, 1.0]]])
    with_map = V.configure("local", {"detector.static_map": StaticMap.from_boxes(walls=walls)})
    with pytest.raises(ValueError, match="detector.static_map"):
        V.variant_to_data(with_map)

    @dataclasses.dataclass(frozen=True)
    class Local:
        x: float = 1.0

    with pytest.raises(ValueError, match="aligner: Local cannot be imported"):
        V.variant_to_data(dataclasses.replace(V.VARIANTS["local"], aligner=Local()))
    with pytest.raises(ValueError, match="weights: a config dataclass"):
        V.variant_to_data(dataclasses.replace(V.VARIANTS["local"], weights={"rule": "x"}))


def _data(**changes):
    data = V.variant_to_data(V.VARIANTS["dkcf"])
    data.update(changes)
    return data


def _with_field(part, name, value):
    data = V.variant_to_data(V.VARIANTS["dkcf"])
    data["parts"][part]["fields"][name] = value
    return data


@pytest.mark.parametrize(("data", "match"), [
    (_data(extra=1), "keys must be"),
    ({k: v for k, v in _data().items() if k != "parts"}, "keys must be"),
    (_data(name=3), "name: a string"),
    (_data(factory="os:getcwd"), "factory: 'os:getcwd' does not take"),
    (_data(factory="math:pi"), "not callable"),
    (_data(factory="../x:y"), "dotted names"),
    (_data(parts={"detector": None}), "parts: a mapping of exactly"),
    (_with_field("tracker", "nope", 1), "parts.tracker.nope: TrackerConfig has no field"),
    (_with_field("tracker", "max_misses", -3), "parts.tracker: TrackerConfig"),
    (_with_field("consensus", "limits", {"type": "collections:OrderedDict", "fields": {}}),
     "parts.consensus.limits.type: 'collections:OrderedDict' is not a dataclass"),
    (_with_field("consensus", "limits", {"type": "x"}), "parts.consensus.limits: a config"),
    (_with_field("consensus", "rule", {"a": 1}), "parts.consensus.rule: a config"),
])
def test_bad_variant_data_names_the_field(data, match):
    with pytest.raises(ValueError, match=match):
        V.variant_from_data(data)


def test_variant_data_of_code_not_installed_is_a_variant_import_error():
    with pytest.raises(V.VariantImportError, match="no_such_pkg"):
        V.variant_from_data(_data(factory="no_such_pkg.mod:Agent"))
    bad = _with_field("consensus", "limits", {"type": "trackers.fusion.messages:Nope",
                                              "fields": {}})
    with pytest.raises(V.VariantImportError, match="parts.consensus.limits.type"):
        V.variant_from_data(bad)
    assert issubclass(V.VariantImportError, ValueError)


def test_a_field_the_data_leaves_out_keeps_its_default():
    data = V.variant_to_data(V.VARIANTS["dkcf"])
    del data["parts"]["detector"]["fields"]["static_margin"]
    assert V.variant_from_data(data) == V.VARIANTS["dkcf"]


def test_a_factory_module_that_fails_to_import_leaves_nothing_registered(tmp_path, monkeypatch):
    """Any error raised while importing a factory's module (not only ImportError) is a
    ValueError naming the factory, and a variants file then registers none of its variants."""
    (tmp_path / "broken_agents.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(V.VariantImportError, match="RuntimeError: boom at import"):
        V.import_factory("broken_agents:Agent")
    path = tmp_path / "v.toml"
    path.write_text('[fine]\nbase = "dkcf"\n\n[broken]\nbase = "local"\n'
                    'factory = "broken_agents:Agent"\n')
    with pytest.raises(ValueError, match="broken"):
        V.load_variants_file(path)
    assert "fine" not in V.VARIANTS

"""Scenario.to_toml: a complete, commented TOML document that Scenario.from_toml loads back equal,
and docs/scenario_format.md names every field of the scenario's parts."""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkcf_env.world.scenario import (
    MAX_SECONDS,
    PRESETS,
    Arena,
    BoxObstacle,
    CylinderObstacle,
    FixRegion,
    LidarSpec,
    LocalizationSpec,
    NetworkSpec,
    ObjectPath,
    PhysicsSpec,
    RobotSpec,
    Scenario,
    get_scenario,
)
from dkcf_env.world.scenario_toml import field_docs

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
INF = math.inf

#: TOML table path (no indices) -> the dataclass written there; None is the top level.
TABLES = {
    None: Scenario, "arena": Arena, "arena.boxes": BoxObstacle,
    "arena.cylinders": CylinderObstacle, "robots": RobotSpec, "robots.lidar": LidarSpec,
    "robots.localization": LocalizationSpec, "robots.localization.fix_regions": FixRegion,
    "objects": ObjectPath, "physics": PhysicsSpec, "network": NetworkSpec,
}


def _load(text: str) -> Scenario:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(text, encoding="utf-8")
        return Scenario.from_toml(path)


def _round_trip(sc: Scenario) -> Scenario:
    text = sc.to_toml()
    tomllib.loads(text)  # plain TOML, whatever the loader adds
    return _load(text)


def _lidar_pair() -> Scenario:
    paper = get_scenario("paper")
    return paper.with_overrides({
        "robots.0.lidar": LidarSpec(n_beams=90, fov=math.pi, range_min=0.0, range_max=12.5,
                                    noise_std=0.0, dropout=0.0),
        "robots.1.lidar": LidarSpec(n_beams=8192, fov=2.0 * math.pi + 1e-12, range_max=1000.0,
                                    noise_std=0.1 + 0.2, dropout=0.999999),
    })


def _fix_regions() -> Scenario:
    regions = (FixRegion(-INF, -INF, INF, INF, rate_scale=0.25, std_scale=3.0),
               FixRegion(-1.5, -INF, 1.5, INF),
               FixRegion(0, 0, 1, 1, rate_scale=1, std_scale=1e-300))  # ints become floats
    return get_scenario("paper").with_overrides({
        "robots.0.localization": LocalizationSpec.drifting(regions[1:]),
        "robots.1.localization": dataclasses.replace(LocalizationSpec.accurate(),
                                                     fix_regions=regions, fix_rate=0.0,
                                                     initial_std=(0.0, 0.0, 0.0)),
    })


def _many_robots() -> Scenario:
    robots = tuple(RobotSpec(name=f"r{i}", start=(-4.0 + 2.0 * i, 4.0, -math.pi + 0.5 * i),
                             wheel_radius=0.09, wheel_base=0.1 + 0.05 * i,
                             lidar=LidarSpec(n_beams=1 + 7 * i))
                   for i in range(5))
    return Scenario(name='odd "name" \\ with\ttabs\nnewline \x7f \u00e9\u2028 \U0001F600',
                    arena=Arena(size=(12.0, 10.0), wall_thickness=1e-3, wall_height=2.5),
                    robots=robots, physics=PhysicsSpec(timestep=0.004, control_period=0.02),
                    network=NetworkSpec(latency_mean=0.0, latency_jitter=0.0, drop_prob=1.0,
                                        max_range=3.5),
                    seconds=1e-1 * 3)


CASES = {
    "default": Scenario,
    "lidars": _lidar_pair,
    "fix_regions": _fix_regions,
    "many_robots": _many_robots,
    "no_objects": lambda: dataclasses.replace(get_scenario("empty"), objects=()),
    "long": lambda: get_scenario("paper").with_overrides({
        "seconds": MAX_SECONDS, "objects.0.speed": 0.0, "objects.1.phase": math.nextafter(1, 0),
        "objects.2.phase_jitter": 0.5, "arena.boxes.1.yaw": -3.0, "network.max_range": 1e300}),
}


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_round_trips_equal(name):
    sc = get_scenario(name)
    assert _round_trip(sc) == sc


@pytest.mark.parametrize("case", sorted(CASES))
def test_scenarios_with_overrides_round_trip_equal(case):
    sc = CASES[case]()
    again = _round_trip(sc)
    assert again == sc
    assert again.to_toml() == sc.to_toml()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seconds=st.floats(0.1, MAX_SECONDS),
    latency=st.floats(0.0, 1e3),
    jitter_frac=st.floats(0.0, 1.0),
    drop=st.floats(0.0, 1.0),
    noise=st.floats(0.0, 1e6),
    yaw=st.floats(-math.pi, math.pi),
    speed=st.floats(0.0, 1e6),
    phase=st.floats(0.0, 1.0, exclude_max=True),
    fix_std=st.tuples(*[st.floats(1e-300, 1e300)] * 3),
    xmin=st.floats(allow_nan=False, max_value=0.0),
    name=st.text(st.characters(blacklist_categories=("Cs",)), max_size=20),
)
def test_numeric_fields_round_trip_exactly(seconds, latency, jitter_frac, drop, noise, yaw,
                                           speed, phase, fix_std, xmin, name):
    sc = get_scenario("paper").with_overrides({
        "name": name,
        "seconds": seconds,
        "network": NetworkSpec(latency, min(latency, latency * jitter_frac), drop),
        "robots.1.lidar.noise_std": noise,
        "robots.0.start": (-3.5, -0.5, yaw),
        "objects.3.speed": speed,
        "objects.3.phase": phase,
        "robots.0.localization": dataclasses.replace(
            LocalizationSpec.drifting((FixRegion(xmin, -INF, 1.0, INF),)), fix_std=fix_std),
    })
    assert _round_trip(sc) == sc


def _documented_keys(text: str) -> list[tuple[str | None, str, str]]:
    """(table path, key, the comment lines right above it joined) of every key line."""
    out, table, comment = [], None, []
    for line in text.splitlines():
        if line.startswith("#"):
            comment.append(line[1:].strip())
            continue
        header = re.fullmatch(r"\[\[?([\w.]+)\]\]?", line)
        if header:
            table = header.group(1)
        elif line.strip():
            key = line.split("=", 1)[0].strip()
            out.append((table, key, " ".join(comment)))
        comment = []
    return out


@pytest.mark.parametrize("case", ["paper", "empty", "fix_regions", "no_objects"])
def test_every_field_has_its_comment(case):
    sc = get_scenario(case) if case in PRESETS else CASES[case]()
    text = sc.to_toml()
    keys = _documented_keys(text)
    seen: dict[str | None, set[str]] = {}
    for table, key, comment in keys:
        doc = field_docs(TABLES[table])[key]
        assert doc, f"{TABLES[table].__name__}.{key} has no documentation"
        assert comment == doc, (table, key)
        seen.setdefault(table, set()).add(key)
    # every field is written: as a key, or as the sub-table it is
    for table, keys_here in seen.items():
        names = {f.name for f in dataclasses.fields(TABLES[table])}
        subtables = {t.rpartition(".")[2] for t in TABLES
                     if t and (t.rpartition(".")[0] or None) == table and t in seen}
        assert keys_here | subtables == names, table


def test_every_part_documents_every_field():
    for cls in TABLES.values():
        missing = [k for k, v in field_docs(cls).items() if not v]
        assert not missing, f"{cls.__name__}: {missing}"


def test_an_edited_file_loads_with_the_change(tmp_path):
    paper = get_scenario("paper")
    text = paper.to_toml()
    assert text.count("\nlatency_mean = 0.15\n") == 1
    # the second robot's lidar: the second n_beams line of the file
    first = text.index("n_beams = 360")
    second = text.index("n_beams = 360", first + 1)
    edited = (text[:second] + "n_beams = 720" + text[second + len("n_beams = 360"):]).replace(
        "\nlatency_mean = 0.15\n", "\nlatency_mean = 0.25\n")
    path = tmp_path / "edited.toml"
    path.write_text(edited, encoding="utf-8")
    sc = Scenario.from_toml(path)
    assert sc == paper.with_overrides({"robots.1.lidar.n_beams": 720,
                                       "network.latency_mean": 0.25})
    # a deleted line takes the field's default
    path.write_text(text.replace("\nslip_rate = 0.5\n", "\n"), encoding="utf-8")
    assert Scenario.from_toml(path).robots[0].localization.slip_rate == LocalizationSpec().slip_rate
    # the written file also takes a base-less [overrides] table appended to it
    path.write_text(text + '\n[overrides]\n"objects.0.speed" = 0.1\n', encoding="utf-8")
    assert Scenario.from_toml(path) == paper.with_overrides({"objects.0.speed": 0.1})


# ---------------------------------------------------------------------------- the reference page
def _doc_sections(text: str) -> dict[str, set[str]]:
    """Heading line -> the backquoted names in the first column of the tables under it."""
    out: dict[str, set[str]] = {}
    heading = None
    for line in text.splitlines():
        if line.startswith("#"):
            heading = line
            out[heading] = set()
        elif heading and (m := re.match(r"\|\s*`([\w]+)`", line)):
            out[heading].add(m.group(1))
    return out


def test_scenario_format_page_names_every_field():
    sections = _doc_sections((ROOT / "docs" / "scenario_format.md").read_text(encoding="utf-8"))
    for cls in TABLES.values():
        matching = [h for h in sections if f"({cls.__name__})" in h]
        assert len(matching) == 1, f"no single section for {cls.__name__}: {matching}"
        names = {f.name for f in dataclasses.fields(cls) if f.init}
        assert sections[matching[0]] == names, cls.__name__


def test_scenario_format_page_example_loads(tmp_path):
    text = (ROOT / "docs" / "scenario_format.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, flags=re.DOTALL)
    assert blocks, "no toml example"
    for i, block in enumerate(blocks):
        path = tmp_path / f"example_{i}.toml"
        path.write_text(block, encoding="utf-8")
        Scenario.from_toml(path)  # every example is a valid scenario file
    assert any(_load(b) == get_scenario("paper") for b in blocks)

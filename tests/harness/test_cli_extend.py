"""Extending the bench from the command line: TOML scenarios, variants files, ``--agent``,
``--grid``, ``dkcf summarize``, the listings, the render formats and the plain terminal
tables (short real episodes)."""

from __future__ import annotations

import csv
import json
import sys

import pytest

from dkcf_env.harness import cli, cli_extend
from dkcf_env.harness.cli_sweep import markdown_to_text
from dkcf_env.harness.sweep import run_sweep
from dkcf_env.harness.sweep_trials import Trial, make_trials
from dkcf_env.world.scenario import PRESETS, Scenario, get_scenario
from trackers.variants import BUILTIN_VARIANTS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - python 3.10
    import tomli as tomllib

AGENT = "synthetic.agents:SilentLocalAgent"


@pytest.fixture(autouse=True)
def _loaded_files_forgotten():
    """Leave the CLI's cache of loaded variants files as the test found it (the registry
    itself is restored by conftest's fixture)."""
    yield
    cli_extend._LOADED_FILES.clear()


def _refused(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


def _rows(path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _world_file(tmp_path, capsys, name="mine.toml", preset="empty"):
    assert cli.main(["scenarios", "show", preset]) == 0
    path = tmp_path / name
    path.write_text(capsys.readouterr().out)
    return path


# ----------------------------------------------------------------------------- scenarios
def test_scenarios_lists_the_presets_and_shows_one_as_toml(tmp_path, capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name, factory in PRESETS.items():
        line = next(ln for ln in lines if ln.split()[:1] == [name])
        assert " ".join(factory.__doc__.split())[:30] in line
    path = _world_file(tmp_path, capsys, preset="paper")
    assert Scenario.from_dict(tomllib.loads(path.read_text())) == get_scenario("paper")
    assert "nope" in _refused(["scenarios", "show", "nope"], capsys)
    _refused(["scenarios", "show"], capsys)


def test_run_takes_a_toml_scenario_and_writes_to_its_name(tmp_path, capsys, monkeypatch):
    path = _world_file(tmp_path, capsys)
    assert cli.main(["run", "--scenario", str(path), "--seconds", "1", "--variants", "local",
                     "--out-dir", str(tmp_path / "runs")]) == 0  # fmt: skip
    assert (tmp_path / "runs" / "mine" / "recording_local.npz").is_file()
    assert cli.main(["run", "--scenario", "empty", "--seconds", "1", "--variants", "local",
                     "--out-dir", str(tmp_path / "runs")]) == 0  # fmt: skip
    assert (tmp_path / "runs" / "empty" / "metrics.json").is_file()
    assert not (tmp_path / "runs" / "paper").exists()
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text("robots = 3\n")
    err = _refused(["run", "--scenario", "bad.toml", "--out-dir", "out"], capsys)
    assert "argument --scenario" in err and "bad.toml" in err
    assert "argument --scenario" in _refused(["sweep", "--scenario", "gone.toml"], capsys)
    assert not (tmp_path / "out").exists()


def test_a_sweep_of_a_toml_scenario_carries_it_and_preset_trials_keep_their_ids(tmp_path,
                                                                                 capsys):
    path = _world_file(tmp_path, capsys)
    (trial,) = make_trials([0], ["local"], str(path), seconds=1.0)
    assert trial.scenario == "mine" and trial.trial_id.startswith("mine_local_s0_")
    assert Trial.from_fields(json.loads(json.dumps(trial.fields()))) == trial
    assert trial.world() == get_scenario("empty").with_overrides({"seconds": 1.0}) or \
        trial.world() == get_scenario("empty")
    (preset,) = make_trials([0], ["local"], "empty", seconds=1.0)
    assert set(preset.fields()) == {"scenario", "variant", "seed", "seconds", "overrides"}
    assert preset.scenario_toml is None
    a = run_sweep([0], ["local"], tmp_path / "a", scenario=str(path), seconds=1.0,
                  backend="serial", progress=False, plots=False)
    b = run_sweep([0], ["local"], tmp_path / "b", scenario="empty", seconds=1.0,
                  backend="serial", progress=False, plots=False)
    strip = [{k: v for k, v in r.items() if k not in ("trial_id", "scenario")} for r in a.rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("trial_id", "scenario")}
                     for r in b.rows]  # the same world, the same rows
    assert {r["scenario"] for r in a.rows} == {"mine"}


# ----------------------------------------------------------------------------- variants
VARIANTS_TOML = """
[loose-local]
base = "local"
description = "local tracking with a wider DBSCAN radius"
"detector.eps" = 0.35
"""


def test_variants_lists_the_registry_with_a_file(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text(VARIANTS_TOML)
    assert cli.main(["variants", "--variants-file", str(path)]) == 0
    out = capsys.readouterr().out
    for name in [*BUILTIN_VARIANTS, "loose-local"]:
        assert any(line.split()[:1] == [name] for line in out.splitlines()), name
    assert "local tracking with a wider DBSCAN radius" in out
    assert cli.main(["variants", "--variants-file", str(path)]) == 0  # again: no double load
    capsys.readouterr()
    assert "--variants-file" in _refused(["variants", "--variants-file", "none.toml"], capsys)


def test_a_variants_file_reaches_the_workers_of_a_pool_sweep(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text(VARIANTS_TOML)
    out = tmp_path / "sweep"
    assert "argument --variants" in _refused(["sweep", "--variants", "loose-local", "--out",
                                              str(out)], capsys)  # fmt: skip
    rc = cli.main(["sweep", "--variants-file", str(path), "--variants", "local,loose-local",
                   "--seeds", "2", "--seconds", "1", "--workers", "2", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    rows = _rows(out / "trials.csv")
    assert {r["variant"] for r in rows} == {"local", "loose-local"} and len(rows) == 16


# ----------------------------------------------------------------------------- --agent
def test_agent_runs_the_variants_parts_with_another_factory_in_a_pool_sweep(tmp_path, capsys):
    out = tmp_path / "sweep"
    rc = cli.main(["sweep", "--agent", AGENT, "--variants", "local", "--seeds", "2",
                   "--seconds", "1", "--workers", "2", "--out", str(out)])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    rows = _rows(out / "trials.csv")
    assert {r["variant"] for r in rows} == {"local+synthetic.agents.SilentLocalAgent"}
    assert all(float(r["n_hyp"]) == 0 for r in rows if r["view"] == "global")
    assert any(float(r["n_hyp"]) > 0 for r in rows if r["view"] == "local")
    capsys.readouterr()
    err = _refused(["run", "--agent", AGENT, "--variants", "dkcf"], capsys)
    assert "argument --agent" in err and "aligner" in err
    assert "argument --agent" in _refused(["run", "--agent", "no_such_pkg:Agent"], capsys)


def test_agent_in_run_and_render(tmp_path, capsys):
    assert cli.main(["run", "--agent", AGENT, "--variants", "local", "--seconds", "1",
                     "--out-dir", str(tmp_path), "--name", "a"]) == 0  # fmt: skip
    assert (tmp_path / "a" / "recording_local+synthetic.agents.SilentLocalAgent.npz").is_file()
    args = cli.parse_args(["render", "--agent", AGENT, "--variant", "local", "--out",
                           str(tmp_path / "v.gif")])  # fmt: skip
    assert args.variant == "local+synthetic.agents.SilentLocalAgent"


# ----------------------------------------------------------------------------- --grid
def test_grid_arguments_become_the_sweeps_override_lists(tmp_path):
    args = cli.parse_args(["sweep", "--grid", "detector.eps=0.2,0.3", "--grid",
                           "network.latency_mean=0.1,0.2,0.3", "--override", "tracker.max_misses=4",
                           "--out", str(tmp_path / "s")])  # fmt: skip
    assert args.overrides_grid == [{"network.latency_mean": v} for v in (0.1, 0.2, 0.3)]
    assert args.agent_grid == [{"tracker.max_misses": 4, "detector.eps": v} for v in (0.2, 0.3)]
    args = cli.parse_args(["sweep", "--grid", "robots.0.start=[-3.5,-0.5,0],[-3.4,-0.5,0]",
                           "--out", str(tmp_path / "s")])  # fmt: skip
    assert args.overrides_grid == [{"robots.0.start": [-3.5, -0.5, 0]},
                                   {"robots.0.start": [-3.4, -0.5, 0]}]
    args = cli.parse_args(["sweep", "--out", str(tmp_path / "s")])
    assert args.overrides_grid is None and args.agent_grid is None


@pytest.mark.parametrize("grid, words", [
    (["--grid", "detector.eps=0.2,-1"], ["detector.eps=0.2,-1"]),
    (["--grid", "network.latency_mean=0.1,abc"], ["latency_mean"]),
    (["--grid", "detector.eps=0.2", "--grid", "detector.eps=0.3"], ["twice"]),
    (["--grid", "detector.eps=0.2,0.2"], ["repeated"]),
    (["--grid", "detector.eps=0.2,0.3", "--override", "detector.eps=0.1"], ["also"]),
    (["--grid", "detector.eps=" + ",".join(str(i / 1e4 + 0.1) for i in range(1000)),
      "--seeds", "2000"], ["limit"]),
    (["--grid", "no-equals"], ["path=v1"]),
])
def test_a_bad_grid_is_refused_before_anything_runs(grid, words, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    err = _refused(["sweep", *grid, "--out", "out"], capsys)
    assert "argument --grid" in err and all(w in err for w in words), err
    assert list(tmp_path.iterdir()) == []


def test_a_grid_sweep_then_summarize_rebuilds_the_same_outputs(tmp_path, capsys):
    out = tmp_path / "grid"
    rc = cli.main(["sweep", "--grid", "detector.eps=0.2,0.3", "--grid",
                   "network.latency_mean=0.1,0.2", "--variants", "local", "--seeds", "1",
                   "--seconds", "1", "--backend", "serial", "--out", str(out)])  # fmt: skip
    assert rc == 0
    printed = capsys.readouterr().out
    rows = _rows(out / "trials.csv")
    assert len({(r["overrides"], r["agent_overrides"]) for r in rows}) == 4
    summary = (out / "summary.md").read_text()
    assert "&Delta;" in summary or "| " in summary  # the file keeps its Markdown
    assert "&" not in printed and "|" not in printed and "```" not in printed
    csv_bytes, md_bytes = (out / "trials.csv").read_bytes(), summary.encode()
    (out / "trials.csv").unlink()
    for png in out.glob("*.png"):
        png.unlink()
    assert cli.main(["summarize", str(out)]) == 0
    assert (out / "trials.csv").read_bytes() == csv_bytes
    assert (out / "summary.md").read_bytes() == md_bytes
    assert list(out.glob("*.png"))
    capsys.readouterr()
    (tmp_path / "empty").mkdir()
    assert "no trial files" in _refused(["summarize", str(tmp_path / "empty")], capsys)


# ----------------------------------------------------------------------------- terminal
def test_sweep_prints_a_plain_aligned_table(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["sweep", "--variants", "local,dkcf", "--seeds", "1", "--seconds", "1",
                     "--backend", "serial", "--out", str(out)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "&Delta;" in (out / "summary.md").read_text()
    assert "&" not in printed and "|" not in printed and "***" not in printed
    assert "Delta Mean (dkcf - local)" in printed
    header = next(line for line in printed.splitlines() if line.startswith("Configuration"))
    assert header.split() == ["Configuration", "Mean", "Median", "Std", "Dev", "Range", "n"]


def test_markdown_to_text_aligns_columns():
    text = markdown_to_text("# Title\n\n| A | Num |\n|---|---:|\n| ***x*** | |\n"
                            "| &Delta; y | *+0.5* |\n| long name | 10.25 |\n")
    assert text.splitlines() == ["Title", "=====", "", "A" + " " * 12 + "Num",
                                 "---------  -----", "x", "Delta y" + " " * 5 + "+0.5",
                                 "long name  10.25"]


# ----------------------------------------------------------------------------- render
def test_render_without_an_mp4_encoder_fails_before_rendering(tmp_path, monkeypatch, capsys):
    from dkcf_env.harness import video

    monkeypatch.setattr(video, "has_mp4_encoder", lambda: False)
    monkeypatch.setattr(video, "run_episode", lambda *a, **k: pytest.fail("rendered"))
    err = _refused(["render", "--out", str(tmp_path / "v.mp4")], capsys)
    assert "pip install imageio-ffmpeg" in err and "argument --out" in err
    with pytest.raises(RuntimeError, match="pip install imageio-ffmpeg"):
        video.write_episode_video(tmp_path / "v.mp4")
    assert list(tmp_path.iterdir()) == []


def test_render_shows_progress_and_writes_the_format_asked_for(tmp_path, capsys):
    from dkcf_env.harness.video import has_mp4_encoder

    path = tmp_path / ("v.mp4" if has_mp4_encoder() else "v.gif")
    assert cli.main(["render", "--seconds", "1", "--every", "3", "--out", str(path)]) == 0
    err = capsys.readouterr().err
    assert "simulate" in err and "draw overlays" in err
    assert [p.name for p in tmp_path.iterdir()] == [path.name] and path.stat().st_size > 0


def test_review_fixes_output_folders_grid_values_and_agent_names(tmp_path, capsys):
    """An output folder below a plain file is refused up front; 1 and 1.0 are one grid value;
    --agent names its variants as run_episode(agent_factory=...) does."""
    from dkcf_env.harness import cli
    from trackers.variants import with_factory

    plain = tmp_path / "afile"
    plain.write_text("x")
    for argv in (["run", "--out-dir", str(plain)], ["sweep", "--out", str(plain / "x")]):
        with pytest.raises(SystemExit) as exc:
            cli.parse_args(argv)
        assert exc.value.code == 2
        assert "exists and is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.parse_args(["sweep", "--grid", "detector.eps=1,1.0", "--out", str(tmp_path / "g")])
    assert "repeated" in capsys.readouterr().err
    from synthetic.agents import SilentLocalAgent

    args = cli.parse_args(["run", "--variants", "local", "--agent", AGENT,
                           "--out-dir", str(tmp_path / "r")])
    assert args.variants == [with_factory("local", SilentLocalAgent)[1]]

"""``dkcf bench``: the benchmarks come from the source checkout's ``scripts/benchmarks``; without
it, or without a dev-only package, one line says what to install and the command exits 2."""

from __future__ import annotations

import sys

import synthetic

from dkcf_env.harness import cli

INSTALL = 'pip install -e ".[dev]"'


def test_every_section_is_in_the_source_checkout():
    bench = cli.bench_scripts() / "benchmarks"
    for target in cli.BENCH_SECTIONS.values():
        module, func = target.split(":")
        path = bench / f"{module.split('.', 1)[1]}.py"
        assert f"def {func}(" in path.read_text(encoding="utf-8"), target


def test_bench_without_a_source_checkout_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "bench_scripts", lambda: tmp_path / "site-packages" / "scripts")
    assert cli.main(["bench", "scoring"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "source checkout" in lines[0] and INSTALL in lines[0]


def test_bench_names_a_missing_dev_only_package(monkeypatch, capsys):
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.delitem(sys.modules, "benchmarks.scoring", raising=False)
    monkeypatch.setitem(sys.modules, "motmetrics", None)  # import motmetrics fails
    assert cli.main(["bench", "env", "scoring"]) == 2
    out = capsys.readouterr()
    assert out.out == ""  # nothing ran: every section is imported first
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "'motmetrics'" in lines[0] and INSTALL in lines[0]


def test_scoring_benchmark_runs_and_agrees_with_motmetrics(monkeypatch, capsys):
    monkeypatch.setattr(sys, "path", list(sys.path))
    scoring_vs_motmetrics = cli.load_benchmark("scoring")
    out = scoring_vs_motmetrics(synthetic.synthetic_recording(seconds=4.0, seed=1), repeats=1)
    assert out["agree"] and out["n_frames"] == 40 and out["n_rows"] == 4
    assert "py-motmetrics" in capsys.readouterr().out

"""The ``dkcf`` command end to end on short episodes (real simulation, real files)."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from dkcf_env.harness.cli import build_parser, main
from dkcf_env.harness.recording import Recording


def _png_ok(path) -> None:
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert img.std() > 1.0  # not blank


def test_run_prints_the_mota_table_and_writes_figures(tmp_path, capsys):
    rc = main(["run", "--seconds", "3", "--seed", "1", "--out-dir", str(tmp_path),
               "--name", "short"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0].split()
    assert header[:4] == ["robot", "view", "variant", "mota"]
    body = [line.split() for line in out.splitlines()[2:] if line.startswith("robot_")]
    assert len(body) == 2 * 2 * 3  # robots x views x variants
    assert {b[2] for b in body} == {"local", "dkcf", "dkcf-adaptive"}
    run_dir = tmp_path / "short"
    rows = json.loads((run_dir / "metrics.json").read_text())
    for b, r in zip(body, rows):
        assert b[:3] == [r["robot"], r["view"], r["variant"]]
        assert float(b[3]) == pytest.approx(r["mota"], abs=5e-4)
    for v in ("local", "dkcf", "dkcf-adaptive"):
        for fig in ("tracks", "errors", "scene"):
            _png_ok(run_dir / f"{fig}_{v}.png")
        rec = Recording.load(run_dir / f"recording_{v}.npz")
        assert rec.variant == v and rec.n_frames == 30


def test_sweep_writes_table_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "--seeds", "2", "--seconds", "2", "--variants", "local,dkcf",
            "--out", str(out), "--workers", "2"]  # fmt: skip
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "4 trials run" in first
    with open(out / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 2 * 2 * 2  # seeds x variants x robots x views
    assert "MOTA" in (out / "summary.md").read_text() or "mota" in (out / "summary.md").read_text()
    assert main(args) == 0
    assert "0 trials run, 4 already done" in capsys.readouterr().out


def test_sweep_and_run_take_agent_overrides_as_dotted_paths(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "--seeds", "1", "--seconds", "2", "--variants", "local", "--out", str(out),
            "--backend", "serial", "--override", "tracker.max_misses=3",
            "--override", "network.latency_mean=0.2"]  # fmt: skip
    assert main(args) == 0
    capsys.readouterr()
    with open(out / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["agent_overrides"] for r in rows} == {'{"tracker.max_misses":3}'}
    assert {r["overrides"] for r in rows} == {'{"network.latency_mean":0.2}'}
    with pytest.raises(SystemExit) as exc:  # refused before anything runs, one line
        main(["run", "--seconds", "1", "--out-dir", str(tmp_path / "r"), "--override",
              "detector__eps=0.3"])  # fmt: skip
    assert exc.value.code == 2
    assert re.search(r"'detector__eps'.*'detector\.eps'", capsys.readouterr().err)
    assert not (tmp_path / "r").exists()


def test_render_writes_a_video(tmp_path):
    path = tmp_path / "episode.gif"
    assert main(["render", "--seconds", "1", "--every", "2", "--out", str(path)]) == 0
    assert path.is_file()
    frames = Image.open(path)
    assert frames.n_frames == 6  # frames 0, 2, 4, 6, 8 and the last one (9)


def test_every_command_has_help():
    parser = build_parser()
    for cmd in ("run", "sweep", "summarize", "scenarios", "variants", "bench", "render"):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([cmd, "--help"])
        assert exc.value.code == 0


def test_bad_arguments_fail_clearly(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--override", "no-equals-sign"])
    assert "path=value" in capsys.readouterr().err
    assert main(["bench", "no-such-section"]) == 2


@pytest.mark.skipif(shutil.which("dkcf") is None, reason="console script not installed")
def test_console_script_is_installed():
    res = subprocess.run(["dkcf", "--help"], capture_output=True, text=True, check=False)
    assert res.returncode == 0 and "run" in res.stdout and "sweep" in res.stdout
    res = subprocess.run([sys.executable, "-m", "dkcf_env.harness.cli", "run", "--help"],
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert res.returncode == 0 and "--variants" in res.stdout

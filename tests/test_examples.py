"""Every example of ``scripts/examples`` runs, with tiny durations, and prints what it promises.

Each example is imported by path and its ``main(argv)`` called in this process (the numba
kernels are loaded once for all of them); one is also run as a script. Variants the examples
register are removed again afterwards, so the registry of the other tests is untouched.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackers.variants import unregister_variant, variant_names

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "scripts" / "examples"

#: example -> (argv with tiny durations, {tmp} for tmp_path; strings its output must hold)
EXAMPLES = {
    "custom_scenario": (["--seconds", "4"],
                        ["scenario 'team3': 3 robots", "robot_2: 180 beams", "2 pillars",
                         "robot    view    variant", "robot_2  global  dkcf-adaptive"]),
    "custom_variant": (["--seconds", "4"],
                       ["registered from my_variants.toml:",
                        "dkcf-adaptive-circle, dkcf-adaptive-circle-tight", "mota dkcf-adaptive-circle", "delta",
                        "robot_0  local", "robot_1  global"]),
    "custom_agent": (["--seconds", "4", "--min-speed", "0.2"],
                     ["robot    view    variant", "robot_0  local   local-moving",
                      "robot_1  global  local-moving"]),
    "grid_sweep": (["--seconds", "3", "--out", "{tmp}/sweep", "--workers", "2"],
                   ["8 trials run, 0 already done, 0 failed", "summary: ", "# Sweep summary",
                    '"network.drop_prob":0.3', "&Delta; Mean (dkcf-adaptive &minus; dkcf)",
                    "mean global MOTA"]),
    "analyse_recording": (["--seconds", "4", "--out", "{tmp}/episode.npz"],
                          ["loaded ", "mean error to the nearest object", "re-scored",
                           "mota (0.5 m)", "replayed 'local' on the recorded detections"]),
    "rl_loop": (["--steps", "20", "--max-cycles", "15", "--tracking"],
                ["vector env: 2 robots, observation 1496 = 4 x 374",
                 "mean team_coverage reward over 20 steps",
                 "mean tracking quality (tracked - false tracks) over 15 steps"]),
}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"dkcf_example_{name}",
                                                  EXAMPLES_DIR / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # as an import would: classes and pickles find it
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def registry_restored():
    before = set(variant_names())
    yield
    for name in set(variant_names()) - before:
        unregister_variant(name)


def test_every_example_is_tested_and_has_the_promised_shape():
    files = {p.stem for p in EXAMPLES_DIR.glob("*.py")}
    assert files == set(EXAMPLES), "an example without a test here (or a test without it)"
    for name in files:
        source = (EXAMPLES_DIR / f"{name}.py").read_text()
        tree = ast.parse(source)
        assert ast.get_docstring(tree), f"{name}: no module docstring"
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), name
        assert 'if __name__ == "__main__":\n    main()' in source, name
        assert len(source.splitlines()) <= 90, f"{name}: keep examples short"


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_runs_and_prints_what_it_promises(name, tmp_path, capsys, registry_restored):
    argv, expected = EXAMPLES[name]
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert _load(name).main(argv) == 0
    out = capsys.readouterr().out
    for text in expected:
        assert text in out, f"{name}: {text!r} not in its output:\n{out}"
    if name == "grid_sweep":
        assert (tmp_path / "sweep" / "summary.md").is_file()
        assert (tmp_path / "sweep" / "trials.csv").is_file()
    if name == "analyse_recording":
        assert (tmp_path / "episode.npz").is_file()


def test_an_example_runs_as_a_script():
    proc = subprocess.run([sys.executable, str(EXAMPLES_DIR / "custom_agent.py"), "--seconds",
                           "2"], check=False, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert proc.returncode == 0, proc.stderr
    assert "local-moving" in proc.stdout

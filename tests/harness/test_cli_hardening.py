"""``dkcf`` under bad arguments: one line naming the flag, status 2, nothing created; a sweep
with failed trials exits 1; and a fuzz of the validation layer (:func:`cli.parse_args`)."""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkcf_env.harness import cli
from dkcf_env.harness.sweep_store import folder_lock


def _refused(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("argv, flag", [
    (["run", "--variants", "nope"], "--variants"),
    (["run", "--seconds", "0"], "--seconds"),
    (["run", "--seconds", "-5"], "--seconds"),
    (["run", "--seconds", "nan"], "--seconds"),
    (["run", "--seconds", "inf"], "--seconds"),
    (["run", "--seed", "-1"], "--seed"),
    (["run", "--name", "../../escape"], "--name"),
    (["run", "--name", "a/b"], "--name"),
    (["run", "--name", ".."], "--name"),
    (["run", "--override", "detector.eps=abc"], "--override"),
    (["sweep", "--seeds", "0"], "--seeds"),
    (["sweep", "--seeds", "1000000000"], "--seeds"),
    (["sweep", "--workers", "0"], "--workers"),
    (["sweep", "--first-seed", "-3"], "--first-seed"),
    (["sweep", "--trial-timeout", "0"], "--trial-timeout"),
    (["sweep", "--variants", "nope"], "--variants"),
    (["sweep", "--scenario", "nope"], "--scenario"),
    (["sweep", "--override", "robots.7.start=[0,0,0]"], "--override"),
    (["sweep", "--override", "network.latency_mean=abc"], "--override"),
    (["sweep", "--override", "tracker.max_misses=-4"], "--override"),
    (["render", "--every", "0"], "--every"),
    (["render", "--variant", "nope"], "--variant"),
    (["render", "--seconds", "nan"], "--seconds"),
])
def test_a_bad_value_is_one_line_naming_the_flag_and_creates_nothing(argv, flag, tmp_path,
                                                                      monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    where = {"run": ["--out-dir", "out"], "sweep": ["--out", "out"],
             "render": ["--out", "out/v.gif"]}[argv[0]]
    err = _refused(argv + where, capsys)
    assert f"argument {flag}" in err and argv[2] in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_a_run_name_cannot_leave_the_output_folder(tmp_path, capsys):
    base = tmp_path / "a" / "b"
    _refused(["run", "--out-dir", str(base), "--name", "../../escape"], capsys)
    assert not (tmp_path / "escape").exists() and not base.exists()


def test_a_sweep_with_failed_trials_exits_1_and_says_where_the_tracebacks_are(
        tmp_path, monkeypatch, capsys):
    import dkcf_env.harness.rollout

    def broken(*args, **kwargs):
        raise RuntimeError("injected simulation fault")

    monkeypatch.setattr(dkcf_env.harness.rollout, "simulate", broken)
    out = tmp_path / "sweep"
    rc = cli.main(["sweep", "--seeds", "2", "--seconds", "1", "--variants", "local",
                   "--backend", "serial", "--out", str(out)])  # fmt: skip
    assert rc == 1
    err = capsys.readouterr().err
    assert "2 of 2 trials failed" in err
    files = sorted((out / "trials").glob("*.json"))
    assert len(files) == 2 and all(str(f) in err for f in files)


def test_a_sweep_into_a_busy_folder_exits_2_naming_it(tmp_path, capsys):
    import os

    out = tmp_path / "sweep"
    out.mkdir()
    with folder_lock(out):
        rc = cli.main(["sweep", "--seeds", "1", "--seconds", "1", "--variants", "local",
                       "--backend", "serial", "--out", str(out)])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert str(out) in err and f"pid {os.getpid()}" in err
    assert not (out / "trials.csv").exists()


# ----------------------------------------------------------------------------- fuzz
_NUMBERS = st.one_of(
    st.integers(-(10**30), 10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "1e400", "-0", "0", "1", "2", "0.5", "1e-300", " 3",
                     "0x10", "1_000", "", "-"]),
)
_WORDS = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["local", "dkcf", "dkcf-adaptive", "ci", "local,dkcf", "dkcf,dkcf", ",",
                     "paper", "empty", "nope", "a/b", "..", ".", "x.gif", "x.mp4", "x.avi"]),
)
_OVERRIDES = st.one_of(
    st.text(max_size=16),
    st.tuples(st.sampled_from(["network.latency_mean", "robots.0.start", "robots.9.start",
                               "detector.eps", "tracker.max_misses", "seconds", "objects",
                               "consensus.gamma", "weights", "detector", "a.b.c", ""]),
              st.one_of(_NUMBERS, _WORDS, st.just("[0,0,0]"), st.just("[1e999]"),
                        st.just("{}"), st.just("null"), st.just("true"))
              ).map(lambda kv: f"{kv[0]}={kv[1]}"),
)
_FLAGS = {
    "run": {"--seconds": _NUMBERS, "--seed": _NUMBERS, "--variants": _WORDS,
            "--name": _WORDS, "--scenario": _WORDS, "--override": _OVERRIDES},
    "sweep": {"--seconds": _NUMBERS, "--seeds": _NUMBERS, "--first-seed": _NUMBERS,
              "--workers": _NUMBERS, "--trial-timeout": _NUMBERS, "--variants": _WORDS,
              "--scenario": _WORDS, "--override": _OVERRIDES, "--backend": _WORDS},
    "render": {"--seconds": _NUMBERS, "--seed": _NUMBERS, "--every": _NUMBERS,
               "--variant": _WORDS, "--scenario": _WORDS, "--override": _OVERRIDES,
               "--out": _WORDS},
}


@st.composite
def _argv(draw) -> list[str]:
    command = draw(st.sampled_from(sorted(_FLAGS)))
    flags = draw(st.lists(st.sampled_from(sorted(_FLAGS[command])), max_size=5))
    argv = [command]
    for flag in flags:
        argv += [flag, draw(_FLAGS[command][flag])]
    return argv


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(argv=_argv())
def test_fuzzed_arguments_are_valid_or_refused_with_status_2(argv):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            args = cli.parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 2, (argv, err.getvalue())
        assert len(err.getvalue().strip().splitlines()) == 1, err.getvalue()
        return
    # accepted: the values are the ones main may use without further checks
    assert args.seconds is None or (math.isfinite(args.seconds) and args.seconds > 0)
    assert args.seed >= 0 if hasattr(args, "seed") else True
    if args.command == "sweep":
        assert args.seeds >= 1 and args.first_seed >= 0
        assert args.workers is None or args.workers >= 1
        assert args.trial_timeout is None or math.isfinite(args.trial_timeout)
    if args.command == "run":
        assert Path(args.name).name == args.name and args.name not in (".", "..")
    if args.command == "render":
        assert args.every >= 1

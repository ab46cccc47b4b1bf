"""What a recording says of its agents: the full variant configuration (a custom variant's
recording replays in an interpreter that never registered it) and the odometry of every frame
(a custom agent gets in ``run_episode`` the observation the env gives it)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dkcf_env.harness.recording import Recording
from dkcf_env.harness.rollout import make_scenario, replay, run_episode, simulate, track
from trackers import variants as V
from trackers.perception.agent import LocalAgent

#: per agent name, the observations :class:`OdomAgent` was given: (keys, odom, scan, pose)
SEEN: dict[str, list[tuple]] = {}


class OdomAgent(LocalAgent):
    """A researcher's agent that reads the whole observation, odometry included."""

    def observe(self, obs, t):
        SEEN.setdefault(self.name, []).append(
            (sorted(obs), np.array(obs["odom"]), np.array(obs["scan"]), np.array(obs["pose"])))
        return super().observe(obs, t)


def _tracks(rec: Recording) -> dict[str, np.ndarray]:
    out = {}
    for (a, v), log in rec.tracks.items():
        for f in ("frame", "ids", "x", "P"):
            out[f"trk/{a}/{v}/{f}"] = getattr(log, f)
    for a, log in rec.detections.items():
        for f in ("frame", "z", "R"):
            out[f"det/{a}/{f}"] = getattr(log, f)
    return out


_FRESH = textwrap.dedent("""
    import json, sys
    import numpy as np
    from dkcf_env.harness.recording import Recording
    from dkcf_env.harness.rollout import replay
    from trackers.variants import VARIANTS

    assert "prov-custom" not in VARIANTS
    rec = Recording.load(sys.argv[1])
    out = {}
    for label, res in (("own", replay(rec)), ("true", replay(rec, localization="true"))):
        assert res.variant == "prov-custom", res.variant
        for (a, v), log in res.recording.tracks.items():
            for f in ("frame", "ids", "x", "P"):
                out[f"{label}/trk/{a}/{v}/{f}"] = getattr(log, f)
        for a, log in res.recording.detections.items():
            for f in ("frame", "z", "R"):
                out[f"{label}/det/{a}/{f}"] = getattr(log, f)
        out[f"{label}/metrics"] = np.frombuffer(json.dumps(res.metrics).encode(), np.uint8)
    # a recording whose factory is not importable here still loads; replay says why
    other = Recording.load(sys.argv[2])
    assert other.variant_config is None and other.variant_data is not None
    try:
        replay(other)
    except ValueError as e:
        assert "prov_agents" in str(e), e
    else:
        raise AssertionError("replay of an unimportable factory did not fail")
    assert replay(other, "dkcf").variant == "dkcf"
    np.savez(sys.argv[3], **out)
""")


def test_a_custom_variant_replays_bit_for_bit_in_an_interpreter_that_never_registered_it(
        tmp_path, monkeypatch):
    cfg = V.register_variant("prov-custom", {
        "base": "dkcf-adaptive", "tracker.max_misses": 7, "detector.eps": 0.28,
        "consensus.limits.max_age": 2.0, "aligner.prior_std": [0.25, 0.03]})
    res = run_episode("paper", "prov-custom", seed=5, seconds=4.0,
                      agent_overrides={"weights.tau": 0.07})
    rec = res.recording
    # the configuration the agents had: registered overrides and agent overrides applied,
    # the scenario's map named, not stored
    want = V.configure(cfg, {"weights.tau": 0.07})
    assert rec.variant_config == want and rec.static_map == "scenario"
    path = rec.save(tmp_path / "rec.npz")
    meta = json.loads(np.load(path)["__meta__"].tobytes().decode())
    assert meta["variant_config"]["parts"]["tracker"]["fields"]["max_misses"] == 7
    assert meta["variant_config"]["parts"]["detector"]["fields"]["static_map"] is None
    assert meta["static_map"] == "scenario"
    back = Recording.load(path)
    assert back.variant_config == want and back.static_map == "scenario"

    # the same recording with a factory of a module the fresh interpreter cannot import
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / "prov_agents.py").write_text(
        "from trackers.fusion.agent import FusionAgent\n\n"
        "class PassAgent(FusionAgent):\n    pass\n")
    monkeypatch.syspath_prepend(str(mods))
    from prov_agents import PassAgent  # made above

    other = dataclasses.replace(rec, variant_config=dataclasses.replace(
        rec.variant_config, factory=PassAgent))
    other_path = other.save(tmp_path / "other.npz")
    assert Recording.load(other_path).variant_config.factory is PassAgent  # importable here

    expected = {f"own/{k}": v for k, v in _tracks(rec).items()}
    here_true = replay(back, localization="true")  # detects again, with the scenario's map
    expected.update({f"true/{k}": v for k, v in _tracks(here_true.recording).items()})
    out = tmp_path / "fresh.npz"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-c", _FRESH, str(path), str(other_path), str(out)],
                   check=True, cwd=tmp_path, env={**env, "MUJOCO_GL": "egl"}, timeout=300)
    with np.load(out) as fresh:
        assert json.loads(fresh["own/metrics"].tobytes().decode()) == json.loads(
            json.dumps(res.metrics))
        assert json.loads(fresh["true/metrics"].tobytes().decode()) == json.loads(
            json.dumps(here_true.metrics))
        for key, value in expected.items():
            assert fresh[key].dtype == value.dtype and np.array_equal(fresh[key], value), key
    assert any(len(rec.tracks[(a, "global")]) for a in rec.agents)


def test_replay_without_a_variant_needs_the_recordings_own_configuration(tmp_path):
    """A recording of a variant that cannot be written as data (a local factory) saves
    without it, with a warning; replay then needs a name. A registered name still works."""
    class Local(LocalAgent):
        pass

    cfg = dataclasses.replace(V.VARIANTS["local"], factory=Local)
    V.register_variant("prov-local-class", cfg)
    rec = run_episode("empty", "prov-local-class", seed=1, seconds=1.0).recording
    assert rec.variant_config.factory is Local and rec.static_map == "scenario"
    assert replay(rec).variant == "prov-local-class"  # in memory: the configuration is there
    with pytest.warns(UserWarning, match="not stored"):
        path = rec.save(tmp_path / "r.npz")
    back = Recording.load(path)
    assert back.variant_config is None and back.static_map is None
    with pytest.raises(ValueError, match="replay\\(recording, 'prov-local-class'\\)"):
        replay(back)
    again = replay(back, "prov-local-class")
    for key, log in rec.tracks.items():
        assert np.array_equal(again.recording.tracks[key].x, log.x)


def test_a_detector_map_of_another_origin_is_not_claimed_as_the_scenarios():
    """use_map=False with a map of the user's own: the recording does not pretend to know
    the configuration (it could not rebuild the map)."""
    from dkcf_env.harness.rollout import static_map_of

    own_map = static_map_of(make_scenario("empty"))
    rec = run_episode("paper", "local", seed=0, seconds=0.5, use_map=False,
                      agent_overrides={"detector.static_map": own_map}).recording
    assert rec.variant_config is None and rec.static_map is None
    plain = run_episode("paper", "local", seed=0, seconds=0.5, use_map=False).recording
    assert plain.variant_config == V.VARIANTS["local"] and plain.static_map is None


def _env_observations(seed: int, seconds: float) -> dict[str, list[dict]]:
    """Every robot's observation of every frame, the env stepped directly with the
    explorers (as the interleaved loop of test_rollout does)."""
    from dkcf_env.world.env import parallel_env
    from dkcf_env.world.policies import ExplorerPolicy

    sc = make_scenario("paper", seconds)
    env = parallel_env(scenario=sc)
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    names = env.possible_agents
    explorers = {a: ExplorerPolicy(sc, a, u.policy_rng(a)) for a in names}
    out: dict[str, list[dict]] = {a: [] for a in names}
    for k in range(sc.max_cycles):
        for a in names:
            out[a].append({key: np.array(v) for key, v in obs[a].items()})
        if k + 1 < sc.max_cycles:
            obs, _, _, _, _ = env.step({a: explorers[a](obs[a]) for a in names})
    env.close()
    return out


def test_a_custom_agent_sees_the_env_loops_observation_odometry_included():
    seed, seconds = 3, 3.0
    V.register_variant("prov-odom", dataclasses.replace(V.VARIANTS["local"], factory=OdomAgent))
    ref = _env_observations(seed, seconds)
    SEEN.clear()
    rec = run_episode("paper", "prov-odom", seed=seed, seconds=seconds).recording
    assert set(SEEN) == set(ref)
    for a, frames in ref.items():
        seen = SEEN[a]
        assert len(seen) == len(frames) == rec.n_frames
        for k, (obs, (keys, odom, scan, pose)) in enumerate(zip(frames, seen)):
            assert keys == sorted(obs) == ["odom", "pose", "pose_cov", "scan"], (a, k)
            assert np.array_equal(odom, obs["odom"]), (a, k)
            assert np.array_equal(scan, obs["scan"]) and np.array_equal(pose, obs["pose"])
        i = rec.agent_index(a)
        assert np.array_equal(rec.odom[:, i], np.array([o["odom"] for o in frames]))
    assert np.abs(rec.odom).max() > 0.1  # the robots move
    # the same odometry when the agents are given the true poses (the scans detected again)
    SEEN.clear()
    track(simulate("paper", seed, seconds), "prov-odom", localization="true")
    for a, frames in ref.items():
        assert all(np.array_equal(o["odom"], s[1]) for o, s in zip(frames, SEEN[a]))


def test_recordings_without_odometry_give_agents_the_three_fields(tmp_path):
    """A recording written before odometry (no odom array) still tracks its scans again;
    the agents then get scan, pose and pose_cov only."""
    rec = run_episode("empty", "local", seed=2, seconds=0.5).recording
    old = dataclasses.replace(rec, odom=None, variant_config=None, static_map=None)
    back = Recording.load(old.save(tmp_path / "old.npz"))
    assert back.odom is None and back.variant_config is None
    with pytest.raises(ValueError, match="replay\\(recording, 'local'\\)"):
        replay(back)

    class ThreeFields(LocalAgent):
        def observe(self, obs, t):
            assert sorted(obs) == ["pose", "pose_cov", "scan"] and len(obs) == 3
            with pytest.raises(KeyError):
                obs["odom"]
            return super().observe(obs, t)

    V.register_variant("prov-three", dataclasses.replace(V.VARIANTS["local"],
                                                         factory=ThreeFields))
    assert replay(back, "prov-three", localization="true").variant == "prov-three"

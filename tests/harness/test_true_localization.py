"""The ground-truth-localization control: ``localization="true"`` runs the agents on the same
scans with the robots' true poses (the upper bound of each variant beside its estimated-pose
run), ``"estimated"`` (the default) is the episode as it always was."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from dkcf_env.harness import rollout
from dkcf_env.harness.recording import Recording
from dkcf_env.harness.rollout import (
    TRUE_POSE_COV,
    make_scenario,
    replay,
    run_episode,
    run_variants,
    simulate,
    static_map_of,
    track,
    track_variants,
)
from dkcf_env.world.lidar import beam_angles
from trackers.perception.detection import detect
from trackers.variants import configure

SEED, SECONDS = 2, 8.0
#: the documented near-certain pose covariance, written out independently of the constant
TINY_COV = np.diag([1e-4**2, 1e-4**2, 1e-5**2])
ARRAYS = ("t", "object_ids", "object_pos", "object_vel", "visible", "true_pose", "pose",
          "pose_cov", "scans", "n_beams")


@pytest.fixture(scope="module")
def episode():
    """(simulation, dkcf result with estimated poses, dkcf result with true poses)."""
    sim = simulate("paper", SEED, SECONDS)
    return sim, track(sim, "dkcf"), track(sim, "dkcf", localization="true")


def assert_same_outputs(a: Recording, b: Recording) -> None:
    """Detections, tracks and message counters bit-identical."""
    assert a.detections.keys() == b.detections.keys()
    for agent in a.detections:
        for part in ("frame", "z", "R"):
            np.testing.assert_array_equal(getattr(a.detections[agent], part),
                                          getattr(b.detections[agent], part))
    assert a.tracks.keys() == b.tracks.keys()
    for key in a.tracks:
        for part in ("frame", "ids", "x", "P"):
            np.testing.assert_array_equal(getattr(a.tracks[key], part),
                                          getattr(b.tracks[key], part))
    assert a.messages.keys() == b.messages.keys()
    for name in a.messages:
        np.testing.assert_array_equal(a.messages[name], b.messages[name])


def test_the_true_pose_covariance_is_the_documented_one():
    np.testing.assert_array_equal(TRUE_POSE_COV, TINY_COV)
    assert not TRUE_POSE_COV.flags.writeable
    assert np.linalg.eigvalsh(TRUE_POSE_COV).min() > 0


@pytest.mark.parametrize("bad", ["truth", "TRUE", "", None, 1, ("true",)])
def test_a_bad_localization_fails_before_anything_is_simulated(bad, monkeypatch, episode):
    sim, est, _ = episode

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated")

    monkeypatch.setattr(rollout, "simulate", no_simulation)
    match = r"localization must be one of 'estimated', 'true', got"
    with pytest.raises(ValueError, match=match):
        run_episode("paper", "dkcf", SEED, SECONDS, localization=bad)
    with pytest.raises(ValueError, match=match):
        run_variants("paper", ("local", "dkcf"), SEED, SECONDS, localization=bad)
    with pytest.raises(ValueError, match=match):
        track(sim, "dkcf", localization=bad)
    with pytest.raises(ValueError, match=match):
        replay(est.recording, "dkcf", localization=bad)
    with pytest.raises(ValueError, match=match):
        next(track_variants(no_simulation, ["dkcf"], localization=bad, isolate=True))


def test_estimated_is_the_default_and_bit_identical_to_it():
    sc = make_scenario("paper", SECONDS)
    plain = run_episode(sc, "dkcf-adaptive", SEED)
    named = run_episode(sc, "dkcf-adaptive", SEED, localization="estimated")
    assert plain.localization == named.localization == "estimated"
    assert plain.recording.localization == named.recording.localization == "estimated"
    assert json.dumps(plain.metrics) == json.dumps(named.metrics)  # floats exactly, same keys
    assert plain.agent_stats == named.agent_stats
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(plain.recording, name),
                                      getattr(named.recording, name))
    assert_same_outputs(plain.recording, named.recording)


def test_every_agent_observes_its_true_pose_on_the_recorded_scans(episode):
    """The detections of each robot are detect() run here on its recorded scan with its
    recorded true pose and the documented covariance; the scans are the same as with
    estimated poses, and the recording's poses stay the believed ones."""
    sim, est, true = episode
    sc, rec = sim.scenario, true.recording
    assert true.localization == rec.localization == "true"
    detector = configure("dkcf", {"detector.static_map": static_map_of(sc)}).detector
    n_det = 0
    for i, a in enumerate(rec.agents):
        lidar = sc.robots[i].lidar
        angles = beam_angles(lidar)
        config = replace(detector, range_max=lidar.range_max)  # as the agent's own
        scans = rec.scans_of(a).astype(np.float64)
        for k in range(rec.n_frames):
            want = detect(scans[k], angles, rec.true_pose[k, i], TINY_COV, config)
            z, R = rec.detections[a].at(k)
            np.testing.assert_array_equal(z, want.z)
            np.testing.assert_array_equal(R, want.R)
            n_det += len(z)
            believed = detect(scans[k], angles, rec.pose[k, i], rec.pose_cov[k, i], config)
            np.testing.assert_array_equal(est.recording.detections[a].at(k)[0], believed.z)
    assert n_det > 0
    # truth stays truth, beliefs stay beliefs: only what the agents were given changed
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(rec, name), getattr(est.recording, name))
    assert np.abs(rec.pose - rec.true_pose)[1:].max() > 1e-3  # the robots did drift


def test_replay_with_true_poses_detects_again_from_the_scans(episode):
    sim, est, true = episode
    again = replay(est.recording, "dkcf", localization="true")
    assert again.localization == again.recording.localization == "true"
    assert_same_outputs(again.recording, true.recording)
    assert json.dumps(again.metrics) == json.dumps(true.metrics)
    # and back: a recording of true poses replayed with estimated ones is the estimated run
    back = replay(true.recording, "dkcf", localization="estimated")
    assert_same_outputs(back.recording, est.recording)
    # the same localization reuses the recorded detections, and reproduces the tracks
    same = replay(true.recording, "dkcf", localization="true")
    assert_same_outputs(same.recording, true.recording)
    # without scans there is nothing to detect again from
    bare = Recording(**{**est.recording.__dict__, "scans": None, "n_beams": None})
    with pytest.raises(ValueError, match="localization='true' needs the recording's scans"):
        replay(bare, "dkcf", localization="true")
    assert replay(bare, "dkcf").localization == "estimated"


def test_run_variants_and_track_variants_pass_it_through(episode):
    sim, _, true = episode
    results = run_variants("paper", ("dkcf", "dkcf-adaptive", "local"), SEED, SECONDS,
                           localization="true")
    assert_same_outputs(results["dkcf"].recording, true.recording)
    alone = track(sim, "dkcf-adaptive", localization="true")  # replayed by run_variants
    assert_same_outputs(results["dkcf-adaptive"].recording, alone.recording)
    assert json.dumps(results["dkcf-adaptive"].metrics) == json.dumps(alone.metrics)
    assert {r.localization for r in results.values()} == {"true"}
    shared = list(track_variants(sim, ["local", "dkcf"], localization="true", record=False))
    assert [r.localization for r in shared] == ["true", "true"]
    assert json.dumps(shared[1].metrics) == json.dumps(true.metrics)


def test_the_recording_keeps_its_localization(episode, tmp_path):
    _, est, true = episode
    loaded = Recording.load(true.recording.save(tmp_path / "true.npz"))
    assert loaded.localization == "true"
    np.testing.assert_array_equal(loaded.pose, true.recording.pose)
    assert Recording.load(est.recording.save(tmp_path / "est.npz")).localization == "estimated"

    def rewrite(name: str, change) -> object:
        """A copy of the saved true recording with its metadata changed by ``change``."""
        src, dst = tmp_path / "true.npz", tmp_path / name
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
            for item in zin.namelist():
                data = zin.read(item)
                if item == "__meta__.npy":
                    arr = np.load(zin.open(item))
                    meta = json.loads(arr.tobytes().decode())
                    change(meta)
                    raw = np.frombuffer(json.dumps(meta).encode(), np.uint8)
                    with zout.open(item, "w") as fh:
                        np.lib.format.write_array(fh, raw)
                    continue
                zout.writestr(item, data)
        return dst

    # written before the field existed: the agents had the believed poses
    assert Recording.load(rewrite("old.npz", lambda m: m.pop("localization"))).localization \
        == "estimated"
    for bad in ("truth", 1, None):
        path = rewrite("bad.npz", lambda m, bad=bad: m.update(localization=bad))
        with pytest.raises(ValueError, match="metadata 'localization' must be one of"):
            Recording.load(path)
    with pytest.raises(ValueError, match="localization must be one of"):
        Recording(**{**est.recording.__dict__, "localization": "perfect"})


def test_true_poses_pay_off_for_the_drifting_robot():
    """Local MOTA with true vs estimated poses (variant ``local``), paired over 5 seeds of
    60 s: the drifting robot_0 gains clearly on every seed. The well-localized robot_1 (~1 cm
    of error) neither gains nor loses more than noise: true poses are not a strict upper bound
    of the pipeline's MOTA (its mean is ~0.002 lower over 12 seeds, see the report), so its
    check is a tolerance."""
    diff: dict[str, list[float]] = {"robot_0": [], "robot_1": []}
    for seed in range(5):
        sim = simulate("paper", seed, 60.0)
        mota = {loc: {r["robot"]: r["mota"] for r in track(sim, "local", record=False,
                                                            localization=loc).metrics
                      if r["view"] == "local"}
                for loc in ("estimated", "true")}
        for robot, d in diff.items():
            d.append(mota["true"][robot] - mota["estimated"][robot])
    gain0, gain1 = np.array(diff["robot_0"]), np.array(diff["robot_1"])
    assert gain0.min() > 0.1 and gain0.mean() > 0.3, gain0
    assert gain1.mean() >= -0.01 and gain1.min() >= -0.03, gain1

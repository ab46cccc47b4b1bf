"""Recording files: a saved recording loads back equal; anything else a file can hold (wrong
shapes, dtypes or metadata, truncated or random bytes, a decompression bomb) gives a ValueError
that names the file and the key, never a foreign exception or a huge allocation; concurrent
saves to one path each leave a complete file."""

from __future__ import annotations

import io
import json
import os
import threading
import tracemalloc
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkcf_env.harness.recording import (
    MAX_EXPANSION,
    MIN_LOAD_BUDGET,
    DetectionLog,
    Recording,
    TrackLog,
)
from trackers.variants import VARIANTS, variant_to_data

T, N, M, B = 6, 2, 3, 8
AGENTS = ["robot_0", "robot_1"]


def small_recording() -> Recording:
    """A consistent recording of T frames, N robots, M objects, B beams (no simulation)."""
    rng = np.random.default_rng(0)
    tracks = {(a, v): TrackLog(np.array([0, 1, 1, 5]), np.array([1, 1, 2, 1]),
                               rng.normal(size=(4, 4)), np.tile(np.eye(4), (4, 1, 1)))
              for a in AGENTS for v in ("local", "global")}
    detections = {a: DetectionLog(np.array([0, 2, 2]), rng.normal(size=(3, 2)),
                                  np.tile(0.01 * np.eye(2), (3, 1, 1))) for a in AGENTS}
    return Recording(
        scenario_name="paper", variant="dkcf", seed=3, dt=0.1, agents=list(AGENTS),
        t=0.1 * np.arange(T), object_ids=np.arange(M), object_pos=rng.normal(size=(T, M, 2)),
        object_vel=rng.normal(size=(T, M, 2)), visible=rng.random((T, N, M)) < 0.5,
        true_pose=rng.normal(size=(T, N, 3)), pose=rng.normal(size=(T, N, 3)),
        pose_cov=np.tile(0.01 * np.eye(3), (T, N, 1, 1)), detections=detections,
        tracks=tracks, messages={"sent": np.ones((T, N), np.int64)},
        scenario={"name": "paper"}, scans=rng.uniform(0, 5, (T, N, B)).astype(np.float32),
        odom=rng.normal(size=(T, N, 2)), variant_config=VARIANTS["dkcf"],
        static_map="scenario")


def _members(rec: Recording, tmp_path) -> dict[str, np.ndarray]:
    path = rec.save(tmp_path / "good.npz")
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def _meta(arrays: dict) -> dict:
    return json.loads(arrays["__meta__"].tobytes().decode())


def _with_meta(arrays: dict, meta: dict) -> dict:
    return {**arrays, "__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8)}


def _variant_field(part: str, name: str, value) -> dict:
    data = variant_to_data(VARIANTS["dkcf"])
    data["parts"][part]["fields"][name] = value
    return data


def _write(tmp_path, arrays: dict, name: str = "bad.npz"):
    path = tmp_path / name
    np.savez_compressed(path, **arrays)
    return path


def test_round_trip_is_exact(tmp_path):
    rec = small_recording()
    back = Recording.load(rec.save(tmp_path / "r.npz"))
    for name in ("t", "object_ids", "object_pos", "object_vel", "visible", "true_pose", "pose",
                 "pose_cov", "odom", "scans"):
        a, b = getattr(rec, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert back.variant_config == VARIANTS["dkcf"] and back.static_map == "scenario"
    for key, log in rec.tracks.items():
        other = back.tracks[key]
        assert all(np.array_equal(getattr(log, f), getattr(other, f))
                   for f in ("frame", "ids", "x", "P"))
    assert back.agents == AGENTS and back.seed == 3 and back.dt == 0.1
    assert np.array_equal(back.messages["sent"], rec.messages["sent"])


def unequal_lidars() -> Recording:
    """:func:`small_recording` with robot 1's lidar of 5 beams of B: its scans padded with NaN."""
    rec = small_recording()
    rec.scans[:, 1, 5:] = np.nan
    rec.n_beams = np.array([B, 5])
    return rec


def test_unequal_lidars_round_trip(tmp_path):
    rec = unequal_lidars()
    back = Recording.load(rec.save(tmp_path / "r.npz"))
    assert np.array_equal(back.scans, rec.scans, equal_nan=True)
    assert back.n_beams.dtype == np.int64 and back.n_beams.tolist() == [B, 5]
    assert back.scans_of("robot_1").shape == (T, 5)
    assert np.array_equal(back.scans_of("robot_1"), rec.scans[:, 1, :5])
    assert back.scans_of("robot_0").shape == (T, B)


def test_equal_lidars_are_not_padded_and_old_files_read_as_equal(tmp_path):
    rec = small_recording()
    assert rec.n_beams.tolist() == [B, B]  # filled in from the scans
    arrays = _members(rec, tmp_path)
    assert arrays["n_beams"].tolist() == [B, B] and not np.isnan(arrays["scans"]).any()
    del arrays["n_beams"]  # written before n_beams existed
    back = Recording.load(_write(tmp_path, arrays, "old.npz"))
    assert back.n_beams.tolist() == [B, B] and np.array_equal(back.scans, rec.scans)
    no_scans = {k: v for k, v in arrays.items() if k != "scans"}
    assert Recording.load(_write(tmp_path, no_scans, "none.npz")).n_beams is None


@pytest.mark.parametrize(("change", "key"), [
    (lambda a: {**a, "n_beams": np.array([B, 0])}, "'n_beams'"),
    (lambda a: {**a, "n_beams": np.array([B, B + 1])}, "'n_beams'"),
    (lambda a: {**a, "n_beams": np.array([B - 1, 5])}, "'n_beams'"),  # B wider than any
    (lambda a: {**a, "n_beams": np.array([B, 4])}, "'scans'"),  # beam 4 of robot 1 is a range
    (lambda a: {**a, "n_beams": np.array([B, 5, 5])}, "'n_beams'"),
    (lambda a: {**a, "n_beams": np.array([B, 5.0])}, "'n_beams'"),
    (lambda a: {k: v for k, v in a.items() if k != "scans"}, "'n_beams' without 'scans'"),
])
def test_inconsistent_beam_counts_name_the_key(tmp_path, change, key):
    path = _write(tmp_path, change(_members(unequal_lidars(), tmp_path)))
    with pytest.raises(ValueError, match=key) as info:
        Recording.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(("change", "key"), [
    (lambda a: {**a, "pose": a["pose"][:, :, :2]}, "'pose'"),                 # (T, N, 2)
    (lambda a: {**a, "true_pose": a["true_pose"][:5]}, "'true_pose'"),        # 5 of T frames
    (lambda a: {**a, "t": np.array([str(x) for x in a["t"]])}, "'t'"),         # string times
    (lambda a: {**a, "visible": a["visible"].astype(np.float64)}, "'visible'"),
    (lambda a: {**a, "t": a["t"][::-1].copy()}, "'t'"),                       # time reversed
    (lambda a: {**a, "trk/robot_0/local/frame": np.array([0, 1, 1, T])}, "trk/robot_0/local"),
    (lambda a: {**a, "trk/robot_1/global/frame": np.array([-1, 1, 1, 2])}, "trk/robot_1"),
    (lambda a: {**a, "det/robot_0/z": a["det/robot_0/z"][:2]}, "det/robot_0/z"),
    (lambda a: {**a, "pose_cov": np.full_like(a["pose_cov"], np.nan)}, "'pose_cov'"),
    (lambda a: {**a, "msg/sent": a["msg/sent"][:, :1]}, "msg/sent"),
    (lambda a: {k: v for k, v in a.items() if k != "object_vel"}, "'object_vel'"),
    (lambda a: _with_meta(a, {**_meta(a), "agents": "robot_0"}), "'agents'"),
    (lambda a: _with_meta(a, {**_meta(a), "agents": ["robot_0", "robot_0"]}), "'agents'"),
    (lambda a: _with_meta(a, {**_meta(a), "seed": "zero"}), "'seed'"),
    (lambda a: _with_meta(a, {**_meta(a), "seed": True}), "'seed'"),
    (lambda a: _with_meta(a, {**_meta(a), "dt": -1}), "'dt'"),
    (lambda a: _with_meta(a, {**_meta(a), "tracks": [["robot_9", "local"]]}), "'tracks'"),
    (lambda a: _with_meta(a, {k: v for k, v in _meta(a).items() if k != "messages"}),
     "'messages'"),
    (lambda a: {**a, "odom": a["odom"][:, :, :1]}, "'odom'"),
    (lambda a: {**a, "odom": np.full_like(a["odom"], np.inf)}, "'odom'"),
    (lambda a: {**a, "odom": a["odom"].astype(np.int64)}, "'odom'"),
    (lambda a: _with_meta(a, {**_meta(a), "static_map": "mine"}), "'static_map'"),
    (lambda a: _with_meta(a, {k: v for k, v in _meta(a).items() if k != "variant_config"}),
     "'static_map' without 'variant_config'"),
    (lambda a: _with_meta(a, {**_meta(a), "variant_config": [1]}), "'variant_config'"),
    (lambda a: _with_meta(a, {**_meta(a), "variant_config": _variant_field(
        "tracker", "nope", 1)}), "'variant_config': .*parts.tracker.nope"),
    (lambda a: _with_meta(a, {**_meta(a), "variant_config": _variant_field(
        "detector", "static_map", {"type": "trackers.perception.static_map:StaticMap",
                                   "fields": {}})}), "parts.detector.static_map"),
    (lambda a: {**a, "__meta__": np.frombuffer(b"{not json", np.uint8)}, "not JSON"),
    (lambda a: {**a, "__meta__": np.frombuffer(b"\xff\xfe", np.uint8)}, "not JSON"),
])
def test_inconsistent_files_name_the_key(tmp_path, change, key):
    """Every check of Recording.load names the file and the key."""
    path = _write(tmp_path, change(_members(small_recording(), tmp_path)))
    with pytest.raises(ValueError, match=key) as info:
        Recording.load(path)
    assert str(path) in str(info.value)


def test_other_version_and_format_are_named(tmp_path):
    arrays = _members(small_recording(), tmp_path)
    with pytest.raises(ValueError, match="format version 99"):
        Recording.load(_write(tmp_path, _with_meta(arrays, {**_meta(arrays), "version": 99})))
    other = np.frombuffer(json.dumps({"format": "something else"}).encode(), np.uint8)
    with pytest.raises(ValueError, match="is not a dkcf-env recording"):
        Recording.load(_write(tmp_path, {"a": np.zeros(3), "__meta__": other}))


@pytest.mark.parametrize("content", [
    b"",
    b"PK\x03\x04 truncated",
    bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8)),
])
def test_unreadable_bytes_are_not_a_valid_recording(tmp_path, content):
    path = tmp_path / "junk.npz"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="not a valid dkcf-env recording"):
        Recording.load(path)


def test_a_truncated_recording_is_not_valid(tmp_path):
    data = small_recording().save(tmp_path / "r.npz").read_bytes()
    for cut in (len(data) // 3, len(data) // 2, len(data) - 40):
        path = tmp_path / f"cut{cut}.npz"
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="not a valid dkcf-env recording"):
            Recording.load(path)


def test_a_missing_file_is_still_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        Recording.load(tmp_path / "nope.npz")


def test_a_decompression_bomb_is_refused_before_it_is_allocated(tmp_path):
    """A 1 GB array of zeros compresses to about a megabyte; load refuses it from the sizes
    in the archive, allocating nothing near it."""
    arrays = _members(small_recording(), tmp_path)
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for key, value in arrays.items():
            if key != "scans":
                buf = io.BytesIO()
                np.lib.format.write_array(buf, value)
                zf.writestr(key + ".npy", buf.getvalue())
        with zf.open("scans.npy", "w", force_zip64=True) as fh:
            header = {"descr": "<f4", "fortran_order": False, "shape": (T, N, 2**27 // (T * N))}
            np.lib.format.write_array_header_1_0(fh, header)
            chunk = bytes(2**24)
            for _ in range(2**29 // 2**24):
                fh.write(chunk)
    assert path.stat().st_size * MAX_EXPANSION < 2**29 and MIN_LOAD_BUDGET < 2**29
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match="expands to more than"):
            Recording.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 32 * 2**20


def test_a_header_claiming_more_data_than_stored_is_refused(tmp_path):
    arrays = _members(small_recording(), tmp_path)
    path = tmp_path / "liar.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for key, value in arrays.items():
            buf = io.BytesIO()
            if key == "t":
                np.lib.format.write_array_header_1_0(
                    buf, {"descr": "<f8", "fortran_order": False, "shape": (10**9,)})
                buf.write(value.tobytes())
            else:
                np.lib.format.write_array(buf, value)
            zf.writestr(key + ".npy", buf.getvalue())
    with pytest.raises(ValueError, match="claims"):
        Recording.load(path)


def test_concurrent_saves_to_one_path_each_write_a_whole_file(tmp_path):
    rec = small_recording()
    path = tmp_path / "shared.npz"
    errors = []

    def save():
        try:
            for _ in range(5):
                rec.save(path)
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    threads = [threading.Thread(target=save) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert [p.name for p in tmp_path.iterdir()] == ["shared.npz"]  # no temp file left
    assert np.array_equal(Recording.load(path).pose, rec.pose)


def test_saved_files_respect_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = small_recording().save(tmp_path / "r.npz")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


GOOD = None


def _good_bytes(tmp_path_factory) -> bytes:
    global GOOD
    if GOOD is None:
        GOOD = small_recording().save(tmp_path_factory.mktemp("good") / "r.npz").read_bytes()
    return GOOD


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=8),
       st.integers(0, 10**6))
def test_fuzzed_bytes_give_value_error_or_a_recording(tmp_path_factory, flips, cut):
    """Flipped bytes and cuts of a valid file: load returns a recording or raises ValueError,
    nothing else."""
    data = bytearray(_good_bytes(tmp_path_factory))
    for pos, value in flips:
        data[pos % len(data)] = value
    data = bytes(data[: max(1, cut % (len(data) + 1))])
    path = tmp_path_factory.mktemp("fuzz") / "f.npz"
    path.write_bytes(data)
    try:
        Recording.load(path)
    except ValueError:
        pass


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 10**6) | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["scenario_name", "variant", "seed", "dt", "agents", "tracks",
                        "messages", "scenario", "format", "variant_config", "static_map"]),
       json_values)
def test_fuzzed_metadata_gives_value_error_or_a_recording(tmp_path_factory, key, value):
    tmp = tmp_path_factory.mktemp("meta")
    arrays = _members(small_recording(), tmp)
    path = _write(tmp, _with_meta(arrays, {**_meta(arrays), key: value}))
    try:
        Recording.load(path)
    except ValueError:
        pass


def test_files_without_odometry_or_variant_configuration_still_load(tmp_path):
    """Files written before the odometry and the variant configuration load with both None."""
    arrays = _members(small_recording(), tmp_path)
    meta = {k: v for k, v in _meta(arrays).items() if k not in ("variant_config", "static_map")}
    old = _with_meta({k: v for k, v in arrays.items() if k != "odom"}, meta)
    back = Recording.load(_write(tmp_path, old, "old.npz"))
    assert back.odom is None and back.variant_config is None and back.static_map is None


def test_a_variant_configuration_of_code_not_installed_here_loads_and_saves_again(tmp_path):
    """A factory this interpreter cannot import leaves the recording readable: the data is
    kept (and saved again as it was), the configuration is None."""
    arrays = _members(small_recording(), tmp_path)
    data = {**variant_to_data(VARIANTS["dkcf"]), "factory": "not_installed_pkg:Agent"}
    path = _write(tmp_path, _with_meta(arrays, {**_meta(arrays), "variant_config": data}))
    back = Recording.load(path)
    assert back.variant_config is None and back.variant_data == data
    assert back.static_map == "scenario"
    again = Recording.load(back.save(tmp_path / "again.npz"))
    assert again.variant_data == data and again.variant_config is None


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(["name", "factory", "description", "parts", "detector", "tracker",
                        "consensus", "limits", "eps", "max_misses", "rule", "type"]),
       json_values)
def test_fuzzed_variant_data_gives_value_error_or_a_configuration(key, value):
    """Any one entry of valid variant data replaced by any JSON value: variant_from_data
    returns a configuration or raises ValueError, nothing else."""
    from trackers.variants import variant_from_data

    data = json.loads(json.dumps(variant_to_data(VARIANTS["dkcf-adaptive"])))
    parts = data["parts"]
    slots = {"name": data, "factory": data, "description": data, "parts": data,
             "detector": parts, "tracker": parts, "consensus": parts,
             "limits": parts["consensus"]["fields"], "eps": parts["detector"]["fields"],
             "max_misses": parts["tracker"]["fields"], "rule": parts["weights"]["fields"],
             "type": parts["aligner"]}
    slots[key][key] = value
    try:
        variant_from_data(data)
    except ValueError:
        pass

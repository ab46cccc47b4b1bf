"""What one episode leaves behind: ground truth, poses, detections, tracks, message counters.

A :class:`Recording` is the single artefact the metrics, the figures and the replay read. It is
written as one ``.npz`` archive (plain numpy arrays, no pickles) whose ``__meta__`` entry is a JSON
document with the format version, the scenario, the variant, the seed and the array layout, so
it can be read without this package (``numpy.load(path)``).

Layout ("long" format for the ragged parts, like MOT challenge files):

* frames are control periods, indexed ``0 .. T-1``; ``t[k]`` is the simulated time in seconds;
* tracks of robot ``agent`` in view ``view`` ("local" or "global") are a :class:`TrackLog`:
  one row per (frame, track) with the state ``[x, vx, y, vy]`` and its 4x4 covariance in that
  robot's map frame. The map frame coincides with the world frame at t = 0, so these values are
  "world coordinates as the robot believes them": a robot's drift shows up as track error;
* detections of each robot are a :class:`DetectionLog` (map-frame centroids and 2x2 covariances);
* lidar scans are one (T, N, B) array, B the team's largest beam count: robot ``i``'s ranges
  are ``scans[:, i, :n_beams[i]]`` (:meth:`Recording.scans_of`), NaN after them (robots with
  equal lidars: no padding);
* the variant's configuration (:attr:`Recording.variant_config`) is plain JSON in the metadata
  (:func:`trackers.variants.variant_to_data`), the detector's map left out and named by
  :attr:`Recording.static_map`, so a recording replays without the code that registered its
  variant.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import struct
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trackers.tracks import TrackSet

#: Version of the on-disk format; bumped whenever the array layout changes incompatibly.
FORMAT_VERSION = 1
VIEWS = ("local", "global")
#: the poses a recording's agents were given: "estimated" (what each robot believed, ``pose``
#: and ``pose_cov``) or "true" (``true_pose``, see :mod:`dkcf_env.harness.observers`)
LOCALIZATIONS = ("estimated", "true")
#: where the detector's static map of :attr:`Recording.variant_config` came from: "scenario"
#: (``rollout.static_map_of`` of the recording's scenario, rebuilt so on replay) or None (none)
STATIC_MAPS = ("scenario", None)


@dataclass(frozen=True)
class TrackLog:
    """One robot's tracks of one view over an episode, one row per (frame, track).

    Attributes:
        frame: (K,) int64 frame index into ``Recording.t`` (non-decreasing).
        ids: (K,) int64 track ids.
        x: (K, 4) float64 states ``[x, vx, y, vy]`` (m, m/s) in the robot's map frame.
        P: (K, 4, 4) float64 covariances.
    """

    frame: np.ndarray
    ids: np.ndarray
    x: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame", np.asarray(self.frame, np.int64).reshape(-1))
        object.__setattr__(self, "ids", np.asarray(self.ids, np.int64).reshape(-1))
        object.__setattr__(self, "x", np.asarray(self.x, np.float64).reshape(-1, 4))
        object.__setattr__(self, "P", np.asarray(self.P, np.float64).reshape(-1, 4, 4))
        n = len(self.frame)
        if not (len(self.ids) == len(self.x) == len(self.P) == n):
            raise ValueError("TrackLog: frame, ids, x and P must have the same number of rows")
        if n and np.any(np.diff(self.frame) < 0):
            raise ValueError("TrackLog: frame must be non-decreasing")

    @classmethod
    def from_sets(cls, sets: list[TrackSet]) -> TrackLog:
        """Stack one :class:`TrackSet` per frame (frame k = ``sets[k]``)."""
        return cls.from_frames([(s.ids, s.x, s.P) for s in sets])

    @classmethod
    def from_frames(cls, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> TrackLog:
        """Stack one ``(ids (n,) int64, x (n, 4), P (n, 4, 4))`` per frame (frame k =
        ``frames[k]``), the arrays of a :class:`TrackSet`."""
        if not frames:
            return cls(np.zeros(0), np.zeros(0), np.zeros((0, 4)), np.zeros((0, 4, 4)))
        ids, x, P = zip(*frames)
        frame = np.repeat(np.arange(len(frames)), [len(i) for i in ids])
        return cls(frame, np.concatenate(ids), np.concatenate(x), np.concatenate(P))

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def pos(self) -> np.ndarray:
        """(K, 2) positions."""
        return self.x[:, [0, 2]]

    @property
    def pos_cov(self) -> np.ndarray:
        """(K, 2, 2) position covariances."""
        return self.P[:, [0, 2]][:, :, [0, 2]]

    def at(self, frame: int) -> TrackSet:
        """The tracks of one frame as a :class:`TrackSet`."""
        lo, hi = np.searchsorted(self.frame, [frame, frame + 1])
        return TrackSet(self.ids[lo:hi], self.x[lo:hi], self.P[lo:hi])


@dataclass(frozen=True)
class DetectionLog:
    """One robot's detections over an episode, one row per (frame, detection).

    Attributes:
        frame: (D,) int64 frame index (non-decreasing).
        z: (D, 2) float64 centroids in the robot's map frame (m).
        R: (D, 2, 2) float64 measurement covariances (m^2).
    """

    frame: np.ndarray
    z: np.ndarray
    R: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame", np.asarray(self.frame, np.int64).reshape(-1))
        object.__setattr__(self, "z", np.asarray(self.z, np.float64).reshape(-1, 2))
        object.__setattr__(self, "R", np.asarray(self.R, np.float64).reshape(-1, 2, 2))
        if not (len(self.frame) == len(self.z) == len(self.R)):
            raise ValueError("DetectionLog: frame, z and R must have the same number of rows")

    @classmethod
    def from_frames(cls, zs: list[np.ndarray], Rs: list[np.ndarray]) -> DetectionLog:
        """Stack per-frame detections ``zs[k] (k_i, 2)``, ``Rs[k] (k_i, 2, 2)``."""
        if not zs:
            return cls(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2)))
        frame = np.repeat(np.arange(len(zs)), [len(z) for z in zs])
        return cls(frame, np.concatenate(zs).reshape(-1, 2), np.concatenate(Rs).reshape(-1, 2, 2))

    def at(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(z (k,2), R (k,2,2))`` of one frame."""
        lo, hi = np.searchsorted(self.frame, [frame, frame + 1])
        return self.z[lo:hi], self.R[lo:hi]

    def __len__(self) -> int:
        return len(self.frame)


@dataclass
class Recording:
    """Everything one episode produced; see the module docstring for frames and frames of reference.

    Shapes: T frames, N robots (``agents``), M objects.
    """

    scenario_name: str
    variant: str
    seed: int
    dt: float
    agents: list[str]
    t: np.ndarray  # (T,)
    object_ids: np.ndarray  # (M,)
    object_pos: np.ndarray  # (T, M, 2) world
    object_vel: np.ndarray  # (T, M, 2) world
    visible: np.ndarray  # (T, N, M) bool
    true_pose: np.ndarray  # (T, N, 3) world
    pose: np.ndarray  # (T, N, 3) believed, map frame
    pose_cov: np.ndarray  # (T, N, 3, 3)
    detections: dict[str, DetectionLog]
    tracks: dict[tuple[str, str], TrackLog]
    messages: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (T, N) int
    scenario: dict = field(default_factory=dict)  # the scenario as plain data, for provenance
    # (T, N, B) float32 lidar ranges (m), as observed; B the largest of n_beams, robot i's
    # beams in [:, i, :n_beams[i]], NaN after them
    scans: np.ndarray | None = None
    version: int = FORMAT_VERSION
    # (N,) int64 each robot's beam count; None with scans: B for every robot (equal lidars)
    n_beams: np.ndarray | None = None
    # the poses the agents were given (LOCALIZATIONS); pose and pose_cov are the believed
    # ones either way
    localization: str = "estimated"
    # (T, N, 2) float64 each robot's measured odometry [v, omega] (m/s, rad/s), the
    # observation's ``odom``; None for files written before it
    odom: np.ndarray | None = None
    # the trackers.variants.VariantConfig the agents were built with (agent overrides applied),
    # its detector's static_map None (see static_map); None when unknown (older files, or code
    # that is not importable here: then variant_data holds what the file said)
    variant_config: Any = None
    # with variant_config: "scenario" when its detector had the scenario's static map
    # (rollout.static_map_of), None when it had none (STATIC_MAPS)
    static_map: str | None = None
    # the plain data of a stored variant configuration whose code does not import here
    variant_data: dict | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not (isinstance(self.localization, str) and self.localization in LOCALIZATIONS):
            raise ValueError(f"Recording: localization must be one of {list(LOCALIZATIONS)}, "
                             f"got {self.localization!r}")
        if self.static_map not in STATIC_MAPS:
            raise ValueError(f"Recording: static_map must be one of {list(STATIC_MAPS)}, got "
                             f"{self.static_map!r}")
        if self.scans is not None and self.n_beams is None:
            self.n_beams = np.full(len(self.agents), self.scans.shape[2], np.int64)

    @property
    def n_frames(self) -> int:
        return len(self.t)

    def scans_of(self, agent: str) -> np.ndarray:
        """(T, n_beams) the scans of robot ``agent`` as its lidar observed them (no padding);
        ValueError when the recording has no scans or does not know ``agent``."""
        i = self.agent_index(agent)
        if self.scans is None:
            raise ValueError("Recording: this recording holds no scans")
        return self.scans[:, i, : int(self.n_beams[i])]

    def agent_index(self, agent: str) -> int:
        """Position of ``agent`` in :attr:`agents` (ValueError naming it if unknown)."""
        try:
            return self.agents.index(agent)
        except ValueError:
            raise ValueError(f"Recording: unknown agent {agent!r}; agents are {self.agents}") from None

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording to exactly ``path`` (a compressed ``.npz``) and return it.

        The file is written to a uniquely named temporary sibling first and renamed, so a crash
        never leaves a half-written recording at ``path`` and concurrent saves to one path
        each write a complete file (the last rename wins).
        """
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "t": self.t,
            "object_ids": self.object_ids,
            "object_pos": self.object_pos,
            "object_vel": self.object_vel,
            "visible": self.visible,
            "true_pose": self.true_pose,
            "pose": self.pose,
            "pose_cov": self.pose_cov,
        }
        if self.odom is not None:
            arrays["odom"] = self.odom
        if self.scans is not None:
            arrays["scans"] = self.scans
            arrays["n_beams"] = np.asarray(self.n_beams, np.int64)
        for agent, log in self.detections.items():
            for name in ("frame", "z", "R"):
                arrays[f"det/{agent}/{name}"] = getattr(log, name)
        for (agent, view), log in self.tracks.items():
            for name in ("frame", "ids", "x", "P"):
                arrays[f"trk/{agent}/{view}/{name}"] = getattr(log, name)
        for name, counts in self.messages.items():
            arrays[f"msg/{name}"] = counts
        meta = {
            "format": "dkcf-env recording",
            "version": self.version,
            "scenario_name": self.scenario_name,
            "variant": self.variant,
            "seed": int(self.seed),
            "dt": float(self.dt),
            "agents": list(self.agents),
            "tracks": [[a, v] for a, v in self.tracks],
            "messages": list(self.messages),
            "scenario": self.scenario,
            "localization": self.localization,
        }
        variant = self._variant_data()
        if variant is not None:
            meta["variant_config"] = variant
            meta["static_map"] = self.static_map
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        # a temporary name of our own in the same folder (concurrent saves to one path never
        # share it), created like any file (the umask applies), then renamed over ``path``
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            with open(tmp, "xb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path

    def _variant_data(self) -> dict | None:
        """The plain data of :attr:`variant_config` to store (None: nothing to store; a
        configuration that cannot be written as data is left out with a warning)."""
        if self.variant_config is None:
            return self.variant_data
        from trackers.variants import variant_to_data

        try:
            return variant_to_data(self.variant_config)
        except ValueError as e:
            warnings.warn(f"Recording.save: the variant configuration is not stored, a replay "
                          f"of the file will need the variant named: {e}", stacklevel=3)
            return None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Recording:
        """Read a recording written by :meth:`save`, checking everything before use.

        Every array's dtype and shape is checked against the metadata (T frames from ``t``,
        N robots from ``agents``, M objects from ``object_ids``), frame indices against
        ``[0, T)``, and the metadata's fields against their types; what a file can make this
        allocate is bounded (:data:`MAX_EXPANSION`): each array's header is read and checked
        against its stored size before its data.

        Raises:
            ValueError: naming the file and the key at fault; "is not a valid dkcf-env
                recording" for anything that is not a readable archive of this format (an
                empty, truncated or random file, a missing key, metadata that is not JSON);
                an unsupported format version says so.
        """
        path = Path(path)
        try:
            size = path.stat().st_size
            zf = zipfile.ZipFile(path)
        except FileNotFoundError:
            raise
        except _UNREADABLE as e:
            raise ValueError(f"Recording.load: {path} is not a valid dkcf-env recording "
                             f"({type(e).__name__}: {e})") from None
        with zf:
            return _load_checked(cls, path, zf, size)


#: Bound on what :meth:`Recording.load` decompresses: at most this many times the file's size
#: (or :data:`MIN_LOAD_BUDGET`, whichever is larger). Real recordings expand 2-10x; a crafted
#: archive of zeros can claim 600x and more.
MAX_EXPANSION = 64
MIN_LOAD_BUDGET = 64 * 2**20

_META_FIELDS = {"format": str, "version": int, "scenario_name": str, "variant": str,
                "seed": int, "dt": float, "agents": list, "tracks": list, "messages": list,
                "scenario": dict}


#: What reading a damaged archive raises (a flipped byte can make zlib, the zip structure
#: parser or numpy's header parser fail in any of these ways).
_UNREADABLE = (OSError, EOFError, zipfile.BadZipFile, ValueError, RuntimeError, zlib.error,
               struct.error, NotImplementedError, KeyError, OverflowError, SyntaxError)


class _Reader:
    """Reads the ``.npy`` members of an open archive, checking each header against the
    member's stored size and the whole against the load budget before any data is read."""

    def __init__(self, path: Path, zf: zipfile.ZipFile, file_size: int):
        self.path, self.zf = path, zf
        self.members = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
        self.budget = max(MIN_LOAD_BUDGET, MAX_EXPANSION * file_size)

    def invalid(self, why: str) -> ValueError:
        return ValueError(f"Recording.load: {self.path} is not a valid dkcf-env recording: {why}")

    def has(self, key: str) -> bool:
        return key in self.members

    def read(self, key: str, kinds: str, shape: tuple) -> np.ndarray:
        """The array ``key``, whose dtype kind is one of ``kinds`` ("f" float, "i" integer,
        "b" bool, "u" unsigned) and whose shape matches ``shape`` (None: any length)."""
        if key not in self.members:
            raise self.invalid(f"array {key!r} is missing")
        info = self.zf.getinfo(key + ".npy")
        try:
            with self.zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                          else np.lib.format.read_array_header_2_0)
                arr_shape, fortran, dtype = header(fh, max_header_size=10_000)
                if dtype.hasobject:
                    raise ValueError(f"array {key!r} holds Python objects")
                nbytes = int(np.prod(arr_shape, dtype=np.int64)) * dtype.itemsize
                if nbytes > info.file_size:
                    raise ValueError(f"array {key!r} claims {nbytes} bytes, stores "
                                     f"{info.file_size}")
                self.budget -= info.file_size
                if self.budget < 0:
                    raise ValueError(f"the archive expands to more than {MAX_EXPANSION}x its "
                                     f"size ({key!r})")
                fh.seek(0)
                arr = np.lib.format.read_array(fh, allow_pickle=False)
        except _UNREADABLE as e:
            raise self.invalid(f"{e}") from None
        _check_array(self.path, key, arr, kinds, shape)
        return arr


def _check_array(path: Path, key: str, arr: np.ndarray, kinds: str, shape: tuple) -> None:
    if arr.dtype.kind not in kinds:
        raise ValueError(f"Recording.load: {path}: array {key!r} has dtype {arr.dtype}, "
                         f"expected kind {kinds!r}")
    want = tuple("?" if d is None else d for d in shape)
    if arr.ndim != len(shape) or any(d is not None and d != n for d, n in zip(shape, arr.shape)):
        raise ValueError(f"Recording.load: {path}: array {key!r} has shape {arr.shape}, "
                         f"expected {want}")
    if arr.dtype.kind == "f" and key != "scans" and not np.isfinite(arr).all():
        raise ValueError(f"Recording.load: {path}: array {key!r} holds non-finite values")


def _check_meta(path: Path, meta: object) -> dict:
    if not isinstance(meta, dict):
        raise ValueError(f"Recording.load: {path} is not a valid dkcf-env recording: "
                         "its metadata is not a JSON object")
    if meta.get("format") != "dkcf-env recording":
        raise ValueError(f"Recording.load: {path} is not a dkcf-env recording")
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"Recording.load: format version {meta.get('version')!r} of {path} is not "
            f"supported (this build reads version {FORMAT_VERSION})")
    for key, kind in _META_FIELDS.items():
        value = meta.get(key)
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
              if kind is float else isinstance(value, kind) and not isinstance(value, bool))
        if not ok:
            raise ValueError(f"Recording.load: {path}: metadata {key!r} must be a "
                             f"{kind.__name__}, got {value!r}")
    if not (math.isfinite(meta["dt"]) and meta["dt"] > 0):
        raise ValueError(f"Recording.load: {path}: metadata 'dt' must be finite and > 0, "
                         f"got {meta['dt']!r}")
    if meta["seed"] < 0:
        raise ValueError(f"Recording.load: {path}: metadata 'seed' must be >= 0, "
                         f"got {meta['seed']!r}")
    agents = meta["agents"]
    if not agents or not all(isinstance(a, str) and a for a in agents) \
            or len(set(agents)) != len(agents):
        raise ValueError(f"Recording.load: {path}: metadata 'agents' must be distinct "
                         f"non-empty names, got {agents!r}")
    for entry in meta["tracks"]:
        if not (isinstance(entry, list) and len(entry) == 2 and entry[0] in agents
                and entry[1] in VIEWS):
            raise ValueError(f"Recording.load: {path}: metadata 'tracks' entry {entry!r} is "
                             f"not [agent, view] of agents {agents} and views {list(VIEWS)}")
    if not all(isinstance(m, str) for m in meta["messages"]):
        raise ValueError(f"Recording.load: {path}: metadata 'messages' must be names")
    localization = meta.setdefault("localization", "estimated")  # files written before it
    if not (isinstance(localization, str) and localization in LOCALIZATIONS):
        raise ValueError(f"Recording.load: {path}: metadata 'localization' must be one of "
                         f"{list(LOCALIZATIONS)}, got {localization!r}")
    if meta.setdefault("static_map", None) not in STATIC_MAPS:
        raise ValueError(f"Recording.load: {path}: metadata 'static_map' must be one of "
                         f"{list(STATIC_MAPS)}, got {meta['static_map']!r}")
    if meta.get("variant_config") is None and meta["static_map"] is not None:
        raise ValueError(f"Recording.load: {path}: metadata 'static_map' without "
                         "'variant_config'")
    return meta


def _read_variant(path: Path, meta: dict) -> tuple[Any, dict | None]:
    """``(variant_config, variant_data)`` of the metadata: the rebuilt configuration and no
    data, or None and the data when its code does not import here, or (None, None)."""
    data = meta.get("variant_config")
    if data is None:
        return None, None
    from trackers.variants import VariantImportError, variant_from_data

    try:
        cfg = variant_from_data(data)
    except VariantImportError:
        return None, data
    except ValueError as e:
        raise ValueError(f"Recording.load: {path}: metadata 'variant_config': {e}") from None
    if getattr(cfg.detector, "static_map", None) is not None:
        raise ValueError(f"Recording.load: {path}: metadata 'variant_config': "
                         "parts.detector.static_map must be null (the map is 'static_map')")
    return cfg, None


def _check_frames(path: Path, key: str, frame: np.ndarray, n_frames: int) -> None:
    if len(frame) and (frame[0] < 0 or frame[-1] >= n_frames or np.any(np.diff(frame) < 0)):
        raise ValueError(f"Recording.load: {path}: array {key!r} must hold non-decreasing "
                         f"frame indices in [0, {n_frames})")


def _read_scans(r: _Reader, path: Path, n_frames: int,
                n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(scans, n_beams)`` of the archive, both None when it has no scans; without
    ``n_beams`` (a team of equal lidars may be written so) every robot has all B beams."""
    if not r.has("scans"):
        if r.has("n_beams"):
            raise r.invalid("array 'n_beams' without 'scans'")
        return None, None
    scans = r.read("scans", "f", (n_frames, n, None))
    width = scans.shape[2]
    if not r.has("n_beams"):
        return scans, np.full(n, width, np.int64)
    n_beams = r.read("n_beams", "iu", (n,)).astype(np.int64)
    if n and (n_beams.min() < 1 or n_beams.max() != width):
        raise ValueError(f"Recording.load: {path}: array 'n_beams' must hold beam counts in "
                         f"[1, {width}] whose largest is the width of 'scans', got "
                         f"{n_beams.tolist()}")
    for i, b in enumerate(n_beams.tolist()):
        if b < width and not np.isnan(scans[:, i, b:]).all():
            raise ValueError(f"Recording.load: {path}: array 'scans' must hold NaN past robot "
                             f"{i}'s {b} beams ('n_beams')")
    return scans, n_beams


def _load_checked(cls: type[Recording], path: Path, zf: zipfile.ZipFile,
                  file_size: int) -> Recording:
    """:meth:`Recording.load` of the open archive ``zf`` (see there)."""
    r = _Reader(path, zf, file_size)
    raw = r.read("__meta__", "u", (None,))
    if raw.dtype != np.uint8 or len(raw) > 16 * 2**20:
        raise r.invalid("'__meta__' is not a JSON document of bytes")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise r.invalid(f"'__meta__' is not JSON ({e})") from None
    meta = _check_meta(path, meta)
    agents = meta["agents"]
    t = r.read("t", "f", (None,))
    n_frames, n = len(t), len(agents)
    if n_frames and np.any(np.diff(t) < 0):
        raise ValueError(f"Recording.load: {path}: array 't' must be non-decreasing")
    object_ids = r.read("object_ids", "iu", (None,))
    m = len(object_ids)
    arrays = {
        "object_pos": r.read("object_pos", "f", (n_frames, m, 2)),
        "object_vel": r.read("object_vel", "f", (n_frames, m, 2)),
        "visible": r.read("visible", "b", (n_frames, n, m)),
        "true_pose": r.read("true_pose", "f", (n_frames, n, 3)),
        "pose": r.read("pose", "f", (n_frames, n, 3)),
        "pose_cov": r.read("pose_cov", "f", (n_frames, n, 3, 3)),
    }
    scans, n_beams = _read_scans(r, path, n_frames, n)
    odom = r.read("odom", "f", (n_frames, n, 2)) if r.has("odom") else None
    variant_config, variant_data = _read_variant(path, meta)
    detections = {}
    for a in agents:
        if not r.has(f"det/{a}/frame"):
            continue
        frame = r.read(f"det/{a}/frame", "iu", (None,))
        d = len(frame)
        _check_frames(path, f"det/{a}/frame", frame, n_frames)
        detections[a] = DetectionLog(frame, r.read(f"det/{a}/z", "f", (d, 2)),
                                     r.read(f"det/{a}/R", "f", (d, 2, 2)))
    tracks = {}
    for a, v in meta["tracks"]:
        key = f"trk/{a}/{v}"
        frame = r.read(f"{key}/frame", "iu", (None,))
        k = len(frame)
        _check_frames(path, f"{key}/frame", frame, n_frames)
        tracks[(a, v)] = TrackLog(frame, r.read(f"{key}/ids", "iu", (k,)),
                                  r.read(f"{key}/x", "f", (k, 4)),
                                  r.read(f"{key}/P", "f", (k, 4, 4)))
    messages = {name: r.read(f"msg/{name}", "iu", (n_frames, n)) for name in meta["messages"]}
    return cls(scenario_name=meta["scenario_name"], variant=meta["variant"],
               seed=meta["seed"], dt=float(meta["dt"]), agents=list(agents), t=t,
               object_ids=object_ids, scans=scans, n_beams=n_beams, detections=detections, tracks=tracks,
               messages=messages, scenario=meta["scenario"], version=meta["version"],
               localization=meta["localization"], odom=odom, variant_config=variant_config,
               static_map=meta["static_map"],
               variant_data=variant_data, **arrays)

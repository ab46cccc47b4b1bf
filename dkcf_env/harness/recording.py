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
* detections of each robot are a :class:`DetectionLog` (map-frame centroids and 2x2 covariances).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from trackers.tracks import TrackSet

#: Version of the on-disk format; bumped whenever the array layout changes incompatibly.
FORMAT_VERSION = 1
VIEWS = ("local", "global")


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
    scans: np.ndarray | None = None  # (T, N, n_beams) float32 lidar ranges (m), as observed
    version: int = FORMAT_VERSION

    @property
    def n_frames(self) -> int:
        return len(self.t)

    def agent_index(self, agent: str) -> int:
        """Position of ``agent`` in :attr:`agents` (ValueError naming it if unknown)."""
        try:
            return self.agents.index(agent)
        except ValueError:
            raise ValueError(f"Recording: unknown agent {agent!r}; agents are {self.agents}") from None

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording to exactly ``path`` (a compressed ``.npz``) and return it.

        The file is written to a temporary sibling first and renamed, so a crash never leaves a
        half-written recording at ``path``.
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
        if self.scans is not None:
            arrays["scans"] = self.scans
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
        }
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Recording:
        """Read a recording written by :meth:`save` (ValueError on an unknown format version)."""
        with np.load(Path(path), allow_pickle=False) as npz:
            meta = json.loads(npz["__meta__"].tobytes().decode())
            if meta.get("format") != "dkcf-env recording":
                raise ValueError(f"Recording.load: {path} is not a dkcf-env recording")
            if meta.get("version") != FORMAT_VERSION:
                raise ValueError(
                    f"Recording.load: format version {meta.get('version')!r} of {path} is not "
                    f"supported (this build reads version {FORMAT_VERSION})"
                )
            agents = meta["agents"]
            detections = {
                a: DetectionLog(*(npz[f"det/{a}/{n}"] for n in ("frame", "z", "R")))
                for a in agents
                if f"det/{a}/frame" in npz
            }
            tracks = {
                (a, v): TrackLog(*(npz[f"trk/{a}/{v}/{n}"] for n in ("frame", "ids", "x", "P")))
                for a, v in meta["tracks"]
            }
            messages = {name: npz[f"msg/{name}"] for name in meta["messages"]}
            return cls(
                scenario_name=meta["scenario_name"],
                variant=meta["variant"],
                seed=meta["seed"],
                dt=meta["dt"],
                agents=agents,
                t=npz["t"],
                object_ids=npz["object_ids"],
                object_pos=npz["object_pos"],
                object_vel=npz["object_vel"],
                visible=npz["visible"],
                true_pose=npz["true_pose"],
                pose=npz["pose"],
                pose_cov=npz["pose_cov"],
                scans=npz.get("scans"),
                detections=detections,
                tracks=tracks,
                messages=messages,
                scenario=meta["scenario"],
                version=meta["version"],
            )

"""The recorder of an episode: truth and observations while simulating, agents' outputs while
tracking, sealed into a :class:`~dkcf_env.harness.recording.Recording` at the end.

:class:`Recorder` is the working state of :func:`dkcf_env.harness.rollout.simulate` and
:func:`dkcf_env.harness.rollout.track`; the recording is the artefact everything else reads.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from dkcf_env.harness.jsonable import jsonable
from dkcf_env.harness.recording import VIEWS, DetectionLog, Recording, TrackLog
from dkcf_env.world.scenario import Scenario

__all__ = ["MESSAGE_COUNTERS", "TRUTH", "Recorder"]

MESSAGE_COUNTERS = ("sent", "delivered", "rejected")
#: the recording's arrays of truth and observations (written while simulating only)
TRUTH = ("t", "object_ids", "object_pos", "object_vel", "visible", "true_pose", "pose",
         "pose_cov", "odom", "scans", "n_beams")


class Recorder:
    """Accumulates one episode frame by frame: the truth and observations (scans, believed
    poses and covariances, odometry) copied into
    preallocated arrays as each frame arrives (so later changes to the caller's arrays cannot
    reach the recording); agents' outputs in per-frame lists.

    ``n_beams`` is every robot's beam count (one int for a team of equal lidars): ``scans`` is
    (T, N, B) with B the largest, robot i's ranges in ``scans[:, i, :n_beams[i]]`` and NaN
    after them (a team of equal lidars has no padding)."""

    def __init__(self, agents: Sequence[str], n_frames: int, n_objects: int,
                 n_beams: int | Sequence[int]):
        n = len(agents)
        beams = [n_beams] * n if isinstance(n_beams, (int, np.integer)) else list(n_beams)
        if len(beams) != n:
            raise ValueError(f"Recorder: {len(beams)} beam counts for {n} agents")
        width = max(beams, default=0)
        self.agents = list(agents)
        self.n_frames = n_frames
        self.t = np.zeros(n_frames)
        self.object_ids = np.zeros(n_objects, np.int64)
        self.object_pos = np.zeros((n_frames, n_objects, 2))
        self.object_vel = np.zeros((n_frames, n_objects, 2))
        self.visible = np.zeros((n_frames, n, n_objects), bool)
        self.true_pose = np.zeros((n_frames, n, 3))
        self.pose = np.zeros((n_frames, n, 3))
        self.pose_cov = np.zeros((n_frames, n, 3, 3))
        self.odom = np.zeros((n_frames, n, 2))
        self.n_beams = np.array(beams, np.int64)
        self.scans = np.zeros((n_frames, n, width), np.float32)
        if any(b != width for b in beams):  # a mixed team: the padding stays NaN
            self.scans.fill(np.nan)
        # per agent: (name, true_pose, pose, pose_cov, odom, scans, visible) views
        # (frame-major)
        self._rows = [(a, self.true_pose[:, i], self.pose[:, i], self.pose_cov[:, i],
                       self.odom[:, i], self.scans[:, i, :b], self.visible[:, i])
                      for i, (a, b) in enumerate(zip(agents, beams))]
        self._columns: dict[int, int] | None = None  # object id -> column, from the first frame
        self._identity = False  # the first frame's ids are 0..M-1 (columns == ids)
        self._last_ids: np.ndarray | None = None
        self._init_outputs()

    def _init_outputs(self) -> None:
        """Empty agent outputs: detections, tracks and message counters."""
        agents = self.agents
        self.det_z = {a: [] for a in agents}
        self.det_R = {a: [] for a in agents}
        self.tracks = {(a, v): [] for a in agents for v in VIEWS}
        self.messages = {c: np.zeros((self.n_frames, len(agents)), np.int64)
                         for c in MESSAGE_COUNTERS}
        # per frame from 0: the message counters (MESSAGE_COUNTERS in order, one per agent
        # each), flat, written into ``messages`` by finish()
        self.counts: list[int] = []
        # per agent: the append methods of its detection z, R and local / global track lists
        self._logs = {a: (self.det_z[a].append, self.det_R[a].append,
                          self.tracks[(a, "local")].append, self.tracks[(a, "global")].append)
                      for a in agents}

    def with_fresh_outputs(self) -> Recorder:
        """A recorder sharing this one's truth and observation arrays (which tracking never
        writes) with empty agent outputs: one per variant tracked on one simulation."""
        out = copy.copy(self)
        out._init_outputs()
        return out

    def truth(self, k: int, t: float, obs: Mapping | None, infos: Mapping | None,
              frame: tuple | None = None) -> None:
        """Copy frame ``k``'s truth and observations into the arrays (object ids and their
        columns from the first agent's infos: ids of the last frame, columns of the first).
        With ``frame`` (what the env's ``step_frame`` returns) they come from its arrays
        instead and ``obs`` / ``infos`` are not read."""
        if frame is None:
            objects = infos[self.agents[0]]["objects"]
            ids, pos, vel = objects["ids"], objects["pos"], objects["vel"]
        else:
            _, poses, banks, ids, pos, vel = frame
        if self._columns is None:
            self._columns = {int(o): j for j, o in enumerate(ids)}
            self._identity = all(o == j for o, j in self._columns.items())
        self._last_ids = ids
        self.t[k] = t
        self.object_pos[k] = pos
        self.object_vel[k] = vel
        identity, columns = self._identity, self._columns
        if frame is not None:
            self.true_pose[k] = poses
            visible = self.visible[k]
            for members, ranges, buf, vis_ids, counts in banks:
                if len(banks) == 1:  # one bank: its rows are the agents in order
                    self.pose[k] = buf[:, :3]
                    self.pose_cov[k] = buf[:, 3:12].reshape(-1, 3, 3)
                    self.odom[k] = buf[:, 12:14]
                    self.scans[k] = ranges
                else:
                    self.pose[k, members] = buf[:, :3]
                    self.pose_cov[k, members] = buf[:, 3:12].reshape(-1, 3, 3)
                    self.odom[k, members] = buf[:, 12:14]
                    self.scans[k, members, :ranges.shape[1]] = ranges
                for j, c in enumerate(counts):
                    if c:
                        vis = vis_ids[j, :c]
                        visible[members[j]][
                            vis if identity else [columns[int(v)] for v in vis.tolist()]] = True
            return
        for a, true_pose, pose, pose_cov, odom, scans, visible in self._rows:
            o, info = obs[a], infos[a]
            true_pose[k] = info["true_pose"]
            pose[k] = o["pose"]
            pose_cov[k] = o["pose_cov"]
            if "odom" in o:  # the env's always have it; a hand-made one records zeros
                odom[k] = o["odom"]
            scans[k] = o["scan"]
            vis = info["visible"]
            if len(vis):  # visible[k][...], not visible[k, ...]: numpy's mixed int / array
                # indexing costs a microsecond more
                visible[k][vis if identity else [columns[int(v)] for v in vis.tolist()]] = True

    def frame_logger(self, agents: Mapping) -> Callable[[], None]:
        """A function that appends every agent's detections and local / global tracks of the
        current frame (the agents' methods looked up once)."""
        logs = self._logs
        rows = [(agent.last_detections, agent.local_tracks, agent.global_tracks, *logs[a])
                for a, agent in agents.items()]

        def log() -> None:
            for last_detections, local_tracks, global_tracks, det_z, det_R, local, global_ in rows:
                z, R = last_detections()
                det_z(np.asarray(z, float).reshape(-1, 2))
                det_R(np.asarray(R, float).reshape(-1, 2, 2))
                # the arrays, not the TrackSet: a tuple of arrays is no object for the GC to
                # follow (a TrackSet is, and thousands of them kept make it scan everything)
                s = local_tracks()
                local((s.ids, s.x, s.P))
                s = global_tracks()
                global_((s.ids, s.x, s.P))

        return log

    def seal(self) -> None:
        """The truth and observations are complete: write the object ids and make those
        arrays read-only (every recording tracked on them shares them)."""
        if self._last_ids is not None:
            self.object_ids[:] = self._last_ids
            self._last_ids = None
        for name in TRUTH:
            getattr(self, name).setflags(write=False)

    def finish(self, scenario: Scenario, variant: str, seed: int,
               localization: str = "estimated", variant_config: object = None,
               static_map: str | None = None) -> Recording:
        """The :class:`Recording` of the episode, ``localization`` the poses its agents were
        given (:data:`~dkcf_env.harness.recording.LOCALIZATIONS`), ``variant_config`` and
        ``static_map`` the configuration they were built with (see
        :attr:`~dkcf_env.harness.recording.Recording.variant_config`; None: unknown)."""
        if self._last_ids is not None:
            self.object_ids[:] = self._last_ids
        if self.counts:
            n = len(self.agents)
            counts = np.array(self.counts, np.int64).reshape(-1, len(MESSAGE_COUNTERS), n)
            for j, c in enumerate(MESSAGE_COUNTERS):
                self.messages[c][: len(counts)] = counts[:, j]
        return Recording(
            scenario_name=scenario.name,
            variant=variant,
            seed=int(seed),
            dt=scenario.physics.control_period,
            agents=self.agents,
            t=self.t,
            object_ids=self.object_ids,
            object_pos=self.object_pos,
            object_vel=self.object_vel,
            visible=self.visible,
            true_pose=self.true_pose,
            pose=self.pose,
            pose_cov=self.pose_cov,
            odom=self.odom,
            scans=self.scans,
            n_beams=self.n_beams,
            detections={
                a: DetectionLog.from_frames(self.det_z[a], self.det_R[a]) for a in self.agents
            },
            tracks={key: TrackLog.from_frames(f) for key, f in self.tracks.items()},
            messages=self.messages,
            scenario=jsonable(scenario.to_dict()),
            localization=localization,
            variant_config=variant_config,
            static_map=static_map if variant_config is not None else None,
        )

"""One episode of the experiment: env + explorer + one tracking agent per robot + the network.

An episode runs in two phases over the same control periods, frame ``k`` at simulated time
``t = k * control_period``:

1. **Simulate** (:func:`simulate`): the explorer picks each robot's command from its own
   observation only and the env steps; ground truth and every robot's observation (lidar scan,
   believed pose and covariance) are recorded frame by frame.
2. **Track**: for every frame in order, every agent observes its robot's recorded observation,
   every agent's outbox message is broadcast on :class:`dkcf_env.world.network.Network`, every agent
   fuses what the network delivers to it by ``t`` (late messages arrive later), and detections,
   local and global tracks and message counters are recorded.

This is the interleaved loop (observe, send, deliver, fuse, step) with its two halves run one
after the other: the explorer never sees tracks, so the physics does not depend on the agents
and no agent sees anything of a later frame; the tracks are the interleaved loop's, bit for
bit. Running the phases apart keeps MuJoCo's and the agents' working sets out of each other's
caches, which makes an episode about a fifth cheaper.

Every random stream (sensor noise, localization, network, policy) is a child of the episode
seed, so for one scenario and seed every variant sees bit-identical scans and poses:
comparisons between variants are paired.

:func:`replay` runs any variant on the detections of a :class:`Recording` without simulating
again (same poses, same network realisation), which makes variant sweeps over a fixed set of
episodes cheap and exactly paired; :func:`track_variants` ("simulate once, track the first,
replay the rest") is how :func:`run_variants` and the sweep run many variants on one world.

Every entry point takes ``localization``: ``"estimated"`` (the default) gives each agent what
its robot believes (the recorded ``pose`` and ``pose_cov``); ``"true"`` gives it the recorded
``true_pose`` with the near-certain :data:`TRUE_POSE_COV` on the same scans (the physics does
not depend on the agents): the variant under perfect localization, paired with its
estimated-pose run (a reference, not a guaranteed upper bound of every metric: with equal,
tiny position sigmas the inverse-sigma weights stop discounting any robot). Only what the agents are given changes: the recording's ``pose``
and ``pose_cov`` stay what the robots believed, and ``Recording.localization`` and
``EpisodeResult.localization`` say which one the agents got.

Scenario overrides (``network.latency_mean``, ``robots.0.lidar.n_beams``) and agent overrides
(``detector.eps``, ``tracker.max_misses``) are both dotted paths; :func:`split_overrides` tells
them apart by their first segment.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dkcf_env.harness.observers import (
    TRUE_POSE_COV,
    check_localization,
    detection_observer,
    scan_observer,
)
from dkcf_env.harness.recorder import TRUTH, Recorder
from dkcf_env.harness.recording import LOCALIZATIONS, Recording
from dkcf_env.harness.scoring import score
from dkcf_env.world.network import Network
from dkcf_env.world.scenario import Scenario, get_scenario
from dkcf_env.world.seeding import network_rng
from trackers.perception.static_map import StaticMap
from trackers.variants import (
    PARTS,
    VariantConfig,
    configure,
    make_agent,
    variant_from_data,
    with_factory,
)

__all__ = ["LOCALIZATIONS", "TRUE_POSE_COV", "EpisodeResult", "Recording", "Simulation",
           "check_localization", "detection_key", "make_agents", "make_scenario", "replay",
           "run_episode", "run_variants", "simulate", "split_overrides", "static_map_of",
           "track", "track_variants"]


@dataclass
class EpisodeResult:
    """What :func:`run_episode` returns.

    Attributes:
        scenario: scenario name. variant: tracker variant. seed: episode seed.
        metrics: one row per (robot, view) for view in ("local", "global"), see
            :func:`dkcf_env.harness.metrics.score` (keys robot, view, mota, motp, idf1, idsw, fp, fn,
            gt, gospa, nees, ...), plus ``variant`` and ``seed``.
        recording: the :class:`Recording` (None when ``record=False``).
        agent_stats: each agent's counters at the end (messages rejected by reason, ...).
        frames: ``{frame index: (H, W, 3) uint8 top-down image}`` for the frames asked for
            with ``capture``; empty otherwise.
        world_to_pixel: the camera's world (m) -> pixel (column, row) mapping of ``frames``.
        localization: the poses the agents were given, "estimated" or "true" (see
            :data:`LOCALIZATIONS`; the metric rows do not say it).
    """

    scenario: str
    variant: str
    seed: int
    metrics: list[dict]
    recording: Recording | None
    agent_stats: dict[str, dict] = field(default_factory=dict)
    frames: dict[int, np.ndarray] = field(default_factory=dict)
    world_to_pixel: Any = None
    localization: str = "estimated"
    #: per receiving agent, the neighbours none of whose messages it accepted although some
    #: arrived (fusion with them was silently local tracking); empty when every link worked
    silent_senders: dict[str, list[str]] = field(default_factory=dict)


def make_scenario(
    scenario: str | Scenario = "paper",
    seconds: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Scenario:
    """Resolve a preset name or Scenario, then apply ``seconds`` and dotted ``overrides``."""
    sc = get_scenario(scenario)
    changes = dict(overrides or {})
    if seconds is not None:
        changes["seconds"] = seconds
    return sc.with_overrides(changes) if changes else sc


def split_overrides(
    overrides: Mapping[str, Any] | None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(scenario_overrides, agent_overrides)`` of one mapping of dotted paths.

    Scenario and agent overrides share one grammar, dotted paths: ``network.latency_mean``,
    ``robots.0.lidar.n_beams`` change the scenario (:meth:`Scenario.with_overrides`),
    ``detector.eps``, ``tracker.max_misses`` the agents (:func:`trackers.variants.configure`);
    a path belongs to the agents when its first segment is a variant part
    (:data:`trackers.variants.PARTS`: detector, tracker, aligner, consensus, weights), and a
    ``part__field`` key of the old keyword spelling is sent there too, to be refused with the
    dotted path to use. Both keep the order of ``overrides``.
    """
    scenario: dict[str, Any] = {}
    agents: dict[str, Any] = {}
    for key, value in (overrides or {}).items():
        head = str(key).split(".", 1)[0]
        is_agent = head in PARTS or head.split("__", 1)[0] in PARTS
        (agents if is_agent else scenario)[key] = value
    return scenario, agents


@functools.lru_cache(maxsize=8)
def static_map_of(scenario: Scenario) -> StaticMap:
    """The arena's static structure as the robots' map: the four interior wall faces, every box's
    faces and every pillar, in the world frame (which is each robot's map frame at t = 0).

    The map of a scenario is made once (the last few are kept): equal scenarios share one
    :class:`StaticMap`, which is immutable, with its lookup grids built on its first scan."""
    arena = scenario.arena
    hx, hy = arena.half_extent
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    walls = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
    boxes = [[*b.center, *b.half_size, b.yaw] for b in arena.boxes]
    circles = [[*c.center, c.radius] for c in arena.cylinders]
    return StaticMap.from_boxes(boxes=boxes, circles=circles, walls=walls)


def make_agents(sc: Scenario, agents: Sequence[str], variant: str | VariantConfig,
                use_map: bool, agent_overrides: Mapping[str, Any] | None) -> tuple[dict, tuple]:
    """One ``variant`` agent per robot; the detector gets the arena map unless ``use_map`` is
    False; ``agent_overrides`` (dotted paths, see :func:`trackers.variants.configure`) come
    last and win. Returns the agents and ``(config, static_map)``, what the recording says of
    them (:attr:`Recording.variant_config`, :attr:`Recording.static_map`): the configuration
    with the detector's map left out and "scenario" when it is this scenario's map, or
    ``(None, None)`` when the detector has a map of another origin."""
    from dkcf_env.world.lidar import beam_angles

    arena_map = static_map_of(sc) if use_map else None
    kw: dict[str, Any] = {"detector.static_map": arena_map} if use_map else {}
    kw.update(agent_overrides or {})
    cfg = configure(variant, kw)
    made = {
        a: make_agent(cfg, a, beam_angles=beam_angles(sc.robots[i].lidar),
                      range_max=sc.robots[i].lidar.range_max, team=sc.agents)
        for i, a in enumerate(agents)
    }  # fmt: skip
    the_map = getattr(cfg.detector, "static_map", None)
    if the_map is None:
        return made, (cfg, None)
    if the_map is arena_map:
        return made, (replace(cfg, detector=replace(cfg.detector, static_map=None)), "scenario")
    return made, (None, None)


def _communicate(k: int, t: float, items: Sequence[tuple], network,
                 counts: list | None) -> None:
    """Outbox -> network -> deliver -> fuse for every agent at frame ``k``: ``items`` are
    :func:`_agent_items` of the agents; ``counts`` (None: not recorded) receives the frame's
    message counters, :data:`~dkcf_env.harness.recorder.MESSAGE_COUNTERS` in order, one per
    agent each."""
    sent = [0] * len(items)
    for i, (a, agent, counted) in enumerate(items):
        msg = agent.outbox(t)
        if msg is not None:
            network.send(a, msg, t)
            sent[i] = 1
    delivered_n, rejected = [], []
    for a, agent, counted in items:
        delivered = network.deliver(a, t)
        before = int(agent.messages_rejected) if counted else _rejected(agent)
        agent.fuse(delivered, t)
        delivered_n.append(len(delivered))
        rejected.append((int(agent.messages_rejected) if counted else _rejected(agent)) - before)
    if counts is not None:  # flat ints: no per-frame container for the GC to keep track of
        counts += sent
        counts += delivered_n
        counts += rejected


def _agent_items(agents: Mapping) -> list[tuple]:
    """``(name, agent, counted)`` per agent, ``counted`` when it has the cheap
    ``messages_rejected`` counter (see :func:`_rejected`)."""
    return [(a, agent, getattr(agent, "messages_rejected", None) is not None)
            for a, agent in agents.items()]


def _rejected(agent) -> int:
    """Messages ``agent`` rejected so far: the sum of its ``messages_rejected*`` counters (read
    from a cheap ``messages_rejected`` attribute when the agent has one)."""
    n = getattr(agent, "messages_rejected", None)
    if n is not None:
        return int(n)
    return int(sum(v for k, v in agent.stats.items() if k.startswith("messages_rejected")))


@dataclass
class Simulation:
    """Phase 1 of an episode (:func:`simulate`): the physics, explorers and sensors of a whole
    episode, recorded, with no agents. Track it with :func:`track`, once per variant.

    Attributes:
        scenario: the resolved :class:`Scenario`. seed: the episode seed.
        frames: ``{frame index: (H, W, 3) uint8 top-down image}`` captured while simulating.
        world_to_pixel: the camera's world (m) -> pixel (column, row) mapping of ``frames``.
    """

    scenario: Scenario
    seed: int
    frames: dict[int, np.ndarray]
    world_to_pixel: Any
    _recorder: Recorder = field(repr=False)

    @property
    def n_frames(self) -> int:
        """Control periods (frames) simulated."""
        return self._recorder.n_frames


def simulate(
    scenario: str | Scenario = "paper",
    seed: int = 0,
    seconds: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    capture: Callable[[int, int], bool] | None = None,
) -> Simulation:
    """Simulate one episode's world without agents: env + one explorer per robot, every frame's
    truth and observations recorded (phase 1 of :func:`run_episode`).

    Args:
        scenario: preset name ("paper", "empty") or a :class:`Scenario`.
        seed: episode seed; the whole episode is a function of (scenario, seed).
        seconds: episode length override (s of simulated time).
        overrides: dotted scenario overrides, e.g. ``{"network.latency_mean": 0.3}``.
        capture: ``capture(k, n_frames) -> bool`` selects frames to render top-down into
            ``Simulation.frames`` (rendering never changes the episode).
    """
    from dkcf_env.world.env import parallel_env
    from dkcf_env.world.policies import ExplorerPolicy

    sc = make_scenario(scenario, seconds, overrides)
    env = parallel_env(scenario=sc, render_mode="rgb_array" if capture else None)
    frames: dict[int, np.ndarray] = {}
    world_to_pixel = None
    try:
        obs, infos = env.reset(seed=seed)
        u = env.unwrapped
        names = env.possible_agents  # all live until the truncating step, which is not taken
        explorers = [(a, ExplorerPolicy(sc, a, u.policy_rng(a))) for a in names]
        n_frames = sc.max_cycles
        rec = Recorder(names, n_frames, len(sc.objects), [len(u.beam_angles[a]) for a in names])
        first = names[0]
        policies = [p for _, p in explorers]
        # one lidar bank (the presets): robot i is row i of step_frame's arrays, which the
        # explorers and the recorder read without the obs / infos dicts
        trusted = len(u.lidar_banks) == 1
        frame = None
        for k in range(n_frames):
            if frame is None:
                rec.truth(k, float(infos[first]["t"]), obs, infos)
            else:
                rec.truth(k, frame[0], None, None, frame)
            if capture is not None and capture(k, n_frames):
                frames[k] = env.render()
                world_to_pixel = u.renderer.world_to_pixel
            if k + 1 < n_frames:
                if not trusted:
                    # the explorers' own actions: finite (2,) float32, one per robot in order
                    obs, _, _, _, infos = u.step_trusted([p(obs[a]) for a, p in explorers])
                    continue
                if frame is None:
                    scans = [obs[a]["scan"] for a in names]
                    beliefs = [obs[a]["pose"].tolist() for a in names]
                else:
                    _, scans, buf, _, _ = frame[2][0]
                    beliefs = buf[:, :3].tolist()
                frame = u.step_frame([p.command(s, *b).tolist()
                                      for p, s, b in zip(policies, scans, beliefs)])
    finally:
        env.close()
    rec.seal()
    return Simulation(sc, int(seed), frames, world_to_pixel, rec)


def _track_frames(sc: Scenario, seed: int, rec: Recorder, agents: Mapping,
                  observe: Callable[[int, float], None], positions_trusted: bool) -> None:
    """Phase 2: for every frame ``k`` of ``rec`` in order, ``observe(k, t)`` feeds the agents,
    then the network (realised from ``seed``, as the env's) carries their messages and every
    agent fuses; the agents' outputs go into ``rec``. Robot positions for the network come from
    ``rec.true_pose``, checked unless ``positions_trusted`` (the env's own poses)."""
    network = Network.for_scenario(sc, network_rng(seed, len(sc.robots)))
    names = rec.agents
    true_pose = rec.true_pose
    items = _agent_items(agents)
    counts = rec.counts
    agents_frame = rec.frame_logger(agents)
    for k, t in enumerate(rec.t.tolist()):
        observe(k, t)
        if positions_trusted:
            network.update_positions_trusted(true_pose[k])
        else:
            network.update_positions({a: true_pose[k, i, :2] for i, a in enumerate(names)})
        _communicate(k, t, items, network, counts)
        agents_frame()


def _result(sc: Scenario, variant: str, seed: int, rec: Recorder, agents: Mapping,
            score_options: Mapping[str, Any] | None, record: bool,
            localization: str, provenance: tuple) -> EpisodeResult:
    """Score the tracked recorder ``rec`` and wrap it as an :class:`EpisodeResult`
    (``provenance`` as :func:`make_agents` returns it)."""
    recording = rec.finish(sc, variant, seed, localization, *provenance)
    rows = _label(score(recording, **dict(score_options or {})), variant, seed)
    stats = {a: dict(agents[a].stats) for a in agents}
    silent = {a: names for a, agent in agents.items()
              if (names := list(getattr(agent, "rejected_senders", list)()))}
    return EpisodeResult(sc.name, variant, int(seed), rows, recording if record else None, stats,
                         localization=localization, silent_senders=silent)


def track(
    simulation: Simulation,
    variant: str = "dkcf-adaptive",
    record: bool = True,
    agent_overrides: Mapping[str, Any] | None = None,
    score_options: Mapping[str, Any] | None = None,
    use_map: bool = True,
    localization: str = "estimated",
    agent_factory: Callable[..., Any] | None = None,
) -> EpisodeResult:
    """Run one ``variant`` agent per robot on a :class:`Simulation` and score it (phase 2 of
    :func:`run_episode`): every frame, each agent observes its robot's recorded scan, pose and
    pose covariance (or true pose, see ``localization``), then messages travel and are fused.
    The simulation is not changed, so one simulation can be tracked by any number of variants
    and localizations, each getting the result of its own :func:`run_episode`.

    Args: as :func:`run_episode`'s.
    """
    check_localization(localization)
    variant, label = with_factory(variant, agent_factory)
    agents, provenance = make_agents(simulation.scenario, simulation.scenario.agents, variant,
                                      use_map, agent_overrides)
    return _track(simulation, agents, label, record, score_options, localization, provenance)


def _track(simulation: Simulation, agents: Mapping, variant: str, record: bool,
           score_options: Mapping[str, Any] | None, localization: str,
           provenance: tuple) -> EpisodeResult:
    """:func:`track` with the agents made (one per robot, in the scenario's agent order)."""
    sc, seed = simulation.scenario, simulation.seed
    rec = simulation._recorder.with_fresh_outputs()
    observe = scan_observer(agents, rec, localization)
    _track_frames(sc, seed, rec, agents, observe, positions_trusted=True)
    res = _result(sc, variant, seed, rec, agents, score_options, record, localization,
                  provenance)
    res.frames, res.world_to_pixel = simulation.frames, simulation.world_to_pixel
    return res


def run_episode(
    scenario: str | Scenario = "paper",
    variant: str = "dkcf-adaptive",
    seed: int = 0,
    seconds: float | None = None,
    record: bool = True,
    overrides: Mapping[str, Any] | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
    score_options: Mapping[str, Any] | None = None,
    capture: Callable[[int, int], bool] | None = None,
    use_map: bool = True,
    localization: str = "estimated",
    agent_factory: Callable[..., Any] | None = None,
) -> EpisodeResult:
    """Simulate one episode with one ``variant`` agent per robot and score it:
    :func:`simulate`, then :func:`track` (see the module docstring for why in two phases).

    Args:
        scenario: preset name ("paper", "empty") or a :class:`Scenario`.
        variant: a name from :func:`trackers.variants.variant_names`.
        seed: episode seed; the whole episode is a function of (scenario, seed).
        seconds: episode length override (s of simulated time).
        record: keep the :class:`Recording` in the result (metrics are computed either way).
        overrides: dotted scenario overrides, e.g. ``{"network.latency_mean": 0.3}``.
        agent_overrides: dotted agent overrides, e.g. ``{"detector.eps": 0.2}`` (see
            :func:`trackers.variants.configure`; :func:`split_overrides` separates them from
            scenario overrides).
        score_options: keyword options of :func:`dkcf_env.harness.metrics.score`.
        capture: ``capture(k, n_frames) -> bool`` selects frames to render top-down into
            ``EpisodeResult.frames`` (rendering never changes the episode).
        use_map: give each robot's detector the arena's static structure
            (:func:`static_map_of`) so lidar points on walls and obstacles are not clustered
            as objects (the robots of the paper localize in a map). Default True.
        localization: the poses the agents are given: "estimated" (default: what each robot
            believes, the recorded ``pose`` and ``pose_cov``) or "true" (its true pose with
            :data:`TRUE_POSE_COV`, on the same scans: the variant under perfect
            localization). The recording's ``pose`` and ``pose_cov`` are the believed ones
            either way; ``Recording.localization`` and ``EpisodeResult.localization`` say
            which the agents got, the metric rows do not.
    """
    check_localization(localization)
    sc = make_scenario(scenario, seconds, overrides)
    variant, label = with_factory(variant, agent_factory)
    # the agents first: a bad variant or override fails before anything is simulated
    agents, provenance = make_agents(sc, sc.agents, variant, use_map, agent_overrides)
    return _track(simulate(sc, seed, capture=capture), agents, label, record, score_options,
                  localization, provenance)



def _label(rows: list[dict], variant: str, seed: int) -> list[dict]:
    return [{"variant": variant, "seed": int(seed), **r} for r in rows]


def replay(
    recording: Recording,
    variant: str | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
    score_options: Mapping[str, Any] | None = None,
    use_map: bool | None = None,
    localization: str = "estimated",
) -> EpisodeResult:
    """Run ``variant`` on the detections and poses of ``recording`` without re-simulating.

    The agents receive the recorded detections (``observe_detections``) with the position
    sigma of the pose covariance they were computed with, and messages travel on a network
    realised from the recording's seed exactly as in the original run, so replaying a
    recording with its own variant reproduces its tracks.

    ``variant`` None (the default) replays the recording's own configuration
    (:attr:`Recording.variant_config`: no registration needed), with the map it says
    (:attr:`Recording.static_map`) unless ``use_map`` is given; ValueError when it carries
    none. A registered name replays that variant, with the arena's map unless ``use_map`` is
    False. ``agent_overrides`` apply on top of either.

    The recorded detections were computed with the poses of ``recording.localization``. A
    replay with another ``localization`` (see :func:`run_episode`; "true" on a recording of
    estimated poses, the usual case) detects again: every agent observes the recorded scans
    with the poses asked for, as :func:`track` does (the result of :func:`track` with that
    localization, bit for bit); ValueError when the recording holds no scans.
    The returned recording shares the ground truth and poses of ``recording``.
    """
    check_localization(localization)
    if variant is None:
        config = _own_config(recording)
        use_map = recording.static_map == "scenario" if use_map is None else use_map
        label = recording.variant
    else:
        config, label = variant, variant
        use_map = True if use_map is None else use_map
    redetect = localization != recording.localization
    if redetect and recording.scans is None:
        raise ValueError(f"replay: localization={localization!r} needs the recording's scans "
                         f"(its detections were computed with {recording.localization!r} poses) "
                         "and this recording holds none")
    sc = Scenario.from_dict(recording.scenario)
    agents, provenance = make_agents(sc, recording.agents, config, use_map, agent_overrides)
    # no scans of its own: the truth and observations are the recording's (set below)
    rec = Recorder(recording.agents, recording.n_frames, len(recording.object_ids), 0)
    for name in TRUTH:
        setattr(rec, name, getattr(recording, name))  # shared, never written
    observe = (scan_observer(agents, recording, localization) if redetect
               else detection_observer(agents, recording, localization))
    _track_frames(sc, recording.seed, rec, agents, observe, positions_trusted=False)
    return _result(sc, label, recording.seed, rec, agents, score_options, True, localization,
                   provenance)


def _own_config(recording: Recording) -> VariantConfig:
    """The recording's own variant configuration; ValueError saying why there is none."""
    if recording.variant_config is not None:
        return recording.variant_config
    why = "it carries none (written before recordings stored it, or not storable as data)"
    if recording.variant_data is not None:  # its code does not import here: say what
        try:
            variant_from_data(recording.variant_data)
        except ValueError as e:
            why = f"it cannot be rebuilt here: {e}"
    raise ValueError(f"replay: no variant given and the recording's own configuration is "
                     f"unavailable ({why}); name one, e.g. replay(recording, "
                     f"{recording.variant!r})")


def detection_key(variant: str, agent_overrides: Mapping[str, Any] | None = None) -> str:
    """Variants with equal keys see bit-identical detections of a given episode (the repr of
    their detector configuration, ``agent_overrides`` applied; everything else about an episode
    is independent of the variant), so one simulation serves them all through :func:`replay`.
    ValueError on an unknown variant or a bad override."""
    detector = configure(variant, agent_overrides).detector
    if getattr(detector, "static_map", None) is None:
        return repr(detector)
    # a map's repr may elide its arrays: the map object itself tells maps apart
    return f"{replace(detector, static_map=None)!r} map {id(detector.static_map)}"


def track_variants(
    simulation: Simulation | Callable[[], Simulation],
    variants: Sequence[str | tuple[str, Mapping[str, Any] | None]],
    *,
    record: bool = True,
    score_options: Mapping[str, Any] | None = None,
    use_map: bool = True,
    isolate: bool = False,
    localization: str = "estimated",
) -> Iterator[EpisodeResult | Exception]:
    """Simulate once, track the first, replay the rest: the result of each variant's own
    :func:`run_episode` on one simulated world, at the cost of its tracker only.

    The first variant of each detector configuration (:func:`detection_key`) is tracked on the
    simulation's scans (:func:`track`); the others see bit-identical detections, so they are
    :func:`replay` ed on its recording. Every result shares the simulation's captured frames.

    Args:
        simulation: a :class:`Simulation`, or a function that makes one, called once, when the
            first variant is tracked (never when every variant fails to configure).
        variants: variant names, or ``(name, agent_overrides)`` pairs (dotted agent overrides,
            see :func:`trackers.variants.configure`); a name may repeat with other overrides.
        record: keep each result's recording (it is kept internally for the replays anyway).
        score_options, use_map, localization: as :func:`run_episode`'s (``localization``
            applies to every variant; a bad one raises ValueError at once, whatever
            ``isolate``).
        isolate: False: the first error raises, and every variant is configured before anything
            is simulated, so a bad variant or override fails first. True: a failed variant
            yields its exception (traceback attached) in its place and the others go on; a
            failed track leaves the next variant of its detector to track the scans itself,
            a failed simulation fails every variant with its (one) error.

    Yields:
        One :class:`EpisodeResult` (or, with ``isolate``, exception) per variant, in order, each
        computed when asked for.
    """
    check_localization(localization)
    jobs: list[tuple[str, Any, Any]] = []  # (variant, agent overrides, detection key or error)
    for item in variants:
        variant, agent_overrides = (item, None) if isinstance(item, str) else item
        try:
            key: Any = detection_key(variant, agent_overrides)
        except Exception as exc:
            if not isolate:
                raise
            key = (exc, exc.__traceback__)
        jobs.append((variant, agent_overrides, key))
    state: dict[str, Any] = {}

    def simulated() -> Simulation:
        if "error" in state:  # the first failure's traceback, not one grown by every variant
            exc, tb = state["error"]
            raise exc.with_traceback(tb)
        if "simulation" not in state:
            try:
                state["simulation"] = simulation() if callable(simulation) else simulation
            except Exception as exc:
                state["error"] = (exc, exc.__traceback__)
                raise
        return state["simulation"]

    tracked: dict[str, Recording] = {}  # detection key -> recording tracked on the scans
    for variant, agent_overrides, key in jobs:
        try:
            if isinstance(key, tuple):  # the variant did not configure
                exc, tb = key
                raise exc.with_traceback(tb)
            base = tracked.get(key)
            if base is None:
                res = track(simulated(), variant, True, agent_overrides, score_options, use_map,
                            localization)
                tracked[key] = res.recording
            else:
                res = replay(base, variant, agent_overrides, score_options, use_map,
                             localization)
                res.frames = state["simulation"].frames
                res.world_to_pixel = state["simulation"].world_to_pixel
        except Exception as exc:
            if not isolate:
                raise
            yield exc
            continue
        yield res if record else replace(res, recording=None)


def run_variants(
    scenario: str | Scenario = "paper",
    variants: Sequence[str] = ("local", "dkcf", "dkcf-adaptive"),
    seed: int = 0,
    seconds: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    capture: Callable[[int, int], bool] | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
    localization: str = "estimated",
) -> dict[str, EpisodeResult]:
    """One episode per variant on one scenario and seed, simulated once (:func:`simulate`: the
    world does not depend on the trackers) and tracked by :func:`track_variants`: every variant
    gets the tracks and metrics of its own :func:`run_episode`. The captured ``frames``
    (top-down pictures of the world) are shared by all results. ``agent_overrides`` (dotted,
    see :func:`trackers.variants.configure`) apply to every variant, and so does
    ``localization`` (see :func:`run_episode`).

    Returns:
        ``{variant: EpisodeResult}`` in the order of ``variants``; every result has its
        recording. A bad variant, override or localization raises ValueError before anything
        is simulated.
    """
    variants = list(dict.fromkeys(variants))
    if not variants:
        raise ValueError("run_variants: variants is empty")
    results = track_variants(lambda: simulate(scenario, seed, seconds, overrides, capture),
                             [(v, agent_overrides) for v in variants],
                             localization=localization)
    return dict(zip(variants, results))

"""Bad inputs and faults at the fusion agent's edges: a bad time is refused early and changes
nothing, a robot without localization noise still fuses (its sigma is floored), the senders a
receiver keeps state for are bounded (a team, or ``MessageLimits.max_senders``), a forged
future stamp locks no genuine sender out, and a receiver names the senders it rejects."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic import RobotSpec, SceneSpec, make_scene

from trackers.fusion.agent import FusionAgent
from trackers.fusion.alignment import AlignerConfig
from trackers.fusion.config import ConsensusConfig
from trackers.fusion.messages import (
    MIN_POSITION_SIGMA,
    REJECTION_REASONS,
    MessageLimits,
    floor_sigma,
    make_message,
)
from trackers.tracks import TrackSet

ANGLES = np.linspace(-np.pi, np.pi, 360, endpoint=False)
NOW = 10.0
SCENE = SceneSpec(robots=(RobotSpec((-2.5, 0.0)), RobotSpec((2.5, 0.0), frame=(1.5, -2.0, 0.6))),
                  duration=8.0)


def _agent(name="robot_0", **kw):
    return FusionAgent(name, beam_angles=ANGLES, range_max=8.0, **kw)


def _warm(agent):
    """A few periods with two static targets up to NOW, so the agent has confirmed tracks."""
    z = np.array([[1.0, 1.0], [3.0, -1.0]])
    R = np.broadcast_to(0.01 * np.eye(2), (2, 2, 2))
    for k in range(6):
        agent.observe_detections(NOW - 0.5 + 0.1 * k, z, R, 0.05)
    agent.observe_detections(NOW, z, R, 0.05)
    return agent


def _message(sender="robot_1", stamp=NOW - 0.1, sigma=0.05):
    rng = np.random.default_rng(len(sender))
    x = rng.normal(0, 3, size=(2, 4))
    P = np.broadcast_to(0.05 * np.eye(4), (2, 4, 4)).copy()
    tr = TrackSet(np.array([1, 4]), x, P)
    z, R = tr.pos + 0.01, np.broadcast_to(0.01 * np.eye(2), (2, 2, 2))
    return make_message(sender, stamp, sigma, tr, tr.ids, z, R)


def _state(agent):
    tr, g = agent.local_tracks(), agent.global_tracks()
    return (tr.ids.tolist(), tr.x.tobytes(), tr.P.tobytes(), g.ids.tolist(), g.x.tobytes(),
            g.P.tobytes(), agent.stats)


# ---------------------------------------------------------------------- 1. time checks
def _two_robot_run(bad_at=None, bad_times=()):
    """Two aligning DKCF agents on a synthetic scene (ideal network); at frame ``bad_at``
    robot r0 is first called with every bad time of ``bad_times`` (each must raise). Returns
    r0's state after every frame."""
    scene = make_scene(SCENE, np.random.default_rng(0))
    agents = [_agent(f"r{i}", aligner=AlignerConfig(prior=None)) for i in range(2)]
    out = []
    for k, t in enumerate(scene.t):
        t = float(t)
        for a, rd in zip(agents, scene.robots):
            a.observe_detections(t, rd.z[k], rd.R[k], float(rd.sigma[k]))
        msgs = [a.outbox(t) for a in agents]
        if k == bad_at:
            for bad in bad_times:
                with pytest.raises(ValueError, match="'r0'.*t must"):
                    agents[0].fuse([msgs[1]], bad)
        for a, m in zip(agents, reversed(msgs)):
            a.fuse([m], t)
        out.append(_state(agents[0]))
    return out, agents[0]


def test_fuse_refuses_a_bad_time_and_changes_nothing():
    """fuse(t=NaN) used to pass every check (NaN comparisons are False) and corrupt the
    aligner; fuse(t=None) raised TypeError. Now both, inf, a non-number and a time before the
    last observe or fuse raise ValueError naming the agent, and the run goes on exactly as
    without the bad calls."""
    reference, agent = _two_robot_run()
    assert agent.stats["alignment_accepted"] > 0  # the aligner is really in use
    bad = [np.nan, None, np.inf, -np.inf, "1.0", True, 0.0]
    faulty, _ = _two_robot_run(bad_at=40, bad_times=bad)
    assert faulty == reference


def test_fuse_time_is_checked_against_the_last_fuse_too():
    a = _warm(_agent())  # observed up to NOW
    with pytest.raises(ValueError, match="robot_0.*previous"):
        a.fuse([], NOW - 0.05)  # before the last observe
    a.fuse([], NOW + 0.1)
    with pytest.raises(ValueError, match="robot_0.*previous"):
        a.fuse([], NOW + 0.05)  # before the last fuse
    a.fuse([], NOW + 0.1)  # the same time again is fine
    with pytest.raises(ValueError, match="robot_5"):
        _agent("robot_5").fuse([], NOW)  # before the first observe


@pytest.mark.parametrize("t", [None, np.nan, "x", NOW - 1.0])
def test_fusion_agent_observe_refuses_a_bad_time(t):
    a = _warm(_agent())
    before = _state(a)
    obs = {"scan": np.full(len(ANGLES), 8.0), "pose": np.zeros(3), "pose_cov": np.eye(3) * 1e-4}
    for call in (lambda: a.observe(obs, t),
                 lambda: a.observe_detections(t, np.zeros((0, 2)), np.zeros((0, 2, 2)), 0.05)):
        with pytest.raises(ValueError, match="robot_0.*t must"):
            call()
        assert _state(a) == before


# ---------------------------------------------------------------------- 2. sigma floor
def test_a_robot_without_localization_noise_still_fuses():
    """All-zero pose covariance used to give sigma = 0, which every receiver rejects; the
    sender now floors it at MIN_POSITION_SIGMA and the receiver fuses."""
    sender, receiver = _agent("robot_1"), _warm(_agent("robot_0"))
    scan = np.full(len(ANGLES), 8.0)
    scan[:5] = 2.0  # one object
    obs = {"scan": scan, "pose": np.zeros(3), "pose_cov": np.zeros((3, 3))}
    for k in range(7):
        sender.observe(obs, NOW - 0.6 + 0.1 * k)
    msg = sender.outbox(NOW)
    assert msg.sigma == MIN_POSITION_SIGMA
    receiver.fuse([msg], NOW)
    s = receiver.stats
    assert s["messages_accepted"] == 1 and s["messages_rejected_sigma"] == 0
    assert receiver.rejected_senders() == []
    # a replayed tiny sigma is floored as well; normal sigmas are untouched
    sender.observe_detections(NOW + 0.1, np.zeros((0, 2)), np.zeros((0, 2, 2)), 1e-9)
    assert sender.outbox(NOW + 0.1).sigma == MIN_POSITION_SIGMA
    assert floor_sigma(0.02) == 0.02 and np.isnan(floor_sigma(np.nan))


def test_rejected_senders_are_named_with_per_sender_counts():
    a = _warm(_agent())
    broken = dataclasses.replace(_message("robot_2"), sigma=0.0)  # a sender without the floor
    a.fuse([_message("robot_1"), broken], NOW)
    a.fuse([dataclasses.replace(broken, stamp=NOW)], NOW)
    assert a.rejected_senders() == ["robot_2"]
    assert a.sender_stats() == {"robot_1": {"accepted": 1, "rejected": 0},
                                "robot_2": {"accepted": 0, "rejected": 2}}
    assert a.stats["messages_rejected_sigma"] == 2
    a.fuse([None, _message("robot_0")], NOW)  # no sender / its own: counted in stats only
    assert set(a.sender_stats()) == {"robot_1", "robot_2"}


# ---------------------------------------------------------------------- 3. senders
def test_forged_senders_leave_bounded_state():
    """2000 valid messages from distinct made-up senders used to leave 2000 aligners forever;
    now at most max_senders senders are kept, the rest are rejected as unknown_sender."""
    assert "unknown_sender" in REJECTION_REASONS
    a = _warm(_agent(aligner=AlignerConfig(prior=None)))
    max_senders = MessageLimits().max_senders
    a.fuse([_message(f"forged_{i}", stamp=NOW) for i in range(2000)], NOW)
    s = a.stats
    assert len(a._aligners) <= max_senders and len(a.sender_stats()) == max_senders
    assert s["messages_accepted"] == max_senders
    assert s["messages_rejected_unknown_sender"] == 2000 - max_senders
    assert a.messages_rejected == 2000 - max_senders
    # a genuine robot that speaks up once the forgers fell silent (> max_age) gets a place
    z, R = np.array([[1.0, 1.0]]), 0.01 * np.eye(2)[None]
    for k in range(1, 16):
        a.observe_detections(NOW + 0.1 * k, z, R, 0.05)
    late = NOW + 1.5
    a.fuse([_message("robot_1", stamp=late)], late)
    assert a.sender_stats()["robot_1"] == {"accepted": 1, "rejected": 0}
    assert len(a.sender_stats()) == max_senders and len(a._aligners) <= max_senders


def test_junk_from_many_names_never_blocks_a_genuine_sender():
    limits = MessageLimits(max_senders=4)
    a = _warm(_agent(consensus=ConsensusConfig(limits=limits)))
    junk = [dataclasses.replace(_message(f"junk_{i}", stamp=NOW), sigma=-1.0) for i in range(50)]
    a.fuse([*junk, _message("robot_1", stamp=NOW)], NOW)
    assert a.sender_stats()["robot_1"] == {"accepted": 1, "rejected": 0}
    assert len(a.sender_stats()) <= 4


def test_a_team_admits_its_members_only():
    a = _warm(_agent(team=("robot_0", "robot_1", "robot_2")))
    a.fuse([_message("robot_1"), _message("intruder"), _message("robot_3")], NOW)
    s = a.stats
    assert s["messages_accepted"] == 1 and s["messages_rejected_unknown_sender"] == 2
    assert a.sender_stats() == {"robot_1": {"accepted": 1, "rejected": 0},
                                "robot_2": {"accepted": 0, "rejected": 0}}
    for team, what in ((("robot_1", "robot_2"), "itself"), (("robot_0", "robot_0"), "distinct"),
                       ("robot_0", "sequence"), (("robot_0", ""), "distinct"),
                       (("robot_0", 3), "distinct")):
        with pytest.raises(ValueError, match=f"robot_0.*{what}"):
            _agent(team=team)


@pytest.mark.parametrize("tolerance", [1e-6, 0.5])
def test_a_forged_future_stamp_does_not_lock_out_the_genuine_sender(tolerance):
    """A message stamped inside the future tolerance used to become the sender's ordering
    reference, so its genuine messages stamped before it were rejected as out of order."""
    limits = MessageLimits(future_tolerance=tolerance)
    a = _warm(_agent(consensus=ConsensusConfig(limits=limits)))
    a.fuse([_message(stamp=NOW + 0.9 * tolerance)], NOW)  # forged, accepted (valid)
    assert a.stats["messages_accepted"] == 1
    z, R = np.array([[1.0, 1.0]]), 0.01 * np.eye(2)[None]
    a.observe_detections(NOW + 0.1, z, R, 0.05)
    # the genuine message of time NOW, delivered one period late
    a.fuse([_message(stamp=NOW)], NOW + 0.1)
    s = a.stats
    assert s["messages_accepted"] == 2 and s["messages_rejected_out_of_order"] == 0
    # ordering still works for stamps up to the receiver's time
    a.fuse([_message(stamp=NOW - 0.05)], NOW + 0.1)
    assert a.stats["messages_rejected_out_of_order"] == 1

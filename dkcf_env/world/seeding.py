"""How one episode seed becomes every random stream of the episode, in one place.

An episode's root is ``np.random.SeedSequence(seed)``; its children, in the order of
:data:`STREAMS`, drive the lidar noise (one per robot), the localization noise (one per robot),
the object motion, the network and the policies (one per robot). The env draws from these
streams while simulating; the harness rebuilds the network's stream from the seed alone to
track a recorded episode (:func:`network_rng`). Both go through :func:`episode_seeds`, so the
layout cannot drift apart, and a change in one stream never shifts another.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["STREAMS", "EpisodeSeeds", "episode_seeds", "network_rng"]

#: Order of the children of an episode's SeedSequence (changing it changes every episode).
STREAMS = ("sensors", "localization", "objects", "network", "policy")


@dataclass(frozen=True)
class EpisodeSeeds:
    """The independent child seed sequences of one episode.

    Attributes:
        sensors, localization, policy: one SeedSequence per robot, in scenario order.
        objects, network: one SeedSequence each, shared by the whole episode.
    """

    sensors: tuple[np.random.SeedSequence, ...]
    localization: tuple[np.random.SeedSequence, ...]
    objects: np.random.SeedSequence
    network: np.random.SeedSequence
    policy: tuple[np.random.SeedSequence, ...]


def episode_seeds(root: np.random.SeedSequence, n_robots: int) -> EpisodeSeeds:
    """The streams of the episode whose root sequence is ``root``, for ``n_robots`` robots."""
    kids = dict(zip(STREAMS, root.spawn(len(STREAMS))))
    return EpisodeSeeds(
        sensors=tuple(kids["sensors"].spawn(n_robots)),
        localization=tuple(kids["localization"].spawn(n_robots)),
        objects=kids["objects"],
        network=kids["network"],
        policy=tuple(kids["policy"].spawn(n_robots)),
    )


def network_rng(seed: int, n_robots: int) -> np.random.Generator:
    """A fresh generator on the network stream of the episode seeded with ``seed`` (the one
    the env's ``make_network()`` uses after ``reset(seed=seed)``)."""
    return np.random.default_rng(episode_seeds(np.random.SeedSequence(seed), n_robots).network)

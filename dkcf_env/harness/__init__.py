"""Experiments on the world: episodes, recordings, metrics, sweeps, figures and the CLI.

Contract: :func:`dkcf_env.harness.rollout.run_episode` (and ``simulate`` / ``track``) turn a
scenario, a variant and a seed into metric rows and a
:class:`~dkcf_env.harness.recording.Recording`; everything else here reads recordings or runs
many episodes. Imports :mod:`dkcf_env.world` and :mod:`trackers`; nothing imports the harness
except the command line and scripts.
"""

"""The simulated world: everything the robots live in, nothing about how they track.

Contract: :class:`dkcf_env.world.scenario.Scenario` describes a world as frozen, validated
data; :class:`dkcf_env.world.env.DkcfTrackingEnv` is the PettingZoo environment over it.
Imports mujoco, gymnasium, pettingzoo, numpy and :mod:`trackers.numerics` only: no module here
loads :mod:`dkcf_env.harness` or any tracking code (a test checks ``sys.modules``).

Modules: :mod:`~.scenario` (the world as data), :mod:`~.seeding` (one episode seed -> every
random stream), :mod:`~.scene` (the MuJoCo model), :mod:`~.objects` (moving cylinders),
:mod:`~.lidar`, :mod:`~.localization` (odometry + map fixes in an EKF), :mod:`~.network`
(latency, drops, range), :mod:`~.env`, :mod:`~.policies` (the scripted explorer),
:mod:`~.render`, :mod:`~.paths` (bundled assets).
"""

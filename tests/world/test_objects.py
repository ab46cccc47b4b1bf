"""Scripted object motion: analytic shuttle with reversal, and what the simulation shows."""

from __future__ import annotations

import numpy as np
import pytest

import dkcf_env
from dkcf_env.world.objects import ObjectMotion
from dkcf_env.world.scenario import ObjectPath


def _shuttle(path: ObjectPath, phase: float, times: np.ndarray, dt: float = 0.01):
    """Independent truth: integrate the arc length with explicit reflections at both ends
    (exact for any step dt, since the motion is piecewise linear)."""
    L, v = path.length, path.speed
    # initial arc length and direction from the phase (fraction of the 2L/v cycle)
    s0 = 2.0 * L * phase
    s, sign = (s0, 1.0) if s0 <= L else (2.0 * L - s0, -1.0)
    a, b = np.array(path.start), np.array(path.end)
    out_p, out_v, t = [], [], 0.0
    for target in times:
        while t < target - 1e-12:
            h = min(dt, target - t)
            s += sign * v * h
            if s > L:
                s, sign = 2.0 * L - s, -1.0
            elif s < 0.0:
                s, sign = -s, 1.0
            t += h
        out_p.append(a + (s / L) * (b - a))
        out_v.append(sign * v * (b - a) / L)
    return np.array(out_p), np.array(out_v)


@pytest.mark.parametrize("phase", [0.0, 0.1, 0.5, 0.8])
def test_positions_and_velocities_equal_the_shuttle(phase):
    path = ObjectPath(start=(-2.0, 1.0), end=(1.0, -3.0), speed=0.7)  # L = 5, cycle 14.3 s
    motion = ObjectMotion.from_paths((path,), phases=np.array([phase]))
    times = np.linspace(0.0, 40.0, 83) + 0.0137  # avoid the reversal instants themselves
    p_true, v_true = _shuttle(path, phase, times)
    p = np.array([motion.position(t)[0] for t in times])
    v = np.array([motion.velocity(t)[0] for t in times])
    np.testing.assert_allclose(p, p_true, atol=1e-6)
    np.testing.assert_allclose(v, v_true, atol=1e-9)
    ps, vs = zip(*(motion.state(t) for t in times))
    np.testing.assert_array_equal(np.array(ps)[:, 0], p)
    np.testing.assert_array_equal(np.array(vs)[:, 0], v)


def test_reversal_at_both_ends():
    path = ObjectPath(start=(0.0, 0.0), end=(4.0, 0.0), speed=0.5)  # reverses at t = 8, 16, ...
    motion = ObjectMotion.from_paths((path,))
    t = np.arange(0.0, 32.0, 0.01)
    x = np.array([motion.position(ti)[0, 0] for ti in t])
    vx = np.array([motion.velocity(ti)[0, 0] for ti in t])
    assert x.min() == pytest.approx(0.0, abs=1e-9) and x.max() == pytest.approx(4.0, abs=1e-9)
    assert np.all((x >= -1e-12) & (x <= 4.0 + 1e-12))
    flips = t[1:][np.diff(np.sign(vx)) != 0]
    np.testing.assert_allclose(flips, [8.0, 16.0, 24.0], atol=0.011)
    assert np.all(np.abs(np.abs(vx) - 0.5) < 1e-12)
    # exactly at an end the velocity is that of the leg starting there
    assert motion.velocity(8.0)[0, 0] == -0.5 and motion.velocity(16.0)[0, 0] == 0.5


def test_standing_object_and_phase_jitter():
    still = ObjectPath(start=(0.0, 0.0), end=(2.0, 0.0), speed=0.0, phase=0.25)
    m = ObjectMotion.from_paths((still,))
    np.testing.assert_allclose(m.position(123.0), [[1.0, 0.0]])
    np.testing.assert_array_equal(m.velocity(5.0), [[0.0, 0.0]])
    paths = tuple(ObjectPath(start=(0.0, 0.0), end=(1.0, 0.0), phase=0.3, phase_jitter=0.1)
                  for _ in range(500))
    phases = ObjectMotion.sample(paths, np.random.default_rng(1)).phase
    assert np.all(np.abs(phases - 0.3) <= 0.1 + 1e-12)
    assert phases.std() > 0.04  # U[-0.1, 0.1] has std 0.0577


def test_simulated_objects_follow_the_analytic_paths():
    env = dkcf_env.parallel_env("paper")
    _, infos = env.reset(seed=3)
    u = env.unwrapped
    paths = u.scenario.objects
    motion = u.object_motion
    for p, base in zip(motion.phase, paths):
        assert abs((p - base.phase + 0.5) % 1.0 - 0.5) <= base.phase_jitter + 1e-12
    seen, geoms, times = [], [], []
    for k in range(300):
        t = infos["robot_0"]["t"]
        assert t == pytest.approx(k * 0.1)
        times.append(t)
        seen.append(infos["robot_0"]["objects"]["pos"].copy())
        # what MuJoCo simulates: the cylinders' geoms
        geoms.append(u.data.geom_xpos[u.scene.object_geom, :2].copy())
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    truth = np.stack([_shuttle(path, ph, np.array(times))[0]
                      for path, ph in zip(paths, motion.phase)], axis=1)
    np.testing.assert_allclose(np.array(seen), truth, atol=1e-6)
    np.testing.assert_allclose(np.array(geoms), truth, atol=1e-6)
    env.close()

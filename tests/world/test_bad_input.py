"""Bad world input fails early with a ValueError / RuntimeError that names the field or the
problem, never late inside MuJoCo, gymnasium or numpy: documented bounds on sizes, ranges, beam
counts and episode length; seeds, actions and calls out of order in the env; a missing OpenGL
backend."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

import dkcf_env
from dkcf_env.world.scenario import (
    MAX_ARENA_SIZE,
    MAX_BEAMS,
    MAX_LIDAR_RANGE,
    MAX_SECONDS,
    RobotSpec,
    Scenario,
    get_scenario,
)


@pytest.mark.parametrize(("path", "value", "field"), [
    ("robots.0.lidar.range_max", 1e300, "LidarSpec.range_max"),
    ("robots.0.lidar.range_max", MAX_LIDAR_RANGE * 1.01, "LidarSpec.range_max"),
    ("arena.size", [1e9, 1e9], "Arena.size"),
    ("arena.size", [10.0, MAX_ARENA_SIZE + 1], r"Arena.size\[1\]"),
    ("robots.0.lidar.n_beams", 10**7, "LidarSpec.n_beams"),
    ("robots.1.lidar.n_beams", MAX_BEAMS + 1, "LidarSpec.n_beams"),
    ("seconds", 10**400, "seconds"),
    ("seconds", MAX_SECONDS * 2, "Scenario.seconds"),
    ("network.latency_mean", "abc", "network.latency_mean"),
])
def test_values_beyond_their_documented_bound_name_the_field(path, value, field):
    with pytest.raises(ValueError, match=field):
        get_scenario("paper").with_overrides({path: value})


def test_values_at_the_bounds_are_accepted():
    sc = get_scenario("paper").with_overrides({"robots.0.lidar.n_beams": 720,
                                               "robots.0.lidar.range_max": MAX_LIDAR_RANGE})
    assert sc.robots[0].lidar.range_max == MAX_LIDAR_RANGE


@pytest.mark.parametrize("start", [{0: 1.0, 1: 2.0, 2: 3.0}, {1.0, 2.0, 3.0}, "abc"])
def test_a_vector_must_be_an_ordered_sequence(start):
    with pytest.raises(ValueError, match="RobotSpec.start"):
        RobotSpec(name="r", start=start)


def test_a_binary_toml_file_is_invalid_toml(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(bytes(range(256)))
    with pytest.raises(ValueError, match="invalid TOML"):
        Scenario.from_toml(path)


@pytest.mark.parametrize("seed", [-1, 3.0, "3", True, [3]])
def test_reset_names_a_bad_seed(seed):
    env = dkcf_env.parallel_env("paper")
    with pytest.raises(ValueError, match="seed must be an int >= 0"):
        env.reset(seed=seed)


def test_numpy_integer_seeds_are_the_int_seed():
    a, b = dkcf_env.parallel_env("paper"), dkcf_env.parallel_env("paper")
    oa, _ = a.reset(seed=np.int64(4))
    ob, _ = b.reset(seed=4)
    assert np.array_equal(oa["robot_0"]["scan"], ob["robot_0"]["scan"])


def test_state_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        dkcf_env.parallel_env("paper").unwrapped.state()


@pytest.mark.parametrize("action", [np.array([0.1 + 1j, 0.0]), [0.1 + 0j, 0.0]])
def test_a_complex_action_is_refused_without_a_warning(action):
    env = dkcf_env.parallel_env("paper")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="must be real"):
            env.step({"robot_0": action, "robot_1": np.zeros(2, np.float32)})


def test_rendering_without_a_working_gl_backend_says_what_to_try():
    """osmesa needs libOSMesa, which this machine may lack: then the error names MUJOCO_GL and
    the backends to try (on a machine with it, rendering simply works)."""
    code = ("import dkcf_env\n"
            "e = dkcf_env.parallel_env('paper', render_mode='rgb_array'); e.reset(seed=0)\n"
            "e.render()\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"MUJOCO_GL": "osmesa", "PATH": "/usr/bin:/bin",
                              "PYTHONNOUSERSITE": "1"}, check=False, timeout=300)
    if res.returncode == 0:
        pytest.skip("osmesa works on this machine")
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError: rendering needs a working OpenGL backend")
    assert "MUJOCO_GL=osmesa failed" in last and "MUJOCO_GL=egl" in last

"""Synthetic data with known truth for the tests and the benchmarks (no MuJoCo), in one place.

* :mod:`synthetic.streams` -- detection streams of targets on straight segments or following
  the white-noise acceleration model (:class:`MotionSpec`, :class:`StreamSpec`,
  :func:`make_stream`) and their CLEAR MOT with py-motmetrics (:func:`mot_summary`,
  :func:`mota`);
* :mod:`synthetic.scans` -- exact lidar scans of a room with cylinders (:func:`synthetic_scan`);
* :mod:`synthetic.scenes` -- two or more robots seeing the same targets from their own map
  frames, with pose errors (:class:`SceneSpec`, :class:`RobotSpec`, :func:`make_scene`);
* :mod:`synthetic.recordings` -- a Recording shaped like a paper episode
  (:func:`synthetic_recording`).

Every generator is a pure function of its spec and the ``np.random.Generator`` passed in.
``tests/`` is on ``sys.path`` under pytest (``tests/conftest.py`` is a rootdir conftest of a
folder without ``__init__.py``), so any test imports ``from synthetic import ...``; the
benchmarks in ``scripts/benchmarks`` put ``tests/`` on the path themselves.
"""

from synthetic.recordings import synthetic_recording
from synthetic.scans import synthetic_scan
from synthetic.scenes import (
    RobotData,
    RobotSpec,
    Scene,
    SceneSpec,
    make_scene,
    position_rmse,
    se2_apply,
)
from synthetic.streams import (
    MotionSpec,
    Stream,
    StreamSpec,
    make_stream,
    mot_summary,
    mota,
    segment_distance,
)

__all__ = [
    "MotionSpec",
    "RobotData",
    "RobotSpec",
    "Scene",
    "SceneSpec",
    "Stream",
    "StreamSpec",
    "make_scene",
    "make_stream",
    "mot_summary",
    "mota",
    "position_rmse",
    "se2_apply",
    "segment_distance",
    "synthetic_recording",
    "synthetic_scan",
]

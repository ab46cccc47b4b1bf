"""The env's compiled per-period kernels: true robot poses from MuJoCo's ``qpos``, the objects
each robot's beams hit, and the float32 packing of the beliefs into the observation.

Called by :class:`dkcf_env.world.env.DkcfTrackingEnv` only; inputs are the env's own arrays
(shapes and dtypes as each docstring says), never checked here.
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["observe_bank", "pack_belief", "robot_state", "visible_objects"]


@jit
def robot_state(qpos, root_adr, wheel_adr, prev_wheels, poses, dphi):
    """True robot poses and wheel increments from the MuJoCo ``qpos``, in place.

    Fills ``poses`` (N, 3) [x, y, yaw] and ``dphi`` (N, 2) [left, right]: x, y of each
    freejoint at ``root_adr`` and the yaw of its body's x axis projected on the floor; the
    wheel hinges at ``wheel_adr`` (2N,) minus ``prev_wheels`` (2N,), which is set to them."""
    n = root_adr.shape[0]
    for i in range(n):
        a = root_adr[i]
        w, x, y, z = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
        poses[i, 0] = qpos[a]
        poses[i, 1] = qpos[a + 1]
        poses[i, 2] = math.atan2(w * z + x * y, 0.5 - (y * y + z * z))
    for j in range(wheel_adr.shape[0]):
        v = qpos[wheel_adr[j]]
        dphi[j // 2, j % 2] = v - prev_wheels[j]
        prev_wheels[j] = v


@jit
def visible_objects(geom, geom_object, ids, counts):
    """Objects hit by each robot's beams, in place: row i of ``ids`` (N, M) int64 gets in its
    first ``counts[i]`` entries the ids (== indices) of the objects that some beam of robot i
    hit, in increasing order (``counts`` (N,) int64). ``geom`` (N, n) hit geom ids (-1: no
    hit); ``geom_object`` maps a geom id to its object index, or to M for every other geom."""
    n_rob, n = geom.shape
    n_objects = ids.shape[1]
    seen = np.zeros((n_rob, n_objects + 1), dtype=np.bool_)
    for i in range(n_rob):
        for j in range(n):
            g = geom[i, j]
            if g >= 0:
                seen[i, geom_object[g]] = True
    for i in range(n_rob):
        c = 0
        for o in range(n_objects):
            if seen[i, o]:
                ids[i, c] = o
                c += 1
        counts[i] = c


@jit
def pack_belief(belief, lo, hi, out):
    """``belief`` (14,) float64 into ``out`` (14,) float32, clipped to [lo, hi] (NaN stays
    NaN, as with np.maximum / np.minimum)."""
    for i in range(belief.shape[0]):
        x = np.float32(belief[i])
        if x < lo[i]:
            x = lo[i]
        elif x > hi[i]:
            x = hi[i]
        out[i] = x


@jit
def observe_bank(geom, geom_object, ids, counts, beliefs, lo, hi, buf):
    """One bank's part of an observation in one call: :func:`visible_objects` of ``geom`` into
    ``ids`` / ``counts``, and :func:`pack_belief` of robot j's ``beliefs[j]`` (a tuple of (14,)
    float64) into row j of ``buf`` (N, 14) float32."""
    visible_objects(geom, geom_object, ids, counts)
    for j in range(len(beliefs)):
        pack_belief(beliefs[j], lo, hi, buf[j])

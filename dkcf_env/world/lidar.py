"""Planar scanning lidars: one ``mj_multiRay`` per robot per scan.

Rays leave the robot's lidar site horizontally (the scan plane is the world-horizontal plane
through the site, turned by the robot's yaw only, like a gimballed 2D scanner), so a slightly
pitching chassis never makes the lidar see the floor. The robot never sees itself: the ray cast
excludes its chassis body (which holds the site, the casters and the housing) and the geom groups
of wheels, casters and floor (see :mod:`dkcf_env.world.scene`).

Range model, per beam: true distance ``d`` to the first geom hit; no hit, or ``d > range_max``,
reads exactly ``range_max`` (no return); otherwise ``clip(max(d, range_min) + noise_std * N(0,1),
range_min, range_max)``; independently with probability ``dropout`` the beam gives no return.

:class:`LidarBank` scans several robots whose lidars share beam count and field of view with
compiled kernels over all of them (the env's hot path); :class:`Lidar` is a bank of one.
Per scan the Python side does the ray casts (one ``mj_multiRay`` per robot) and two kernel
calls: one turns the beams into world directions, one classifies the hits and adds the noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from dkcf_env.world.scenario import LidarSpec
from dkcf_env.world.scene import LIDAR_GEOMGROUP
from trackers.numerics.jit import fma, jit

__all__ = ["NOISE_CHUNK", "Lidar", "LidarBank", "beam_angles"]

#: Scans whose noise is drawn in one call per robot (bulk draws are cheaper than per-scan ones).
NOISE_CHUNK = 64


@jit
def _ray_directions(local, cs, vec):
    """Fill ``vec`` (N, n, 3) x and y with the beams ``local`` (n, 2) [cos a, sin a] turned by
    each robot's heading ``cs`` (N, 2) [cos yaw, sin yaw]: ``[c la - s lb, s la + c lb]``.

    Each component is one fused multiply-add of the two products, which is how the BLAS
    matrix product the env used before rounds them (bit-identical rays)."""
    for i in range(cs.shape[0]):
        c, s = cs[i, 0], cs[i, 1]
        ms = -s
        for j in range(local.shape[0]):
            la, lb = local[j, 0], local[j, 1]
            vec[i, j, 0] = fma(lb, ms, la * c)
            vec[i, j, 1] = fma(lb, c, la * s)


@jit(inline="always")
def _clean_one(d, half, hi, lo):
    """One beam's raw distance ``d`` -> ``(miss, range)``: a distance outside [0, hi] (with
    ``half == hi / 2``) is a miss reading ``hi``; every range is at least ``lo``."""
    m = abs(d - half) > half
    if m:
        d = hi
    return m, (lo if d < lo else d)  # noqa: FURB136 - np.maximum's NaN rule


@jit
def _clean_hits(dist, geom, rmin, rmax):
    """In place: a distance outside [0, range_max] (mj_multiRay's -1 for no hit, or a hit past
    its cutoff) is a miss: range_max and geom -1; every range is at least range_min.
    ``rmin``, ``rmax`` (N,) per robot. Returns the miss mask (N, n)."""
    n_rob, n = dist.shape
    miss = np.empty((n_rob, n), dtype=np.bool_)
    for i in range(n_rob):
        half, hi, lo = 0.5 * rmax[i], rmax[i], rmin[i]
        for j in range(n):
            m, d = _clean_one(dist[i, j], half, hi, lo)
            miss[i, j] = m
            if m:
                geom[i, j] = -1
            dist[i, j] = d
    return miss


@jit
def _noisy_ranges(dist, geom, rmin, rmax, rmin32, rmax32, noise, dropped, k):
    """:func:`_clean_hits` (without building the mask), then the noisy float32 ranges (N, n)
    (new array) of scan ``k`` of the noise chunk (``noise``, ``dropped`` (N, chunk, n)):
    ``clip(float32(d) + noise, rmin, rmax)`` in float32, range_max where the scene missed or
    the beam dropped out."""
    n_rob, n = dist.shape
    out = np.empty((n_rob, n), dtype=np.float32)
    for i in range(n_rob):
        half, hi, lo = 0.5 * rmax[i], rmax[i], rmin[i]
        lo32, hi32 = rmin32[i], rmax32[i]
        for j in range(n):
            m, d = _clean_one(dist[i, j], half, hi, lo)
            dist[i, j] = d
            if m:
                geom[i, j] = -1
            if m or dropped[i, k, j]:
                out[i, j] = hi32
            else:
                x = np.float32(d) + noise[i, k, j]
                x = lo32 if x < lo32 else x  # noqa: FURB136 - NaN stays NaN, as in np.clip
                out[i, j] = hi32 if x > hi32 else x  # noqa: FURB136
    return out


def beam_angles(spec: LidarSpec) -> np.ndarray:
    """Beam directions (n_beams,) in rad in the robot frame, increasing, within [-pi, pi).

    A full circle (fov == 2 pi) starts at -pi with spacing 2 pi / n_beams; a partial fov is
    centred on the robot's x axis with beams at the centres of n_beams equal sectors.
    """
    n = spec.n_beams
    if abs(spec.fov - 2.0 * math.pi) < 1e-9:
        return -math.pi + np.arange(n) * (2.0 * math.pi / n)
    return -0.5 * spec.fov + (np.arange(n) + 0.5) * (spec.fov / n)


class LidarBank:
    """The lidars of N robots of one model that share ``n_beams`` and ``fov``.

    Range limits, noise and dropout may differ per robot. Each robot's noise comes from its own
    generator (see :meth:`reset`), so it does not depend on which other robots share the bank.

    Args:
        model: the MjModel.
        sites: (N,) ids of the lidar sites (ray origins).
        bodies: (N,) ids of the robots' chassis bodies (each excluded from its own rays).
        specs: the N lidar specs.
    """

    def __init__(self, model: mujoco.MjModel, sites: Sequence[int], bodies: Sequence[int],
                 specs: Sequence[LidarSpec]) -> None:
        specs = tuple(specs)
        if not (len(specs) == len(sites) == len(bodies)) or not specs:
            raise ValueError("sites, bodies and specs must have the same, non-zero length")
        if len({(s.n_beams, s.fov) for s in specs}) != 1:
            raise ValueError(f"lidars of one bank must share n_beams and fov, got "
                             f"{[(s.n_beams, s.fov) for s in specs]}")
        self.specs = specs
        self._model = model
        self._sites = [int(s) for s in sites]
        self._bodies = [int(b) for b in bodies]
        self.angles = beam_angles(specs[0])
        self.angles.setflags(write=False)
        n_rob, n = len(specs), specs[0].n_beams
        self.n_robots, self.n_beams = n_rob, n
        self._local = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)
        self._cs = np.zeros((n_rob, 2))  # [cos yaw, sin yaw] per robot
        self._vec = np.zeros((n_rob, n, 3))  # z stays 0: horizontal rays
        self._vec_rows = list(self._vec.reshape(n_rob, -1))
        self._dist = np.empty((n_rob, n))
        self._geomid = np.empty((n_rob, n), dtype=np.int32)
        self._normal = np.empty((n_rob, 3 * n))
        self._geomgroup = LIDAR_GEOMGROUP.copy()

        self._rmax_list = [s.range_max for s in specs]
        self._rmin = np.array([s.range_min for s in specs], dtype=float)
        self._rmax = np.array(self._rmax_list, dtype=float)
        self._rmin32 = self._rmin.astype(np.float32)
        self._rmax32 = self._rmax.astype(np.float32)
        # per robot: the arguments of its mj_multiRay besides data, origin and group
        self._casts = [(self._vec_rows[i], self._bodies[i], self._geomid[i], self._dist[i],
                        self._normal[i], self._rmax_list[i]) for i in range(n_rob)]
        self._views: tuple | None = None  # (data, [(site_xpos row, site_xmat row)] per robot)
        self._rngs: list[np.random.Generator] | None = None
        # per robot NOISE_CHUNK scans of noise and dropouts, and the uniforms behind the latter
        self._noise = np.empty((n_rob, NOISE_CHUNK, n), dtype=np.float32)
        self._dropped = np.empty((n_rob, NOISE_CHUNK, n), dtype=bool)
        self._uniform = np.empty((NOISE_CHUNK, n), dtype=np.float32)
        self._next = NOISE_CHUNK  # refill on the first scan

    @property
    def sites(self) -> list[int]:
        """Ids of the lidar sites (ray origins)."""
        return list(self._sites)

    @property
    def bodies(self) -> list[int]:
        """Ids of the bodies excluded from each robot's rays (the chassis)."""
        return list(self._bodies)

    @property
    def geomgroup(self) -> np.ndarray:
        """The geom-group mask passed to mj_multiRay (a copy)."""
        return self._geomgroup.copy()

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Make ``rngs[i]`` the source of robot i's noise, discarding noise drawn before.

        Robot i's noise is drawn NOISE_CHUNK scans at a time from ``rngs[i]``: that many scans'
        float32 standard normals, then as many float32 uniforms; so the noise of every scan is
        a function of the generator's state at reset and of the scan's index only.
        """
        rngs = list(rngs)
        if len(rngs) != self.n_robots or not all(
                isinstance(r, np.random.Generator) for r in rngs):
            raise TypeError(f"need {self.n_robots} numpy Generators, got {rngs!r}")
        self._rngs = rngs
        self._next = NOISE_CHUNK  # refill on the next scan

    def _refill(self) -> None:
        """Draw the next NOISE_CHUNK scans' noise in place: per robot its standard normals times
        noise_std, then its uniforms compared with dropout (float32, as drawn into new arrays)."""
        u = self._uniform
        for rng, spec, noise, dropped in zip(self._rngs, self.specs, self._noise,
                                             self._dropped):
            rng.standard_normal(dtype=np.float32, out=noise)
            np.multiply(noise, spec.noise_std, out=noise)
            rng.random(dtype=np.float32, out=u)
            np.less(u, spec.dropout, out=dropped)
        self._next = 0

    def cast(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free scans at the current kinematics of ``data`` (mj_kinematics current).

        Returns ``(ranges (N, n), geom (N, n))``: ranges in m in [range_min, range_max] with no
        return == range_max, and the id of the geom each beam hit (-1 for no return). Both are
        internal buffers, overwritten by the next call; copy what you keep.
        """
        self._rays(data)
        _clean_hits(self._dist, self._geomid, self._rmin, self._rmax)
        return self._dist, self._geomid

    def _rays(self, data: mujoco.MjData) -> None:
        """Cast every robot's beams into ``_dist`` / ``_geomid`` (raw mj_multiRay output)."""
        views = self._views
        if views is None or views[0] is not data:  # row views into data's arrays, made once
            views = self._views = (data, [(data.site_xpos[s], data.site_xmat[s])
                                          for s in self._sites])
        cs = self._cs
        for i, (_, xmat) in enumerate(views[1]):
            c, s = xmat[0], xmat[3]  # site x axis projected on the floor plane
            norm = math.hypot(c, s)  # Python's hypot (numba's differs in the last bit)
            cs[i, 0] = c / norm
            cs[i, 1] = s / norm
        _ray_directions(self._local, cs, self._vec)
        model, group, n = self._model, self._geomgroup, self.n_beams
        for (xpos, _), (vec, body, gid, dist, normal, rmax) in zip(views[1], self._casts):
            mujoco.mj_multiRay(model, data, xpos, vec, group, 1, body, gid, dist, normal, n,
                               rmax)

    def scan(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Noisy scans: ``(ranges (N, n) float32 new array, geom (N, n) internal buffer)``.

        ``geom`` is the noise-free hit of each beam as from :meth:`cast`. The range arithmetic
        is done in float32, the dtype of the observation.
        """
        if self._rngs is None:
            raise RuntimeError("scan needs generators: call reset(rngs) first")
        self._rays(data)
        if self._next >= NOISE_CHUNK:
            self._refill()
        k = self._next
        self._next = k + 1
        out = _noisy_ranges(self._dist, self._geomid, self._rmin, self._rmax, self._rmin32,
                            self._rmax32, self._noise, self._dropped, k)
        return out, self._geomid


class Lidar:
    """The lidar of one robot: a :class:`LidarBank` of one with (n,) results.

    Args:
        model: the MjModel.
        site: id of the robot's lidar site (ray origin).
        body: id of the robot's chassis body (excluded from the rays).
        spec: beams, range limits and noise.
    """

    def __init__(self, model: mujoco.MjModel, site: int, body: int, spec: LidarSpec) -> None:
        self.spec = spec
        self._bank = LidarBank(model, [site], [body], [spec])
        self.angles = self._bank.angles

    @property
    def site(self) -> int:
        return self._bank.sites[0]

    @property
    def body(self) -> int:
        return self._bank.bodies[0]

    @property
    def geomgroup(self) -> np.ndarray:
        return self._bank.geomgroup

    def reset(self, rng: np.random.Generator) -> None:
        """Make ``rng`` the source of all further noise (see :meth:`LidarBank.reset`)."""
        self._bank.reset([rng])

    def cast(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ``(ranges (n,), geom (n,))``, internal buffers (see LidarBank.cast)."""
        d, g = self._bank.cast(data)
        return d[0], g[0]

    def scan(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Noisy ``(ranges (n,) float32 new array, geom (n,) buffer)`` (see LidarBank.scan)."""
        r, g = self._bank.scan(data)
        return r[0], g[0]

"""Scripted motion of the moving objects: straight segments travelled back and forth.

Pure functions of time, vectorised over objects. For object k with segment ``a_k -> b_k`` of
length ``L_k``, speed ``v_k`` and phase ``p_k`` (fraction of a cycle), the cycle is
``T_k = 2 L_k / v_k`` and the arc length from ``a_k`` at time t is ``L_k * tri(t / T_k + p_k)``
with the triangle wave ``tri(u) = 1 - |1 - 2 (u mod 1)|`` (0 at ``a``, 1 at ``b``). The
velocity is ``+-v_k`` along the segment: towards ``b`` while ``u mod 1 < 1/2``, towards ``a``
after; at the reversal instants it is the velocity of the leg that starts there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkcf_env.world.scenario import ObjectPath

__all__ = ["ObjectMotion"]


@dataclass(frozen=True)
class ObjectMotion:
    """The paths of all objects of a scenario as arrays (M objects).

    Attributes:
        start: (M, 2) segment starts in m.
        direction: (M, 2) unit vectors start -> end.
        length: (M,) segment lengths in m.
        speed: (M,) speeds in m/s.
        phase: (M,) phases (fraction of a cycle) used at t = 0, in [0, 1).
    """

    start: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    speed: np.ndarray
    phase: np.ndarray

    @classmethod
    def from_paths(cls, paths: tuple[ObjectPath, ...], phases: np.ndarray | None = None
                   ) -> ObjectMotion:
        """Arrays of ``paths``; ``phases`` (M,) replaces each path's own phase (mod 1)."""
        m = len(paths)
        start = np.array([p.start for p in paths], dtype=float).reshape(m, 2)
        end = np.array([p.end for p in paths], dtype=float).reshape(m, 2)
        length = np.array([p.length for p in paths], dtype=float)
        direction = (end - start) / np.where(length > 0, length, 1.0)[:, None]
        phase = np.array([p.phase for p in paths], dtype=float) if phases is None else (
            np.mod(np.asarray(phases, dtype=float).reshape(m), 1.0))
        for a in (start, direction, length, phase):
            a.setflags(write=False)
        speed = np.array([p.speed for p in paths], dtype=float)
        speed.setflags(write=False)
        return cls(start=start, direction=direction, length=length, speed=speed, phase=phase)

    @classmethod
    def sample(cls, paths: tuple[ObjectPath, ...], rng: np.random.Generator) -> ObjectMotion:
        """Like :meth:`from_paths` with each phase offset by ``U[-jitter, jitter]`` of its path.

        Always draws exactly one uniform per object from ``rng``.
        """
        u = rng.uniform(-1.0, 1.0, size=len(paths))
        base = np.array([p.phase for p in paths], dtype=float)
        jitter = np.array([p.phase_jitter for p in paths], dtype=float)
        return cls.from_paths(paths, base + jitter * u)

    def __post_init__(self) -> None:
        # Column vectors (M, 1) so that the hot path broadcasts straight into (M, 2).
        rate = np.zeros(len(self.length))  # cycles per second; speed 0 stays at its phase
        moving = self.speed > 0
        rate[moving] = self.speed[moving] / (2.0 * self.length[moving])
        cols = {"_rate": rate, "_phase": self.phase, "_two_length": 2.0 * self.length,
                "_speed": self.speed}
        for name, v in cols.items():
            c = np.array(v, dtype=float).reshape(-1, 1)
            c.setflags(write=False)
            object.__setattr__(self, name, c)

    @property
    def n(self) -> int:
        return len(self.length)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Positions in m at time(s) t (s): (M, 2) for a scalar t, (K, M, 2) for t of shape (K,)."""
        return self.state(t)[0]

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Velocities in m/s at time(s) t (s), shaped like :meth:`position`."""
        return self.state(t)[1]

    def state(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions in m, velocities in m/s) at time(s) t (s), each (M, 2) for a scalar t and
        (K, M, 2) for t of shape (K,)."""
        t = np.asarray(t, dtype=float)[..., None, None]
        u = self._rate * t
        u += self._phase
        np.mod(u, 1.0, out=u)  # (..., M, 1) where each object is in its cycle
        outbound = u < 0.5
        # tri(u) * L = 2 L min(u, 1 - u): out along the segment, then back
        s = np.minimum(u, 1.0 - u)
        s *= self._two_length
        pos = s * self.direction
        pos += self.start
        vel = np.where(outbound, self._speed, -self._speed) * self.direction
        return pos, vel

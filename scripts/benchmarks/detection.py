"""Per-scan DBSCAN time: :func:`trackers.perception.dbscan.dbscan` against
``sklearn.cluster.DBSCAN`` on synthetic 360-beam scans (labels checked equal)."""

from __future__ import annotations

import time

import numpy as np
import synthetic as syn
from sklearn.cluster import DBSCAN

from trackers.perception.dbscan import dbscan

__all__ = ["dbscan_vs_sklearn"]


def _time_per_call(fn, repeats: int) -> float:
    """Mean seconds per call of ``fn()`` over ``repeats`` calls (after one warm-up call)."""
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def dbscan_vs_sklearn(
    n_scans: int = 20,
    n_beams: int = 360,
    eps: float = 0.3,
    min_samples: int = 3,
    repeats: int = 20,
    seed: int = 0,
    verbose: bool = True,
) -> dict[str, float]:
    """Per-scan DBSCAN time, ours vs scikit-learn, on scans of a 10 m room with 4 cylinders.

    Both run on the same scan one after the other (interleaved, so machine load hits both);
    the labels are checked identical. Returns ``sklearn_us``, ``fast_us`` (medians over
    scans of the mean per call), ``ratio`` and ``points`` (mean valid points per scan).
    """
    rng = np.random.default_rng(seed)
    sk_t, fast_t, pts = [], [], []
    for _ in range(n_scans):
        pose = (*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi))
        circles = rng.uniform(-4.0, 4.0, (4, 2))
        ang, r = syn.synthetic_scan(pose, circles, 0.2, n_beams=n_beams, noise=0.01, rng=rng)
        ok = r < 8.0
        a = ang[ok] + pose[2]
        p = np.stack([pose[0] + r[ok] * np.cos(a), pose[1] + r[ok] * np.sin(a)], axis=1)
        ref = DBSCAN(eps=eps, min_samples=min_samples).fit(p).labels_
        if not np.array_equal(dbscan(p, eps, min_samples), ref):
            raise AssertionError("dbscan labels differ from scikit-learn's")
        sk_t.append(_time_per_call(
            lambda p=p: DBSCAN(eps=eps, min_samples=min_samples).fit(p), repeats
        ))
        fast_t.append(_time_per_call(lambda p=p: dbscan(p, eps, min_samples), repeats))
        pts.append(len(p))
    out = {
        "sklearn_us": float(np.median(sk_t) * 1e6),
        "fast_us": float(np.median(fast_t) * 1e6),
        "points": float(np.mean(pts)),
    }
    out["ratio"] = out["sklearn_us"] / out["fast_us"]
    if verbose:
        print(
            f"dbscan vs scikit-learn, {n_beams}-beam scans ({out['points']:.0f} points): "
            f"sklearn {out['sklearn_us']:.0f} us, ours {out['fast_us']:.0f} us, "
            f"ratio {out['ratio']:.1f}x (labels identical)"
        )
    return out

"""Speed benchmarks of the perception/tracking hot paths, each measured side by side with its
reference implementation in one run (ratios, not absolute times, are what carry over).

* :func:`dbscan_vs_sklearn` -- :func:`trackers.perception.dbscan.dbscan` against
  ``sklearn.cluster.DBSCAN`` on synthetic 360-beam scans (labels checked equal).
* :func:`tracker_vs_stonesoup` -- :class:`trackers.perception.tracker.LocalTracker` against Stone Soup's
  standard pipeline (Kalman predictor/updater with a constant-velocity model, Mahalanobis
  ``DistanceHypothesiser``, ``GNNWith2DAssignment``, ``MultiMeasurementInitiator``, a
  time-steps deleter) on identical detection streams, with MOTA (py-motmetrics) of both.

Both print one line per configuration and return a dict. The synthetic data come from
``trackers.synthetic`` (needs the ``dev`` extra for scikit-learn's and Stone Soup's side).
Not tests: nothing here asserts.
"""

from __future__ import annotations

import datetime
import time
from types import ModuleType

import numpy as np

from trackers.perception.dbscan import dbscan
from trackers.perception.tracker import DEFAULT_TRACKER, LocalTracker, TrackerConfig
from trackers.tracks import TrackSet

__all__ = ["dbscan_vs_sklearn", "tracker_vs_stonesoup"]


def _synthetic() -> ModuleType:
    """The synthetic stream generator (:mod:`trackers.synthetic`)."""
    from trackers import synthetic

    return synthetic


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
    from sklearn.cluster import DBSCAN

    syn = _synthetic()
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


def _stonesoup_tracker(scans, accel_var: float, dt: float, cfg: TrackerConfig):
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.deleter.time import UpdateTimeStepsDeleter
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.initiator.simple import MultiMeasurementInitiator
    from stonesoup.measures import Mahalanobis
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import (
        CombinedLinearGaussianTransitionModel,
        ConstantVelocity,
    )
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.tracker.simple import MultiTargetTracker
    from stonesoup.types.state import GaussianState
    from stonesoup.updater.kalman import KalmanUpdater

    from trackers.perception.association import gate_threshold

    # Stone Soup's CV model is the continuous white-noise acceleration one; its spectral
    # density q_c = accel_var * dt gives the same velocity-noise variance per period.
    q_c = accel_var * dt
    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(q_c)] * 2)
    predictor = KalmanPredictor(transition)
    updater = KalmanUpdater(LinearGaussian(4, (0, 2), np.eye(2)))  # detections carry R
    gate = float(np.sqrt(gate_threshold(cfg.gate_probability, 2)))  # Mahalanobis distance
    hypothesiser = DistanceHypothesiser(predictor, updater, Mahalanobis(), missed_distance=gate)
    associator = GNNWith2DAssignment(hypothesiser)
    prior = GaussianState(
        np.zeros((4, 1)), np.diag([0.0, cfg.init_velocity_var, 0.0, cfg.init_velocity_var])
    )
    initiator = MultiMeasurementInitiator(
        prior,
        UpdateTimeStepsDeleter(cfg.confirm_window - cfg.confirm_hits + 1),
        associator,
        updater,
        min_points=cfg.confirm_hits,
    )
    return MultiTargetTracker(
        initiator, UpdateTimeStepsDeleter(cfg.max_misses), iter(scans), associator, updater
    )


def tracker_vs_stonesoup(
    n_targets: tuple[int, ...] = (4, 20),
    duration: float = 60.0,
    clutter_rate: float = 2.0,
    seed: int = 0,
    repeats: int = 3,
    config: TrackerConfig = DEFAULT_TRACKER,
    verbose: bool = True,
) -> dict[int, dict[str, float]]:
    """Per-scan cost and MOTA of LocalTracker vs Stone Soup on identical detection streams.

    For each target count: a stream of targets on straight segments with reversals (Pd 0.9,
    Poisson clutter, sigma 5 cm, 10 Hz; area grows with the target count). Stone Soup is run
    once, ours ``repeats`` times around it (min time; outputs are deterministic). Detection
    objects for Stone Soup are built before timing. Returns, per target count, ``ours_us``,
    ``stonesoup_us``, ``ratio``, ``mota_ours``, ``mota_stonesoup``.
    """
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.types.detection import Detection

    syn = _synthetic()
    results: dict[int, dict[str, float]] = {}
    for n in n_targets:
        half = 10.0 * max(1.0, np.sqrt(n / 4.0))
        spec = syn.StreamSpec(
            n_targets=n, duration=duration, clutter_rate=clutter_rate,
            area=(-half, half, -half, half),
        )
        stream = syn.make_stream(spec, np.random.default_rng(seed))
        n_scans = len(stream.t)
        dt = 1.0 / spec.rate

        def run_ours(stream=stream, n_scans=n_scans):
            tr = LocalTracker(config)
            t0 = time.perf_counter()
            frames = [tr.step(stream.t[k], stream.z[k], stream.R[k]) for k in range(n_scans)]
            return (time.perf_counter() - t0) / n_scans, frames

        t_ours = []
        for _ in range(max(1, repeats // 2)):
            el, frames_ours = run_ours()
            t_ours.append(el)

        epoch = datetime.datetime(2000, 1, 1)
        scans = []
        for k in range(n_scans):
            ts = epoch + datetime.timedelta(seconds=float(stream.t[k]))
            dets = {
                Detection(z.reshape(2, 1), timestamp=ts,
                          measurement_model=LinearGaussian(4, (0, 2), R))
                for z, R in zip(stream.z[k], stream.R[k])
            }
            scans.append((ts, dets))
        ss = _stonesoup_tracker(scans, config.accel_var, dt, config)
        ids: dict[object, int] = {}
        frames_ss = []
        t0 = time.perf_counter()
        for _, tracks in ss:
            tl = list(tracks)
            frames_ss.append((
                [ids.setdefault(tr.id, len(ids)) for tr in tl],
                [np.asarray(tr.state_vector, dtype=float).ravel() for tr in tl],
            ))
        t_ss = (time.perf_counter() - t0) / n_scans

        for _ in range(max(1, repeats - repeats // 2)):
            el, frames_ours = run_ours()
            t_ours.append(el)

        sets_ss = [
            TrackSet(np.array(i, np.int64), np.array(x).reshape(-1, 4), np.zeros((len(i), 4, 4)))
            for i, x in frames_ss
        ]
        res = {
            "ours_us": float(min(t_ours) * 1e6),
            "stonesoup_us": float(t_ss * 1e6),
            "mota_ours": syn.mota(stream, frames_ours),
            "mota_stonesoup": syn.mota(stream, sets_ss),
        }
        res["ratio"] = res["stonesoup_us"] / res["ours_us"]
        results[n] = res
        if verbose:
            print(
                f"tracker vs Stone Soup, {n} targets ({n_scans} scans): "
                f"ours {res['ours_us']:.0f} us/scan, Stone Soup "
                f"{res['stonesoup_us'] / 1e3:.2f} ms/scan, ratio {res['ratio']:.0f}x; "
                f"MOTA ours {res['mota_ours']:.4f}, Stone Soup {res['mota_stonesoup']:.4f}"
            )
    return results


if __name__ == "__main__":
    dbscan_vs_sklearn()
    tracker_vs_stonesoup()

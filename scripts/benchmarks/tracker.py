"""Per-scan cost and MOTA of :class:`trackers.perception.tracker.LocalTracker` against Stone
Soup's standard pipeline (Kalman predictor/updater with a constant-velocity model, Mahalanobis
``DistanceHypothesiser``, ``GNNWith2DAssignment``, ``MultiMeasurementInitiator``, a time-steps
deleter) on identical detection streams, with MOTA (py-motmetrics) of both."""

from __future__ import annotations

import datetime
import time

# synthetic.mota scores both sides with py-motmetrics: imported here so that a missing one
# fails before anything runs
import motmetrics  # noqa: F401
import numpy as np
import synthetic as syn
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
from stonesoup.types.detection import Detection
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import KalmanUpdater

from trackers.perception.association import gate_threshold
from trackers.perception.tracker import DEFAULT_TRACKER, LocalTracker, TrackerConfig
from trackers.tracks import TrackSet

__all__ = ["tracker_vs_stonesoup"]


def _stonesoup_tracker(scans, accel_var: float, dt: float, cfg: TrackerConfig):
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

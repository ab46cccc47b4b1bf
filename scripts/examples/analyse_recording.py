"""A recording as data: run an episode, save it (``Recording.save``, one ``.npz``), load it back
(``Recording.load``, validated) and compute from its arrays by hand robot 0's mean position
error of its global tracks against the nearest true object per frame and its localization
error; then re-score it (``scoring.score``, with another match threshold) and replay another
variant on its recorded detections (``rollout.replay``: no simulation).

    python scripts/examples/analyse_recording.py --seconds 60 --out /tmp/episode.npz
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dkcf_env.harness.recording import Recording
from dkcf_env.harness.rollout import replay, run_episode
from dkcf_env.harness.scoring import score


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    p.add_argument("--variant", default="dkcf-adaptive")
    p.add_argument("--replay", default="local", help="the variant replayed on the recording")
    p.add_argument("--out", default=None, help="recording path (default: a temporary file)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    out = Path(args.out or Path(tempfile.mkdtemp(prefix="dkcf_rec_")) / "episode.npz")
    run_episode("paper", args.variant, seed=args.seed, seconds=args.seconds).recording.save(out)
    rec = Recording.load(out)
    print(f"loaded {out}: {rec.variant} seed {rec.seed}, {rec.n_frames} frames, "
          f"agents {rec.agents}, {len(rec.object_ids)} objects")

    robot = rec.agents[0]
    log = rec.tracks[(robot, "global")]  # one row per (frame, track), map frame
    if len(log) == 0:
        raise SystemExit(f"{robot} has no global tracks yet: run longer (--seconds)")
    truth = rec.object_pos[log.frame]  # (K, M, 2): the objects at each row's frame, world frame
    # (K,) distance of each track to its nearest object (ghosts and tracks on teammates count)
    nearest = np.linalg.norm(truth - log.pos[:, None, :], axis=2).min(axis=1)
    per_frame = [nearest[log.frame == k].mean() for k in np.unique(log.frame)]
    i = rec.agent_index(robot)
    pose_err = np.linalg.norm(rec.pose[:, i, :2] - rec.true_pose[:, i, :2], axis=1)
    print(f"{robot} global tracks: {len(log)} rows over {len(per_frame)} frames; mean error to "
          f"the nearest object {np.mean(per_frame):.3f} m per frame; median over rows "
          f"{np.median(nearest):.3f} m; mean localization error {pose_err.mean():.3f} m")

    print("\nre-scored           robot    view    mota (1.0 m)  mota (0.5 m)")
    strict = {(r["robot"], r["view"]): r for r in score(rec, threshold=0.5)}
    for r in score(rec):
        s = strict[(r["robot"], r["view"])]
        print(f"{rec.variant:19} {r['robot']:8} {r['view']:7} {r['mota']:12.3f} {s['mota']:13.3f}")

    other = replay(rec, args.replay)
    print(f"\nreplayed {args.replay!r} on the recorded detections:")
    for r in other.metrics:
        print(f"{args.replay:19} {r['robot']:8} {r['view']:7} {r['mota']:12.3f}")
    return 0


if __name__ == "__main__":
    main()

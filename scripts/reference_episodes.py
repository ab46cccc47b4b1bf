"""Fingerprint a fixed set of reference episodes, so a refactor can prove it changed nothing.

Every array an episode leaves behind (truth, poses, scans, each robot's detections, local and
global tracks, message counters) is hashed bit for bit, and every metric row is kept with its
floats written exactly (``float.hex``). Two fingerprints are equal only if the episodes are
bit-identical.

Usage::

    python scripts/reference_episodes.py record before.json    # on the commit before a change
    python scripts/reference_episodes.py check before.json     # after it: exit 1 on any change
    python scripts/reference_episodes.py check                 # against the committed file

The committed ``scripts/reference_episodes.json`` was recorded on the development machine at
the commit that wrote it; another CPU may round MuJoCo's or the kernels' floats differently,
so on a new machine record a fingerprint of the parent commit first and check against that.

``check`` prints each differing key (episode, array or metric) so a change can be located. The
set covers the paper variants and the extensions, the shared-simulation path (``run_variants``:
track once, replay the rest), a replay from a saved and reloaded recording, and a lossy, late
network. Fingerprints are machine-specific only as far as floating point is: record
and check on the same machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

#: The committed fingerprints (see the module docstring for when they apply).
COMMITTED = Path(__file__).with_name("reference_episodes.json")

#: (label, scenario, variants, seed, seconds, scenario overrides)
EPISODES = (
    ("paper-s0", "paper", ("local", "dkcf", "dkcf-adaptive"), 0, 60.0, {}),
    ("paper-s3-ext", "paper", ("dkcf-adaptive-tc", "ci", "dkcf-adaptive-info"), 3, 40.0, {}),
    ("paper-s7-latency", "paper", ("dkcf", "dkcf-adaptive"), 7, 40.0,
     {"network.latency_mean": 0.3, "network.drop_prob": 0.2}),
)


def _digest(a: np.ndarray | None) -> str:
    """sha256 of dtype, shape and bytes (None for a missing array)."""
    if a is None:
        return "none"
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()[:24]


def _exact(v):
    """JSON-safe value with floats written exactly."""
    if isinstance(v, (float, np.floating)):
        return float(v).hex()
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, dict):
        return {str(k): _exact(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_exact(x) for x in v]
    return v


def recording_fingerprint(rec) -> dict[str, str]:
    """``{array name: digest}`` of everything a :class:`Recording` holds."""
    out = {name: _digest(getattr(rec, name)) for name in
           ("t", "object_ids", "object_pos", "object_vel", "visible", "true_pose", "pose",
            "pose_cov", "scans")}
    for agent, log in sorted(rec.detections.items()):
        for part in ("frame", "z", "R"):
            out[f"det/{agent}/{part}"] = _digest(getattr(log, part))
    for (agent, view), log in sorted(rec.tracks.items()):
        for part in ("frame", "ids", "x", "P"):
            out[f"trk/{agent}/{view}/{part}"] = _digest(getattr(log, part))
    for name, counts in sorted(rec.messages.items()):
        out[f"msg/{name}"] = _digest(counts)
    return out


def result_fingerprint(res) -> dict:
    return {"recording": recording_fingerprint(res.recording),
            "metrics": [_exact(r) for r in res.metrics],
            "agent_stats": _exact(res.agent_stats)}


def fingerprints() -> dict:
    """Run every reference episode and return its fingerprint, keyed by label and variant."""
    from dkcf_env.harness.recording import Recording
    from dkcf_env.harness.rollout import replay, run_episode, run_variants

    out: dict = {}
    for label, scenario, variants, seed, seconds, overrides in EPISODES:
        results = run_variants(scenario, variants, seed, seconds, overrides)
        for variant, res in results.items():
            out[f"{label}/{variant}"] = result_fingerprint(res)
        # the first variant alone, simulated and tracked by run_episode
        first = variants[0]
        alone = run_episode(scenario, first, seed, seconds, overrides=overrides)
        out[f"{label}/{first}/run_episode"] = result_fingerprint(alone)
        # a replay of another variant from the saved and reloaded recording
        with tempfile.TemporaryDirectory() as tmp:
            path = alone.recording.save(Path(tmp) / "rec.npz")
            loaded = Recording.load(path)
        out[f"{label}/{variants[-1]}/replay-loaded"] = result_fingerprint(
            replay(loaded, variants[-1]))
    return out


def _flatten(d: dict, prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            flat.update(_flatten(v, key + "/"))
        elif isinstance(v, list):
            flat.update(_flatten({str(i): x for i, x in enumerate(v)}, key + "/"))
        else:
            flat[key] = v
    return flat


def compare(reference: dict, current: dict) -> list[str]:
    """Keys whose values differ (or exist on one side only), sorted."""
    a, b = _flatten(reference), _flatten(current)
    return sorted(k for k in a.keys() | b.keys() if a.get(k, "<missing>") != b.get(k, "<missing>"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("record", "check"))
    parser.add_argument("path", type=Path, nargs="?", default=COMMITTED,
                        help=f"the fingerprint JSON file (default: {COMMITTED.name})")
    args = parser.parse_args(argv)
    current = fingerprints()
    if args.mode == "record":
        args.path.write_text(json.dumps(current, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(current)} reference results to {args.path}")
        return 0
    reference = json.loads(args.path.read_text())
    diff = compare(reference, current)
    if diff:
        print(f"{len(diff)} values differ from {args.path}:")
        for key in diff[:50]:
            print(f"  {key}")
        return 1
    print(f"all {len(current)} reference results bit-identical to {args.path} "
          f"({len(_flatten(current))} values)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

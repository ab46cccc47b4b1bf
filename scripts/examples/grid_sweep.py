"""A small Monte Carlo sweep with ``run_sweep``: seeds x variants x a grid of scenario overrides
(here the network's drop probability), written to a folder (one JSON file per trial, resumable,
``trials.csv``, ``summary.md`` with the paper's Table I per override set); prints the summary's
path and the comparison.

    python scripts/examples/grid_sweep.py --seeds 2 --seconds 60 --out /tmp/grid_sweep
"""

from __future__ import annotations

import argparse
import tempfile
from collections import defaultdict

from dkcf_env.harness.sweep import run_sweep


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2, help="seeds 0 .. N-1")
    p.add_argument("--variants", default="dkcf,dkcf-adaptive", help="comma list")
    p.add_argument("--drop-probs", default="0.02,0.3", help="comma list of network.drop_prob")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per trial")
    p.add_argument("--out", default=None, help="output folder (default: a new temporary one)")
    p.add_argument("--backend", default="local", choices=("local", "serial", "ray"))
    p.add_argument("--workers", type=int, default=None)
    args = p.parse_args(argv)

    out = args.out or tempfile.mkdtemp(prefix="dkcf_grid_sweep_")
    grid = {"network.drop_prob": [float(x) for x in args.drop_probs.split(",")]}
    res = run_sweep(range(args.seeds), args.variants.split(","), out, scenario="paper",
                    overrides_grid=grid, seconds=args.seconds, backend=args.backend,
                    workers=args.workers, progress=False, plots=False)
    print(f"{res.n_run} trials run, {res.n_skipped} already done, {len(res.failed)} failed")
    print(f"summary: {res.summary_path}")
    print(res.summary_path.read_text())

    # the same comparison by hand from the rows of trials.csv: mean global MOTA
    mota = defaultdict(list)
    for r in res.rows:
        if r["view"] == "global":
            mota[(r["overrides"], r["robot"], r["variant"])].append(float(r["mota"]))
    print("overrides                     robot    variant          mean global MOTA")
    for (over, robot, variant), values in sorted(mota.items()):
        print(f"{over:29} {robot:8} {variant:16} {sum(values) / len(values):.3f}")
    return 0


if __name__ == "__main__":
    main()

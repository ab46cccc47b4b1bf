"""A variant of your own from a TOML file (``my_variants.toml``: ``dkcf-adaptive`` with the
detector's circle fit, ``detector.cylinder_radius = 0.2``), run beside its base on the same
simulated episode (``run_variants``: one simulation, bit-identical scans for both); prints the
paired difference of MOTA per robot and view.

    python scripts/examples/custom_variant.py --seconds 60
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dkcf_env.harness.rollout import run_variants
from trackers.variants import VARIANTS, load_variants_file

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants-file", default=str(HERE / "my_variants.toml"))
    p.add_argument("--variant", default="dkcf-adaptive-circle", help="a variant of the file")
    p.add_argument("--base", default="dkcf-adaptive", help="the variant to compare it with")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    names = load_variants_file(args.variants_file)  # registers them (ValueError if taken)
    print(f"registered from {Path(args.variants_file).name}: {', '.join(names)}")
    base = args.base
    print(f"{args.variant}: {VARIANTS[args.variant].description}")

    results = run_variants("paper", [base, args.variant], seed=args.seed, seconds=args.seconds)
    rows = {v: {(r["robot"], r["view"]): r for r in res.metrics} for v, res in results.items()}
    print(f"\n{'robot':8} {'view':7} {'mota ' + base:>22} {'mota ' + args.variant:>27} "
          f"{'delta':>7}  {'nees':>16}")
    for key, b in rows[base].items():
        m = rows[args.variant][key]
        print(f"{key[0]:8} {key[1]:7} {b['mota']:22.3f} {m['mota']:27.3f} "
              f"{m['mota'] - b['mota']:+7.3f}  {b['nees']:7.1f} -> {m['nees']:6.1f}")
    return 0


if __name__ == "__main__":
    main()

"""Speed benchmarks of dkcf-env, each a ratio measured side by side in one run (ratios, not
absolute times, are what carry over). Run them with ``dkcf bench [SECTION ...]`` or
``python scripts/bench_speed.py [SECTION ...]`` (sections: :data:`dkcf_env.harness.cli.BENCH_SECTIONS`).

* :mod:`benchmarks.world` -- env step vs the raw MuJoCo floor;
* :mod:`benchmarks.detection` -- our DBSCAN vs scikit-learn's;
* :mod:`benchmarks.tracker` -- the local tracker vs Stone Soup's GNN pipeline;
* :mod:`benchmarks.scoring` -- our CLEAR MOT / IDF1 scoring vs py-motmetrics;
* :mod:`benchmarks.pipeline` -- whole episodes vs the floor, and a real sweep.

They live in the source checkout, not in the installed packages, because they need dev-only
packages (Stone Soup, py-motmetrics: ``pip install -e ".[dev]"``) and the synthetic data
generators of the tests. Those are in ``tests/synthetic`` (one home for the tests and the
benchmarks), so importing this package appends the checkout's ``tests/`` folder to
``sys.path`` (appended, so nothing installed is shadowed) to make ``import synthetic`` work
outside pytest. Not tests: nothing here asserts a speed.
"""

from __future__ import annotations

import sys
from pathlib import Path

_TESTS = str(Path(__file__).resolve().parents[2] / "tests")
if _TESTS not in sys.path:
    sys.path.append(_TESTS)

"""Speed benchmarks of dkcf-env, each a ratio measured side by side in one run.

Sections (run all, or name some: ``python scripts/bench_speed.py env tracker``):

* ``env``       env step vs the raw MuJoCo floor (mj_step x frame_skip + one mj_multiRay/robot)
* ``detection`` our DBSCAN vs scikit-learn's on 360-beam scans
* ``tracker``   the local tracker vs Stone Soup's standard GNN pipeline, 4 and 20 targets
* ``scoring``   our CLEAR MOT / IDF1 scoring vs py-motmetrics on a 120 s episode
* ``pipeline``  env + two agents + fusion + recording vs the raw MuJoCo floor
* ``sweep``     a real 4-seed x 2-variant sweep of 120 s episodes, shared simulation vs one
                simulation per trial, and the 100-seed time extrapolated from it
* ``cold-start`` the ``dkcf run`` job with an empty numba cache (without and with the parallel
                warm-up) against a warm one, each in a fresh interpreter

Each section prints its own lines; nothing here asserts a speed (tests never time anything).
The sections are the modules of ``scripts/benchmarks`` (the same as ``dkcf bench``).
"""

from __future__ import annotations

import sys

from dkcf_env.harness.cli import run_benchmarks

if __name__ == "__main__":
    sys.exit(run_benchmarks(sys.argv[1:]))

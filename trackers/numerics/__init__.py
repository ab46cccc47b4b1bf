"""The low-level home of compiled and bit-exact numeric helpers, shared by both packages.

Imports numpy and numba only (never another module of ``trackers`` or ``dkcf_env``), so the
world modules of :mod:`dkcf_env` can use it without loading any tracking code.

* :mod:`~trackers.numerics.jit` -- how kernels are compiled and cached (``jit``, ``fma``);
* :mod:`~trackers.numerics.reductions` -- numpy's pairwise summation order, a stable argsort,
  a linear id search;
* :mod:`~trackers.numerics.linalg` -- 2x2 inverses and positive-definiteness tests;
* :mod:`~trackers.numerics.angles` -- angle wrapping;
* :mod:`~trackers.numerics.checks` -- finite-number tests.
"""

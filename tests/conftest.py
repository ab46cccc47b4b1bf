"""Test configuration shared by every test file.

MuJoCo chooses its OpenGL backend when it is first imported, so the headless backend must be
set before any test module imports mujoco: EGL (on a CPU-only machine it runs on Mesa's
software renderer). Set MUJOCO_GL yourself to override (e.g. osmesa).
"""

import os
import sys

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _variant_registry_restored():
    """Variants a test registers (register_variant, a variants file, --agent) do not leak into
    the tests after it. The registry is only looked at when some test has loaded it."""
    loaded = sys.modules.get("trackers.variants")
    before = set(loaded.VARIANTS) if loaded is not None else set()
    yield
    variants = sys.modules.get("trackers.variants")
    if variants is None:
        return
    for name in set(variants.VARIANTS) - before:
        if name not in variants.BUILTIN_VARIANTS:
            variants.unregister_variant(name)

"""Test configuration shared by every test file.

MuJoCo chooses its OpenGL backend when it is first imported, so the headless backend must be
set before any test module imports mujoco: EGL (on a CPU-only machine it runs on Mesa's
software renderer). Set MUJOCO_GL yourself to override (e.g. osmesa).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

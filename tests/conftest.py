"""Test-wide settings: offscreen rendering through EGL."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

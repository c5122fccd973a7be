"""Test setup shared by every test module.

MuJoCo picks its OpenGL backend when `mujoco` is first imported, so this must run before any test
module imports it: on these headless machines only Mesa's software EGL works (shared REFERENCE,
section 7), and Gymnasium's env checker renders every declared render mode.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

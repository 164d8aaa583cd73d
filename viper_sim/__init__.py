"""viper-sim: drone pursuit-evasion from planner to real flight."""

import os as _os
import sys as _sys

# Headless MuJoCo rendering (EGL, Mesa's software renderer here) unless a display
# or an explicit MUJOCO_GL is set; must happen before anything imports mujoco.
if _sys.platform.startswith("linux") and not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

"""viper-sim: drone pursuit-evasion from planner to real flight."""

import os as _os, sys as _sys; _sys.platform.startswith("linux") and not _os.environ.get("DISPLAY") and _os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering; must run before mujoco is imported

__version__ = "0.1.0"

# Import the package first so its headless MuJoCo default (MUJOCO_GL=egl without a
# display) is in place before any test module imports mujoco.
import viper_sim  # noqa: F401

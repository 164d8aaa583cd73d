"""viper-sim: drone pursuit-evasion from planner to real flight."""

__version__ = "0.1.0"

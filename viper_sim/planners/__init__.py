"""Planners: observations of the team in, one action slot (next viewpoint) per agent out.

The package's names load on first use (PEP 562), so a module that only needs ``planners.choices`` (the
command line, the training config) does not load the 2D world with it."""

from importlib import import_module

_WHERE = {"BeliefView": "viper_sim.planners.base", "Planner": "viper_sim.planners.base",
          "PLANNERS": "viper_sim.planners.registry", "make_planner": "viper_sim.planners.registry"}

__all__ = ["BeliefView", "PLANNERS", "Planner", "make_planner"]


def __getattr__(name: str):
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'viper_sim.planners' has no attribute {name!r}")
    return getattr(import_module(where), name)

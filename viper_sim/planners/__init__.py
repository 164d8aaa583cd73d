"""Planners: observations of the team in, one action slot (next viewpoint) per agent out."""

from viper_sim.planners.base import STAY, BeliefView, Planner, make_planner

__all__ = ["STAY", "BeliefView", "Planner", "make_planner"]

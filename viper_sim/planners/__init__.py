"""Planners: observations of the team in, one action slot (next viewpoint) per agent out."""

from viper_sim.planners.base import BeliefView, Planner
from viper_sim.planners.registry import PLANNERS, make_planner

__all__ = ["BeliefView", "PLANNERS", "Planner", "make_planner"]

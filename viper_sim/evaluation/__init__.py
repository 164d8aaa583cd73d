"""Evaluation: many episodes of a planner over many maps, in parallel and resumable."""

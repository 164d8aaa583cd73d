"""The one episode loop: plan -> move -> ``World.step`` / ``World.step_to``.

Evaluation, training rollouts, the world benchmark and missions all play episodes
through :class:`EpisodeRunner`; only the way agents move is plugged in (a *mover*: the
:class:`Mover` contract below; the flying ones live in ``viper_sim.missions.movers``):

- a mover that ``teleports`` (``ideal``): the world moves the agents itself with
  ``World.step(actions)``, exactly as training and evaluation always did;
- any other mover flies the agents to the chosen nodes and reports where they
  arrived, twice: the *true* positions and the *believed* ones (the estimator's, or
  telemetry). The planner's world (``world``) is stepped on the believed positions:
  it is what the team thinks it has seen and cleared. A second world
  (``truth_world``) on the same map is stepped on the true positions. After every
  step the runner counts the cells the team believes cleared that truly are not
  (false clearance).

One decision step is synchronous, as in the ViPER formulation: every agent picks a
neighbouring node, all move, and when all have arrived (or the mover gives up) the
2D worlds update from where they are.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol, Sequence

import numpy as np

from viper_sim.planners import BeliefView

# what a mover reports to end the mission early (besides the world's own success / limits)
MOVER_END_REASONS = ("crash", "timeout", "link_lost", "refused")


@dataclass
class Arrival:
    """Where the agents are after a move, in map metres (n, 2)."""

    true_xy: np.ndarray
    believed_xy: np.ndarray
    flight_s: float = 0.0  # simulated (or real) seconds the move took
    end: str | None = None  # one of MOVER_END_REASONS: the mission stops after this step
    detail: str = ""  # one sentence saying what happened (which drone hit what, which link)
    # (n,) map metres: 1-sigma horizontal uncertainty of believed_xy (an estimator's); None: taken as exact
    believed_sigma: np.ndarray | None = None


class Mover(Protocol):
    """How agents get from node to node. ``teleports`` movers are never asked to ``move``."""

    name: str
    teleports: bool
    timings: dict  # layer name -> wall seconds spent (physics, estimation, rendering, mavlink)

    def start(self, start_xy: np.ndarray) -> Arrival: ...

    def move(self, targets_xy: np.ndarray, hold: np.ndarray) -> Arrival: ...

    def close(self) -> None: ...


class IdealMover:
    """Agents teleport between viewpoints (training, evaluation): the world moves them."""

    name = "ideal"
    teleports = True

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def start(self, start_xy: np.ndarray) -> Arrival:
        xy = np.asarray(start_xy, float)
        return Arrival(xy.copy(), xy.copy())

    def move(self, targets_xy: np.ndarray, hold: np.ndarray) -> Arrival:
        xy = np.asarray(targets_xy, float)
        return Arrival(xy.copy(), xy.copy())

    def close(self) -> None:
        pass


@dataclass
class StepOutcome:
    """One decision step: what the planner saw and chose, and what came of it."""

    step: int  # 1-based index of the step just taken
    observations: list  # the observations the planner decided on
    actions: np.ndarray
    result: object  # the planner world's StepResult
    arrival: Arrival | None  # None for a teleporting mover
    true_metrics: dict | None  # the truth world's metrics (None: identical to result.info)
    false_clear_cells: int  # cells believed cleared that truly are not
    false_clear_mask: np.ndarray | None  # (rows, cols) those cells; None without a truth world
    plan_s: float
    move_s: float
    world_s: float  # wall seconds of the world update(s)
    world_cpu_s: float
    margins: np.ndarray | None = None  # (n,) map metres the planner's world shrank each footprint by (conservative)


def truth_config(cfg):
    """The truth world's config: the same world, but the limits and failures are the planner world's to decide."""
    return replace(cfg, max_steps=10**9, max_length=1e18, failures=())


@dataclass
class EpisodeRunner:
    """Plays one episode of ``world`` with ``decide(observations) -> actions``.

    ``on_decision(world, observations, actions)`` is called before every step with the
    chosen actions and once at the end with ``actions=None`` (for pictures).
    ``truth_world`` (only with a mover that does not teleport): a world on the same map
    built with :func:`truth_config`; None means the truth is the believed state.
    """

    world: object
    decide: Callable
    mover: Mover = field(default_factory=IdealMover)
    truth_world: object | None = None
    on_decision: Callable | None = None
    trace_length: list = field(default_factory=list)
    trace_cleared: list = field(default_factory=list)
    end: str | None = None  # why the episode ended (success, length, steps or a mover's reason)
    end_detail: str = ""
    start_arrival: Arrival | None = None
    # conservative clearing: the planner's world clears and guards only what is seen from every position
    # within clearing_k x the arrival's believed_sigma (World.step_to margins); None: nominal
    clearing_k: float | None = None

    def reset(self, start_nodes=None, seed: int | None = None) -> list:
        """Reset the world(s) and the mover; returns the first observations."""
        if self.truth_world is not None and self.mover.teleports:
            raise ValueError("a teleporting mover needs no truth world (true and believed states are the same)")
        obs = self.world.reset(start_nodes=start_nodes, seed=seed)
        if self.truth_world is not None:
            self.truth_world.reset(start_nodes=self.world.agent_nodes, seed=seed)
        self.end, self.end_detail = None, ""
        self.start_arrival = None
        if not self.mover.teleports:
            self.start_arrival = self.mover.start(np.asarray(self.world.agent_xy, float))
            if self.start_arrival.end is not None:  # e.g. a crash on take-off
                self.stop(self.start_arrival.end, self.start_arrival.detail)
        self.trace_length = [float(self.world.metrics["trajectory_length"])]
        self.trace_cleared = [float(self.world.metrics["cleared_rate"])]
        self._obs = obs
        return obs

    @property
    def observations(self) -> list:
        return self._obs

    @property
    def done(self) -> bool:
        return self.end is not None or bool(self.world.done)

    def stop(self, reason: str, detail: str = "") -> None:
        """End the episode from outside (a wall-time limit, an interrupt)."""
        if self.end is None:
            self.end, self.end_detail = reason, detail

    def step(self) -> StepOutcome:
        """One synchronous decision step."""
        world, obs = self.world, self._obs
        t0 = time.perf_counter()
        actions = self.decide(obs)
        t1 = time.perf_counter()
        if self.on_decision is not None:
            self.on_decision(world, obs, actions)
        arrival, true_metrics, false_clear, false_clear_mask, margins = None, None, 0, None, None
        if self.mover.teleports:
            t2 = time.perf_counter()
            c0 = time.process_time()
            res = world.step(actions)
        else:
            failed = world.apply_failures()
            truth = self.truth_world
            if truth is not None and not truth.done:
                truth.apply_failures(also=failed)
            targets = world.layout.xy[world.resolve_actions(actions)]
            arrival = self.mover.move(targets, failed.copy())
            t2 = time.perf_counter()
            c0 = time.process_time()
            if self.clearing_k is not None and arrival.believed_sigma is not None:
                margins = self.clearing_k * np.asarray(arrival.believed_sigma, float)
            res = world.step_to(arrival.believed_xy, margins=margins)
            if truth is not None:
                if not truth.done:
                    truth.step_to(arrival.true_xy)
                true_metrics = truth.metrics
                false_clear_mask = world.cleared & ~truth.cleared
                false_clear = int(np.count_nonzero(false_clear_mask))
            if arrival.end is not None:   # said even when this step also hit a limit: no failure is hidden
                self.stop(arrival.end, arrival.detail)
        world_s, world_cpu_s = time.perf_counter() - t2, time.process_time() - c0
        m = world.metrics
        self.trace_length.append(float(m["trajectory_length"]))
        self.trace_cleared.append(float(m["cleared_rate"]))
        self._obs = res.observations
        if res.done and self.end is None:
            self.end = end_reason(world)
        return StepOutcome(int(m["steps"]), obs, np.asarray(actions), res, arrival, true_metrics, false_clear,
                           false_clear_mask, t1 - t0, t2 - t1, world_s, world_cpu_s, margins)

    def run(self, on_outcome: Callable[[StepOutcome], None] | None = None) -> str:
        """Step until the episode ends; returns the end reason."""
        while not self.done:
            out = self.step()
            if on_outcome is not None:
                on_outcome(out)
        if self.on_decision is not None:
            self.on_decision(self.world, self._obs, None)
        return self.end or end_reason(self.world)


def end_reason(world) -> str:
    """success | length | steps | other, from a finished world (as the evaluation reports it)."""
    if world.success:
        return "success"
    m, cfg = world.metrics, world.config
    if float(m["trajectory_length"]) > cfg.max_length:
        return "length"
    if int(m["steps"]) >= cfg.max_steps:
        return "steps"
    return "other"


def planner_decider(planner, world) -> Callable[[Sequence], np.ndarray]:
    """``decide`` for a project planner: it plans on the world's belief (through ``BeliefView``)."""
    view = BeliefView(world)
    return lambda obs: planner.plan(obs, view)

"""The one place that builds the flight stack: scene, multirotor physics, controller, closed loop, estimator.

Every flight in MuJoCo (a mission's drones, the odometry flight, the MAVLink vehicles' MuJoCo model,
the HIL bridges, the Betaflight mover) is built here from parts passed in, composed rather than
inherited (as RotorPy's environment takes its vehicle, controller and estimator):

- the scene: the map, the team's starts (arena metres) and the ``ArenaFrame`` that maps the map into
  the arena (``sim.scene.build_scene``);
- the physics: ``sim.multirotor.MultiDroneSim`` with its ``PhysicsOptions``;
- the controller: a kind and gain set (``control.config.make_controller``), or none where an autopilot
  outside (PX4, ArduPilot, Betaflight) turns the motors; ``armed`` cuts the thrust of disarmed drones;
- the estimator: a factory ``estimator(sim) -> source`` (the estimation layer stands above this one,
  so it is passed in, not imported); the controllers fly on ``flown_source(source)`` (default: the
  source itself) for the drones in ``fly_on`` (default: all);
- the closed loop ``control.flight.Flight`` joining them.

What each flight flies (the ``WaypointFollower`` of a decision step, a route, a streamed setpoint) is
its own business: it is the target handed to ``stack.flight.run`` for each leg, not part of the stack.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from viper_sim.control.config import make_controller
from viper_sim.control.flight import Flight
from viper_sim.errors import ConfigError
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.multirotor import MultiDroneSim, PhysicsOptions
from viper_sim.sim.scene import Scene, build_scene


class ArmedOnly:
    """A controller with the thrust of disarmed drones cut (a disarmed vehicle's motors do not spin).

    ``armed`` is the caller's (n,) bool array, read at every update."""

    def __init__(self, controller, armed: np.ndarray) -> None:
        self._controller, self._armed = controller, armed

    def __getattr__(self, name):
        return getattr(self._controller, name)

    def update(self, s, sp, n_steps: int = 1):
        thrust = self._controller.update(s, sp, n_steps)
        thrust[~self._armed] = 0.0
        return thrust


@dataclass
class FlightStack:
    """One team of drones in one scene and what flies them."""

    scene: Scene
    sim: MultiDroneSim
    controller: Any | None       # the project's controller (None: an autopilot outside turns the motors)
    flight: Flight | None        # the closed loop (None without a controller)
    estimator: Any | None        # what the estimator factory built (None without one)

    @property
    def frame(self) -> ArenaFrame:
        return self.scene.frame


def build_flight_stack(
    occ_map,
    n_drones: int,
    starts_arena=None,
    *,
    frame: ArenaFrame | None = None,
    airframe: str = "crazyflie2",
    physics: PhysicsOptions | None = None,
    hover: bool = False,
    controller: str | None = "pid",
    gains=None,
    armed: np.ndarray | None = None,
    estimator: Callable[[MultiDroneSim], Any] | None = None,
    flown_source: Callable[[Any], Any] | None = None,
    fly_on: Iterable[int] | None = None,
    **scene_options,
) -> FlightStack:
    """Build the scene, the physics, the controller and the loop, and the estimator, in that order.

    occ_map, n_drones, starts_arena, frame, airframe and ``scene_options`` (wall_height, floor_texture,
    texture_seed, timestep, floor_margin, start_spacing, texture_metres) go to ``build_scene``;
    starts are arena metres (``frame.map_to_arena`` of map points), default: near the map's start cell.
    hover: the drones start with their motors at hover thrust (else at rest, motors off).
    controller: ``pid`` or ``geometric`` (gains: a gain set, mapping or file; default the airframe's
    file), or None for no controller and no loop (an autopilot outside flies the physics).
    """
    scene = build_scene(occ_map, n_drones, starts_arena, airframe=airframe, frame=frame, **scene_options)
    sim = MultiDroneSim(scene, physics=physics)
    if hover:
        sim.reset(hover=True)
    ctrl = flight = source = None
    if controller is not None:
        ctrl = make_controller(airframe, controller, sim.n, sim.dt, gains=gains)
    if estimator is not None:
        source = estimator(sim)
    if ctrl is not None:
        flown = {}
        if source is not None:
            via = source if flown_source is None else flown_source(source)
            flown = {i: via for i in (range(sim.n) if fly_on is None else fly_on)}
        flight = Flight(sim, ctrl if armed is None else ArmedOnly(ctrl, armed), sources=flown)
    elif armed is not None or flown_source is not None or fly_on is not None:
        raise ConfigError("armed, flown_source and fly_on need a controller; controller is None.")
    return FlightStack(scene, sim, ctrl, flight, source)


__all__ = ["ArmedOnly", "FlightStack", "build_flight_stack"]

"""The one arena frame (sim.arena_frame) and the one flight-stack builder (control.flight_stack)."""

from __future__ import annotations

import ast
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import viper_sim  # noqa: F401  (first: picks the headless EGL backend before mujoco is imported)
from viper_sim.control.flight import Flight
from viper_sim.control.flight_stack import ArmedOnly, build_flight_stack
from viper_sim.control.types import Setpoint
from viper_sim.errors import ConfigError
from viper_sim.maps import OccupancyMap
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.sim.multirotor import MultiDroneSim, PhysicsOptions

PACKAGE = Path(__file__).resolve().parents[1] / "viper_sim"


def _room() -> OccupancyMap:
    cells = np.zeros((10, 10), np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 1
    return OccupancyMap(cells, cell_size=0.4, origin=(0.2, 0.2), name="room")


def test_the_frame_scales_x_and_y_not_the_height_both_ways():
    frame = ArenaFrame(0.25)
    assert frame.n == 0 and frame.arena_scale == 0.25
    p = np.array([[8.0, 4.0, 0.5], [2.0, -6.0, 1.0]])
    assert frame.map_to_arena(p) == pytest.approx(np.array([[2.0, 1.0, 0.5], [0.5, -1.5, 1.0]]))
    assert frame.map_to_arena(p[:, :2]) == pytest.approx(np.array([[2.0, 1.0], [0.5, -1.5]]))
    assert frame.arena_to_map(frame.map_to_arena(p)) == pytest.approx(p)
    assert p[0, 0] == 8.0                                   # the input is not changed in place
    assert frame.to_dict()["arena_scale"] == 0.25
    assert repr(frame) == "ArenaFrame(arena_scale=0.25)"


def test_a_vehicle_frame_turned_by_its_heading():
    # vehicle 0 stands at arena (1, 2), its north turned 90 degrees clockwise: its north is the arena's east
    frame = ArenaFrame(0.5, [[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]], [math.pi / 2, 0.0])
    ahead = frame.local_to_arena(0, [0.0, 1.0, 0.0])        # 1 m along its own (ENU) y, its north
    assert ahead == pytest.approx([2.0, 2.0, 0.0])
    assert frame.local_to_arena(1, [0.0, 1.0, 0.3]) == pytest.approx([0.0, 1.0, 0.3])
    p_map = np.array([6.0, 2.0, 0.4])
    for i in range(2):
        assert frame.local_to_map(i, frame.map_to_local(i, p_map)) == pytest.approx(p_map)
    # arena (3, 1) is 2 m east and 1 m south of vehicle 0: 2 m along its north, 1 m along its east
    assert frame.map_to_local(0, p_map) == pytest.approx([1.0, 2.0, 0.4])


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf"), True, "0.5", None])
def test_one_sentence_refuses_a_bad_scale(scale):
    with pytest.raises(ConfigError, match=r"^arena_scale must be a positive number \(arena metres per map metre\), "
                                          r"got .*\.$"):
        ArenaFrame(scale)


def test_bad_origins_and_headings_are_refused():
    with pytest.raises(ConfigError, match=r"finite \(n, 3\) array"):
        ArenaFrame(1.0, [[0.0, 0.0]])
    with pytest.raises(ConfigError, match=r"finite \(n, 3\) array"):
        ArenaFrame(1.0, np.zeros((0, 3)))
    with pytest.raises(ConfigError, match="2 finite angles"):
        ArenaFrame(1.0, np.zeros((2, 3)), [0.0])


def test_the_stack_is_built_from_the_parts_passed_in():
    frame = ArenaFrame(0.5)
    built = {}

    class Source:
        def __init__(self, sim):
            built["sim"] = sim

        def state(self, i):   # a perfect estimator: drone i's true state
            t = built["sim"].truth()
            return SimpleNamespace(position=t.position[i], velocity=t.velocity[i], quaternion=t.quaternion[i],
                                   body_rates=t.body_rates[i])

    wrapped = []
    stack = build_flight_stack(_room(), 2, frame.map_to_arena([[1.0, 1.0, 0.5], [2.6, 1.0, 0.5]]), frame=frame,
                               physics=PhysicsOptions(drag=True, seed=3), hover=True, controller="pid",
                               estimator=Source, flown_source=lambda s: wrapped.append(s) or s, fly_on=[1],
                               wall_height=0.2)
    assert stack.frame is frame and stack.scene.frame is frame
    assert isinstance(stack.sim, MultiDroneSim) and built["sim"] is stack.sim
    assert stack.sim.physics.drag and stack.sim.physics.seed == 3
    assert stack.scene.starts[:, :2] == pytest.approx(np.array([[0.5, 0.5], [1.3, 0.5]]))   # arena metres, as given
    assert isinstance(stack.flight, Flight) and stack.flight.controller is stack.controller
    assert isinstance(stack.estimator, Source) and wrapped == [stack.estimator]
    assert sorted(stack.flight.sources) == [1]                  # drone 0 flies on the truth
    # hover: the motors start at hover thrust, so the first second holds the start height
    log = stack.flight.run(1.0, Setpoint.hold(stack.scene.starts.copy()))
    assert np.abs(log.position[-1] - stack.scene.starts).max() < 0.05


def test_disarmed_drones_get_no_thrust_and_an_autopilot_stack_has_no_loop():
    armed = np.array([True, False])
    stack = build_flight_stack(None, 2, [[0.0, 0.0], [1.0, 0.0]], armed=armed)   # on the floor
    assert isinstance(stack.flight.controller, ArmedOnly)
    start = stack.sim.truth().position.copy()
    stack.flight.run(1.0, Setpoint.hold(start + [0.0, 0.0, 0.5]))
    z = stack.sim.truth().position[:, 2] - start[:, 2]
    assert z[0] > 0.3 and abs(z[1]) < 0.005       # the armed one climbed, the other settled on the floor (2 mm)
    hil = build_flight_stack(None, 1, controller=None, timestep=0.001)
    assert hil.flight is None and hil.controller is None and hil.sim.dt == pytest.approx(0.001)
    with pytest.raises(ConfigError, match="need a controller"):
        build_flight_stack(None, 1, controller=None, armed=np.ones(1, bool))


def test_starts_outside_free_cells_are_named_in_map_metres():
    frame = ArenaFrame(0.5)
    with pytest.raises(ConfigError, match=r"start points \[\[0\.2, 0\.2\]\] \(map metres\) are not in free cells"):
        build_flight_stack(_room(), 1, frame.map_to_arena([[0.2, 0.2]]), frame=frame)


def _calls(name: str) -> list[str]:
    """Files of the package (relative) that call ``name(...)``."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
                if called == name:
                    out.append(str(path.relative_to(PACKAGE)))
                    break
    return out


def test_one_place_builds_the_flight_stack_and_one_class_maps_the_arena():
    assert _calls("MultiDroneSim") == ["control/flight_stack.py"]
    assert _calls("Flight") == ["control/flight_stack.py"]
    assert _calls("make_controller") == ["control/flight_stack.py"]
    # build_scene: the stack, and the scene command (which writes an MJCF and flies nothing)
    assert _calls("build_scene") == ["control/flight_stack.py", "sim/cli_scene.py"]
    defined = [str(p.relative_to(PACKAGE)) for p in sorted(PACKAGE.rglob("*.py"))
               if any(isinstance(n, ast.ClassDef) and n.name == "ArenaFrame"
                      for n in ast.walk(ast.parse(p.read_text(encoding="utf-8"))))]
    assert defined == ["sim/arena_frame.py"]

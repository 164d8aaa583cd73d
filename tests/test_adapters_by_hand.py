"""The pursuit package's config, scenarios and adapters by hand: WorldConfig's paper defaults and refusals,
AgentFailure triggers at their boundaries, the map-length rule at exactly 100 m, the scenario maps' cell counts
worked out from their docstrings, the padded observation spaces (shapes, bounds, padding values), map factories,
and the Gymnasium / PettingZoo adapters (what reset and step return, invalid actions, terminated vs truncated,
seeded replays).

Expected values come from pursuit/README.md's tables and the module docstrings; cell counts and map sizes are
worked out on paper from the documented geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from viper_sim.errors import ConfigError, ViperError
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.pursuit import AgentFailure, World, WorldConfig
from viper_sim.pursuit.config import default_max_length
from viper_sim.pursuit.graph import STAY_SLOT, lattice_size
from viper_sim.pursuit.gym_env import ViperGymEnv
from viper_sim.pursuit.pettingzoo_env import ViperParallelEnv
from viper_sim.pursuit.scenarios import CELL, corridor_rooms, open_room, pillar_room, room_slices
from viper_sim.pursuit.spaces import (
    BOUND,
    as_map_factory,
    default_max_nodes,
    observation_space,
    padded_observation,
)

# --- WorldConfig and AgentFailure -----------------------------------------------------------------------

PAPER_DEFAULTS = {  # pursuit/README.md's table
    "n_agents": 4, "sensor_range": 20.0, "utility_range": 16.0, "node_spacing": 4.0, "evader_speed": None,
    "known_map": False, "max_steps": 128, "max_length": 1000.0, "reward_per_cell": 1e-3,
    "reward_per_metre": 1 / 30, "reward_success": 30.0, "position_scale": 40.0, "utility_scale": 30.0,
    "failures": (), "sense_spacing": 2.0, "frontier_block": 3, "footprint_cache": 4096,
}


def test_world_config_defaults_are_the_papers():
    cfg = WorldConfig()
    for name, value in PAPER_DEFAULTS.items():
        assert getattr(cfg, name) == value, name
    assert WorldConfig.from_dict(None) == cfg and WorldConfig.from_dict({}) == cfg


@pytest.mark.parametrize("kwargs, message", [
    ({"n_agents": 0}, "WorldConfig.n_agents = 0: expected an integer >= 1."),
    ({"n_agents": 2.0}, "WorldConfig.n_agents = 2.0: expected an integer >= 1."),
    ({"sensor_range": 0.0}, "WorldConfig.sensor_range = 0.0: expected a positive finite number."),
    ({"utility_range": -1.0}, "WorldConfig.utility_range = -1.0: expected a positive finite number."),
    ({"node_spacing": math.inf}, "WorldConfig.node_spacing = inf: expected a positive finite number."),
    ({"max_length": math.nan}, "WorldConfig.max_length = nan: expected a positive finite number."),
    ({"position_scale": 0}, "WorldConfig.position_scale = 0: expected a positive finite number."),
    ({"utility_scale": "30"}, "WorldConfig.utility_scale = '30': expected a positive finite number."),
    ({"sense_spacing": 0.0}, "WorldConfig.sense_spacing = 0.0: expected a positive finite number."),
    ({"evader_speed": 0.0},
     "WorldConfig.evader_speed = 0.0: expected None (unbounded) or a positive finite speed in m per step."),
    ({"evader_speed": math.inf},
     "WorldConfig.evader_speed = inf: expected None (unbounded) or a positive finite speed in m per step."),
    ({"max_steps": 0}, "WorldConfig.max_steps = 0: expected an integer >= 1."),
    ({"frontier_block": 0}, "WorldConfig.frontier_block = 0: expected an integer >= 1."),
    ({"footprint_cache": -1}, "WorldConfig.footprint_cache = -1: expected an integer >= 0."),
    ({"failures": (3,)}, "WorldConfig.failures = 3: expected AgentFailure entries."),
    ({"n_agents": 2, "failures": (AgentFailure(2, at_step=0),)},
     "WorldConfig.failures = AgentFailure(agent=2, at_step=0, at_cleared=None, at_explored=None): "
     "expected an agent index in 0..1."),
])
def test_world_config_refuses_impossible_values_in_code(kwargs, message):
    with pytest.raises(ConfigError) as e:
        WorldConfig(**kwargs)
    assert str(e.value) == message


def test_world_config_accepts_the_edges_and_values_past_the_file_bounds_in_code():
    cfg = WorldConfig(n_agents=1, max_steps=1, frontier_block=1, footprint_cache=0, evader_speed=1e-9,
                      failures=[AgentFailure(0, at_step=0)])
    assert cfg.failures == (AgentFailure(0, at_step=0),) and type(cfg.failures) is tuple  # a list becomes a tuple
    big = WorldConfig(max_steps=10**9, max_length=1e12, n_agents=100)  # code may pass the file bounds
    assert big.max_steps == 10**9 and big.n_agents == 100
    assert WorldConfig(n_agents=3, failures=(AgentFailure(2, at_cleared=0.5),)).failures[0].agent == 2


@pytest.mark.parametrize("data, message", [
    ({"n_agents": 65}, "world.n_agents must be in [1, 64], got 65."),
    ({"n_agents": 0}, "world.n_agents must be in [1, 64], got 0."),
    ({"sensor_range": 0}, "world.sensor_range must be in (0, 1000], got 0.0."),
    ({"node_spacing": 100.5}, "world.node_spacing must be in (0, 100], got 100.5."),
    ({"max_steps": 100_001}, "world.max_steps must be in [1, 100000], got 100001."),
    ({"footprint_cache": -1}, "world.footprint_cache must be in [0, 1e+06], got -1."),
    ({"evader_speed": 0}, "world.evader_speed must be in (0, 1e+06], got 0.0."),
    ({"known_map": "yes"}, "world.known_map must be true or false, got 'yes'."),
    ({"failures": [{"agent": 64}]}, "world.failures[0].agent must be in [0, 63], got 64."),
    ({"failures": [{"at_step": 1}]}, "world.failures[0].agent is required (an integer)."),
    ({"failures": [{"agent": 0, "at_cleared": 1.5}]}, "world.failures[0].at_cleared must be in [0, 1], got 1.5."),
    ({"speed": 1}, "world.speed is not a known setting"),
])
def test_world_config_from_a_file_names_the_field(data, message):
    with pytest.raises(ConfigError) as e:
        WorldConfig.from_dict(data)
    assert str(e.value).startswith(message), str(e.value)


# The ranges a world file may give (WorldConfig's field bounds, the contract for files): (field, low, high, low
# open, integer). Each end is accepted when closed, refused when open, and a step past it is refused.
FILE_RANGES = [
    ("n_agents", 1, 64, False, True), ("sensor_range", 0, 1000, True, False),
    ("utility_range", 0, 1000, True, False), ("node_spacing", 0, 100, True, False),
    ("evader_speed", 0, 1e6, True, False), ("max_steps", 1, 100_000, False, True),
    ("max_length", 0, 1e7, True, False), ("reward_per_cell", -1e6, 1e6, False, False),
    ("reward_per_metre", -1e6, 1e6, False, False), ("reward_success", -1e6, 1e6, False, False),
    ("position_scale", 0, 1e6, True, False), ("utility_scale", 0, 1e6, True, False),
    ("sense_spacing", 0, 100, True, False), ("frontier_block", 1, 64, False, True),
    ("footprint_cache", 0, 1_000_000, False, True),
]


@pytest.mark.parametrize("name, lo, hi, lo_open, integer", FILE_RANGES)
def test_world_file_ranges_at_both_ends(name, lo, hi, lo_open, integer):
    step = 1 if integer else 0.5
    assert getattr(WorldConfig.from_dict({name: hi}), name) == hi
    with pytest.raises(ConfigError, match=rf"^world\.{name} must be "):
        WorldConfig.from_dict({name: hi + step})
    if lo_open:
        with pytest.raises(ConfigError, match=rf"^world\.{name} must be in \("):
            WorldConfig.from_dict({name: lo})
        assert getattr(WorldConfig.from_dict({name: lo + 1e-3}), name) == pytest.approx(lo + 1e-3)
    else:
        assert getattr(WorldConfig.from_dict({name: lo}), name) == lo
        with pytest.raises(ConfigError, match=rf"^world\.{name} must be in \["):
            WorldConfig.from_dict({name: lo - step})


def test_agent_failure_file_ranges():
    assert AgentFailure.__dataclass_fields__["at_step"].default is None
    assert WorldConfig.from_dict({"n_agents": 64, "failures": [{"agent": 63, "at_step": 100_000, "at_cleared": 1,
                                                                  "at_explored": 0}]}).failures[0].at_step == 100_000
    with pytest.raises(ConfigError, match=r"at_step must be in \[0, 100000\], got 100001"):
        WorldConfig.from_dict({"failures": [{"agent": 0, "at_step": 100_001}]})
    with pytest.raises(ConfigError, match=r"at_explored must be in \[0, 1\], got 1.5"):
        WorldConfig.from_dict({"failures": [{"agent": 0, "at_explored": 1.5}]})


def test_world_config_from_a_file_reads_failures_and_ends():
    cfg = WorldConfig.from_dict({"n_agents": 64, "sensor_range": 1000, "failures": [{"agent": 63, "at_step": 5}],
                                 "evader_speed": 2, "footprint_cache": 0}, "w.yaml")
    assert cfg.failures == (AgentFailure(63, at_step=5),) and cfg.evader_speed == 2.0 and cfg.sensor_range == 1000.0
    with pytest.raises(ConfigError, match=r"^w\.yaml: WorldConfig\.failures = .*expected an agent index in 0\.\.1\.$"):
        WorldConfig.from_dict({"n_agents": 2, "failures": [{"agent": 3}]}, "w.yaml")


def test_agent_failure_triggers_from_the_first_step_any_condition_holds():
    f = AgentFailure(0, at_step=3)
    assert not f.triggered(2, 1.0, 1.0) and f.triggered(3, 0.0, 0.0) and f.triggered(4, 0.0, 0.0)
    c = AgentFailure(1, at_cleared=0.5)
    assert not c.triggered(10**6, 0.49, 1.0) and c.triggered(0, 0.5, 0.0)
    e = AgentFailure(1, at_explored=0.25)
    assert not e.triggered(10**6, 1.0, 0.2499) and e.triggered(0, 0.0, 0.25)
    assert not AgentFailure(0).triggered(10**6, 1.0, 1.0)  # no condition: never
    both = AgentFailure(0, at_step=10, at_cleared=0.9)
    assert both.triggered(10, 0.0, 0.0) and both.triggered(0, 0.95, 0.0) and not both.triggered(9, 0.8, 1.0)
    assert AgentFailure(0, at_step=0).triggered(0, 0.0, 0.0)
    assert AgentFailure(0, at_cleared=0.0).triggered(0, 0.0, 0.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"agent": -1}, "agent failure agent must be in [0, 63], got -1."),
    ({"agent": 64}, "agent failure agent must be in [0, 63], got 64."),
    ({"agent": 0, "at_step": -1}, "agent failure at_step must be in [0, 100000], got -1."),
    ({"agent": 0, "at_cleared": 1.01}, "agent failure at_cleared must be in [0, 1], got 1.01."),
    ({"agent": 0, "at_explored": -0.1}, "agent failure at_explored must be in [0, 1], got -0.1."),
])
def test_agent_failure_refuses_values_out_of_range(kwargs, message):
    with pytest.raises(ConfigError) as e:
        AgentFailure(**kwargs)
    assert str(e.value) == message


def _blank(rows, cols, cell=0.4):
    return OccupancyMap.from_free(np.ones((rows, cols), dtype=bool), cell_size=cell)


@pytest.mark.parametrize("rows, cols, cell, limit", [
    (250, 250, 0.4, 1000.0),   # 100 m x 100 m: not larger than 100 m
    (250, 251, 0.4, 3000.0),   # 100.4 m wide
    (251, 10, 0.4, 3000.0),    # 100.4 m tall
    (100, 100, 1.0, 1000.0),   # 100 m at 1 m cells
    (101, 100, 1.0, 3000.0),
    (20, 20, 0.4, 1000.0),
])
def test_default_max_length_switches_above_100_m(rows, cols, cell, limit):
    assert default_max_length(_blank(rows, cols, cell)) == limit


# --- scenarios -----------------------------------------------------------------------------------------

def _components(free):
    """Number of 4-connected components of free cells (a flood fill)."""
    seen = np.zeros_like(free)
    n = 0
    for start in zip(*np.nonzero(free)):
        if seen[start]:
            continue
        n += 1
        stack = [start]
        seen[start] = True
        while stack:
            r, c = stack.pop()
            for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                q = (r + dr, c + dc)
                if 0 <= q[0] < free.shape[0] and 0 <= q[1] < free.shape[1] and free[q] and not seen[q]:
                    seen[q] = True
                    stack.append(q)
    return n


def _border_closed(free):
    return not (free[0].any() or free[-1].any() or free[:, 0].any() or free[:, -1].any())


def test_open_room_is_one_room_inside_a_one_cell_border():
    occ = open_room()
    assert occ.shape == (40, 40) and occ.cell_size == CELL == 0.4 and occ.origin == (0.0, 0.0)
    assert occ.free.sum() == 38 * 38 and occ.free[1:-1, 1:-1].all() and _border_closed(occ.free)
    assert occ.start is None and occ.name == "open_room"
    small = open_room(5, 7, start=(2, 3))
    assert small.shape == (5, 7) and small.free.sum() == 3 * 5 and tuple(small.start) == (2, 3)
    np.testing.assert_allclose(occ.cell_to_world((0, 0)), [0.0, 0.0])
    np.testing.assert_allclose(occ.cell_to_world((2, 5)), [2.0, 0.8])


def test_pillar_room_has_a_centred_square_pillar():
    occ = pillar_room()
    assert occ.shape == (32, 32) and _border_closed(occ.free)
    # pillar at (32 - 12) // 2 = 10 .. 21 on both axes
    assert not occ.free[10:22, 10:22].any() and occ.free[9, 10:22].all() and occ.free[22, 10:22].all()
    assert occ.free[10:22, 9].all() and occ.free[10:22, 22].all()
    assert occ.free.sum() == 30 * 30 - 12 * 12
    assert tuple(occ.start) == (4, 4) and occ.name == "pillar_room"
    assert _components(occ.free) == 1
    other = pillar_room(size=20, pillar=4)  # pillar at 8..11
    assert other.free.sum() == 18 * 18 - 16 and not other.free[8:12, 8:12].any() and other.free[7, 8]


def test_corridor_rooms_geometry_worked_out_from_its_docstring():
    occ = corridor_rooms()
    # cols = 1 + 3 * 18 + 2 * 2 + 1 = 60, rows = 1 + 4 + 2 + 18 + 1 = 26
    assert occ.shape == (26, 60) and _border_closed(occ.free)
    # corridor 4 x 58, rooms 3 x 18 x 18, doors 3 x (2 wall rows x 3 cells)
    assert occ.free.sum() == 4 * 58 + 3 * 18 * 18 + 3 * 2 * 3
    assert occ.free[1:5, 1:-1].all()  # the corridor along the south (low rows)
    assert tuple(occ.start) == (2, 2) and occ.name == "corridor_rooms"
    assert _components(occ.free) == 1
    slices = room_slices(occ)
    assert len(slices) == 3
    for k, (rs, cs) in enumerate(slices):
        # room k spans columns 1 + 20 k .. 18 + 20 k, rows 7 .. 24
        assert (rs.start, rs.stop, cs.start, cs.stop) == (7, 25, 1 + 20 * k, 19 + 20 * k)
        assert occ.free[rs, cs].all()
        # its door: columns c0 + (18 - 3) // 2 = c0 + 7 .. c0 + 9, through wall rows 5 and 6
        c0 = 1 + 20 * k
        assert occ.free[5:7, c0 + 7 : c0 + 10].all()
        assert not occ.free[5:7, c0 : c0 + 7].any() and not occ.free[5:7, c0 + 10 : c0 + 18].any()
    # the walls between rooms: columns 19-20 and 39-40 above the corridor
    assert not occ.free[5:, 19:21].any() and not occ.free[5:, 39:41].any()
    two = corridor_rooms(n_rooms=2, room=10, wall=1, corridor=3, door=2)
    assert two.shape == (1 + 3 + 1 + 10 + 1, 1 + 2 * 10 + 1 + 1)
    assert two.free.sum() == 3 * 21 + 2 * 100 + 2 * 1 * 2
    assert [(s[0].start, s[1].start) for s in room_slices(two, 2, 10, 1, 3)] == [(5, 1), (5, 12)]


# --- padded observations and spaces ---------------------------------------------------------------------

def test_observation_space_shapes_and_bounds():
    sp = observation_space(max_nodes=7, n_agents=3, utility_scale=20.0)
    assert set(sp.spaces) == {"features", "node_xy", "node_ids", "node_mask", "neighbors", "current",
                              "agent_nodes", "action_mask"}
    f = sp["features"]
    assert f.shape == (7, 8) and f.dtype == np.float32
    np.testing.assert_allclose(f.low[0], [-BOUND, -BOUND, -1 / 20, -1 / 20, 0, 0, 0, 0], rtol=1e-6)
    np.testing.assert_allclose(f.high[6], [BOUND, BOUND, BOUND, BOUND, 1, 1, 1, 1], rtol=1e-6)
    assert sp["node_xy"].shape == (7, 2)
    assert sp["node_ids"].shape == (7,) and sp["node_ids"].low.min() == -1 and sp["node_ids"].dtype == np.int64
    assert sp["node_mask"].n == 7
    nb = sp["neighbors"]
    assert nb.shape == (7, 25) and nb.low.min() == -1 and nb.high.max() == 6
    assert sp["current"].n == 7
    an = sp["agent_nodes"]
    assert an.shape == (3,) and an.low.min() == 0 and an.high.max() == 6
    assert sp["action_mask"].n == 25
    assert observation_space(4, 1)["features"].low[0, 2] == pytest.approx(-1 / 30)  # the default utility scale
    assert BOUND == 1.0e4
    assert (f.low[:, 4:] == 0).all() and (f.high[:, 4:] == 1).all()
    assert (f.low == f.low[0]).all() and (f.high == f.high[0]).all()  # every row the same
    xy = sp["node_xy"]
    assert (xy.low == -1e6).all() and (xy.high == 1e6).all() and xy.dtype == np.float32
    assert (sp["node_ids"].high == np.iinfo(np.int64).max).all()
    assert sp["neighbors"].dtype == np.int64 and sp["agent_nodes"].dtype == np.int64


def _world_obs():
    w = World(open_room(10, 10), WorldConfig(n_agents=2, node_spacing=1.2, sensor_range=2.0), seed=0)
    return w, w.reset(seed=1)


def test_padded_observation_pads_with_zeros_and_minus_one():
    w, obs = _world_obs()
    o = obs[1]
    n = o.n_nodes
    # a 10 x 10 room with step 3: (9 // 3 + 1) ** 2 = 16 lattice points
    assert lattice_size((10, 10), 1.2, 0.4) == 16 and 0 < n <= 16
    p = padded_observation(o, n + 3)
    assert p["features"].shape == (n + 3, 8) and p["features"].dtype == np.float32
    np.testing.assert_array_equal(p["features"][:n], o.features)
    assert not p["features"][n:].any() and not p["node_xy"][n:].any()
    np.testing.assert_array_equal(p["node_xy"][:n], o.node_xy)
    assert p["node_ids"][:n].tolist() == o.node_ids.tolist() and p["node_ids"][n:].tolist() == [-1] * 3
    assert p["node_mask"].tolist() == [1] * n + [0] * 3 and p["node_mask"].dtype == np.int8
    np.testing.assert_array_equal(p["neighbors"][:n], o.neighbors)
    assert (p["neighbors"][n:] == -1).all() and p["neighbors"].dtype == np.int64
    assert p["current"] == o.current and type(p["current"]) is int
    assert p["agent_nodes"].tolist() == o.agent_nodes.tolist() and p["agent_nodes"].dtype == np.int64
    assert p["action_mask"].tolist() == o.action_mask.astype(int).tolist() and p["action_mask"].dtype == np.int8
    assert observation_space(n + 3, 2).contains(p)
    exact = padded_observation(o, n)  # exactly full: no padding
    assert exact["node_mask"].tolist() == [1] * n
    with pytest.raises(ViperError) as e:
        padded_observation(o, n - 1)
    assert str(e.value) == (f"the graph has {n} nodes, more than max_nodes = {n - 1}; "
                            "build the environment with a larger max_nodes.")


def test_default_max_nodes_is_the_largest_lattice_of_the_maps_given():
    a, b = open_room(10, 10), open_room(22, 13)  # step 5 at 2.0 m: 2 x 2 = 4 and 5 x 3 = 15 lattice points
    assert default_max_nodes(a, b, 2.0) == 4  # a single map: its own lattice
    assert default_max_nodes([a, b], a, 2.0) == 15 and default_max_nodes((b, a), a, 2.0) == 15
    assert default_max_nodes(lambda rng: a, b, 2.0) == 15  # a callable: the first map drawn
    assert default_max_nodes([], b, 2.0) == 15


def test_map_factories():
    a, b, c = open_room(10, 10), pillar_room(), corridor_rooms()
    single = as_map_factory(a)
    assert single(np.random.default_rng(0)) is a and single(np.random.default_rng(9)) is a

    def draw(rng):
        return b

    assert as_map_factory(draw) is draw
    pool = as_map_factory([a, b, c])
    rng, ref = np.random.default_rng(4), np.random.default_rng(4)
    got = [pool(rng) for _ in range(30)]
    assert got == [[a, b, c][int(ref.integers(3))] for _ in range(30)]  # one uniform draw per call
    assert {id(m) for m in got} == {id(a), id(b), id(c)}
    assert as_map_factory(iter([b]))(np.random.default_rng(0)) is b
    with pytest.raises(ConfigError) as e:
        as_map_factory(5)
    assert str(e.value) == ("map factory: expected an OccupancyMap, a list of them or a callable rng -> OccupancyMap, "
                            "got int.")
    for bad in ([], [a, "x"]):
        with pytest.raises(ConfigError) as e:
            as_map_factory(bad)
        assert str(e.value) == "map factory: a map list must be non-empty and hold only OccupancyMap objects."


# --- Gymnasium ------------------------------------------------------------------------------------------

def _lateral_slot(mask):
    """A slot one lattice column east (13) or west (11) that the mask allows, and the x change it makes (m)."""
    if mask[13]:
        return 13, +1
    assert mask[11]
    return 11, -1


def test_gym_env_defaults_reset_and_a_step_in_an_open_room():
    # 12 x 12 room, 10 x 10 free cells, all within 20 m of any node: the first sight clears everything. Step 3:
    # 11 // 3 + 1 = 4 lattice points a side from row0 = col0 = (11 - 9) // 2 = 1: cells 1, 4, 7, 10, all free,
    # so the nodes sit on the regular lattice 1.2 m apart
    env = ViperGymEnv(open_room(12, 12), WorldConfig(n_agents=1, node_spacing=1.2, sensor_range=20.0), seed=0)
    assert env.max_nodes == 16 and env.action_space.n == 25
    assert env.observation_space["agent_nodes"].shape == (1,)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert info["cleared_rate"] == 1.0 and info["steps"] == 0 and info["newly_cleared"] == 100
    cur = obs["current"]
    k, sign = _lateral_slot(obs["action_mask"])
    x0 = obs["node_xy"][cur, 0]
    obs2, r, term, trunc, info = env.step(k)
    # one lattice step east or west: 3 cells = 1.2 m; reward = 30 (success) - 1.2 m / 30 m
    assert obs2["node_xy"][obs2["current"], 0] == pytest.approx(x0 + sign * 1.2, abs=1e-5)
    assert r == pytest.approx(30.0 - 1.2 / 30.0) and type(r) is float
    assert term is True and trunc is False and info["invalid_action"] is False and info["steps"] == 1
    assert env.metadata["render_modes"] == [] and env.render() is None
    default = ViperGymEnv(open_room(10, 10))
    assert default.config == WorldConfig(n_agents=1)
    assert ViperGymEnv(open_room(10, 10), seed=0, max_nodes=50).observation_space["features"].shape == (50, 8)


@pytest.mark.parametrize("bad", [25, -1, 100, "masked"])
def test_gym_env_an_invalid_action_stays_and_says_so(bad):
    env = ViperGymEnv(open_room(10, 10), WorldConfig(n_agents=1, node_spacing=1.2, sensor_range=20.0), seed=0)
    obs, _ = env.reset(seed=1)
    if bad == "masked":
        bad = int(np.flatnonzero(obs["action_mask"] == 0)[0])
    node = int(env.world.agent_nodes[0])
    obs2, r, _, _, info = env.step(bad)
    assert info["invalid_action"] is True and int(env.world.agent_nodes[0]) == node
    assert r == pytest.approx(30.0)  # no move, no length penalty
    assert obs2["current"] == obs["current"]


def test_gym_env_truncates_at_max_steps_and_drives_teammates():
    cfg = WorldConfig(n_agents=2, node_spacing=2.0, sensor_range=2.0, max_steps=3)
    seen = []

    def mate(o):
        seen.append(o.agent_index)
        return STAY_SLOT

    env = ViperGymEnv(corridor_rooms(), cfg, seed=2, teammates=mate)
    assert env.observation_space["agent_nodes"].shape == (2,)
    env.reset(seed=0)
    flags = [env.step(STAY_SLOT)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    assert seen == [1, 1, 1]
    with pytest.raises(ConfigError) as e:
        ViperGymEnv(corridor_rooms(), WorldConfig(n_agents=3))
    assert "n_agents = 3 needs a teammates callable" in str(e.value)


def test_gym_env_seeds_reproduce_and_differ():
    maps = [open_room(10, 10), open_room(13, 16)]
    cfg = WorldConfig(n_agents=1, node_spacing=1.2, sensor_range=1.0, max_steps=5)
    env = ViperGymEnv(maps, cfg, seed=3)
    # step 3: 4 x 4 and (12 // 3 + 1) x (15 // 3 + 1) = 5 x 6 lattice points
    assert env.max_nodes == max(lattice_size(m.shape, 1.2, 0.4) for m in maps) == 5 * 6
    first, _ = env.reset(seed=8)
    env.step(int(np.flatnonzero(first["action_mask"])[0]))
    again, _ = env.reset(seed=8)  # the same seed after steps: the same episode start
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    other = ViperGymEnv(maps, cfg, seed=99)
    same, _ = other.reset(seed=8)  # the reset seed decides, whatever the construction seed
    for key in first:
        np.testing.assert_array_equal(first[key], same[key])
    shapes = set()
    for s in range(12):
        env.reset(seed=s)
        shapes.add(env.world.map.shape)
    assert shapes == {(10, 10), (13, 16)}  # one map per episode, both drawn


# --- PettingZoo -----------------------------------------------------------------------------------------

def test_parallel_env_agents_spaces_and_one_step():
    cfg = WorldConfig(n_agents=2, node_spacing=1.2, sensor_range=20.0)
    env = ViperParallelEnv(open_room(12, 12), cfg, seed=0)  # nodes 1.2 m apart (see the Gymnasium test)
    assert env.possible_agents == ["agent_0", "agent_1"] and env.agents == []
    assert env.metadata == {"name": "viper_pursuit_v0", "render_modes": [], "is_parallelizable": True}
    assert env.render() is None and env.close() is None
    assert env.observation_space("agent_0") is env.observation_space("agent_1")
    assert env.action_space("agent_1").n == 25 and env.max_nodes == 16
    obs, infos = env.reset(seed=2)
    assert env.agents == ["agent_0", "agent_1"] and set(obs) == set(infos) == set(env.agents)
    assert all(env.observation_space(a).contains(obs[a]) for a in env.agents)
    assert "privileged" not in infos["agent_0"] and infos["agent_0"]["cleared_rate"] == 1.0
    assert obs["agent_0"]["agent_nodes"].tolist() == obs["agent_1"]["agent_nodes"].tolist()
    o0 = obs["agent_0"]
    other = obs["agent_1"]["node_ids"][obs["agent_1"]["current"]]
    # a lateral slot that does not lead onto agent_1's node (no conflict to resolve)
    k, sign = next((k, s) for k, s in ((13, 1), (11, -1))
                   if o0["action_mask"][k] and o0["node_ids"][o0["neighbors"][o0["current"], k]] != other)
    x0 = o0["node_xy"][o0["current"], 0]
    obs2, rew, term, trunc, infos = env.step({"agent_0": k})  # agent_1 gives no action: it stays
    a0 = obs2["agent_0"]
    assert a0["node_xy"][a0["current"], 0] == pytest.approx(x0 + sign * 1.2, abs=1e-5)
    assert obs2["agent_1"]["node_ids"][obs2["agent_1"]["current"]] == other
    assert rew == {"agent_0": pytest.approx(30.0 - 1.2 / 30.0), "agent_1": pytest.approx(30.0 - 1.2 / 30.0)}
    assert term == {"agent_0": True, "agent_1": True} and trunc == {"agent_0": False, "agent_1": False}
    assert infos["agent_0"]["invalid_action"] is False and infos["agent_1"]["invalid_action"] is False
    assert env.agents == []  # done: every agent leaves
    assert ViperParallelEnv(open_room(10, 10)).config == WorldConfig()


def test_parallel_env_invalid_actions_truncation_and_privileged():
    cfg = WorldConfig(n_agents=2, node_spacing=2.0, sensor_range=2.0, max_steps=2)
    env = ViperParallelEnv(corridor_rooms(), cfg, seed=1, privileged=True)
    obs, infos = env.reset(seed=5)
    space = env.observation_space("agent_0")
    assert space.contains(infos["agent_1"]["privileged"])
    # the privileged view is the ground-truth graph: every node the map's layout allows, not the 2 m belief's few
    priv = infos["agent_0"]["privileged"]
    n_truth = int(env.world.layout.valid.sum())
    assert priv["node_mask"].sum() == n_truth > obs["agent_0"]["node_mask"].sum()
    assert priv["node_ids"][:n_truth].tolist() == np.flatnonzero(env.world.layout.valid).tolist()
    nodes = env.world.agent_nodes.copy()
    _, rew, term, trunc, infos = env.step({"agent_0": 25, "agent_1": -3})
    assert infos["agent_0"]["invalid_action"] is True and infos["agent_1"]["invalid_action"] is True
    assert env.world.agent_nodes.tolist() == nodes.tolist()
    masked = int(np.flatnonzero(obs["agent_1"]["action_mask"] == 0)[0])  # in range, but no edge there
    env2 = ViperParallelEnv(corridor_rooms(), cfg, seed=1)
    env2.reset(seed=5)
    _, _, _, _, infos2 = env2.step({"agent_0": STAY_SLOT, "agent_1": masked})
    assert infos2["agent_1"]["invalid_action"] is True and infos2["agent_0"]["invalid_action"] is False
    assert env2.world.agent_nodes.tolist() == nodes.tolist()
    assert term == trunc == {"agent_0": False, "agent_1": False} and env.agents == ["agent_0", "agent_1"]
    _, _, term, trunc, _ = env.step({"agent_0": STAY_SLOT, "agent_1": STAY_SLOT})
    assert term == {"agent_0": False, "agent_1": False} and trunc == {"agent_0": True, "agent_1": True}
    assert env.agents == []


def test_parallel_env_seeds_reproduce():
    cfg = WorldConfig(n_agents=2, node_spacing=1.2, sensor_range=1.0, max_steps=4)
    maps = [open_room(10, 10), open_room(13, 16)]
    a = ViperParallelEnv(maps, cfg, seed=0)
    b = ViperParallelEnv(maps, cfg, seed=1)
    oa, _ = a.reset(seed=21)
    ob, _ = b.reset(seed=21)
    for agent in a.possible_agents:
        for key in oa[agent]:
            np.testing.assert_array_equal(oa[agent][key], ob[agent][key])
    shapes = set()
    for s in range(12):
        a.reset(seed=s)
        shapes.add(a.world.map.shape)
    assert shapes == {(10, 10), (13, 16)}


# --- survivors of the mutation runs (fourth session) -------------------------------------------------------

def test_gym_env_without_teammates_names_what_it_needs():
    with pytest.raises(ConfigError) as e:
        ViperGymEnv(corridor_rooms(), WorldConfig(n_agents=2))
    assert str(e.value) == ("ViperGymEnv: n_agents = 2 needs a teammates callable (Observation -> slot) "
                            "for agents 1..n-1.")


def test_gym_env_observation_space_uses_the_configs_utility_scale():
    # utility features are scaled by 1 / utility_scale and may go down to -1 / utility_scale
    env = ViperGymEnv(open_room(10, 10), WorldConfig(n_agents=1, utility_scale=8.0), seed=0)
    assert env.observation_space["features"].low[0, 2] == pytest.approx(-1 / 8)
    assert env.observation_space["features"].low[0, 3] == pytest.approx(-1 / 8)


def test_gym_env_construction_seed_decides_the_episodes_reset_draws_without_a_seed():
    maps = [open_room(10, 10), open_room(13, 16)]
    cfg = WorldConfig(n_agents=1, node_spacing=1.2, sensor_range=1.0, max_steps=5)
    runs = []
    for _ in range(2):
        env = ViperGymEnv(maps, cfg, seed=11)
        runs.append([(env.world.map.shape, env.reset()[0]) for _ in range(6)])
    for (shape_a, obs_a), (shape_b, obs_b) in zip(*runs):
        assert shape_a == shape_b
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])


def test_gym_env_with_a_map_factory_draws_its_first_map_from_the_seed():
    # a callable factory: the first map (drawn at construction) sizes the node slots; the same seed gives the
    # same first draw, hence the same map and the same slot count
    def run():
        draws = []

        def factory(rng):
            draws.append(float(rng.random()))
            return open_room(10, 10) if len(draws) == 1 else open_room(13, 16)

        env = ViperGymEnv(factory, WorldConfig(n_agents=1, node_spacing=1.2), seed=5)
        return draws, env

    (draws_a, env_a), (draws_b, _) = run(), run()
    assert draws_a == draws_b and len(draws_a) == 1
    assert env_a.max_nodes == lattice_size((10, 10), 1.2, 0.4) == 4 * 4
    assert env_a.world.map.shape == (10, 10)


@pytest.mark.parametrize("env_class, n", [(ViperGymEnv, 1), (ViperParallelEnv, 2)], ids=["gym", "parallel"])
def test_episode_seeds_span_63_bits(env_class, n):
    # reset draws each episode's world seed from [0, 2**63 - 1): ten draws all below 2**32 would have
    # probability 2**-310; a narrower range means few distinct episodes
    env = env_class(open_room(10, 10), WorldConfig(n_agents=n, node_spacing=1.2), seed=0)
    seeds = []
    reset = env.world.reset

    def spy(*args, seed=None, **kw):
        seeds.append(seed)
        return reset(*args, seed=seed, **kw)

    env.world.reset = spy
    for _ in range(10):
        env.reset()
    assert all(isinstance(s, int) and 0 <= s < 2**63 - 1 for s in seeds) and len(seeds) == 10
    assert max(seeds) >= 2**32


def test_gym_env_slot_zero_is_a_valid_action():
    # slot 0 is the lattice offset (-2, -2): two spacings south and two west. In a 12 x 12 open room at
    # spacing 1.2 (a 4 x 4 lattice on cells 1, 4, 7, 10; node id = 4 row + column) an agent on lattice
    # (3, 3), node 15, has it once the whole room is seen (every cell within 20 m)
    env = ViperGymEnv(open_room(12, 12), WorldConfig(n_agents=1, node_spacing=1.2, sensor_range=20.0), seed=0)
    env.reset(seed=1)
    obs = env.world.reset(start_nodes=[15])[0]
    assert obs.action_mask[0]
    x0, y0 = obs.node_xy[obs.current]
    obs2, _, _, _, info = env.step(0)
    assert info["invalid_action"] is False and int(env.world.agent_nodes[0]) == 4 * 1 + 1
    assert obs2["node_xy"][obs2["current"]] == pytest.approx([x0 - 2.4, y0 - 2.4], abs=1e-5)


def test_observation_space_is_built_without_warnings():
    # the bounds are float32 already: gymnasium warns ("Box low's precision lowered by casting to float32")
    # when handed float64 bounds for a float32 box, which every environment built here would repeat
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sp = observation_space(max_nodes=5, n_agents=2, utility_scale=7.0)
    assert sp["features"].low.dtype == np.float32 and sp["features"].high.dtype == np.float32
    assert sp["features"].low[0, 2] == np.float32(-1 / 7)


def test_parallel_env_construction_seed_decides_the_episodes_reset_draws_without_a_seed():
    maps = [open_room(10, 10), open_room(13, 16)]
    cfg = WorldConfig(n_agents=2, node_spacing=1.2, sensor_range=1.0, max_steps=4)
    runs = []
    for _ in range(2):
        env = ViperParallelEnv(maps, cfg, seed=13)
        runs.append([(env.world.map.shape, env.reset()[0]) for _ in range(6)])
    for (shape_a, obs_a), (shape_b, obs_b) in zip(*runs):
        assert shape_a == shape_b
        for agent in obs_a:
            for key in obs_a[agent]:
                np.testing.assert_array_equal(obs_a[agent][key], obs_b[agent][key])


def test_parallel_env_map_factory_max_nodes_and_utility_scale():
    def run():
        draws = []

        def factory(rng):
            draws.append(float(rng.random()))
            return open_room(10, 10) if len(draws) == 1 else open_room(13, 16)

        return draws, ViperParallelEnv(factory, WorldConfig(n_agents=2, node_spacing=1.2, utility_scale=4.0), seed=5)

    (draws_a, env), (draws_b, _) = run(), run()
    assert draws_a == draws_b and len(draws_a) == 1          # the first map drawn from the seed
    assert env.max_nodes == 4 * 4 and env.world.map.shape == (10, 10)
    assert env.observation_space("agent_0")["features"].low[0, 2] == pytest.approx(-1 / 4)
    given = ViperParallelEnv(open_room(10, 10), WorldConfig(n_agents=2), seed=0, max_nodes=50)
    assert given.max_nodes == 50 and given.observation_space("agent_1")["features"].shape == (50, 8)


def test_parallel_env_slot_zero_is_a_valid_action():
    # as for the Gymnasium env: node 15 (lattice (3, 3)) of the 12 x 12 room has slot 0, offset (-2, -2)
    env = ViperParallelEnv(open_room(12, 12), WorldConfig(n_agents=2, node_spacing=1.2, sensor_range=20.0), seed=0)
    env.reset(seed=1)
    obs = env.world.reset(start_nodes=[15, 0])
    assert obs[0].action_mask[0]
    x0, y0 = obs[0].node_xy[obs[0].current]
    obs2, _, _, _, infos = env.step({"agent_0": 0})
    assert infos["agent_0"]["invalid_action"] is False and int(env.world.agent_nodes[0]) == 5
    a0 = obs2["agent_0"]
    assert a0["node_xy"][a0["current"]] == pytest.approx([x0 - 2.4, y0 - 2.4], abs=1e-5)

"""Conservative clearing: an agent that may be anywhere within its margin clears only what it
sees from all of that disk, so a believed-cleared cell is truly cleared while the true
position stays within the margin (``World.step_to(..., margins)``,
``clearing.guaranteed_footprints``)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from viper_sim.episode.runner import Arrival, EpisodeRunner, planner_decider, truth_config
from viper_sim.errors import ViperError
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners import BeliefView
from viper_sim.planners.registry import make_planner
from viper_sim.pursuit import World, WorldConfig
from viper_sim.pursuit.clearing import guaranteed_footprints, sense_cells


@pytest.fixture(scope="module")
def occ():
    return generate_dungeon(1, tiles=8, islands=1)


def _footprints_at(world):
    """Footprints of world points, as the world senses from them."""
    c = world._cache
    return lambda q: c.footprint_list(sense_cells(c.map, c.nearest_free, q))


def test_guaranteed_footprint_is_seen_from_every_free_point_of_the_disk(occ):
    w = World(occ, WorldConfig(n_agents=2))
    w.reset(seed=0)
    at = _footprints_at(w)
    of_cells = w._cache.footprint_list
    rng = np.random.default_rng(0)
    for p in w.agent_xy:
        nominal = np.asarray(at(p[None, :])[0])
        assert np.array_equal(np.sort(guaranteed_footprints(p[None, :], [0.0], of_cells, occ, w.sensor_range)[0]),
                              np.sort(nominal))
        for margin in (0.8, 2.0, 4.0):
            sure = guaranteed_footprints(p[None, :], [margin], of_cells, occ, w.sensor_range)[0]
            assert 0 < len(sure) < len(nominal) and np.isin(sure, nominal).all()
            # random free positions within the margin: each sees everything the shrunk footprint claims
            r = margin * np.sqrt(rng.uniform(0, 1, 40))
            a = rng.uniform(0, 2 * np.pi, 40)
            q = p[None, :] + np.c_[r * np.cos(a), r * np.sin(a)]
            q = q[occ.is_free_world(q)]
            for fp in at(q):
                assert np.isin(sure, fp).all()
    # a margin past the sensor range vouches for nothing
    assert len(guaranteed_footprints(w.agent_xy[:1], [25.0], of_cells, occ, w.sensor_range)[0]) == 0


def _episode(occ, seed, margins, offsets, clearing, steps=12):
    """The planner's world steps on the nodes (believed), a truth world on node + a seeded offset (a hand-made
    drift); step k has margin ``margins[k % len]`` and offset length ``offsets[k % len]``. Returns the
    false-clearance cells per step."""
    cfg = WorldConfig(n_agents=2, max_steps=steps)
    believed, truth = World(occ, cfg), World(occ, cfg)
    believed.reset(seed=seed)
    truth.reset(start_nodes=believed.agent_nodes, seed=seed)
    planner, view, obs = make_planner("greedy"), BeliefView(believed), believed.observe()
    rng = np.random.default_rng(seed)
    false_clear, k = [], 0
    while not believed.done:
        margin, offset_m = margins[k % len(margins)], offsets[k % len(offsets)]
        k += 1
        targets = believed.layout.xy[believed.resolve_actions(planner.plan(obs, view))]
        angle = rng.uniform(0, 2 * np.pi, 2)
        true_xy = targets + offset_m * np.c_[np.cos(angle), np.sin(angle)]
        true_xy = np.where(occ.is_free_world(true_xy)[:, None], true_xy, targets)  # a drone is never in a wall
        obs = believed.step_to(targets, margins=[margin, margin] if clearing == "conservative" else None).observations
        if not truth.done:
            truth.step_to(true_xy)
        false_clear.append(int(np.count_nonzero(believed.cleared & ~truth.cleared)))
    return false_clear, believed


@pytest.mark.parametrize("seed", [0, 3])
def test_offset_within_the_margin_false_clears_in_nominal_and_never_in_conservative(occ, seed):
    offset = 1.5  # metres: more than nominal clearing tolerates (its margin is 0), less than 2 m
    nominal, _ = _episode(occ, seed, (2.0,), (offset,), "nominal")
    conservative, world = _episode(occ, seed, (2.0,), (offset,), "conservative")
    assert max(nominal) > 0
    assert conservative == [0] * len(conservative) and world.metrics["cleared_rate"] > 0.3


def test_zero_margins_step_exactly_as_nominal(occ):
    a, b = World(occ, WorldConfig(n_agents=2)), World(occ, WorldConfig(n_agents=2))
    a.reset(seed=3)
    b.reset(seed=3)
    target = a.agent_xy + np.array([[0.4, 0.0], [0.0, 0.4]])
    ra, rb = a.step_to(target), b.step_to(target, margins=[0.0, 0.0])
    assert np.array_equal(a.cleared, b.cleared) and ra.reward == rb.reward
    # and the margins are for that step only: a later nominal step does not shrink
    a2 = a.fork()
    t2 = a.layout.xy[a.agent_nodes]
    a.step_to(t2, margins=[3.0, 3.0])
    a2.step_to(t2)
    b.step_to(t2)
    assert np.array_equal(a2.cleared, b.cleared) and np.count_nonzero(a.cleared) <= np.count_nonzero(b.cleared)


def test_bad_margins_are_refused(occ):
    w = World(occ, WorldConfig(n_agents=2))
    w.reset(seed=0)
    with pytest.raises(ViperError, match="margins"):
        w.step_to(w.agent_xy, margins=[1.0])
    with pytest.raises(ViperError, match="margins"):
        w.step_to(w.agent_xy, margins=[1.0, -0.5])


class OffsetMover:
    """A hand-made drift: every agent arrives at its node plus a seeded offset of ``offset_m``, and
    says its believed position (the node) is uncertain by ``sigma_m`` (one sigma)."""

    name, teleports = "offset", False

    def __init__(self, occ, offset_m, sigma_m, seed=0):
        self.occ, self.offset_m, self.sigma_m = occ, offset_m, sigma_m
        self.rng = np.random.default_rng(seed)
        self.timings = {}

    def start(self, start_xy):
        return Arrival(start_xy.copy(), start_xy.copy(), believed_sigma=np.zeros(len(start_xy)))

    def move(self, targets_xy, hold):
        a = self.rng.uniform(0, 2 * np.pi, len(targets_xy))
        true_xy = targets_xy + self.offset_m * np.c_[np.cos(a), np.sin(a)]
        true_xy = np.where(self.occ.is_free_world(true_xy)[:, None], true_xy, targets_xy)
        return Arrival(true_xy, targets_xy.copy(), believed_sigma=np.full(len(targets_xy), self.sigma_m))

    def close(self):
        pass


def _runner_episode(occ, clearing_k, offset_m, sigma_m, seed):
    cfg = WorldConfig(n_agents=2, max_steps=12)
    world = World(occ, cfg, seed=seed)
    r = EpisodeRunner(world, planner_decider(make_planner("greedy"), world), OffsetMover(occ, offset_m, sigma_m, seed),
                      World(occ, truth_config(cfg), seed=seed), clearing_k=clearing_k)
    r.reset(seed=seed)
    outs = []
    while not r.done:
        outs.append(r.step())
    return outs


def test_the_runner_shrinks_by_k_sigma_so_an_offset_within_it_never_false_clears(occ):
    # 1.5 m of drift, sigma 0.5 m: within 3 sigma, beyond what nominal clearing tolerates
    nominal = _runner_episode(occ, None, 1.5, 0.5, seed=0)
    conservative = _runner_episode(occ, 3.0, 1.5, 0.5, seed=0)
    assert max(o.false_clear_cells for o in nominal) > 0 and all(o.margins is None for o in nominal)
    assert [o.false_clear_cells for o in conservative] == [0] * len(conservative)
    assert all(np.allclose(o.margins, 1.5) for o in conservative)
    # past the bound (k = 1: 0.5 m margin for 1.5 m of drift) the guarantee is gone, as it should be
    past = _runner_episode(occ, 1.0, 1.5, 0.5, seed=0)
    assert max(o.false_clear_cells for o in past) > 0


def test_a_flown_mission_shrinks_by_its_ekf_sigma_and_counts_the_bound_failures(tmp_path):
    from viper_sim.missions.mission import Mission

    base = {"name": "tiny", "seed": 1, "map": {"seed": 0, "tiles": 8, "sensor_range_m": 8.0}, "team": {"size": 2},
            "planner": "greedy", "limits": {"max_steps": 3},
            "flight": {"fidelity": "mujoco+flow", "arena_scale": 0.1, "altitude_m": 0.3, "altitude_step_m": 0.15,
                       "wall_height_m": 0.1, "speed_mps": 1.0, "accel_mps2": 2.0},
            "outputs": {"video_3d": False, "gif_2d": False, "plots": False}}
    s = {}
    for mode in ("nominal", "conservative"):
        res = Mission.from_dict({**base, "sensing": {"clearing": mode, "k_sigma": 3.0}}).run(
            out=tmp_path / mode, progress=False)
        s[mode] = res.summary
    for mode, summary in s.items():
        assert summary["clearing"] == mode and summary["k_sigma"] == 3.0
        b = summary["k_sigma_bound_failures"]
        assert b["of_agent_steps"] == summary["steps"] * 2 and 0 <= b["agent_steps"] <= b["of_agent_steps"]
    # the shrunk footprints claim less
    assert s["conservative"]["believed_cleared_rate"] < s["nominal"]["believed_cleared_rate"]
    with open(tmp_path / "conservative" / "steps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["max_position_sigma_m"]) > 0 for r in rows)


def test_the_mover_reports_each_drones_odometry_sigma_in_the_missions_mode_in_map_metres():
    """FlightMover._believed_sigma asks each drone's odometry for its sigma in the mode ``sensing.sigma``
    names (DroneOdometry.horizontal_sigma, tested below) and converts arena metres to map metres."""
    from types import SimpleNamespace

    from viper_sim.missions.movers import FlightMover
    from viper_sim.missions.spec import MissionSpec
    from viper_sim.sim.arena_frame import ArenaFrame
    from viper_sim.typed_config import replace_path

    asked = []

    def odometry(i):
        return SimpleNamespace(horizontal_sigma=lambda mode: asked.append((i, mode)) or 0.02 * (i + 1))

    mover = object.__new__(FlightMover)
    mover.sim = SimpleNamespace(n=2)
    mover.frame = ArenaFrame(0.1)  # the map <-> arena transform the mover builds in start()
    mover.estimator = SimpleNamespace(odometry=odometry)
    spec = replace_path(MissionSpec(), "flight.arena_scale", 0.1)
    for mode in ("ekf", "ekf+scale"):
        asked.clear()
        mover.spec = replace_path(spec, "sensing.sigma", mode)
        assert mover._believed_sigma() == pytest.approx([0.2, 0.4])  # 0.02 and 0.04 arena m at 0.1
        assert asked == [(0, mode), (1, mode)]
    mover.estimator = None  # flown on the truth: no sigma
    assert mover._believed_sigma() is None


def test_the_odometry_sigma_adds_the_drifts_the_ekf_has_no_state_for():
    """DroneOdometry.horizontal_sigma: the EKF's worst axis; + the flow's scale sigma x the displacement from
    take-off (ekf+scale); + the heading sigma of an estimated attitude, z gyro bias b t and its walk w (w^2 t^3 / 3),
    x the displacement (ekf+drift). Without drift (no scale error, no biases) the three agree."""
    from dataclasses import replace

    from viper_sim.errors import ConfigError
    from viper_sim.estimation.odometry import DroneOdometry, SensorSuite

    def odometry(suite):
        odo = DroneOdometry(np.array([0.5, 0.5, 0.3]), np.eye(3), suite, flow_sigma=0.01)
        odo.ekf.kf.P[:2, :2] = np.diag([0.01 ** 2, 0.02 ** 2])
        odo.ekf.kf.x[:2] = [3.0, 4.0]  # 5 m from take-off
        odo.t = 100.0
        return odo

    suite = SensorSuite.preset("full", attitude="complementary")
    odo = odometry(suite)
    assert odo.horizontal_sigma("ekf") == pytest.approx(0.02)
    assert odo.horizontal_sigma("ekf+scale") == pytest.approx(np.hypot(0.02, 0.03 * 5.0))
    b, w = suite.imu.gyro_bias_sigma, suite.imu.gyro_bias_walk
    heading = np.sqrt((b * 100.0) ** 2 + w ** 2 * 100.0 ** 3 / 3)  # 0.1 rad after 100 s at the default 1e-3 rad/s
    assert heading == pytest.approx(0.1, rel=0.01)
    assert odo.horizontal_sigma("ekf+drift") == pytest.approx(np.sqrt(0.02 ** 2 + (0.03 * 5) ** 2 + (heading * 5) ** 2))
    assert odo.horizontal_sigma() == odo.horizontal_sigma("ekf+drift")
    # the true attitude has no heading error
    true_att = odometry(replace(suite, attitude="true"))
    assert true_att.horizontal_sigma("ekf+drift") == pytest.approx(true_att.horizontal_sigma("ekf+scale"))
    # no drift: no scale error drawn and no gyro bias (missions' sensors.drift: false)
    still = odometry(replace(suite, flow=replace(suite.flow, scale_sigma=0.0),
                             imu=replace(suite.imu, gyro_bias_sigma=0.0, gyro_bias_walk=0.0)))
    assert still.horizontal_sigma("ekf+drift") == pytest.approx(0.02)
    with pytest.raises(ConfigError, match="sigma mode"):
        odo.horizontal_sigma("ekf+magic")


def test_a_margin_reaching_across_a_wall_vouches_only_for_what_both_sides_see():
    """Two rooms split by a one-cell wall (column 6), 1 m cells, sensor range 4 m. An agent believed at
    (row 3, col 4), 2 m from the far room, with a 2.5 m margin may truly be in the other room (the
    believed position is an estimate; drones also fly over mock-up walls): no cell of its own room that
    the far room's cells cannot see is vouched for. By hand: from column 7-8 the wall hides every cell of
    columns 0-5 (a straight wall with no gap), and from column 3-5 it hides every cell of 7-12, so the
    guaranteed footprint is empty; with a 1 m margin (the disk stays in the near room: columns 3-5,
    rows 2-4) it is the near room's cells all of that disk sees."""
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.ones((7, 13), bool)
    free[:, 6] = False
    occ = OccupancyMap.from_free(free, cell_size=1.0, name="two rooms")
    w = World(occ, WorldConfig(n_agents=1, sensor_range=4.0, node_spacing=1.0, sense_spacing=1.0,
                               utility_range=16.0, frontier_block=1), seed=0)
    w.reset(seed=0)
    of_cells = w._cache.footprint_list
    p = occ.cell_to_world(np.array([[3, 4]]))
    assert len(guaranteed_footprints(p, [2.5], of_cells, occ, 4.0)[0]) == 0
    near = guaranteed_footprints(p, [1.0], of_cells, occ, 4.0)[0]
    cols = np.asarray(near) % occ.cols
    assert len(near) > 0 and (cols < 6).all()
    # each claimed cell is seen from every free cell within 1 m (+ half a diagonal and one cell) of p
    for r in range(7):
        for c in range(13):
            if free[r, c] and np.hypot(r - 3, c - 4) <= 1.0 + np.sqrt(0.5) + 1.0:
                assert np.isin(near, of_cells(np.array([r * 13 + c]))[0]).all()


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_a_margin_that_shrinks_between_steps_still_never_false_clears(occ, seed):
    """The straight true path of a move runs from within the last arrival's margin to within this one's, so
    the points sensed on the way are only as sure as the larger of the two (found on the demo's campaign:
    seeds 2, 23 and 27 false-cleared with conservative clearing while the 3-sigma bound held at every
    arrival, where a drone's sigma had just fallen; before the fix this test false-cleared 7 to 14 cells on
    each of these seeds)."""
    # a drone's sigma falls as well as grows (the scale term of ekf+scale shrinks as it flies back toward its
    # take-off point); each true arrival lies just inside its step's margin
    margins = (3.0, 0.0)
    offsets = tuple(0.95 * m for m in margins)
    nominal, _ = _episode(occ, seed, margins, offsets, "nominal", steps=20)
    conservative, world = _episode(occ, seed, margins, offsets, "conservative", steps=20)
    assert max(nominal) > 0
    assert conservative == [0] * len(conservative)


def test_a_true_position_inside_a_thick_wall_senses_from_its_far_side_and_nothing_false_is_vouched_for():
    """Two rooms split by a wall 5 cells thick (columns 5-9), 1 m cells, sensor range 6 m. An agent believed at
    the centre of cell (3, 4) (the near room's last column) with a 4.1 m margin may truly stand over the wall
    at cell (3, 8) (the demo's drones fly over mock-up walls). The world senses from the nearest free cell of
    a point in a wall: for column 8 that is column 10, in the far room, 6 m from the believed point, which a
    disk of free cells widened by one cell misses. Found on the demo's campaign (seed 2, step 13: a drone 2.7 m off
    inside a 2.8 m thick wall, its guaranteed footprint disjoint from the true one). Expected by hand: from
    column 10 the wall hides every cell of columns 0-4, and from column 4 every cell of 10-14, so nothing
    can be vouched for."""
    from viper_sim.maps.occupancy import OccupancyMap

    free = np.ones((7, 15), bool)
    free[:, 5:10] = False
    occ = OccupancyMap.from_free(free, cell_size=1.0, name="thick wall")
    w = World(occ, WorldConfig(n_agents=1, sensor_range=6.0, node_spacing=1.0, sense_spacing=1.0,
                               utility_range=16.0, frontier_block=1), seed=0)
    w.reset(seed=0)
    c = w._cache
    of_cells = c.footprint_list
    believed, true = occ.cell_to_world(np.array([[3, 4], [3, 8]]))  # 4 m apart, the second over the wall
    sense = sense_cells(occ, c.nearest_free, true[None, :])[0]
    assert sense % occ.cols == 10  # the far room's first column is the nearest free cell of column 8
    sure = guaranteed_footprints(believed[None, :], [4.1], of_cells, occ, 6.0, nearest_free=c.nearest_free)[0]
    assert len(sure) == 0
    # the cells it may sense from: with the world's nearest free cells the far room's column 10 is one; the
    # free cells of the disk widened by one cell (reach 4.1 + 0.71 + 1 = 5.81 m < 6 m) miss it
    from viper_sim.pursuit.clearing import disk_cells
    assert sense in disk_cells(occ, believed, 4.1, c.nearest_free)
    assert sense not in disk_cells(occ, believed, 4.1)
    # where the disk holds no wall the exact rule vouches for at least what the widened one does (the extra
    # ring of cells only shrinks the intersection)
    inside = np.array([[2.5, 3.5]])
    exact = guaranteed_footprints(inside, [1.0], of_cells, occ, 6.0, nearest_free=c.nearest_free)[0]
    widened = guaranteed_footprints(inside, [1.0], of_cells, occ, 6.0)[0]
    assert len(widened) > 0 and np.isin(widened, exact).all()


def test_the_belief_search_plans_with_the_teams_last_margins(occ):
    """On a known map the belief world is the world: its preview of a move, sensing with the margins of the team's
    last step, gives what the world's own conservative step with those margins gives; a nominal preview (the
    planner before 2026-12-18) counts on more. Measured: the demo with a UWB fix and conservative clearing truly
    cleared 3 of 12 seeds with a planner blind to the margins, 12 of 12 with it (results/campaign_demo_uwb/)."""
    w = World(occ, WorldConfig(n_agents=2, known_map=True))
    w.reset(seed=0)
    w.step_to(w.agent_xy, margins=[2.0, 1.0])
    view = BeliefView(w)
    np.testing.assert_array_equal(view.margins, [2.0, 1.0])
    with pytest.raises(ValueError):
        view.margins[0] = 0.0  # read-only
    nb = w.graph.neighbors_lattice
    targets = np.array([int(next(x for x in nb[w.agent_nodes[i]] if x >= 0)) for i in range(2)])
    planned = view.belief_world().preview(targets)
    real = w.fork()
    real.step_to(w.layout.xy[targets], margins=[2.0, 1.0])
    assert planned["cleared_rate"] == pytest.approx(real.metrics["cleared_rate"])
    blind = view.belief_world()
    blind.plan_margins = None
    assert blind.preview(targets)["cleared_rate"] > planned["cleared_rate"]
    # after a nominal step the margins are zeros and the copy senses nominally
    w.step_to(w.agent_xy)
    assert not BeliefView(w).margins.any()


def test_the_guaranteed_footprint_is_the_intersection_over_the_disk_as_documented(occ):
    """On random points and margins of a dungeon (0.5-9 m: near walls, corners and across them)
    ``guaranteed_footprints`` returns exactly the intersection of the footprints of every cell the disk may
    sense from, within sensor range - margin - one cell of the point, as its docstring states (a reference
    written from the docstring)."""
    w = World(occ, WorldConfig(n_agents=2))
    w.reset(seed=0)
    c = w._cache
    rng = np.random.default_rng(4)
    free_xy = occ.cell_to_world(np.argwhere(occ.free))
    for _ in range(12):
        p = free_xy[rng.integers(len(free_xy))] + rng.uniform(-0.2, 0.2, 2)
        m = float(rng.uniform(0.5, 9.0))
        got = guaranteed_footprints(p[None, :], [m], c.footprint_list, occ, w.sensor_range,
                                    nearest_free=c.nearest_free)[0]
        from viper_sim.pursuit.clearing import disk_cells
        cells = disk_cells(occ, p, m, c.nearest_free)
        fps = c.footprint_list(cells)
        plain = np.flatnonzero(np.bincount(np.concatenate(fps), minlength=occ.rows * occ.cols) == len(fps))
        rc = np.stack(np.divmod(plain, occ.cols), axis=1)
        plain = plain[np.linalg.norm(occ.cell_to_world(rc) - p, axis=1) <= w.sensor_range - m - occ.cell_size]
        if m >= w.sensor_range - occ.cell_size:
            plain = plain[:0]
        np.testing.assert_array_equal(np.sort(got), np.sort(plain))

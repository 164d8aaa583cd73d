"""The mission schema by hand: every default as missions/README.md documents it, both ends of every numeric
field's range (accepted on the end, refused just past it in one sentence naming the dotted field), the rules
across fields and files (odd tiles, starts outside the map, in a wall, on one node, failures, the flow
fidelity's 3.5 m rangefinder ceiling, gains, MAVLink vehicles), ``--set`` overrides and their values."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.missions.spec import (
    MissionSpec,
    apply_overrides,
    check_mission,
    load_mission,
    parse_option_value,
    resolve_file,
)
from viper_sim.pursuit import World, WorldConfig
from viper_sim.typed_config import from_dict

REPO = Path(__file__).resolve().parents[1]


def _nest(path: str, value) -> dict:
    """``flight.altitude_m`` -> {"flight": {"altitude_m": value}}; ``evader.simulated[0].count`` -> a list."""
    head, _, rest = path.partition(".")
    if head.endswith("[0]"):
        return {head[:-3]: [_nest(rest, value)]}
    return {head: value} if not rest else {head: _nest(rest, value)}


def _spec(**over) -> MissionSpec:
    data: dict = {}
    for k, v in over.items():
        node = data
        parts = k.split("__")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return from_dict(MissionSpec, data, "m.yaml")


def test_defaults_are_the_documented_ones():
    s = MissionSpec()
    assert (s.name, s.description, s.seed, s.planner, s.failures) == ("mission", "", 0, "durham", ())
    assert (s.map.file, s.map.seed, s.map.tiles, s.map.islands, s.map.known, s.map.sensor_range_m) == (
        None, 0, 8, 1, False, None)
    assert (s.team.size, s.team.airframe, s.team.starts) == (3, "crazyflie2", None)
    assert (s.evader.speed_m_per_step, s.evader.simulated) == (None, ())
    f = s.flight
    assert (f.fidelity, f.arena_scale, f.altitude_m, f.altitude_step_m, f.wall_height_m) == ("ideal", 0.1, 0.3, 0.0,
                                                                                               0.5)
    assert (f.speed_mps, f.accel_mps2, f.acceptance_radius_m, f.step_timeout_s) == (0.5, 1.0, 0.05, 20.0)
    assert (f.controller, f.gains, f.floor, f.gust_std_mps, f.drag, f.ground_effect) == ("pid", None, "noise", 0.0,
                                                                                          False, False)
    assert (s.sensors.noise, s.sensors.drift, s.sensors.flow, s.sensors.attitude) == ("full", True, "analytic",
                                                                                      "complementary")
    assert (s.sensing.clearing, s.sensing.k_sigma, s.sensing.sigma) == ("nominal", 3.0, "ekf+scale")
    v = s.vehicles
    assert (v.kind, v.model, v.endpoints, v.mode, v.dry_run) == ("simulated", "kinematic", (), "offboard", False)
    assert (v.signing_key, v.gcs_port, v.port_base) == (None, None, 14540)
    assert (v.safety_margin_m, v.alt_min_m, v.alt_max_m, v.align, v.align_tolerance_m) == (0.1, 0.1, 2.0, "starts",
                                                                                           0.3)
    assert (v.geodetic_origin, v.origin_xy, v.origin_heading_deg, v.land_timeout_s, v.autopilot) == (
        None, None, 0.0, 30.0, "px4")
    assert (s.limits.max_length_m, s.limits.max_steps, s.limits.wall_time_s) == (None, 128, None)
    o = s.outputs
    assert (o.dir, o.plots, o.gif_2d, o.video_3d, o.video_frames, o.video_size) == ("out/mission", True, True, True,
                                                                                    40, (320, 240))
    sim = from_dict(MissionSpec, {"evader": {"simulated": [{}]}}, "m").evader.simulated[0]
    assert (sim.kind, sim.count, sim.speed_m_per_step) == ("worst_case", 1, 8.0)


# field, lowest, highest, lowest excluded, integer
RANGES = [
    ("seed", 0, 2**31 - 1, False, True), ("map.seed", 0, 2**31 - 1, False, True), ("map.tiles", 3, 40, False, True),
    ("map.islands", 0, 8, False, True), ("map.sensor_range_m", 0, 1000, True, False),
    ("team.size", 1, 16, False, True),
    ("evader.speed_m_per_step", 0, 1000, True, False), ("evader.simulated[0].count", 1, 100, False, True),
    ("evader.simulated[0].speed_m_per_step", 0, 1000, True, False),
    ("flight.arena_scale", 0, 10, True, False), ("flight.altitude_m", 0.1, 50, False, False),
    ("flight.altitude_step_m", 0, 10, False, False), ("flight.wall_height_m", 0.01, 50, False, False),
    ("flight.speed_mps", 0.05, 15, False, False), ("flight.accel_mps2", 0.1, 20, False, False),
    ("flight.acceptance_radius_m", 0.005, 5, False, False), ("flight.step_timeout_s", 1, 600, False, False),
    ("flight.gust_std_mps", 0, 20, False, False),
    ("sensing.k_sigma", 0, 100, False, False),
    ("vehicles.port_base", 1024, 65000, False, True), ("vehicles.gcs_port", 1024, 65535, False, True),
    ("vehicles.safety_margin_m", 0, 10, False, False), ("vehicles.alt_min_m", 0, 100, False, False),
    ("vehicles.alt_max_m", 0, 500, False, False), ("vehicles.align_tolerance_m", 0, 100, True, False),
    ("vehicles.origin_heading_deg", -360, 360, False, False), ("vehicles.land_timeout_s", 1, 600, False, False),
    ("limits.max_length_m", 0, 1e6, True, False), ("limits.max_steps", 1, 100_000, False, True),
    ("limits.wall_time_s", 0, 1e6, True, False),
    ("outputs.video_frames", 2, 400, False, True),
]


def _get(spec, path):
    value = spec
    for part in path.split("."):
        if part.endswith("[0]"):
            value = getattr(value, part[:-3])[0]
        else:
            value = getattr(value, part)
    return value


@pytest.mark.parametrize("path, lo, hi, lo_open, integer", RANGES, ids=[r[0] for r in RANGES])
def test_every_number_s_range_holds_at_both_ends(path, lo, hi, lo_open, integer):
    step = 1 if integer else max(1e-6, 1e-9 * abs(hi))
    inside_lo = lo + step if lo_open else lo
    for ok in (inside_lo, hi):
        assert _get(from_dict(MissionSpec, _nest(path, ok), "m.yaml"), path) == ok
    pattern = r"^m\.yaml: " + re.escape(path) + r" must be in [\[(]"
    for bad in ([lo] if lo_open else [lo - step]) + [hi + step]:
        with pytest.raises(ConfigError, match=pattern):
            from_dict(MissionSpec, _nest(path, bad), "m.yaml")


def test_a_video_size_s_range_holds_for_each_side():
    assert from_dict(MissionSpec, {"outputs": {"video_size": [32, 1920]}}, "m").outputs.video_size == (32, 1920)
    for bad in ([31, 240], [320, 1921]):
        with pytest.raises(ConfigError, match=r"outputs\.video_size must be in \[32, 1920\]"):
            from_dict(MissionSpec, {"outputs": {"video_size": bad}}, "m")


@pytest.mark.parametrize("data, words", [
    ({"team": {"size": 2.5}}, "team.size must be an integer"),
    ({"map": {"known": "yes"}}, "map.known must be true or false"),
    ({"flight": {"fidelity": "warp"}}, "flight.fidelity"),
    ({"sensing": {"clearing": "optimistic"}}, "sensing.clearing"),
    ({"sensing": {"sigma": "ekf+magic"}}, "sensing.sigma"),
    ({"evader": {"simulated": [{"kind": "teleporter"}]}}, "evader.simulated[0].kind"),
    ({"flight": {"wings": 2}}, "flight.wings is not a known setting"),
])
def test_wrong_types_and_choices_name_the_field(data, words):
    with pytest.raises(ConfigError) as e:
        from_dict(MissionSpec, data, "m.yaml")
    assert str(e.value).startswith("m.yaml: ") and words in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------- rules across fields


@pytest.fixture(scope="module")
def occ():
    return generate_dungeon(0, tiles=8, islands=1)


def _check(**over):
    return check_mission(_spec(**over), REPO, "m.yaml")


def test_generated_tiles_must_be_even():
    with pytest.raises(ConfigError, match=r"^m\.yaml: map\.tiles = 7 must be even"):
        _check(map__tiles=7)
    assert _check(map__tiles=6, map__islands=0).occ.shape == generate_dungeon(0, tiles=6, islands=0).shape
    # a generator that finds no map is one sentence naming its seed, tiles and islands
    with pytest.raises(ConfigError, match=r"^m\.yaml: map \(seed 0, tiles 6, islands 1\): generated:0: no dungeon"):
        _check(map__tiles=6)


def test_a_missing_map_file_names_it_and_where_it_looked(tmp_path):
    with pytest.raises(ConfigError, match=r"^m\.yaml: map\.file 'nope\.png' does not exist \(looked in the current "
                                          r"folder and "):
        check_mission(_spec(map__file="nope.png"), tmp_path, "m.yaml")


def test_failures_name_an_agent_of_the_team_and_a_trigger():
    assert len(_check(team__size=2, failures=[{"agent": 1, "at_step": 3}]).spec.failures) == 1
    with pytest.raises(ConfigError, match=r"failures\[1\]\.agent = 2 is not an agent of a team of 2 \(0\.\.1\)"):
        _check(team__size=2, failures=[{"agent": 0, "at_step": 1}, {"agent": 2, "at_step": 3}])
    with pytest.raises(ConfigError, match=r"failures\[0\] needs at_step, at_cleared or at_explored"):
        _check(team__size=2, failures=[{"agent": 0}])
    for trigger in ({"at_cleared": 0.5}, {"at_explored": 0.25}, {"at_step": 1}):
        _check(team__size=2, failures=[{"agent": 0, **trigger}])


def _free_xy(occ, k=0):
    layout = World(occ, WorldConfig(n_agents=1)).layout
    return layout, layout.xy[np.flatnonzero(layout.valid)]


def test_starts_snap_to_their_nearest_viewpoints(occ):
    layout, valid_xy = _free_xy(occ)
    a = valid_xy[0]
    # a free cell centre off the lattice, with one clearly nearest viewpoint (brute force over all of them)
    for rc in np.argwhere(occ.free)[::7]:
        p = occ.cell_to_world(rc)
        d = np.sort(np.linalg.norm(valid_xy - p, axis=1))
        if d[0] > 0.5 and d[1] - d[0] > 0.2 and np.linalg.norm(p - a) > 8:
            break
    else:
        pytest.fail("no free point off the lattice found")
    nearest = valid_xy[int(np.argmin(np.linalg.norm(valid_xy - p, axis=1)))]
    nodes = _check(team__size=2, team__starts=[a.tolist(), p.tolist()]).start_nodes
    assert layout.xy[nodes[0]].tolist() == a.tolist()
    assert layout.xy[nodes[1]].tolist() == nearest.tolist()
    assert nodes.dtype == np.int64


def test_starts_of_the_wrong_count_outside_the_map_in_a_wall_or_on_one_node_are_refused(occ):
    layout, valid_xy = _free_xy(occ)
    a = valid_xy[0].tolist()
    with pytest.raises(ConfigError, match=r"team\.starts has 1 positions but team\.size is 2"):
        _check(team__size=2, team__starts=[a])
    ox, oy = occ.origin
    cs = occ.cell_size
    for outside in ([ox - cs, oy], [ox, oy + occ.rows * cs], [ox + occ.cols * cs, oy], [ox, oy - cs]):
        with pytest.raises(ConfigError, match=r"team\.starts\[1\] = .* lies outside the map"):
            _check(team__size=2, team__starts=[a, outside])
    r, c = np.argwhere(~occ.free)[len(np.argwhere(~occ.free)) // 2]
    wall = occ.cell_to_world([r, c]).tolist()
    with pytest.raises(ConfigError, match=r"team\.starts\[0\] = .* lies in a wall of map"):
        _check(team__size=2, team__starts=[wall, a])
    near = list(a)   # the same point twice
    with pytest.raises(ConfigError, match=r"snap to the same viewpoint node; keep starts at least .* m apart"):
        _check(team__size=2, team__starts=[a, near])
    # the map's last row and column are inside it
    last = occ.cell_to_world([occ.rows - 1, occ.cols - 1]).tolist()
    if occ.free[occ.rows - 1, occ.cols - 1]:
        _check(team__size=2, team__starts=[a, last])
    else:
        with pytest.raises(ConfigError, match="lies in a wall"):
            _check(team__size=2, team__starts=[a, last])


def test_the_flow_fidelity_flies_under_its_rangefinder_s_3_5_m():
    # top drone at altitude_m + (size - 1) x altitude_step_m: 0.5 + 2 x 1.5 = 3.5 m is the ceiling itself
    _check(team__size=3, flight__fidelity="mujoco+flow", flight__altitude_m=0.5, flight__altitude_step_m=1.5)
    with pytest.raises(ConfigError, match=r"flight\.altitude_m \+ \(team\.size - 1\) x flight\.altitude_step_m = "
                                          r"3\.52 m is above the 3\.5 m"):
        _check(team__size=3, flight__fidelity="mujoco+flow", flight__altitude_m=0.52, flight__altitude_step_m=1.5)
    with pytest.raises(ConfigError, match="= 3.6 m is above"):
        _check(team__size=1, flight__fidelity="mujoco+flow", flight__altitude_m=3.6)
    # on the truth (mujoco) or teleporting there is no rangefinder to outfly
    _check(team__size=3, flight__fidelity="mujoco", flight__altitude_m=0.52, flight__altitude_step_m=1.5)
    _check(team__size=3, flight__fidelity="ideal", flight__altitude_m=10.0)


def test_flight_gains_must_exist_and_match_the_airframe_and_controller():
    with pytest.raises(ConfigError, match=r"^m\.yaml: flight\.gains 'no_such\.yaml' does not exist\."):
        _check(flight__fidelity="mujoco", flight__gains="no_such.yaml")
    with pytest.raises(ConfigError, match=r"is for x500/pid, not team\.airframe crazyflie2 with "
                                          r"flight\.controller pid"):
        _check(flight__fidelity="mujoco", flight__gains="controllers/x500_pid.yaml")
    with pytest.raises(ConfigError, match=r"is for crazyflie2/lee, not team\.airframe crazyflie2 with "
                                          r"flight\.controller pid"):
        _check(flight__fidelity="mujoco", flight__gains="controllers/crazyflie2_lee.yaml")
    assert _check(flight__fidelity="mujoco", flight__gains="controllers/crazyflie2_pid.yaml").gains is not None
    # a teleporting mission never reads the gains
    assert _check(flight__fidelity="ideal", flight__gains="no_such.yaml").gains is None
    assert _check(flight__fidelity="mujoco").gains is None


def test_mavlink_vehicles_rules():
    base = {"flight__fidelity": "mavlink", "team__size": 2}
    with pytest.raises(ConfigError, match=r"vehicles\.endpoints lists 1 endpoints but team\.size is 2; real "
                                          r"vehicles need one endpoint per agent"):
        _check(**base, vehicles__kind="real", vehicles__endpoints=["udpin:0.0.0.0:14550"])
    _check(**base, vehicles__kind="real", vehicles__endpoints=["udpin:0.0.0.0:14550", "udpin:0.0.0.0:14551"])
    # the altitude inside the safety band, ends included
    _check(**base, flight__altitude_m=0.3, vehicles__alt_min_m=0.3)
    _check(**base, flight__altitude_m=0.3, vehicles__alt_max_m=0.3)
    with pytest.raises(ConfigError, match=r"flight\.altitude_m = 0\.3 lies outside the vehicles' safety band "
                                          r"\[0\.31, 2\] m"):
        _check(**base, flight__altitude_m=0.3, vehicles__alt_min_m=0.31)
    with pytest.raises(ConfigError, match=r"safety band \[0\.1, 0\.29\] m"):
        _check(**base, flight__altitude_m=0.3, vehicles__alt_max_m=0.29)
    with pytest.raises(ConfigError, match=r"vehicles\.align: origin needs vehicles\.origin_xy"):
        _check(**base, vehicles__align="origin")
    _check(**base, vehicles__align="origin", vehicles__origin_xy=[1.0, 2.0])
    # not mavlink: none of it applies
    _check(team__size=2, vehicles__kind="real", vehicles__align="origin", flight__altitude_m=5.0)


def test_a_bad_planner_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"^m\.yaml: planner 'no-such-planner': "):
        _check(planner="no-such-planner")


# --------------------------------------------------------------------------- --set and files


def test_overrides_are_typed_applied_in_order_and_name_the_key():
    s = apply_overrides(MissionSpec(), {"team.size": 5, "flight.altitude_m": 1.25, "map.known": True}, "m.yaml")
    assert (s.team.size, s.flight.altitude_m, s.map.known) == (5, 1.25, True)
    assert MissionSpec().team.size == 3   # frozen: a new spec each time
    assert apply_overrides(MissionSpec(), {}, "m").team.size == 3
    with pytest.raises(ConfigError) as e:
        apply_overrides(MissionSpec(), {"team.size": 4, "limits.max_steps": 0}, "m.yaml")
    assert str(e.value) == "m.yaml: --set limits.max_steps=0: limits.max_steps must be in [1, 100000], got 0."
    with pytest.raises(ConfigError) as e:
        apply_overrides(MissionSpec(), {"team.bogus": "x"}, "m.yaml")
    assert str(e.value).startswith("m.yaml: --set team.bogus='x': team.bogus is not a known setting")


@pytest.mark.parametrize("raw, value", [("3", 3), ("0.5", 0.5), ("true", True), ("null", None), ("[1, 2]", [1, 2]),
                                        ("mujoco+flow", "mujoco+flow"), ("", ""), ("   ", ""),
                                        ("{a: 1}", {"a": 1})])
def test_set_values_are_read_as_yaml(raw, value):
    assert parse_option_value(raw) == value


def test_a_set_value_that_is_not_yaml_names_the_option():
    with pytest.raises(ConfigError, match=r"^--set '\[1,': the value is not valid YAML\.$"):
        parse_option_value("[1,")
    with pytest.raises(ConfigError, match=r"^vary team\.size '\{': the value is not valid YAML\.$"):
        parse_option_value("{", "vary team.size")


def test_load_mission_reads_a_file_and_applies_overrides_naming_the_file(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("name: mine\nteam: {size: 2}\nflight: {altitude_m: 0.4}\n")
    s = load_mission(p, {"team.size": 4})
    assert (s.name, s.team.size, s.flight.altitude_m) == ("mine", 4, 0.4)
    with pytest.raises(ConfigError, match=r"^mine\.yaml: --set team\.size=17: "):
        load_mission(p, {"team.size": 17})
    p.write_text("team: {size: 0}\n")
    with pytest.raises(ConfigError, match=r"^mine\.yaml: team\.size must be in \[1, 16\], got 0\.$"):
        load_mission(p)


def test_relative_files_are_looked_up_here_first_then_beside_the_mission(tmp_path, monkeypatch):
    here, beside = tmp_path / "here", tmp_path / "beside"
    here.mkdir()
    beside.mkdir()
    (beside / "only_beside.png").write_text("x")
    (beside / "both.png").write_text("x")
    (here / "both.png").write_text("x")
    monkeypatch.chdir(here)
    assert resolve_file("both.png", beside) == Path("both.png")
    assert resolve_file("only_beside.png", beside) == beside / "only_beside.png"
    assert resolve_file("neither.png", beside) == Path("neither.png")
    assert resolve_file(str(beside / "both.png"), here) == beside / "both.png"


def test_a_map_file_is_loaded_beside_the_mission_and_a_broken_one_is_one_sentence(tmp_path, monkeypatch):
    from viper_sim.maps.io import save_map

    free = np.zeros((30, 40), bool)
    free[1:-1, 1:-1] = True
    from viper_sim.maps.occupancy import OccupancyMap

    save_map(OccupancyMap.from_free(free, cell_size=0.4), tmp_path / "room.npy")
    monkeypatch.chdir(REPO)   # not where the map is: it is found beside the mission
    occ = check_mission(_spec(map__file="room.npy", team__size=1), tmp_path, "m.yaml").occ
    assert occ.shape == (30, 40) and int(occ.free.sum()) == 28 * 38
    (tmp_path / "bad.png").write_text("not a picture")
    with pytest.raises(ConfigError, match=r"^m\.yaml: map\.file 'bad\.png': ") as e:
        check_mission(_spec(map__file="bad.png"), tmp_path, "m.yaml")
    assert "\n" not in str(e.value)


# ---------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:37 (b1acd47), each checked against its mutant in the kept copy.

ANCHORS = [[0.0, 0.0, 0.1], [4.0, 0.0, 0.1], [4.0, 3.0, 0.1], [0.0, 3.0, 2.0]]


def test_a_bad_start_is_refused_naming_the_mission_file(occ):
    layout, valid_xy = _free_xy(occ)
    with pytest.raises(ConfigError, match=r"^m\.yaml: team\.starts has 1 positions but team\.size is 2\.$"):
        _check(team__size=2, team__starts=[valid_xy[0].tolist()])


def test_anchors_with_the_uwb_fix_are_accepted_and_checked_under_their_field_name():
    assert _check(sensors__position_fix="uwb", sensors__uwb_anchors=ANCHORS).spec.sensors.position_fix == "uwb"
    flat = [[0.0, 0.0, 1.0], [4.0, 0.0, 1.0], [4.0, 3.0, 1.0], [0.0, 3.0, 1.0]]
    with pytest.raises(ConfigError, match=r"^m\.yaml: sensors\.uwb_anchors all lie in one plane"):
        _check(sensors__position_fix="uwb", sensors__uwb_anchors=flat)

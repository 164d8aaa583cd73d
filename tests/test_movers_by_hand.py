"""The flying mover by hand, on a stand-in simulation and flight loop (no MuJoCo): what an arrival reports
(true and believed positions divided back into map metres, the believed sigma in map metres in the mode
``sensing.sigma`` names), where a move sends each drone (map x arena scale at its own altitude; a lost drone
hovers where it believes it is), and how a flight ends (arrived, the first crash since the move began with its
sentence, a timeout strictly past ``flight.step_timeout_s`` naming the late drones), trajectory samples at
10 Hz, the controller reset once, and the mover chosen per fidelity."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from viper_sim.episode.runner import IdealMover
from viper_sim.errors import ConfigError
from viper_sim.missions import movers as mv
from viper_sim.missions.spec import MissionSpec
from viper_sim.sim.arena_frame import ArenaFrame
from viper_sim.typed_config import from_dict

SCALE = 0.25


def _spec(**flight):
    return from_dict(MissionSpec, {"team": {"size": 2}, "flight": {"fidelity": "mujoco", "arena_scale": SCALE,
                                                                  "altitude_m": 0.4, "altitude_step_m": 0.2,
                                                                  **flight},
                                   "sensing": {"sigma": "ekf"}}, "m")


class FakeSim:
    def __init__(self, true_arena):
        self.pos = np.asarray(true_arena, float)
        self.n = len(self.pos)
        self.time = 0.0
        self.crash_events = []
        self.data = SimpleNamespace(qpos=np.zeros(3))

    def truth(self):
        return SimpleNamespace(position=self.pos.copy())


class FakeOdometry:
    def __init__(self, sigma):
        self.sigma, self.modes = sigma, []

    def horizontal_sigma(self, mode):
        self.modes.append(mode)
        return self.sigma


class FakeEstimator:
    def __init__(self, believed_arena, sigmas):
        self.pos = np.asarray(believed_arena, float)
        self.odo = [FakeOdometry(s) for s in sigmas]
        self.closed = 0

    def state(self, i):
        return SimpleNamespace(position=self.pos[i].copy())

    def odometry(self, i):
        return self.odo[i]

    def close(self):
        self.closed += 1


class FakeFollower:
    made = []

    def __init__(self, waypoints, *, speed, accel, acceptance_radius, yaw_mode):
        self.waypoints = [np.asarray(w) for w in waypoints]
        self.kw = dict(speed=speed, accel=accel, acceptance_radius=acceptance_radius, yaw_mode=yaw_mode)
        self.done = np.zeros(len(waypoints), bool)
        FakeFollower.made.append(self)


class FakeFlight:
    """Each run of ``chunk`` seconds advances the clock; ``script(k, sim, follower)`` changes the world."""

    def __init__(self, sim, script):
        self.sim, self.script, self.runs = sim, script, []

    def run(self, chunk, follower, reset_controller):
        self.runs.append((chunk, reset_controller))
        k = len(self.runs)
        n_samples = int(round(chunk * 100))
        t = self.sim.time + 0.01 * np.arange(1, n_samples + 1)
        self.sim.time += chunk
        self.script(k, self.sim, follower)
        pos = np.repeat(self.sim.pos[None], n_samples, 0)
        return SimpleNamespace(t=t, position=pos, flown_position=pos + 0.001)


def _mover(monkeypatch, true_arena, believed_arena=None, sigmas=None, script=None, **flight):
    monkeypatch.setattr(mv, "WaypointFollower", FakeFollower)
    FakeFollower.made = []
    spec = _spec(**flight)
    m = mv.FlightMover(SimpleNamespace(spec=spec, occ=None, gains=None), seed=3,
                       on_estimate=believed_arena is not None)
    m.frame = ArenaFrame(SCALE)
    m.sim = FakeSim(true_arena)
    m.estimator = None if believed_arena is None else FakeEstimator(believed_arena, sigmas)
    m.altitudes = spec.flight.altitude_m + spec.flight.altitude_step_m * np.arange(2)
    m._first = True

    def arrive_at_chunk_2(k, sim, follower):
        if k == 2:
            follower.done[:] = True

    m.flight = FakeFlight(m.sim, script or arrive_at_chunk_2)
    return m


TRUE = [[1.0, 2.0, 0.4], [3.0, 0.5, 0.6]]
BELIEVED = [[1.1, 1.9, 0.45], [3.0, 0.75, 0.6]]


def test_an_arrival_is_in_map_metres_with_the_sigma_in_map_metres(monkeypatch):
    m = _mover(monkeypatch, TRUE, BELIEVED, sigmas=[0.05, 0.02])
    a = m._arrival(1.5)
    assert a.true_xy == pytest.approx(np.array([[4.0, 8.0], [12.0, 2.0]]))
    assert a.believed_xy == pytest.approx(np.array([[4.4, 7.6], [12.0, 3.0]]))
    assert a.believed_sigma == pytest.approx([0.2, 0.08])
    assert a.flight_s == 1.5 and a.end is None and a.detail == ""
    assert m.estimator.odo[0].modes == ["ekf"] and m.estimator.odo[1].modes == ["ekf"]   # sensing.sigma's mode


def test_on_the_truth_believed_is_true_and_there_is_no_sigma(monkeypatch):
    m = _mover(monkeypatch, TRUE)
    a = m._arrival(0.0)
    assert a.believed_xy.tolist() == a.true_xy.tolist() and a.believed_sigma is None
    assert m.name == "mujoco" and m.teleports is False


def test_a_move_flies_to_the_targets_scaled_at_each_drone_s_altitude(monkeypatch):
    m = _mover(monkeypatch, TRUE, speed_mps=0.7, accel_mps2=1.5, acceptance_radius_m=0.03)
    a = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    (f,) = FakeFollower.made
    assert np.stack(f.waypoints) == pytest.approx(np.array([[[1.0, 2.0, 0.4]], [[2.5, -0.5, 0.6]]]))
    assert f.kw == {"speed": 0.7, "accel": 1.5, "acceptance_radius": 0.03, "yaw_mode": "fixed"}
    assert a.end is None and a.flight_s == pytest.approx(2 * mv.FLIGHT_CHUNK_S)
    assert m.flight.runs == [(mv.FLIGHT_CHUNK_S, True), (mv.FLIGHT_CHUNK_S, False)]   # the controller reset once
    m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert all(reset is False for _, reset in m.flight.runs[2:])


def test_a_lost_drone_hovers_where_it_believes_it_is(monkeypatch):
    m = _mover(monkeypatch, TRUE, BELIEVED, sigmas=[0.1, 0.1])
    m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.array([False, True]))
    (f,) = FakeFollower.made
    assert f.waypoints[0] == pytest.approx(np.array([[1.0, 2.0, 0.4]]))
    assert f.waypoints[1].tolist() == [BELIEVED[1]]


def test_trajectories_are_sampled_at_10_hz_in_arena_metres(monkeypatch):
    m = _mover(monkeypatch, TRUE, BELIEVED, sigmas=[0.1, 0.1])
    m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    # two chunks of 0.2 s logged at 100 Hz: samples 0 and 10 of each, at 0.01, 0.11, 0.21, 0.31 s
    assert m.traj_t == pytest.approx([0.01, 0.11, 0.21, 0.31])
    assert m.traj_true[0].tolist() == TRUE and m.traj_believed[0] == pytest.approx(np.asarray(TRUE) + 0.001)


def test_the_first_crash_since_the_move_began_ends_it_with_its_sentence(monkeypatch):
    old = SimpleNamespace(drone=1, other="wall", time=0.05, position=[0.0, 0.0, 0.3])

    def crash(k, sim, follower):
        if k == 2:
            sim.crash_events.append(SimpleNamespace(drone=0, other="drone1", time=0.37,
                                                    position=[1.25, -0.5, 0.4]))
            sim.crash_events.append(SimpleNamespace(drone=1, other="drone0", time=0.37, position=[0, 0, 0]))

    m = _mover(monkeypatch, TRUE, script=crash)
    m.sim.crash_events.append(old)   # before this move: not its crash
    a = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert a.end == "crash"
    assert a.detail == "drone 0 hit drone1 at t = 0.37 s during the decision step, map (5.0, -2.0) m"
    assert a.flight_s == pytest.approx(0.4)
    assert [e.drone for e in m.crash_events] == [0, 1]   # the move's crashes, not the old one


def test_a_timeout_is_strictly_past_the_step_timeout_and_names_the_late_drones(monkeypatch):
    def one_arrives(k, sim, follower):
        follower.done[0] = True

    m = _mover(monkeypatch, TRUE, script=one_arrives, step_timeout_s=1.0)
    a = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert a.end == "timeout"
    assert a.detail == ("drones [1] did not reach their viewpoints within flight.step_timeout_s = 1 s during the "
                        "decision step")
    # 0.2 s chunks: at 1.0 s (not past the limit) it flies one chunk more and gives up at 1.2 s
    assert len(m.flight.runs) == 6 and a.flight_s == pytest.approx(1.2)


def test_arriving_on_the_last_chunk_before_the_timeout_is_no_timeout(monkeypatch):
    def late(k, sim, follower):
        if k == 6:
            follower.done[:] = True

    m = _mover(monkeypatch, TRUE, script=late, step_timeout_s=1.0)
    a = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert a.end is None and a.flight_s == pytest.approx(1.2)


def test_close_closes_the_estimator_once(monkeypatch):
    m = _mover(monkeypatch, TRUE, BELIEVED, sigmas=[0.1, 0.1])
    est = m.estimator
    m.close()
    m.close()
    assert est.closed == 1 and m.estimator is None
    assert m.name == "mujoco+flow" and m.sim_time == pytest.approx(0.0)
    fresh = mv.FlightMover(SimpleNamespace(spec=_spec(), occ=None, gains=None), seed=0, on_estimate=False)
    assert fresh.sim_time == 0.0 and fresh.traj_t == [] and fresh.crash_events == []
    assert fresh.timings == {"physics": 0.0, "estimation": 0.0, "rendering": 0.0}


def test_the_estimator_s_time_is_counted_as_estimation():
    calls = []

    class Source:
        def state(self, i):
            return f"state {i}"

        def reset(self, sim):
            calls.append(("reset", sim))

        def step(self, sim):
            calls.append(("step", sim))

    timings = {"estimation": 1.0}
    s = mv._TimedSource(Source(), timings)
    assert s.state(2) == "state 2"
    s.reset("sim")
    s.step("sim")
    assert calls == [("reset", "sim"), ("step", "sim")] and timings["estimation"] >= 1.0


def test_the_mover_of_each_fidelity():
    ideal = mv.make_mover(SimpleNamespace(spec=from_dict(MissionSpec, {}, "m")), 0)
    assert isinstance(ideal, IdealMover)
    for fid, name, est in (("mujoco", "mujoco", False), ("mujoco+flow", "mujoco+flow", True)):
        spec = from_dict(MissionSpec, {"flight": {"fidelity": fid}}, "m")
        m = mv.make_mover(SimpleNamespace(spec=spec, occ=None, gains=None), 4)
        assert isinstance(m, mv.FlightMover) and m.name == name and m.on_estimate is est and m.seed == 4
        assert m.sim is None   # nothing flies before start()
    bad = SimpleNamespace(spec=SimpleNamespace(flight=SimpleNamespace(fidelity="warp")))
    with pytest.raises(ConfigError, match=r"^flight\.fidelity 'warp': expected ideal, mujoco, mujoco\+flow, "
                                          r"mavlink, betaflight or betaflight\+flow\.$"):
        mv.make_mover(bad, 0)


def test_start_builds_the_flight_over_the_start_nodes_at_each_altitude(monkeypatch):
    import viper_sim.control.flight_stack as fs

    got = {}

    def fake_stack(occ, n, starts, **kw):
        got.update(occ=occ, n=n, starts=np.asarray(starts), **kw)
        sim = FakeSim(starts)
        return SimpleNamespace(scene="scene", sim=sim, flight=FakeFlight(sim, arrive), estimator=None)

    def arrive(k, sim, follower):
        follower.done[:] = True

    monkeypatch.setattr(fs, "build_flight_stack", fake_stack)
    monkeypatch.setattr(mv, "WaypointFollower", FakeFollower)
    FakeFollower.made = []
    spec = _spec(wall_height_m=0.8, floor="low", gust_std_mps=0.5, drag=True, controller="lee")
    occ = object()
    m = mv.FlightMover(SimpleNamespace(spec=spec, occ=occ, gains="G"), seed=9, on_estimate=False)
    a = m.start(np.array([[4.0, 8.0], [12.0, 2.0]]))
    assert got["occ"] is occ and got["n"] == 2
    # map x arena_scale in x, y; drone i at altitude_m + i x altitude_step_m
    assert got["starts"] == pytest.approx(np.array([[1.0, 2.0, 0.4], [3.0, 0.5, 0.6]]))
    assert m.altitudes == pytest.approx([0.4, 0.6])
    assert got["frame"].arena_scale == SCALE and got["airframe"] == "crazyflie2"
    assert (got["wall_height"], got["floor_texture"], got["texture_seed"]) == (0.8, "low", 9)
    assert got["hover"] is True and got["controller"] == "lee" and got["gains"] == "G"
    assert got["estimator"] is None   # on the truth: no estimator
    p = got["physics"]
    assert (p.drag, p.ground_effect, p.gust_std, p.seed) == (True, False, 0.5, 9)
    # the start hover holds the starts until all are there; the arrival is the start, in map metres
    (f,) = FakeFollower.made
    assert np.stack(f.waypoints)[:, 0] == pytest.approx(got["starts"])
    assert a.end is None and a.true_xy == pytest.approx(np.array([[4.0, 8.0], [12.0, 2.0]]))
    import viper_sim.estimation.estimator_source as es

    made = []
    monkeypatch.setattr(es, "EstimatorSource", lambda sim, drones, suite, seed, texture_quality: made.append(
        (sim, drones, seed, texture_quality)) or "est")
    for floor, quality in (("low", 0.05), ("noise", 1.0)):
        spec = _spec(floor=floor)
        flow = mv.FlightMover(SimpleNamespace(spec=spec, occ=occ, gains=None), seed=9, on_estimate=True)
        flow.start(np.array([[4.0, 8.0], [12.0, 2.0]]))
        assert got["estimator"]("sim") == "est"
        # every drone on its own estimator, seeded by the mission; a low-texture floor degrades the flow
        assert made[-1] == ("sim", [0, 1], 9, quality)


# --- the MAVLink rules, the clock label and the path lines (fifth session, issue 27 mutation survivors) -----


def _mavlink_spec(vehicles=None, **flight):
    return from_dict(MissionSpec, {"team": {"size": 2}, "flight": {"fidelity": "mavlink", **flight},
                                   "vehicles": vehicles or {}}, "m")


def test_mavlink_is_available_in_this_install_only_with_all_four_modules(monkeypatch):
    import importlib.util

    assert mv.mavlink_available() is True  # vehicle, handoff, arena and safety are all in viper_sim/mavlink
    real = importlib.util.find_spec
    for missing in ("vehicle", "handoff", "arena", "safety"):
        monkeypatch.setattr(importlib.util, "find_spec",
                            lambda name, *a, _m=missing: None if name == f"viper_sim.mavlink.{_m}" else real(name, *a))
        assert mv.mavlink_available() is False, missing
    monkeypatch.setattr(importlib.util, "find_spec", real)
    assert mv.mavlink_available() is True


def test_check_mavlink_refuses_each_rule_in_one_sentence(monkeypatch):
    mv.check_mavlink(_mavlink_spec(), "m")  # simulated vehicles, 0.3 m inside the default band [0.1, 2]
    mv.check_mavlink(_mavlink_spec({"kind": "real", "endpoints": ["udpin:0.0.0.0:14550", "udpin:0.0.0.0:14551"]}),
                     "m")  # one endpoint per agent
    with pytest.raises(ConfigError) as e:
        mv.check_mavlink(_mavlink_spec({"kind": "real", "endpoints": ["udpin:0.0.0.0:14550"]}), "m")
    assert str(e.value) == ("m: vehicles.endpoints lists 1 endpoints but team.size is 2; real vehicles need one "
                            "endpoint per agent.")
    with pytest.raises(ConfigError) as e:
        mv.check_mavlink(_mavlink_spec({"kind": "real", "endpoints": ["a", "b", "c"]}), "here")
    assert str(e.value).startswith("here: vehicles.endpoints lists 3 endpoints but team.size is 2;")
    # the band's ends belong to it
    mv.check_mavlink(_mavlink_spec({"alt_min_m": 0.5, "alt_max_m": 1.5}, altitude_m=0.5), "m")
    mv.check_mavlink(_mavlink_spec({"alt_min_m": 0.5, "alt_max_m": 1.5}, altitude_m=1.5), "m")
    for alt in (0.49, 1.51):
        with pytest.raises(ConfigError) as e:
            mv.check_mavlink(_mavlink_spec({"alt_min_m": 0.5, "alt_max_m": 1.5}, altitude_m=alt), "m")
        assert str(e.value) == f"m: flight.altitude_m = {alt:g} lies outside the vehicles' safety band [0.5, 1.5] m."
    with pytest.raises(ConfigError) as e:
        mv.check_mavlink(_mavlink_spec({"align": "origin"}), "m")
    assert str(e.value) == ("m: vehicles.align: origin needs vehicles.origin_xy, the motion-capture frame's origin as "
                            "[x, y] map metres.")
    mv.check_mavlink(_mavlink_spec({"align": "origin", "origin_xy": [0.0, 0.0]}), "m")
    mv.check_mavlink(_mavlink_spec({"align": "vehicles"}), "m")  # only the origin alignment needs the origin
    monkeypatch.setattr(mv, "mavlink_available", lambda: False)
    with pytest.raises(ConfigError) as e:
        mv.check_mavlink(_mavlink_spec(), "m")
    assert str(e.value) == ("m: flight.fidelity mavlink needs viper_sim.mavlink (vehicle, handoff, arena, safety), "
                            "not available in this install.")


def test_the_clock_label_is_black_text_on_a_white_box_in_the_top_left_corner():
    from PIL import Image, ImageDraw, ImageFont

    frame = np.full((64, 160, 3), 40, np.uint8)
    out = mv.FlightMover._clock(frame, 12.34)
    assert out.shape == frame.shape and out.dtype == np.uint8
    assert (frame == 40).all()  # the frame given is not drawn on
    # the label as documented, drawn here independently: "t = " then the time in 6 characters with one decimal
    text = "t =   12.3 s (simulated)"
    font = ImageFont.load_default(size=10)  # max(10, 64 // 16)
    pic = Image.fromarray(np.full((64, 160, 3), 40, np.uint8))
    d = ImageDraw.Draw(pic)
    right = int(d.textlength(text, font=font)) + 8
    d.rectangle([0, 0, right, 16], fill=(255, 255, 255))
    d.text((4, 2), text, fill=(0, 0, 0), font=font)
    assert np.array_equal(out, np.asarray(pic))
    assert out[0, 0].tolist() == [255, 255, 255] and out[16, 0].tolist() == [255, 255, 255]
    assert right < 160 and (out[17:] == 40).all() and (out[:, right + 1:] == 40).all()  # untouched outside the box
    assert (out[:17, 4:right] < 64).sum() > 100  # the text is black (anti-aliased)
    # a taller frame gets a larger font: a 320-row frame, 20 px (320 // 16)
    big = mv.FlightMover._clock(np.zeros((320, 400, 3), np.uint8), 0.0)
    assert (big[26, 0] == 255).all() and (big[27, 0] == 0).all()  # the box is font size + 6 = 26 rows tall


def _paths_mover(times, points):
    m = mv.FlightMover(SimpleNamespace(spec=_spec(), occ=None, gains=None), seed=0, on_estimate=False)
    m.traj_t = list(times)
    m.traj_true = [np.asarray(p, float) for p in points]
    return m


def test_each_drones_path_up_to_the_frame_time_is_drawn_as_capsules_in_its_colour():
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    # two drones, five samples 0.1 s apart: drone 0 along x, drone 1 along y
    times = [0.0, 0.1, 0.2, 0.3, 0.4]
    points = [[[k, 0.0, 1.0], [0.0, 2 * k, 0.5]] for k in range(5)]
    colours = [np.array([1.0, 0.0, 0.0, 1.0], np.float32), np.array([0.0, 0.0, 1.0, 1.0], np.float32)]
    m = _paths_mover(times, points)
    scn = mujoco.MjvScene(model, maxgeom=50)
    m._draw_paths(scn, 0.25, colours, 0.05)  # samples 0, 1, 2 (t <= 0.25): two segments per drone
    assert scn.ngeom == 4
    segments = [((0, 0, 1), (1, 0, 1)), ((1, 0, 1), (2, 0, 1)), ((0, 0, 0.5), (0, 2, 0.5)), ((0, 2, 0.5), (0, 4, 0.5))]
    for g, (a, b), colour in zip(scn.geoms, segments, [colours[0]] * 2 + [colours[1]] * 2):
        a, b = np.array(a, float), np.array(b, float)
        assert g.type == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert np.allclose(g.pos, (a + b) / 2)  # a capsule from a to b: centred between them,
        assert g.size[0] == pytest.approx(0.05) and g.size[2] == pytest.approx(np.linalg.norm(b - a) / 2)  # half long
        assert np.allclose(g.rgba, colour) and g.emission == 1.0 and g.specular == 0.0
    # a frame time exactly on a sample includes it
    scn = mujoco.MjvScene(model, maxgeom=50)
    m._draw_paths(scn, 0.4, colours, 0.05)
    assert scn.ngeom == 8
    # at most max_points samples per drone, spread evenly over the path so far: 0 and 4 with two
    scn = mujoco.MjvScene(model, maxgeom=50)
    m._draw_paths(scn, 0.4, colours, 0.05, max_points=2)
    assert scn.ngeom == 2 and np.allclose(scn.geoms[0].pos, [2.0, 0.0, 1.0]) and scn.geoms[0].size[2] == 2.0
    scn = mujoco.MjvScene(model, maxgeom=50)
    m._draw_paths(scn, 0.4, colours, 0.05, max_points=3)  # 0, 2, 4
    assert scn.ngeom == 4 and np.allclose(scn.geoms[1].pos, [3.0, 0.0, 1.0])
    # fewer than two samples so far: no line
    for t in (0.05, -1.0):
        scn = mujoco.MjvScene(model, maxgeom=50)
        m._draw_paths(scn, t, colours, 0.05)
        assert scn.ngeom == 0
    scn = mujoco.MjvScene(model, maxgeom=50)
    m._draw_paths(scn, 0.1, colours, 0.05)  # samples 0 and 1: one segment each
    assert scn.ngeom == 2
    # a full scene takes no more geoms
    scn = mujoco.MjvScene(model, maxgeom=3)
    m._draw_paths(scn, 0.4, colours, 0.05)
    assert scn.ngeom == 3


def test_the_flight_video_renders_the_frames_picked_evenly_at_the_size_asked():
    from viper_sim.maps.occupancy import OccupancyMap
    from viper_sim.sim.scene import build_scene

    free = np.ones((10, 10), bool)
    occ = OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2))
    scene = build_scene(occ, 1, starts=[[1.0, 1.0, 0.5]], wall_height=0.35)
    m = mv.FlightMover(SimpleNamespace(spec=_spec(), occ=occ, gains=None), seed=0, on_estimate=False)
    assert m.render_video(4, (64, 48)) == []  # nothing flown yet: no frames
    m.scene, m.frame, m.sim = scene, ArenaFrame(1.0), SimpleNamespace(n=1)
    qpos = scene.data.qpos.copy()
    m.video_qpos = [qpos.copy() for _ in range(5)]
    m.video_t = [0.0, 0.2, 0.4, 0.6, 0.8]
    m.traj_t = [0.0, 0.1, 0.2]
    m.traj_true = [np.array([[1.0, 1.0, 0.5]]), np.array([[1.2, 1.0, 0.5]]), np.array([[1.4, 1.0, 0.5]])]
    before = m.timings["rendering"]
    frames = m.render_video(3, (64, 48))  # five snapshots, three frames: 0, 2, 4
    assert len(frames) == 3 and all(f.shape == (48, 64, 3) and f.dtype == np.uint8 for f in frames)
    assert m.timings["rendering"] > before
    # each frame carries its own clock label: frames 0.0 s and 0.8 s differ in the label's box only
    assert not np.array_equal(frames[0][:16], frames[2][:16])
    assert len(m.render_video(10, (64, 48))) == 5  # more frames asked than snapshots: each snapshot once


def test_the_mavlink_and_betaflight_movers_get_the_mission_the_seed_and_their_options(monkeypatch):
    import viper_sim.mavlink.betaflight_mover as bm
    import viper_sim.mavlink.mover as mm

    made = []
    monkeypatch.setattr(mm, "MavlinkMover", lambda checked, seed, tlog_dir: made.append((checked, seed, tlog_dir)))
    monkeypatch.setattr(bm, "BetaflightMover", lambda checked, seed, on_estimate: made.append((checked, seed,
                                                                                             on_estimate)))
    for fid in ("mavlink", "betaflight", "betaflight+flow"):
        checked = SimpleNamespace(spec=SimpleNamespace(flight=SimpleNamespace(fidelity=fid)))
        mv.make_mover(checked, 7, tlog_dir="logs")
        assert made[-1] == ((checked, 7, "logs") if fid == "mavlink" else (checked, 7, fid == "betaflight+flow"))


def test_the_clock_box_fits_the_label_in_the_frames_own_font_size():
    from PIL import Image, ImageDraw, ImageFont

    big = mv.FlightMover._clock(np.zeros((320, 600, 3), np.uint8), 0.0)
    d = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    right = int(d.textlength("t =    0.0 s (simulated)", font=ImageFont.load_default(size=20))) + 8
    assert (big[26, right] == 255).all() and (big[26, right + 1] == 0).all()


# --- the sixth session (issue 27: movers.py's survivors at its tool run): the video's snapshots, the estimator
# built from the mission's sensors and anchors, the controller reset from the start, a crash's flight time in a
# later move, and the overview camera and drone markers of the flight video (on a recording stand-in renderer)


def test_a_recorded_flight_keeps_one_snapshot_and_its_time_per_chunk(monkeypatch):
    def every_second_chunk(k, sim, follower):
        follower.done[:] = k % 2 == 0

    m = _mover(monkeypatch, TRUE, script=every_second_chunk)
    m.record_video = True
    for _ in range(2):   # each move arrives after two 0.2 s chunks; the clock is the simulation's, not the move's
        m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert len(m.video_qpos) == 4 and m.video_t == pytest.approx([0.2, 0.4, 0.6, 0.8])
    assert all(q.shape == m.sim.data.qpos.shape for q in m.video_qpos)
    unrecorded = _mover(monkeypatch, TRUE)
    unrecorded.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert unrecorded.video_qpos == [] and unrecorded.video_t == []


def test_a_crash_in_a_later_move_counts_only_that_move_s_flight_time(monkeypatch):
    def script(k, sim, follower):
        if k == 2:
            follower.done[:] = True   # the first move arrives at 0.4 s
        if k == 3:   # the second move's first chunk: a crash
            sim.crash_events.append(SimpleNamespace(drone=1, other="wall", time=0.55, position=[2.5, 0.0, 0.6]))

    m = _mover(monkeypatch, TRUE, script=script)
    first = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    second = m.move(np.array([[4.0, 8.0], [10.0, -2.0]]), np.zeros(2, bool))
    assert first.flight_s == pytest.approx(0.4) and first.end is None
    assert second.end == "crash" and second.flight_s == pytest.approx(0.2)
    assert second.detail.startswith("drone 1 hit wall at t = 0.55 s during the decision step, map (10.0, 0.0) m")


def _started(monkeypatch, spec, on_estimate):
    import viper_sim.control.flight_stack as fs

    got = {}

    def fake_stack(occ, n, starts, **kw):
        got.update(kw)
        sim = FakeSim(starts)
        got["flight"] = FakeFlight(sim, arrive)
        return SimpleNamespace(scene="scene", sim=sim, flight=got["flight"], estimator=None)

    def arrive(k, sim, follower):
        follower.done[:] = True

    monkeypatch.setattr(fs, "build_flight_stack", fake_stack)
    monkeypatch.setattr(mv, "WaypointFollower", FakeFollower)
    occ = SimpleNamespace(size_m=(8.0, 4.0))
    m = mv.FlightMover(SimpleNamespace(spec=spec, occ=occ, gains=None), seed=4, on_estimate=on_estimate)
    m.start(np.array([[4.0, 8.0], [12.0, 2.0]]))
    return m, got


def test_the_start_hover_resets_the_controller_on_its_first_chunk(monkeypatch):
    m, got = _started(monkeypatch, _spec(), on_estimate=False)
    assert got["flight"].runs == [(mv.FLIGHT_CHUNK_S, True)]
    m.move(np.array([[4.0, 8.0], [12.0, 2.0]]), np.zeros(2, bool))
    assert got["flight"].runs[1:] == [(mv.FLIGHT_CHUNK_S, False)]


def test_the_flow_estimator_gets_the_mission_s_sensor_suite_and_its_uwb_anchors(monkeypatch):
    import viper_sim.estimation.estimator_source as es
    from viper_sim.estimation.odometry import SensorSuite, sensor_suite

    made = []
    monkeypatch.setattr(es, "EstimatorSource", lambda sim, drones, suite, **kw: made.append((suite, kw)) or "est")
    anchors = [[0.0, 0.0, 0.1], [2.0, 0.0, 2.0], [0.0, 1.0, 0.1], [2.0, 1.0, 2.0]]
    spec = from_dict(MissionSpec, {"team": {"size": 2},
                                   "flight": {"fidelity": "mujoco+flow", "arena_scale": SCALE},
                                   "sensors": {"noise": "off", "drift": False, "position_fix": "uwb",
                                               "uwb_anchors": anchors}}, "m")
    m, got = _started(monkeypatch, spec, on_estimate=True)
    assert got["estimator"]("sim") == "est"
    suite, kw = made[-1]
    assert isinstance(suite, SensorSuite) and suite == sensor_suite(spec.sensors) and suite != SensorSuite()
    assert np.array_equal(kw["anchors"], np.asarray(anchors)) and kw["seed"] == 4
    # no position fix: no anchors handed on
    spec = from_dict(MissionSpec, {"team": {"size": 2}, "flight": {"fidelity": "mujoco+flow", "arena_scale": SCALE}},
                     "m")
    m, got = _started(monkeypatch, spec, on_estimate=True)
    got["estimator"]("sim")
    assert "anchors" not in made[-1][1]


class RecordingRenderer:
    """Stands in for mujoco.Renderer: the scene starts empty each frame; records the camera and the geoms."""

    made = []

    def __init__(self, model, height, width):
        import mujoco

        self.scene = mujoco.MjvScene(model, maxgeom=40)
        self.size = (height, width)
        self.cameras, self.frames = [], []
        RecordingRenderer.made.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update_scene(self, data, camera=None, scene_option=None):
        self.scene.ngeom = 0
        self.cameras.append((np.array(camera.lookat), camera.distance, camera.elevation, camera.azimuth))

    def render(self):
        g = [self.scene.geoms[k] for k in range(self.scene.ngeom)]
        self.frames.append([(int(x.type), np.array(x.size), np.array(x.rgba), float(x.emission)) for x in g])
        return np.zeros(self.size + (3,), np.uint8)


def test_the_flight_video_looks_down_on_the_map_s_middle_and_marks_each_drone_in_its_colour(monkeypatch):
    import mujoco

    from viper_sim.maps.occupancy import OccupancyMap
    from viper_sim.sim.scene import build_scene
    from viper_sim.viz.frames import agent_colour

    monkeypatch.setattr(mujoco, "Renderer", RecordingRenderer)
    RecordingRenderer.made = []
    occ = OccupancyMap.from_free(np.ones((10, 20), bool), cell_size=0.4, origin=(0.2, 0.2))   # 8 m x 4 m
    scale = 0.5
    scene = build_scene(occ, 2, starts=[[1.0, 1.0, 0.5], [2.0, 1.0, 0.5]], wall_height=0.35)
    m = mv.FlightMover(SimpleNamespace(spec=_spec(), occ=occ, gains=None), seed=0, on_estimate=False)
    m.scene, m.frame, m.sim = scene, ArenaFrame(scale), SimpleNamespace(n=2)
    m.video_qpos, m.video_t = [scene.data.qpos.copy()], [0.2]
    m.traj_t = [0.0, 0.1, 0.2]
    m.traj_true = [np.array([[1.0, 1.0, 0.5], [2.0, 1.0, 0.5]]) + [0.1 * k, 0.0, 0.0] for k in range(3)]
    (frame,) = m.render_video(1, (64, 48))
    assert frame.shape == (48, 64, 3)
    (r,) = RecordingRenderer.made
    ((lookat, distance, elevation, azimuth),) = r.cameras
    # the map spans x in [0, 8], y in [0, 4] m (cell centres from 0.2): its middle (4, 2) x 0.5, on the floor
    assert lookat[2] == 0.0 and np.abs(lookat[:2] - [2.0, 1.0]).max() <= 1e-9
    assert distance == pytest.approx(1.25 * 8.0 * scale) and elevation == -55.0 and azimuth == 90.0
    # a sphere per drone (mjv_initGeom gives a sphere its radius on all three axes), 2 % of the map's longer
    # side, in its agent colour dimmed to 40 %, opaque, lit by itself;
    # then each drone's path so far as capsules a quarter of the sphere's radius wide
    (geoms,) = r.frames
    radius = 0.02 * 8.0 * scale
    spheres, paths = geoms[:2], geoms[2:]
    for i, (kind, size, rgba, emission) in enumerate(spheres):
        assert kind == int(mujoco.mjtGeom.mjGEOM_SPHERE) and size == pytest.approx([radius] * 3)
        assert rgba == pytest.approx([*(0.4 * np.asarray(agent_colour(i)) / 255.0), 1.0]) and emission == 1.0
    assert len(paths) == 2 * 2 and all(k == int(mujoco.mjtGeom.mjGEOM_CAPSULE) for k, *_ in paths)
    assert all(size[0] == pytest.approx(0.25 * radius) for _, size, _, _ in paths)

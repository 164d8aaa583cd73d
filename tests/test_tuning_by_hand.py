"""The tune command's maths (control/tuning.py) on hand-made responses, grids, gain files and fake flights.

Step metrics of a response y to a step of ``size``, normalised yn = y / size: rise time from the first
sample at yn >= 0.1 to the first at yn >= 0.9; overshoot 100 (max yn - 1) or 0; settling time the time
of the sample after the last one outside |yn - 1| <= band (0 when none is outside, unknown when the
last sample is); steady-state error |size| minus the mean response (sign-corrected) over the last 0.5 s.
Times count from the first sample. The responses below sit on a 0.125 s grid with values that are
exact binary fractions, so every comparison is exact.

The flights (step_test, track_test) are replaced by a fake that records what it is asked to fly and
returns a response written here, so the tests pin what the tuner asks for and what it computes.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import quad

from viper_sim.control import tuning
from viper_sim.control.tuning import apply_gain, parse_grid, step_metrics, sweep, write_table
from viper_sim.errors import ConfigError

DT = 0.125


def overshooting():
    """yn: a ramp 0 -> 1.25 over 1.25 s, back down to 1 at 1.5 s, then 1 until 4 s (33 samples)."""
    t = np.arange(33) * DT
    yn = np.where(t <= 1.25, t, np.maximum(1.0, 1.25 - (t - 1.25)))
    return t, yn


# ---------------------------------------------------------------- step metrics


def test_step_metrics_of_an_overshooting_ramp():
    t, yn = overshooting()
    m = step_metrics(t + 5.0, 2.0 * yn, 2.0)
    assert m["rise_time_s"] == 1.0 - 0.125               # yn >= 0.1 first at 0.125 s, >= 0.9 at 1 s
    assert m["overshoot_pct"] == 25.0
    assert m["settling_time_s"] == 1.5                   # last outside +-5 %: 1.375 s (yn 1.125)
    assert m["settling_band_pct"] == 5.0
    assert m["steady_state_error_m"] == 0.0


def test_a_wider_band_settles_earlier_and_a_negative_step_reads_the_same():
    t, yn = overshooting()
    m = step_metrics(t, 2.0 * yn, 2.0, band=0.3)         # outside +-30 %: yn <= 0.625 (t <= 0.625 s)
    assert m["settling_time_s"] == 0.75 and m["settling_band_pct"] == 30.0
    m = step_metrics(t, -0.5 * yn, -0.5)
    assert (m["rise_time_s"], m["overshoot_pct"], m["settling_time_s"], m["steady_state_error_m"]) == (
        0.875, 25.0, 1.5, 0.0)


def test_a_response_that_stops_short_never_settles_and_leaves_a_steady_error():
    """yn = min(t, 0.875): 0.9 never reached, 12.5 % short at the end, inside no 5 % band."""
    t = np.arange(33) * DT
    yn = np.minimum(t, 0.875)
    m = step_metrics(t, 4.0 * yn, 4.0)
    assert math.isnan(m["rise_time_s"]) and math.isnan(m["settling_time_s"])
    assert m["overshoot_pct"] == 0.0
    assert m["steady_state_error_m"] == 4.0 * 0.125
    m = step_metrics(t, -4.0 * yn, -4.0)
    assert m["steady_state_error_m"] == 0.5


def test_steady_state_error_is_the_mean_over_the_last_half_second():
    """The last 0.5 s are t >= 3.5 s: samples 28-32 (5 of them), yn 1 except one at 1.625."""
    t = np.arange(33) * DT
    yn = np.ones(33)
    yn[30] = 1.625
    yn[27] = 9.0                                         # before the window: counts for the overshoot only
    m = step_metrics(t, yn, 1.0, band=1.0)
    assert m["steady_state_error_m"] == -0.625 / 5
    assert m["overshoot_pct"] == 800.0


def test_a_response_already_there_settles_at_zero_and_one_outside_at_the_end_never():
    t = np.arange(9) * DT
    m = step_metrics(t, np.ones(9), 1.0)
    assert m["settling_time_s"] == 0.0 and m["rise_time_s"] == 0.0 and m["overshoot_pct"] == 0.0
    y = np.ones(9)
    y[-1] = 1.0625                                       # 6.25 % out on the last sample
    assert math.isnan(step_metrics(t, y, 1.0)["settling_time_s"])
    y[-1] = 1.046875                                     # 4.7 %: inside
    assert step_metrics(t, y, 1.0)["settling_time_s"] == 0.0


def test_the_rise_thresholds_count_a_sample_exactly_on_them():
    t = np.arange(6) * DT
    m = step_metrics(t, np.array([0.0, 0.1, 0.9, 1.0, 1.0, 1.0]), 1.0)
    assert m["rise_time_s"] == DT


def test_the_band_edge_counts_as_inside():
    t = np.arange(9) * DT
    y = np.ones(9)
    y[3] = 1.25                                          # on the edge of a 25 % band
    assert step_metrics(t, y, 1.0, band=0.25)["settling_time_s"] == 0.0
    y[3] = 1.375
    assert step_metrics(t, y, 1.0, band=0.25)["settling_time_s"] == 4 * DT


# ---------------------------------------------------------------- grids


def test_an_inline_grid_keeps_its_order_and_tolerates_spaces_and_empty_parts():
    g = parse_grid(" attitude.kp.xy = 6, 8 ,10 ;; rate.kp.xy=200,250, ;position.kp=2")
    assert g == {"attitude.kp.xy": [6.0, 8.0, 10.0], "rate.kp.xy": [200.0, 250.0], "position.kp": [2.0]}
    assert list(g) == ["attitude.kp.xy", "rate.kp.xy", "position.kp"]
    assert parse_grid("a.b=1e-3,-2") == {"a.b": [0.001, -2.0]}


@pytest.mark.parametrize("spec, words", [
    ("attitude.kp.xy", "must look like section.field=v1,v2"),
    ("a.b=1;c.d", "'c.d' must look like section.field=v1,v2"),
    ("a.b=1,x", "inline grid: values of 'a.b' must be numbers"),
    ("a.b=1=2", "values of 'a.b' must be numbers"),
    ("a.b=", "inline grid: 'a.b' has no values"),
    ("a.b= , ", "'a.b' has no values"),
    ("", "inline grid: the sweep grid is empty"),
    (" ; ", "the sweep grid is empty"),
])
def test_bad_inline_grids_are_refused_by_name(spec, words):
    with pytest.raises(ConfigError) as e:
        parse_grid(spec)
    assert words in str(e.value)


def test_grid_files(tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text("attitude.kp.xy: [6, 8]\nposition.kp: 2.5\n")
    assert parse_grid(str(f)) == {"attitude.kp.xy": [6.0, 8.0], "position.kp": [2.5]}
    f.write_text("{}\n")
    with pytest.raises(ConfigError, match="must map gain keys to lists of values"):
        parse_grid(str(f))
    f.write_text("a.b: [1, two]\n")
    with pytest.raises(ConfigError, match=r"g.yaml: values of 'a.b' must be numbers"):
        parse_grid(str(f))
    f.write_text("a.b: []\n")
    with pytest.raises(ConfigError, match=r"'a.b' has no values"):
        parse_grid(str(f))
    with pytest.raises(ConfigError, match="does not exist"):
        parse_grid(str(tmp_path / "missing.yml"))
    other = tmp_path / "grid.txt"                        # any existing file is read as YAML
    other.write_text("rate.kp.z: [100, 120]\n")
    assert parse_grid(str(other)) == {"rate.kp.z": [100.0, 120.0]}


# ---------------------------------------------------------------- editing a gain mapping


def gains():
    return {"attitude": {"kp": [1.0, 2.0, 3.0], "ki": 0.5}, "rates_hz": {"position": 100.0}}


@pytest.mark.parametrize("key, kp", [
    ("attitude.kp", [9.0, 9.0, 9.0]), ("attitude.kp.xyz", [9.0, 9.0, 9.0]), ("attitude.kp.xy", [9.0, 9.0, 3.0]),
    ("attitude.kp.x", [9.0, 2.0, 3.0]), ("attitude.kp.y", [1.0, 9.0, 3.0]), ("attitude.kp.z", [1.0, 2.0, 9.0]),
])
def test_a_per_axis_key_sets_the_components_it_names(key, kp):
    g = gains()
    old = g["attitude"]["kp"]
    assert apply_gain(g, key, 9.0) is g
    assert g["attitude"]["kp"] == kp
    assert old == [1.0, 2.0, 3.0]                        # a new list: the caller's old one is untouched
    assert g["attitude"]["ki"] == 0.5 and g["rates_hz"] == {"position": 100.0}


def test_a_scalar_field_is_replaced():
    g = apply_gain(gains(), "attitude.ki", 0.25)
    assert g["attitude"] == {"kp": [1.0, 2.0, 3.0], "ki": 0.25}


@pytest.mark.parametrize("key, words", [
    ("attitude", "must be section.field or section.field.x|y|z|xy|xyz"),
    ("attitude.kp.x.y", "must be section.field or section.field.x|y|z|xy|xyz"),
    ("attitude.kd", "the gain file has no field 'attitude.kd'"),
    ("rate.kp", "the gain file has no field 'rate.kp'"),
    ("rates_hz.position.x.", "must be section.field"),
    ("attitude.kp.w", "component must be one of ('x', 'y', 'z', 'xy', 'xyz')"),
])
def test_bad_sweep_keys_are_refused_by_name(key, words):
    with pytest.raises(ConfigError) as e:
        apply_gain(gains(), key, 1.0)
    assert words in str(e.value)


def test_a_key_into_a_section_that_is_not_a_mapping_is_refused():
    with pytest.raises(ConfigError, match="no field 'source.x'"):
        apply_gain({"source": "text"}, "source.x", 1.0)


# ---------------------------------------------------------------- sweeps (fake tests)


def fake_step(results, seen):
    """A step_test stand-in: metrics by the candidate's attitude kp x."""
    def step_test(airframe, controller, gains=None, **kw):
        seen.append((airframe, controller, gains, kw))
        return SimpleNamespace(metrics=dict(results[gains.attitude.kp[0]]))
    return step_test


def step_row(settle, overshoot, crashed=False):
    return {"settling_time_s": settle, "overshoot_pct": overshoot, "crashed": crashed}


def test_a_step_sweep_ranks_good_candidates_by_settling_then_the_rest_then_crashes(monkeypatch):
    results = {1.0: step_row(0.9, 12.0), 2.0: step_row(1.2, 10.0), 3.0: step_row(0.8, 3.0, crashed=True),
               4.0: step_row(1.1, 4.0), 5.0: step_row(float("nan"), 0.0), 6.0: step_row(0.5, 30.0)}
    seen, lines = [], []
    monkeypatch.setattr(tuning, "step_test", fake_step(results, seen))
    rows = sweep("crazyflie2", "pid", {"attitude.kp.x": [1, 2, 3, 4, 5, 6]}, progress=lines.append, duration=2.0)
    assert [r["attitude.kp.x"] for r in rows] == [4, 2, 6, 1, 5, 3]
    assert [r["rank"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[0] == {"attitude.kp.x": 4, **results[4.0], "rank": 1}
    # each candidate is the shipped gain file with the swept component changed, the test's options passed on
    assert [s[2].attitude.kp for s in seen] == [(float(k), 10.0, 6.0) for k in range(1, 7)]
    assert all(s[:2] == ("crazyflie2", "pid") and s[3] == {"duration": 2.0} for s in seen)
    assert seen[0][2].rate == seen[1][2].rate
    assert lines[0] == "[1/6] attitude.kp.x=1: settle 0.90 s, overshoot 12.0 %"
    assert len(lines) == 6 and lines[-1].startswith("[6/6] attitude.kp.x=6:")


def test_the_overshoot_limit_is_inclusive_and_can_be_changed(monkeypatch):
    results = {1.0: step_row(0.9, 12.0), 2.0: step_row(1.2, 10.0)}
    monkeypatch.setattr(tuning, "step_test", fake_step(results, []))
    assert [r["attitude.kp.x"] for r in sweep("crazyflie2", "pid", {"attitude.kp.x": [1, 2]}, progress=None)] == [2, 1]
    rows = sweep("crazyflie2", "pid", {"attitude.kp.x": [1, 2]}, progress=None, max_overshoot=15.0)
    assert [r["attitude.kp.x"] for r in rows] == [1, 2]


def test_a_two_key_sweep_runs_every_combination_in_order(monkeypatch):
    seen = []
    results = {k: step_row(1.0, 0.0) for k in (1.0, 2.0)}
    monkeypatch.setattr(tuning, "step_test", fake_step(results, seen))
    rows = sweep("crazyflie2", "pid", {"attitude.kp.x": [1, 2], "rate.kp.z": [50, 60, 70]}, progress=None)
    assert [(s[2].attitude.kp[0], s[2].rate.kp[2]) for s in seen] == [
        (1, 50), (1, 60), (1, 70), (2, 50), (2, 60), (2, 70)]
    assert len(rows) == 6 and sorted(r["rank"] for r in rows) == [1, 2, 3, 4, 5, 6]


def test_a_track_sweep_ranks_by_rmse_with_crashes_last(monkeypatch):
    seen, lines = [], []

    def track_test(airframe, controller, gains=None, **kw):
        seen.append(kw)
        k = gains.position.kx[0]
        return SimpleNamespace(metrics={12.0: {"rmse_m": 0.02, "crashed": False},
                                        16.0: {"rmse_m": 0.01, "crashed": True},
                                        20.0: {"rmse_m": 0.03, "crashed": False}}[k])

    monkeypatch.setattr(tuning, "track_test", track_test)
    rows = sweep("crazyflie2", "lee", {"position.kx.xyz": [12, 16, 20]}, test="track", progress=lines.append,
                 path="figure8")
    assert [r["position.kx.xyz"] for r in rows] == [12, 20, 16]
    assert seen == [{"path": "figure8"}] * 3
    assert lines[0] == "[1/3] position.kx.xyz=12: rmse 2.00 cm"


def test_a_sweep_uses_the_base_gains_it_is_given_and_refuses_other_tests(monkeypatch):
    from viper_sim.control.config import gains_path, load_gains

    base = load_gains(gains_path("crazyflie2", "pid"))
    base_dict = tuning.gains_to_dict(base)
    base_dict["rate"]["kp"] = [111.0, 111.0, 111.0]
    seen = []
    monkeypatch.setattr(tuning, "step_test", fake_step({7.0: step_row(1.0, 0.0)}, seen))
    sweep("crazyflie2", "pid", {"attitude.kp.x": [7]}, base=tuning.validate_gains(base_dict, "b"), progress=None)
    assert seen[0][2].rate.kp == (111.0, 111.0, 111.0)
    with pytest.raises(ConfigError, match="sweep test must be 'step' or 'track', got 'hover'"):
        sweep("crazyflie2", "pid", {"attitude.kp.x": [7]}, test="hover", progress=None)


def test_the_sweep_table_puts_rank_first_and_floats_to_six_figures(tmp_path):
    rows = [{"a": 0.123456789, "settling_time_s": 1.5, "crashed": False, "rank": 1},
            {"a": 2.0, "settling_time_s": float("nan"), "crashed": True, "rank": 2}]
    p = write_table(rows, tmp_path / "t.csv")
    assert p.read_text() == "rank,a,settling_time_s,crashed\n1,0.123457,1.5,False\n2,2,nan,True\n"


# ---------------------------------------------------------------- step and track tests (fake flight)


class FakeFlight:
    """Records each run; the second run of a step test returns ``response`` along ``axis``."""

    def __init__(self, start, make_log):
        self.calls, self.start, self.make_log = [], np.array([start], float), make_log

    def run(self, duration, target, reset_controller=True):
        self.calls.append((duration, target, reset_controller))
        return self.make_log(len(self.calls), duration, target)


class FakeSim:
    def __init__(self, start):
        self.start, self.time, self.resets = np.array([start], float), 7.0, []

    def truth(self):
        return SimpleNamespace(position=self.start.copy())

    def reset(self, positions, hover):
        self.resets.append((np.array(positions), hover))


@pytest.mark.parametrize("axis, k", [("x", 0), ("y", 1), ("z", 2)])
def test_a_step_test_steps_the_named_axis_from_where_the_drone_hovers(monkeypatch, axis, k):
    start = (0.5, -1.0, 1.25)
    t, yn = overshooting()

    def make_log(i, duration, target):
        pos = np.tile(start, (len(t), 1))[:, None, :].copy()
        pos[:, 0, k] += -0.5 * yn
        return SimpleNamespace(t=t + 3.0, position=pos, crashed=np.zeros((len(t), 1), bool))

    flight = FakeFlight(start, make_log)
    asked = {}

    def fake_flight(airframe, controller, gains, dt, height, physics=None):
        asked.update(airframe=airframe, controller=controller, gains=gains, dt=dt, height=height)
        return FakeSim(start), flight

    monkeypatch.setattr(tuning, "_flight", fake_flight)
    r = tuning.step_test("x500", "lee", axis, -0.5, duration=2.5, dt=0.001, height=1.25, settle=0.75, band=0.3)
    assert asked == {"airframe": "x500", "controller": "lee", "gains": None, "dt": 0.001, "height": 1.25}
    (d1, hold, reset1), (d2, step, reset2) = flight.calls
    assert (d1, d2, reset2) == (0.75, 2.5, False)
    assert hold.position == pytest.approx(np.array([start]))
    target = np.array([start])
    target[0, k] -= 0.5
    assert step.position == pytest.approx(target)
    assert r.t == pytest.approx(t) and r.response == pytest.approx(-0.5 * yn)
    assert (r.axis, r.size, r.airframe, r.controller) == (axis, -0.5, "x500", "lee")
    assert r.metrics["settling_time_s"] == 0.75 and r.metrics["overshoot_pct"] == 25.0
    assert r.metrics["crashed"] is False


def test_a_step_test_reports_a_crash(monkeypatch):
    t = np.arange(9) * DT

    def make_log(i, duration, target):
        crashed = np.zeros((9, 1), bool)
        crashed[5] = True
        return SimpleNamespace(t=t, position=np.ones((9, 1, 3)), crashed=crashed)

    monkeypatch.setattr(tuning, "_flight", lambda *a, **k: (FakeSim((0, 0, 1.0)), FakeFlight((0, 0, 1.0), make_log)))
    assert tuning.step_test(size=0.5).metrics["crashed"] is True


@pytest.mark.parametrize("kw, words", [({"axis": "w"}, "axis must be one of ('x', 'y', 'z'), got 'w'"),
                                       ({"size": 0}, "step size must be non-zero")])
def test_bad_step_tests_are_refused_before_flying(monkeypatch, kw, words):
    monkeypatch.setattr(tuning, "_flight", lambda *a, **k: pytest.fail("flew"))
    with pytest.raises(ConfigError) as e:
        tuning.step_test(**kw)
    assert words in str(e.value)


@pytest.mark.parametrize("path, laps, duration", [("square", 1.5, 15.0), ("figure8", 1.0, None)])
def test_a_track_test_flies_the_path_from_its_start_and_scores_the_error(monkeypatch, path, laps, duration):
    """Square side 1 at 0.5 m/s: 10 s a lap, starting at the corner (-0.5, -0.5). The fake flies
    the reference with an error (+-0.03 alternating, -0.04, 0): rmse x 3 cm, y 4 cm, 3D 5 cm, max 5 cm."""
    sim = FakeSim((0.0, 0.0, 2.0))

    def make_log(i, duration, target):
        if i == 1:
            return None
        t = sim.time + np.arange(0.0, duration, 0.1)
        sp = np.array([target(x).position[0] for x in t])[:, None, :]
        err = np.zeros((len(t), 1, 3))
        err[:, 0, 0] = 0.03 * (-1.0) ** np.arange(len(t))
        err[:, 0, 1] = -0.04
        made["err"] = err[:, 0]
        return SimpleNamespace(t=t, position=sp + err, setpoint=sp, crashed=np.zeros((len(t), 1), bool))

    flight, made = FakeFlight((0.0, 0.0, 2.0), make_log), {}
    monkeypatch.setattr(tuning, "_flight", lambda *a, **k: (sim, flight))
    r = tuning.track_test(path=path, speed=0.5, size=1.0, laps=laps, height=2.0, settle=0.5)
    start = [-0.5, -0.5, 2.0] if path == "square" else [0.0, 0.0, 2.0]
    (positions, hover), = sim.resets
    assert positions == pytest.approx(np.array([start])) and hover is True
    (d1, hold, _), (d2, _, reset2) = flight.calls
    assert d1 == 0.5 and hold.position == pytest.approx(np.array([start])) and reset2 is False
    if duration is None:                                  # lead-in 0.5 s plus one lap of the eight
        a = 0.5
        length = quad(lambda u: a * np.hypot(np.cos(u), np.cos(2 * u)), 0, 2 * np.pi, limit=200)[0]
        duration = 0.5 + length / 0.5
    assert d2 == pytest.approx(duration, rel=1e-9)
    assert r.metrics["duration_s"] == pytest.approx(duration, rel=1e-9)
    assert r.reference[0] == pytest.approx(start)        # the reference is timed from the start of the run
    assert r.t[0] == 0.0
    m = r.metrics
    assert (m["rmse_x_m"], m["rmse_y_m"], m["rmse_z_m"]) == pytest.approx((0.03, 0.04, 0.0))
    assert m["rmse_m"] == pytest.approx(0.05) and m["max_error_m"] == pytest.approx(0.05)
    assert m["crashed"] is False and r.position == pytest.approx(r.reference + made["err"])


# ---------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors and "no tests" mutants of the run of 18 December 15:04 (80a5ea0), each checked against
# its mutants in the kept copy: the defaults the tests fly with, the grid file test, a bad candidate's name,
# one-row tables, the real flight builder, and both plots (drawn into a figure captured on its way to the file).

def _recording_flight(monkeypatch, make_log, start=(0.0, 0.0, 1.0)):
    asked = {}

    def fake_flight(airframe, controller, gains, dt, height, physics=None):
        asked.update(airframe=airframe, controller=controller, gains=gains, dt=dt, height=height)
        return FakeSim(start), FakeFlight(start, make_log)

    monkeypatch.setattr(tuning, "_flight", fake_flight)
    return asked


def test_a_step_test_flies_the_documented_defaults(monkeypatch):
    t = np.arange(9) * DT

    def make_log(i, duration, target):
        return SimpleNamespace(t=t, position=np.tile([0.0, 0.0, 1.0], (9, 1, 1)), crashed=np.zeros((9, 1), bool))

    asked = _recording_flight(monkeypatch, make_log)
    tuning.step_test()
    assert asked == {"airframe": "crazyflie2", "controller": "pid", "gains": None, "dt": 0.002, "height": 1.0}


def test_a_track_test_flies_the_documented_defaults(monkeypatch):
    def make_log(i, duration, target):
        if i == 1:
            return None
        t = np.arange(0.0, duration, 0.5)
        sp = np.array([target(x).position[0] for x in t])[:, None, :]
        return SimpleNamespace(t=t, position=sp, setpoint=sp, crashed=np.zeros((len(t), 1), bool))

    asked = _recording_flight(monkeypatch, make_log)
    r = tuning.track_test()
    assert asked == {"airframe": "crazyflie2", "controller": "pid", "gains": None, "dt": 0.002, "height": 1.0}
    assert (r.path, r.airframe, r.controller) == ("square", "crazyflie2", "pid")
    assert type(r.speed) is float and r.speed == 0.5
    tuning.track_test("x500", "lee", speed=1)
    assert (asked["airframe"], asked["controller"]) == ("x500", "lee")


def test_a_grid_file_that_does_not_exist_is_named_whatever_its_yaml_suffix(tmp_path):
    for name in ("g.yaml", "g.yml"):
        with pytest.raises(ConfigError, match=r"^sweep grid file .*g\.ya?ml does not exist\.$"):
            parse_grid(str(tmp_path / name))


def test_a_bad_sweep_candidate_is_named_by_its_number_from_one(monkeypatch):
    monkeypatch.setattr(tuning, "step_test", fake_step({}, []))
    with pytest.raises(ConfigError, match=r"sweep candidate 1\b"):
        sweep("crazyflie2", "pid", {"attitude.kp.x": [-1.0]}, progress=None)


def test_a_track_sweep_flies_the_controller_it_is_given(monkeypatch):
    seen = []

    def track_test(airframe, controller, gains=None, **kw):
        seen.append((airframe, controller))
        return SimpleNamespace(metrics={"rmse_m": 0.02, "crashed": False})

    monkeypatch.setattr(tuning, "track_test", track_test)
    sweep("crazyflie2", "lee", {"position.kx.xyz": [12]}, test="track", progress=None)
    assert seen == [("crazyflie2", "lee")]


def test_a_one_row_sweep_table(tmp_path):
    p = write_table([{"a": 1.5, "rank": 1}], tmp_path / "t.csv")
    assert p.read_text() == "rank,a\n1,1.5\n"


def test_the_flight_is_built_as_asked():
    from viper_sim.sim.multirotor import PhysicsOptions
    phys = PhysicsOptions(drag_per_kg=(0.1, 0.2, 0.3))
    sim, flight = tuning._flight("crazyflie2", "pid", None, 0.001, 1.5, phys)
    assert sim.dt == 0.001 and sim.model.opt.timestep == 0.001
    np.testing.assert_allclose(sim.truth().position, [[0.0, 0.0, 1.5]], atol=1e-9)  # one drone over the origin
    assert sim.physics == phys


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _captured(monkeypatch):
    figs = []
    real = tuning._save_fig

    def save(fig, path):
        figs.append(fig)
        return real(fig, path)

    monkeypatch.setattr(tuning, "_save_fig", save)
    return figs


def _rgba(c):
    from matplotlib.colors import to_rgba
    return to_rgba(c)


def test_the_step_plot(monkeypatch, tmp_path):
    figs = _captured(monkeypatch)
    t = np.arange(5) * 0.5
    y = np.array([0.0, 0.3, 0.55, 0.5, 0.5])
    m = {"rise_time_s": 0.4, "overshoot_pct": 10.0, "settling_time_s": 1.5, "settling_band_pct": 4.0}
    r = tuning.StepResult("crazyflie2", "pid", "y", 0.5, t, y, m)
    out = tuning.plot_step(r, tmp_path / "step.png")
    assert out == tmp_path / "step.png" and _png_size(out) == (7 * 110, 4 * 110)  # 7 x 4 in at 110 dpi
    ax, = figs[0].axes
    resp, target, settle = ax.lines
    np.testing.assert_array_equal(resp.get_xdata(), t)
    np.testing.assert_array_equal(resp.get_ydata(), y)
    assert list(target.get_ydata()) == [0.5, 0.5] and target.get_linestyle() == "--"
    assert _rgba(target.get_color()) == _rgba("k") and target.get_linewidth() == 0.8
    assert list(settle.get_xdata()) == [1.5, 1.5] and _rgba(settle.get_color()) == _rgba("g")
    band, = ax.patches  # +-4 % of 0.5 m around the target: 0.48 .. 0.52
    ys = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1]
    assert min(ys) == pytest.approx(0.48) and max(ys) == pytest.approx(0.52)
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["y response", "target", "+-4 % band"]
    assert ax.get_legend()._loc == 4  # lower right
    assert ax.get_xlabel() == "time since step (s)" and ax.get_ylabel() == "y (m)"
    assert ax.get_title() == ("crazyflie2 / pid: 0.5 m step in y  rise 0.40 s, overshoot 10.0 %, settle 1.50 s")
    assert ax.title.get_fontsize() == 9


def test_the_step_plot_of_an_unsettled_response_has_no_settling_line(monkeypatch, tmp_path):
    figs = _captured(monkeypatch)
    m = {"rise_time_s": float("nan"), "overshoot_pct": 0.0, "settling_time_s": float("nan"),
         "settling_band_pct": 5.0}
    tuning.plot_step(tuning.StepResult("x500", "lee", "z", -1.0, np.arange(3.0), np.zeros(3), m), tmp_path / "s.png")
    assert len(figs[0].axes[0].lines) == 2


def test_the_track_plot(monkeypatch, tmp_path):
    figs = _captured(monkeypatch)
    t = np.array([0.0, 1.0, 2.0])
    ref = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    pos = ref + np.array([[0.01, -0.02, 0.0], [0.0, 0.01, 0.03], [-0.01, 0.0, 0.0]])
    m = {"rmse_x_m": 0.0123, "rmse_y_m": 0.0456, "rmse_z_m": 0.0789, "rmse_m": 0.1}
    out = tuning.plot_track(tuning.TrackResult("crazyflie2", "pid", "square", 0.5, t, ref, pos, m),
                            tmp_path / "track.png")
    assert out == tmp_path / "track.png" and _png_size(out) == (1100, 462)  # 10 x 4.2 in at 110 dpi
    a1, a2 = figs[0].axes
    assert a1.get_position().x1 < a2.get_position().x0  # side by side
    r_line, flown = a1.lines
    np.testing.assert_array_equal(r_line.get_xdata(), ref[:, 0])
    np.testing.assert_array_equal(r_line.get_ydata(), ref[:, 1])
    assert r_line.get_linestyle() == "--" and _rgba(r_line.get_color()) == _rgba("k")
    assert r_line.get_linewidth() == 1.0 and flown.get_linewidth() == 1.2
    np.testing.assert_array_equal(flown.get_xdata(), pos[:, 0])
    np.testing.assert_array_equal(flown.get_ydata(), pos[:, 1])
    assert [x.get_text() for x in a1.get_legend().get_texts()] == ["reference", "flown"]
    assert (a1.get_xlabel(), a1.get_ylabel(), a1.get_title()) == ("x (m)", "y (m)", "square at 0.5 m/s")
    assert a1.get_aspect() == 1.0
    for k, line in enumerate(a2.lines):  # the error in cm, per axis
        np.testing.assert_allclose(line.get_ydata(), (pos - ref)[:, k] * 100, atol=1e-12)
        np.testing.assert_array_equal(line.get_xdata(), t)
    assert [x.get_text() for x in a2.get_legend().get_texts()] == ["x: rmse 1.23 cm", "y: rmse 4.56 cm",
                                                                   "z: rmse 7.89 cm"]
    assert (a2.get_xlabel(), a2.get_ylabel()) == ("time (s)", "error (cm)")
    assert a2.get_title() == "crazyflie2 / pid: rmse 10.00 cm"
    assert a2.xaxis.get_gridlines()[0].get_alpha() == 0.3

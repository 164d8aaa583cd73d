"""The Crazyflie export's polynomials for any plan (Hypothesis): through the waypoints, on the checked segments.

For random plans, arena scales and limits, every piece of every ``cf{i}.csv`` (read back from the file)
starts at one point of the drone's path and ends at the next: start on the ground, straight up to the
first waypoint's altitude, the waypoints, straight down to the ground; the points are the map ENU points
with x, y times the arena scale (z is not scaled). In between a piece never leaves the straight segment,
is at rest (velocity and acceleration zero) at both ends, keeps the speed and acceleration limits, and
lasts as long as the tightest of them needs (no slower); with equal-length plans the drones share each
step's duration. The expected values come from the path and the limits, not from the export's code.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.crazyflie_export import export_plan, read_trajectory


def derivative(c: np.ndarray) -> np.ndarray:
    """Coefficients (powers 0..7 of t) of the time derivative of each row of c."""
    k = np.arange(1, c.shape[1])
    return np.concatenate([c[:, 1:] * k, np.zeros((c.shape[0], 1))], axis=1)


def at(c: np.ndarray, t) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t, float))
    return (t[:, None] ** np.arange(c.shape[1])) @ c.T


point = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(0.2, 2.0))


@st.composite
def plans(draw):
    n = draw(st.integers(1, 3))
    k = draw(st.integers(1, 4))
    same_length = draw(st.booleans())
    plan = []
    for _ in range(n):
        kk = k if same_length else draw(st.integers(1, 4))
        wps = [draw(point) for _ in range(kk)]
        for j in range(1, kk):
            if draw(st.integers(0, 4)) == 0:  # sometimes hold a step: a piece of length zero
                wps[j] = wps[j - 1]
        plan.append(np.array(wps))
    starts = [(w[0, 0] + draw(st.floats(-1, 1)), w[0, 1] + draw(st.floats(-1, 1)), 0.0) for w in plan]
    return plan, np.array(starts)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    plan_starts=plans(),
    scale=st.sampled_from([0.04, 0.1, 0.5, 1.0]),
    max_speed=st.floats(0.1, 3.0),
    max_accel=st.floats(0.2, 5.0),
    min_piece=st.floats(0.1, 2.0),
)
def test_every_piece_runs_from_one_waypoint_to_the_next_on_the_straight_segment_within_the_limits(
        plan_starts, scale, max_speed, max_accel, min_piece):
    plan, starts = plan_starts
    frame = ArenaFrame(scale, np.zeros((len(plan), 3)))
    with tempfile.TemporaryDirectory() as out:
        export_plan(plan, frame, out, starts_map_enu=starts, max_speed_m_s=max_speed, max_accel_m_s2=max_accel,
                    min_piece_s=min_piece)
        trajectories = [read_trajectory(Path(out) / f"cf{i + 1}.csv") for i in range(len(plan))]
    durations = []
    for i, pieces in enumerate(trajectories):
        lifted = np.r_[starts[i][:2], plan[i][0, 2]]
        landed = np.r_[plan[i][-1, :2], 0.0]
        path = np.vstack([starts[i], lifted, plan[i], landed])
        path[:, :2] *= scale                                   # arena ENU: x, y scaled, height not
        assert len(pieces) == len(path) - 1
        durations.append([T for T, _ in pieces])
        for k, (T, c) in enumerate(pieces):
            a, b = path[k], path[k + 1]
            length = float(np.linalg.norm(b - a))
            tol = 1e-6 * (1 + np.abs(path).max())                # the CSV keeps 9 significant digits
            assert T >= min_piece * (1 - 1e-8)
            assert at(c, 0.0)[0, :3] == pytest.approx(a, abs=tol)
            assert at(c, T)[0, :3] == pytest.approx(b, abs=tol)
            assert np.all(c[3] == 0.0)                         # yaw held at 0
            vel, acc = derivative(c[:3]), derivative(derivative(c[:3]))
            assert np.abs(at(vel, [0.0, T])).max() <= 1e-5 * (1 + length)   # at rest at both ends
            assert np.abs(at(acc, [0.0, T])).max() <= 1e-4 * (1 + length)
            t = np.linspace(0.0, T, 401)
            p = at(c[:3], t)
            if length > 1e-9:
                u = (b - a) / length
                along = (p - a) @ u
                off = p - a - along[:, None] * u
                assert np.abs(off).max() <= tol                 # never leaves the segment
                assert along.min() >= -tol and along.max() <= length + tol   # nor overshoots its ends
            else:
                assert np.abs(p - a).max() <= tol               # a held step stays put
            speed = np.linalg.norm(at(vel, t), axis=1)
            accel = np.linalg.norm(at(acc, t), axis=1)
            assert speed.max() <= max_speed * (1 + 1e-6) + 1e-9
            assert accel.max() <= max_accel * (1 + 1e-6) + 1e-9
    shared = len({len(d) for d in durations}) == 1
    if shared:  # equal plans share each step's duration
        assert all(d == durations[0] for d in durations)
    for k in range(len(durations[0]) if shared else 0):
        # ... and it is what the slowest drone needs on its own: some drone is at a limit in that step
        assert any(at_a_limit(pieces[k], max_speed, max_accel, min_piece) for pieces in trajectories)
    for pieces in trajectories if not shared else ():
        # a drone on its own clock is no slower than its tightest limit needs
        assert all(at_a_limit(piece, max_speed, max_accel, min_piece) for piece in pieces)


def at_a_limit(piece, max_speed, max_accel, min_piece) -> bool:
    """At the speed limit, at the acceleration limit or as short as a piece may be (the CSV's 9 digits aside)."""
    T, c = piece
    t = np.linspace(0.0, T, 2001)
    speed = np.linalg.norm(at(derivative(c[:3]), t), axis=1).max()
    accel = np.linalg.norm(at(derivative(derivative(c[:3])), t), axis=1).max()
    return speed >= max_speed * 0.999 or accel >= max_accel * 0.995 or abs(T - min_piece) <= 1e-8 * (1 + T)

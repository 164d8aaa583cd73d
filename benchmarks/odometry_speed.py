"""Real-time factor of one Crazyflie flying closed loop on its own flow/IMU/range EKF estimate.

Simulated time / wall time for a 2 m-perimeter square at 1 m height and 0.5 m/s flown by
the waypoint follower (take-off and a 1 s final hover included, about 10 s simulated),
PID at 500 Hz, EKF at 100 Hz, flow at 100 Hz, range at 40 Hz; analytic flow, then rendered flow
(64 x 64 frames + OpenCV Lucas-Kanade). Median of several runs. Targets on the team's 2-core
machines: >= 10x analytic, >= 2x rendered.
The CPU-time factors (simulated time / this process's CPU time) are printed too: on a
machine shared with other jobs they show the cost that wall time hides.

    python benchmarks/odometry_speed.py [--runs 5]
"""

from __future__ import annotations

import argparse
import statistics

import viper_sim  # noqa: F401  (sets the headless GL backend before mujoco loads)
from viper_sim.estimation.odometry_flight import fly_odometry, path_waypoints


def rtf(flow: str, runs: int, length: float) -> tuple[list[float], list[float]]:
    """Wall-clock and CPU-time real-time factors of ``runs`` seeded flights."""
    wall, cpu = [], []
    for k in range(runs):
        r = fly_odometry(path_waypoints("square", length), flow_mode=flow, seed=k)
        wall.append(r.sim_s / r.wall_s)
        cpu.append(r.sim_s / r.cpu_s)
        print(f"  {flow} run {k + 1}/{runs}: {r.sim_s:.1f} s simulated in {r.wall_s:.2f} s wall "
              f"({r.cpu_s:.2f} s CPU) -> {wall[-1]:.1f}x", flush=True)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--length", type=float, default=2.0, help="square perimeter, m")
    args = ap.parse_args()
    # wall time is what a user waits for; CPU time shows the cost when the shared machine is busy
    analytic, analytic_cpu = rtf("analytic", args.runs, args.length)
    rendered, rendered_cpu = rtf("rendered", args.runs, args.length)
    print(f"odometry_rtf_analytic_cpu: {statistics.median(analytic_cpu):.1f} x")
    print(f"odometry_rtf_rendered_cpu: {statistics.median(rendered_cpu):.1f} x")
    print(f"odometry_rtf_analytic: {statistics.median(analytic):.1f} x")
    print(f"odometry_rtf_rendered: {statistics.median(rendered):.1f} x")


if __name__ == "__main__":
    main()

"""Real-time factor of the MuJoCo flight stack: PID at 500 Hz, no camera.

Scene: a generated dungeon (seed 0) at arena scale 0.25 with 0.5 m walls; each drone
takes off from its start at 0.5 m and flies a 0.5 m step in x with the Crazyflie
cascaded PID (position/velocity 100 Hz, attitude/rate 500 Hz), 2 ms physics.
Prints the median over several runs of simulated time / wall time for 1 and 4 drones.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from viper_sim.control.flight_stack import build_flight_stack
from viper_sim.control.types import Setpoint
from viper_sim.maps import generate_dungeon
from viper_sim.sim.arena_frame import ArenaFrame


def rtf(n: int, sim_seconds: float, runs: int) -> tuple[float, int]:
    occ = generate_dungeon(0)
    stack = build_flight_stack(occ, n, frame=ArenaFrame(0.25), wall_height=0.5, start_spacing=0.3)
    sim, flight = stack.sim, stack.flight
    start = stack.scene.starts.copy()
    start[:, 2] = 0.5
    target = Setpoint.hold(start + [0.5, 0.0, 0.0])
    out, cpu = [], []
    for _ in range(runs):
        sim.reset(positions=start, hover=True)
        t0, c0 = time.perf_counter(), time.process_time()
        flight.run(sim_seconds, target)
        out.append(sim_seconds / (time.perf_counter() - t0))
        cpu.append(sim_seconds / (time.process_time() - c0))
        if sim.crashed.any():
            raise SystemExit(f"benchmark flight crashed: {sim.crash_events}")
    return float(np.median(out)), float(np.median(cpu)), stack.scene.n_walls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run")
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    r1, c1, walls = rtf(1, args.seconds, args.runs)
    print(f"scene: dungeon seed 0, {walls} wall boxes; {args.runs} runs of {args.seconds:g} s simulated; "
          f"load average {load:.2f} on {os.cpu_count()} cores")
    print(f"n1: {c1:.1f} x per CPU second (wall-clock figure below)")
    print(f"flight_rtf_n1: {r1:.1f} x")
    r4, c4, _ = rtf(4, args.seconds, args.runs)
    print(f"n4: {c4:.1f} x per CPU second")
    print(f"flight_rtf_n4: {r4:.1f} x")


if __name__ == "__main__":
    main()

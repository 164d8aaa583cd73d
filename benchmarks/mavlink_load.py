"""MAVLink load: four simulated vehicles streaming telemetry at 50 Hz each while the simulation runs.

Prints, per vehicle, the achieved LOCAL_POSITION_NED and ATTITUDE rates (messages per second of
simulation time, as received by the hand-off), the messages lost (gaps in the MAVLink sequence
numbers), and the hand-off latency: from ``fly_to`` (the plan) to every vehicle's acknowledgement
(mission mode: each MISSION_ACK and each mode-change COMMAND_ACK), median over the steps.

    python benchmarks/mavlink_load.py [--model mujoco|kinematic] [--steps 5] [--window 5]

Last line: ``mavlink_handoff_latency_ms: VALUE ms``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from viper_sim.maps import OccupancyMap  # noqa: E402
from viper_sim.mavlink.arena import ArenaFrame  # noqa: E402
from viper_sim.mavlink.handoff import Handoff  # noqa: E402
from viper_sim.mavlink.link import mavutil  # noqa: E402
from viper_sim.mavlink.safety import SafetyLimits  # noqa: E402
from viper_sim.mavlink.vehicle import start_fleet  # noqa: E402

mavlink = mavutil.mavlink
RATE_HZ = 50.0
STREAMED = {"LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE}


def open_room(size_cells: int = 30) -> OccupancyMap:
    free = np.ones((size_cells, size_cells), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    return OccupancyMap.from_free(free, cell_size=0.4, origin=(0.2, 0.2), name="open room")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="mujoco", choices=("mujoco", "kinematic"))
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--steps", type=int, default=5, help="hand-off steps (latency samples)")
    ap.add_argument("--window", type=float, default=5.0, help="wall seconds of telemetry counted")
    ap.add_argument("--port-base", type=int, default=24540)
    args = ap.parse_args()
    n = args.vehicles
    occ = open_room()
    starts = np.array([[2.0 + 1.0 * i, 2.0, 0.0] for i in range(n)])
    with start_fleet(n, model=args.model, occupancy_map=occ, starts_enu=starts, port_base=args.port_base,
                     speed="realtime") as fleet:
        frame = ArenaFrame(1.0, fleet.origins_enu)
        endpoints = [f"udpin:127.0.0.1:{args.port_base + i}" for i in range(n)]
        with Handoff(endpoints, occupancy_map=occ, frame=frame, limits=SafetyLimits(0.2, 0.1, 2.0), mode="mission",
                     altitude_m=0.5, acceptance_radius_m=0.1, step_timeout_s=30) as handoff:
            handoff.connect(10.0)
            stamps: list[dict[str, list[int]]] = [{k: [] for k in STREAMED} for _ in range(n)]

            def hook_for(i):
                def hook(_link, msg):
                    kind = msg.get_type()
                    if kind in STREAMED:
                        stamps[i][kind].append(msg.time_boot_ms)
                return hook

            for v in handoff.vehicles:
                v.link.message_hooks.append(hook_for(v.index))
                for msg_id in STREAMED.values():
                    handoff._commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lambda _v, m=msg_id: (m, 1e6 / RATE_HZ),
                                      [v], "set message interval")
            handoff.takeoff()
            # telemetry window: the vehicles hover and fly while we count
            for v in handoff.vehicles:
                v.link.mav_loss = 0
                v.link.mav_count = 0
            for s in stamps:
                for k in s:
                    s[k].clear()
            latencies = []
            wall0, sim0 = time.monotonic(), fleet.sim_time
            t_end = wall0 + args.window
            step = 0
            while step < args.steps or time.monotonic() < t_end:
                here = handoff.positions_map_enu()
                dx = 1.0 if step % 2 == 0 else -1.0
                handoff.fly_to(here[:, :2] + [0.0, dx])
                latencies.append(handoff.last_ack_latency_s * 1000)
                step += 1
            # rates per second of simulation time, from the vehicles' own time stamps (frozen before landing)
            rates = [{k: (len(s[k]) - 1) / max((s[k][-1] - s[k][0]) / 1000, 1e-9) for k in STREAMED} for s in stamps]
            pace = (fleet.sim_time - sim0) / (time.monotonic() - wall0)
            lost = [v.link.mav_loss for v in handoff.vehicles]
            received = [v.link.mav_count for v in handoff.vehicles]
            handoff.land()
    print(f"{n} vehicles ({args.model}, realtime), telemetry asked at {RATE_HZ:g} Hz per stream, "
          f"{step} hand-off steps (mission mode); simulation kept {pace:.2f} x real time")
    for i in range(n):
        text = ", ".join(f"{k} {rates[i][k]:.1f} Hz" for k in STREAMED)
        print(f"vehicle {i + 1}: {text}; messages received {received[i]}, lost {lost[i]}")
    print(f"hand-off latency (plan -> every vehicle's acknowledgement), ms: median {statistics.median(latencies):.1f}, "
          f"min {min(latencies):.1f}, max {max(latencies):.1f} over {len(latencies)} steps")
    print(f"mavlink_handoff_latency_ms: {statistics.median(latencies):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())

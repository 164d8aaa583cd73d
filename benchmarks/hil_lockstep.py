"""Lockstep rate of the PX4 HIL bridge against the scripted PX4-like peer over loopback TCP.

One x500 in an open scene, HIL_SENSOR at 250 Hz (2 physics steps of 2 ms per lockstep step),
HIL_STATE_QUATERNION every step, GPS 10 Hz, flow 100 Hz, range 40 Hz; the peer runs in its own
process (as PX4 would) and flies a 0.5 m hover. Each of ``--runs`` windows times ``--steps``
lockstep steps; the figure is the median. Also printed per window: the bridge's and the peer's CPU
time per step (process CPU clocks, /proc for the peer) and the load average. Lockstep alternates the
two, but not strictly: each side's work after its send (the bridge's kernel send path, the peer's
loop back to its read) runs on the other core while the other side computes, so with two free cores
the wall time per step lies between max(bridge, peer) and bridge + peer CPU; on a shared 2-core
machine the wake-ups wait for a core and the load decides where in (or above) that range it lands.

    python benchmarks/hil_lockstep.py [--runs 5] [--steps 2500] [--port 4860]
    python benchmarks/hil_lockstep.py --autopilot betaflight [--runs 5] [--steps 3000] [--wall-clock]

Last line: ``hil_lockstep_steps_per_s: VALUE`` (target >= 2000, 8x real time, for one drone).

``--autopilot betaflight``: the real firmware instead of the scripted peer. One whoop75 hovering at
0.5 m with Betaflight 4.6 SITL (the cached build of ``viper-sim firmware betaflight``) in lockstep,
one state packet per motor packet, 1 ms of simulated time each; each window times ``--steps`` state
packets. Last line ``betaflight_lockstep_steps_per_s: VALUE`` (target >= 1000, real time), the
real-time factor on the line before. The SITL runs on its packet clock (time follows the packets, runs
repeat exactly); ``--wall-clock`` flies the same build on its own wall clock instead, for comparison.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

PEER = """
import sys
sys.path.insert(0, {tests!r})
import numpy as np
from hil_peers import Px4Peer
peer = Px4Peer({port}, {home!r}, np.array({target!r}), connect_timeout_s=20.0, fast={fast!r})
peer.run()
"""


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc), NaN elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2500, help="lockstep steps per timed window (2500 = 10 s)")
    ap.add_argument("--port", type=int, default=4860)
    ap.add_argument("--peer-parser", choices=("struct", "pymavlink"), default="struct",
                    help="how the stand-in autopilot decodes: struct (C++-like cost) or pymavlink (~100 us/msg)")
    ap.add_argument("--autopilot", choices=("px4", "betaflight"), default="px4",
                    help="px4: the scripted PX4-like peer; betaflight: Betaflight SITL itself")
    ap.add_argument("--wall-clock", action="store_true",
                    help="betaflight: fly the SITL on its own wall clock, not on the packet clock")
    args = ap.parse_args()
    if args.autopilot == "betaflight":
        return betaflight(args)

    import viper_sim  # noqa: F401  (headless MuJoCo default)
    from viper_sim.mavlink.frames import GeodeticHome
    from viper_sim.mavlink.hil_sensors import HilSensorConfig
    from viper_sim.mavlink.px4_bridge import Px4Bridge, Px4BridgeConfig
    from viper_sim.sim.multirotor import MultiDroneSim
    from viper_sim.sim.scene import build_scene

    home = GeodeticHome()
    sim = MultiDroneSim(build_scene(None, 1, airframe="x500", timestep=0.002))
    x, y, _ = sim.truth().position[0]
    bridge = Px4Bridge(sim, Px4BridgeConfig(port_base=args.port, late_timeout_s=1.0), HilSensorConfig(), home)
    code = PEER.format(tests=str(ROOT / "tests"), port=args.port, home=(home.lat_deg, home.lon_deg, home.alt_m),
                       target=[float(y), float(x), -0.5], fast=args.peer_parser == "struct")
    peer = subprocess.Popen([sys.executable, "-c", code])
    try:
        while not (bridge.vehicles[0].connected and bridge.vehicles[0].engaged):
            bridge.step()  # real-time paced until the peer answers
            if peer.poll() is not None:
                raise SystemExit("the peer process exited before connecting")
        bridge.run(1.0)  # warm-up: take-off
        rates, cpu_us, peer_us = [], [], []
        for k in range(args.runs):
            late0 = bridge.vehicles[0].stats.late_steps
            t0, c0, p0 = time.perf_counter(), time.process_time(), _cpu_s(peer.pid)
            for _ in range(args.steps):
                bridge.step()
            wall, cpu, peer_cpu = time.perf_counter() - t0, time.process_time() - c0, _cpu_s(peer.pid) - p0
            rates.append(args.steps / wall)
            cpu_us.append(cpu / args.steps * 1e6)
            peer_us.append(peer_cpu / args.steps * 1e6)
            late = bridge.vehicles[0].stats.late_steps - late0
            print(f"run {k + 1}: {rates[-1]:7.0f} steps/s ({rates[-1] / 250:.1f}x real time), wall "
                  f"{wall / args.steps * 1e6:.0f} us/step; CPU per step: bridge {cpu_us[-1]:.0f} us, peer "
                  f"{peer_us[-1]:.0f} us; late steps {late}, load {os.getloadavg()[0]:.1f}", flush=True)
        z = sim.truth().position[0, 2]
        print(f"peer parser {args.peer_parser}; drone at z = {z:.3f} m after {sim.time:.1f} s simulated; "
              f"late steps in total {bridge.vehicles[0].stats.late_steps}; CPU cores {os.cpu_count()}")
        median = statistics.median(rates)
        b_us, p_us = statistics.median(cpu_us), statistics.median(peer_us)
        print(f"CPU per step (medians): bridge {b_us:.0f} us, peer {p_us:.0f} us: {1e6 / (b_us + p_us):.0f} steps/s "
              f"if the two never overlapped, {1e6 / max(b_us, p_us):.0f} at most with a free core each")
    finally:
        bridge.close()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
    print(f"hil_lockstep_steps_per_s: {median:.0f}")


def betaflight(args) -> None:
    import viper_sim  # noqa: F401  (headless MuJoCo default)
    from viper_sim.mavlink.betaflight_run import betaflight_fleet
    from viper_sim.sim.multirotor import MultiDroneSim
    from viper_sim.sim.scene import build_scene

    steps = args.steps if args.steps != 2500 else 3000
    sim = MultiDroneSim(build_scene(None, 1, airframe="whoop75", timestep=0.001))
    with betaflight_fleet(sim, packet_clock=False if args.wall_clock else None) as (bridge, pilot, procs, build):
        pilot.arm()
        pilot.take_off()
        pilot.run_until(lambda: pilot.done.all(), 10.0)
        v = bridge.vehicles[0]
        rates, cpu_us, fw_us = [], [], []
        for k in range(args.runs):
            late0 = v.stats.late_steps
            t0, c0, f0 = time.perf_counter(), time.process_time(), _cpu_s(procs[0].proc.pid)
            pilot.run_until(lambda: False, steps * bridge.config.step_s - 1e-9)
            wall = time.perf_counter() - t0
            rates.append(steps / wall)
            cpu_us.append((time.process_time() - c0) / steps * 1e6)
            fw_us.append((_cpu_s(procs[0].proc.pid) - f0) / steps * 1e6)
            print(f"run {k + 1}: {rates[-1]:7.0f} steps/s ({rates[-1] * bridge.config.step_s:.2f}x real time), "
                  f"CPU per step: bridge {cpu_us[-1]:.0f} us, firmware {fw_us[-1]:.0f} us; late steps "
                  f"{v.stats.late_steps - late0}, load {os.getloadavg()[0]:.1f}", flush=True)
        z = sim.truth().position[0, 2]
        print(f"Betaflight {build.info['firmware_version']} SITL (patches {', '.join(build.info['patches'])}; "
              f"{'packet' if procs[0].packet_clock else 'wall'} clock); whoop at z = {z:.3f} m after "
              f"{sim.time:.1f} s simulated; CPU cores {os.cpu_count()}")
    median = statistics.median(rates)
    print(f"real-time factor (median): {median * 0.001:.2f}")
    print(f"betaflight_lockstep_steps_per_s: {median:.0f}")


if __name__ == "__main__":
    main()

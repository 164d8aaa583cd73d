"""Wall time of the demo mission (``missions/demo.yaml``) and the share of each layer.

Runs the demo mission as ``viper-sim demo`` does (generated 100 m map, 3 Crazyflies,
``mujoco+flow``, the recommended policy, full report) ``--repeats`` times into
temporary folders and prints, per run, the wall time and the seconds spent in each
layer (planning, the 2D world, physics + control, estimation, rendering, MAVLink), then
the median. Target: the demo in under 3 minutes on the project's 2-core machine.

    python benchmarks/mission_speed.py [--repeats 3] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from viper_sim.demo import demo_mission
from viper_sim.missions.spec import parse_set_option

LAYERS = ("planning", "world_2d", "physics", "estimation", "rendering", "mavlink")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    overrides = dict(parse_set_option(o) for o in args.overrides)
    walls, shares = [], {k: [] for k in LAYERS}
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            s = demo_mission(overrides).run(out=tmp, progress=False).summary
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        t = s["timing_s"]
        walls.append(wall)
        for k in LAYERS:
            shares[k].append(t.get(k, 0.0) / wall)
        layers = ", ".join(f"{k} {t.get(k, 0.0):.1f} s" for k in LAYERS)
        print(f"run {rep + 1}/{args.repeats}: {wall:.1f} s wall ({cpu:.1f} s CPU), {s['steps']} steps, "
              f"{s['flight_time_s']:.1f} s flown, end {s['end']}; {layers}", flush=True)
    for k in LAYERS:
        print(f"mission_share_{k}: {100 * statistics.median(shares[k]):.1f} %")
    print(f"mission_demo_wall_s: {statistics.median(walls):.1f} s")


if __name__ == "__main__":
    main()

"""Evaluation throughput: episodes per minute of the Durham baseline at n = 4, unknown maps,
unbounded evader, through the real harness (``viper-sim eval``'s code path) with 2 worker processes.

Maps: the held-out ViPER maps 3901... from ../shared when present (what the README table uses),
else the project's generated dungeons. Each repeat evaluates a fresh set of maps into a temporary
folder; the figure is the median over repeats. Target: 100 maps x 1 run in under 5 minutes on 2
cores, i.e. at least 20 episodes per minute.

    python benchmarks/eval_speed.py [--maps-per-repeat 12] [--repeats 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from viper_sim.evaluation.harness import EvalSettings, Evaluation
from viper_sim.evaluation.map_sources import resolve_maps

SHARED = Path(__file__).resolve().parents[2] / "shared" / "maps" / "viper_train"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--maps-per-repeat", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    k, r = args.maps_per_repeat, args.repeats
    if SHARED.is_dir():
        maps = resolve_maps(str(SHARED), map_range=f"3901-{3900 + k}")
        label = f"ViPER maps 3901-{3900 + k}"
    else:
        maps = resolve_maps(f"generated:{k}")
        label = f"generated:{k}"
    rates = []
    for rep in range(r):
        with tempfile.TemporaryDirectory() as tmp:
            ev = Evaluation(maps=maps, agents=[4], runs_per_map=1, settings=EvalSettings(planner="durham", seed=0),
                            out=Path(tmp), workers=args.workers, progress=False)
            t0 = time.perf_counter()
            s = ev.run()
            dt = time.perf_counter() - t0
        rate = 60.0 * s["runs_done"] / dt
        rates.append(rate)
        print(f"repeat {rep + 1}/{r}: {s['runs_done']} episodes in {dt:.1f} s = {rate:.1f} episodes/min "
              f"(success {100 * s['by_n']['4']['success_rate']:.0f} %, "
              f"mean steps {s['by_n']['4']['mean_steps']:.0f})", flush=True)
    med = statistics.median(rates)
    print(f"maps: {label}; workers: {args.workers}; 100 maps x 1 run would take {100 / med:.1f} min (target < 5 min)")
    print(f"eval_speed_durham_n4: {med:.1f} episodes/min")


if __name__ == "__main__":
    main()

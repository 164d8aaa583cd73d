"""``viper-sim eval``: Table-1 style evaluation of a planner over many maps."""

from __future__ import annotations

import argparse
from pathlib import Path

from viper_sim.errors import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a planner over many maps (success rate, trajectory length); resumable",
        description="Run a planner on every map x team size x run, in parallel; write runs.csv, trace.jsonl, "
        "summary.json and the Fig. 4 plot into --out, print the Table-1 style table. Rerunning the same "
        "command resumes an interrupted evaluation.",
    )
    p.add_argument("--planner", default="durham", help="durham | greedy | random | policy:PATH (default durham)")
    p.add_argument("--agents", type=int, nargs="+", default=[3, 4, 5], help="team sizes (default 3 4 5)")
    p.add_argument("--maps", required=True, help="folder of .png/.npy maps, one map file, or generated:N")
    p.add_argument("--map-range", default=None, help="keep only numbered map files FIRST-LAST (e.g. 3901-4000)")
    p.add_argument("--limit-maps", type=int, default=None, help="use only the first M maps")
    p.add_argument("--runs-per-map", type=int, default=1, help="runs per map and team size, each with its own start (default 1)")
    p.add_argument("--speed", default="unbounded", help="evader speed: unbounded | bounded:V (m per step)")
    p.add_argument("--map-mode", choices=["unknown", "known"], default="unknown")
    p.add_argument("--max-length", type=float, default=None, help="failure limit in m (default 1000, 3000 for maps over 100 m)")
    p.add_argument("--max-steps", type=int, default=128, help="failure limit in decision steps (default 128)")
    p.add_argument("--fail-at-explored", type=float, default=None,
                   help="one random agent stops moving and sensing once this share of the free space is explored (Fig. 7)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--ray-address", default=None, help="run the episodes as Ray tasks on this cluster ('auto', ADDRESS, or 'local')")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder (resumed when it holds an evaluation with the same settings)")
    p.add_argument("--no-plot", action="store_true", help="skip the Fig. 4 plot")
    p.add_argument("--quiet", action="store_true", help="no per-run progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from viper_sim.evaluation.harness import Evaluation, EvalSettings, format_table, parse_speed
    from viper_sim.evaluation.map_sources import load_map_source, resolve_maps
    from viper_sim.planners import make_planner

    speed = parse_speed(args.speed)
    if not args.agents or any(n < 1 for n in args.agents):
        raise ConfigError(f"--agents {args.agents}: expected one or more positive team sizes.")
    if args.runs_per_map < 1:
        raise ConfigError(f"--runs-per-map {args.runs_per_map}: expected a positive number.")
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: expected a positive number of processes.")
    if args.max_length is not None and not args.max_length > 0:
        raise ConfigError(f"--max-length {args.max_length}: expected a positive length in metres.")
    if args.fail_at_explored is not None and not 0.0 <= args.fail_at_explored <= 1.0:
        raise ConfigError(f"--fail-at-explored {args.fail_at_explored}: expected a share between 0 and 1.")
    maps = resolve_maps(args.maps, limit=args.limit_maps, map_range=args.map_range)
    make_planner(args.planner)  # a bad planner spec or checkpoint fails here, before any worker starts
    for m in maps:
        load_map_source(m.source)  # every map loads and validates before the first run
    settings = EvalSettings(
        planner=args.planner,
        speed=speed,
        known_map=args.map_mode == "known",
        max_length=args.max_length,
        max_steps=args.max_steps,
        fail_at_explored=args.fail_at_explored,
        seed=args.seed,
    )
    ev = Evaluation(maps=maps, agents=list(dict.fromkeys(args.agents)), runs_per_map=args.runs_per_map, settings=settings,
                    out=Path(args.out), workers=args.workers, ray_address=args.ray_address, maps_spec=args.maps,
                    progress=not args.quiet)
    summary = ev.run()
    print(format_table(summary))
    if not args.no_plot and summary["runs_done"]:
        from viper_sim.viz.plots import plot_cleared_vs_length

        png = Path(args.out) / "fig4_cleared_vs_length.png"
        plot_cleared_vs_length([Path(args.out)], png)
        print(f"wrote {Path(args.out) / 'runs.csv'}, {Path(args.out) / 'summary.json'}, {png}")
    return 0

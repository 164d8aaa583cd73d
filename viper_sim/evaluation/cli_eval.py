"""``viper-sim eval``: Table-1 style evaluation of a planner over many maps."""

from __future__ import annotations

import argparse
from pathlib import Path

from viper_sim.cli_args import check_ray_address, check_work, flags, float_in, int_in, output_dir, seed, share
from viper_sim.errors import ConfigError, MapError
from viper_sim.evaluation.map_sources import MAP_MODES

MAX_RUNS = 1_000_000  # maps x team sizes x runs per map of one evaluation

# how resolve_maps names its arguments in errors -> this command's flags (cli_args.flags)
MAP_FLAGS = {"maps": "--maps", "map range": "--map-range", "map limit": "--limit-maps"}
# how the harness names its settings in errors -> this command's flags
RUN_FLAGS = {"speed": "--speed", "ray address": "--ray-address"}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a planner over many maps (success rate, trajectory length); resumable",
        description="Run a planner on every map x team size x run, in parallel; write runs.csv, trace.jsonl, "
        "summary.json and the Fig. 4 plot into --out, print the Table-1 style table. Rerunning the same "
        "command resumes an interrupted evaluation.",
    )
    p.add_argument(
        "--planner",
        default="durham",
        help="durham | greedy | random | search[:OPTIONS] | policy:PATH | policy:recommended | policy-sampled:PATH | "
        "teacher:search / teacher:lookahead (privileged DAgger teachers, measured as planners) (default durham)",
    )
    p.add_argument("--agents", type=int_in(1, 64), nargs="+", default=[3, 4, 5], help="team sizes (default 3 4 5)")
    p.add_argument("--maps", required=True, nargs="+",
                   help="one or more of: a folder of .png/.npy maps, a map file, generated:N")
    p.add_argument("--map-range", default=None, help="keep only numbered map files FIRST-LAST (e.g. 3901-4000)")
    p.add_argument("--limit-maps", type=int_in(1), default=None, help="use only the first M maps")
    p.add_argument(
        "--runs-per-map",
        type=int_in(1, 10_000),
        default=1,
        help="runs per map and team size, each with its own start (default 1)",
    )
    p.add_argument("--speed", default="unbounded", help="evader speed: unbounded | bounded:V (m per step)")
    p.add_argument("--map-mode", choices=MAP_MODES, default="unknown")
    p.add_argument(
        "--max-length",
        type=float_in(0, 1e6, lo_open=True),
        default=None,
        help="failure limit in m (default 1000, 3000 for maps over 100 m)",
    )
    p.add_argument(
        "--max-steps", type=int_in(1, 100_000), default=128, help="failure limit in decision steps (default 128)"
    )
    p.add_argument(
        "--fail-at-explored",
        type=share,
        default=None,
        help="one random agent stops moving and sensing once this share of the free space is explored (Fig. 7)",
    )
    p.add_argument("--workers", type=int_in(1, 256), default=1, help="parallel worker processes (default 1)")
    p.add_argument(
        "--ray-address",
        default=None,
        help="run the episodes as Ray tasks on this cluster ('auto', ADDRESS, or 'local')",
    )
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument(
        "--out",
        type=output_dir,
        required=True,
        help="output folder (resumed when it holds an evaluation with the same settings)",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the Fig. 4 plot")
    p.add_argument("--quiet", action="store_true", help="no per-run progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.evaluation.harness import EvalSettings, Evaluation, make_planner, parse_speed
    from viper_sim.evaluation.map_sources import load_map_source, resolve_maps
    from viper_sim.maps.validate import evaluation_problem
    from viper_sim.pursuit import WorldConfig

    # Everything is validated here, before the output folder is created: a refused run leaves nothing.
    with flags(RUN_FLAGS):
        speed = parse_speed(args.speed)
    with flags(MAP_FLAGS):
        maps = resolve_maps(args.maps, limit=args.limit_maps, map_range=args.map_range)
    team_sizes = list(dict.fromkeys(args.agents))
    check_work(
        "the evaluation",
        len(maps) * len(team_sizes) * args.runs_per_map,
        MAX_RUNS,
        "runs",
        "use fewer maps, team sizes or --runs-per-map",
    )
    make_planner(args.planner)  # a bad planner spec or checkpoint fails here, before any worker starts
    node_spacing = WorldConfig().node_spacing
    for m in maps:
        occ = load_map_source(m.source)  # every map loads and validates before the first run
        problem = evaluation_problem(occ, n_agents=max(team_sizes), node_spacing=node_spacing)
        if problem is not None:
            raise MapError(f"{problem.rstrip('.')} (--agents {' '.join(map(str, team_sizes))}).")
    if args.fail_at_explored is not None and min(team_sizes) < 2:
        raise ConfigError(
            "--fail-at-explored needs teams of at least 2 agents (one fails, the others go on); "
            f"got --agents {' '.join(map(str, team_sizes))}."
        )
    check_ray_address(args.ray_address)
    settings = EvalSettings(
        planner=args.planner,
        speed=speed,
        known_map=args.map_mode == "known",
        max_length=args.max_length,
        max_steps=args.max_steps,
        fail_at_explored=args.fail_at_explored,
        seed=args.seed,
    )
    ev = Evaluation(
        maps=maps,
        agents=team_sizes,
        runs_per_map=args.runs_per_map,
        settings=settings,
        out=Path(args.out),
        workers=args.workers,
        ray_address=args.ray_address,
        maps_spec=" ".join(args.maps),
        progress=not args.quiet,
    )
    with flags(RUN_FLAGS):
        summary = ev.run()
    print(format_table(summary))
    if not args.no_plot and summary["runs_done"]:
        # deferred: the CLI imports every command module at start; a command's code loads when it runs
        from viper_sim.evaluation.records import read_evaluation
        from viper_sim.viz.plots import plot_cleared_vs_length

        png = Path(args.out) / "fig4_cleared_vs_length.png"
        plot_cleared_vs_length([read_evaluation(args.out)], png)
        print(f"wrote {Path(args.out) / 'runs.csv'}, {Path(args.out) / 'summary.json'}, {png}")
    return 0


def format_table(summary: dict) -> str:
    """Table-1 style text: success rate, mean length the paper's way (failures at the budget) in parentheses,
    then the mean length as reached and over successes only."""
    head = (f"planner {summary['planner']} | {summary['map_mode']} maps | {summary['speed']} evader | "
            f"{summary['n_maps']} maps x {summary['runs_per_map']} run(s)"
            + (f" | agent fails at {summary['fail_at_explored']:g} explored"
               if summary.get("fail_at_explored") is not None else ""))
    lines = [head, f"{'n':>3}  {'success (mean length m, failures at budget)':>43}  {'mean length reached':>19}  "
                   f"{'mean length, successes':>22}  {'runs':>9}"]
    for n, s in summary["by_n"].items():
        mls = f"{s['mean_length_success']:.1f}" if s["mean_length_success"] is not None else "-"
        lines.append(f"{n:>3}  {100 * s['success_rate']:>27.1f} % ({s['mean_length']:>7.1f})    "
                     f"{s['mean_length_reached']:>19.1f}  {mls:>22}  "
                     f"{s['runs']:>4}/{summary['runs_expected_per_n'].get(n, s['runs']):<4}")
    if not summary["complete"]:
        lines.append(f"(incomplete: {summary['runs_done']} of {summary['runs_total']} runs; "
                     "rerun the same command to resume)")
    return "\n".join(lines)

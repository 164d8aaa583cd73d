"""``viper-sim render-episode`` (GIF of one episode) and the plot commands (Fig. 4, Fig. 7).

Parsing only: the episode is replayed by ``evaluation/replay.py`` (frames by ``viz/episode_gif.py``),
evaluation folders are read by ``evaluation/records.py``, the figures are drawn by ``viz/plots.py``."""

from __future__ import annotations

import argparse

from viper_sim.cli_args import flags, float_in, int_in, output_dir, output_file, seed, share
from viper_sim.evaluation.map_sources import MAP_MODES


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render-episode",
        help="play one episode and write it as a GIF (one frame per decision step)",
        description="Play one episode with a planner and write a GIF; the same --seed and --run as viper-sim eval "
        "replay that evaluation run on that map.",
    )
    p.add_argument("--map", required=True, help="map file (.png/.npy) or generated:SEED")
    p.add_argument("--planner", default="durham", help="durham | greedy | random | policy:PATH")
    p.add_argument("--agents", type=int_in(1, 64), default=4)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--run", type=int_in(0, 10_000), default=0, help="run index (as in viper-sim eval; default 0)")
    p.add_argument("--speed", default="unbounded", help="unbounded | bounded:V")
    p.add_argument("--map-mode", choices=MAP_MODES, default="unknown")
    p.add_argument("--max-length", type=float_in(0, 1e6, lo_open=True), default=None)
    p.add_argument("--max-steps", type=int_in(1, 100_000), default=128)
    p.add_argument("--fail-at-explored", type=share, default=None)
    p.add_argument("--scale", type=int_in(1, 16), default=2, help="pixels per map cell (default 2)")
    p.add_argument("--frame-ms", type=int_in(10, 60_000), default=200, help="milliseconds per frame (default 200)")
    p.add_argument("--no-graph", action="store_true", help="do not draw the viewpoint graph")
    p.add_argument("--frames", type=output_dir, default=None, help="also write every frame as PNG into this folder")
    p.add_argument("--final-png", type=output_file, default=None, help="also write the last frame as this PNG")
    p.add_argument("--out", type=output_file, required=True, help="GIF file to write")
    p.set_defaults(func=run_render)

    q = subparsers.add_parser(
        "plot-cleared", help="Fig. 4: cleared rate vs trajectory length over one or more evaluations"
    )
    q.add_argument("evals", nargs="+", help="output folders of viper-sim eval")
    q.add_argument("--max-length", type=float_in(0, 1e6, lo_open=True), default=None, help="x-axis limit in m")
    q.add_argument("--agents", type=int_in(1, 64), nargs="+", default=None, help="only these team sizes")
    q.add_argument("--out", type=output_file, required=True, help="PNG file to write")
    q.set_defaults(func=run_plot_cleared)

    r = subparsers.add_parser(
        "plot-robustness", help="Fig. 7: success and length when an agent fails half way (n -> n-1 vs n-1 vs n)"
    )
    r.add_argument("--failure", required=True, help="eval folder run with --fail-at-explored")
    r.add_argument(
        "--baseline", required=True, help="eval folder of the same planner without failures, with team sizes n-1 and n"
    )
    r.add_argument("--out", type=output_file, required=True, help="PNG file to write")
    r.set_defaults(func=run_plot_robustness)


def run_render(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.evaluation.replay import render_episode
    from viper_sim.viz.episode_gif import save_gif, save_png

    with flags({"agents": "--agents", "map": "--map", "speed": "--speed"}):
        result, rec = render_episode(args.map, args.planner, args.agents, args.seed, args.run, args.speed,
                                     args.map_mode, args.max_length, args.fail_at_explored, args.scale,
                                     not args.no_graph, args.frames, args.max_steps)
    save_gif(rec.frames, args.out, frame_ms=args.frame_ms)
    if args.final_png:
        save_png(rec.frames[-1], args.final_png)
    row = result["row"]
    print(
        f"{row['planner']} on {row['map']}, n={row['n']}: "
        f"{'success' if row['success'] else 'failure (' + row['end'] + ')'}, "
        f"trajectory length {row['trajectory_length']:.1f} m, {row['steps']} steps, "
        f"cleared {100 * row['cleared_rate']:.1f} %"
    )
    print(f"wrote {args.out} ({len(rec.frames)} frames)" + (f" and {args.final_png}" if args.final_png else ""))
    return 0


def run_plot_cleared(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.evaluation.records import check_eval_folder, read_evaluation
    from viper_sim.viz.plots import plot_cleared_vs_length

    for d in args.evals:
        check_eval_folder(d, "evals:")
    out = plot_cleared_vs_length(
        [read_evaluation(d) for d in args.evals], args.out, max_length=args.max_length, agents=args.agents
    )
    print(f"wrote {out}")
    return 0


def run_plot_robustness(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.evaluation.records import check_eval_folder, read_evaluation
    from viper_sim.viz.plots import plot_robustness

    check_eval_folder(args.failure, "--failure")
    check_eval_folder(args.baseline, "--baseline")
    out = plot_robustness(read_evaluation(args.failure), read_evaluation(args.baseline), args.out)
    print(f"wrote {out}")
    return 0

"""``viper-sim demo``: one 2D pursuit-evasion episode, end to end, in seconds.

A seeded dungeon from the project's own generator, four agents with the Durham
baseline, an unknown map and an arbitrarily fast evader; writes the episode as a
GIF and its last frame as a PNG, and prints the outcome.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

DEMO_AGENTS = 4


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="a 2D episode on a generated map with the Durham planner (GIF + PNG)")
    p.add_argument("--out", default="viper_demo", help="output folder (default ./viper_demo)")
    p.add_argument("--seed", type=int, default=0, help="map and start seed (default 0)")
    p.set_defaults(func=run)


def run_demo(out: str | Path = "viper_demo", seed: int = 0) -> dict:
    """Play the demo episode; returns the eval row plus the written file paths."""
    from viper_sim.viz.cli_render import render_episode
    from viper_sim.viz.episode_gif import save_gif, save_png

    t0 = time.perf_counter()
    out = Path(out)
    result, rec = render_episode(f"generated:{seed}", "durham", DEMO_AGENTS, seed=seed, scale=2)
    gif = save_gif(rec.frames, out / "demo_episode.gif")
    png = save_png(rec.frames[-1], out / "demo_final.png")
    row = dict(result["row"])
    row.update(gif=str(gif), png=str(png), frames=len(rec.frames), demo_wall_s=round(time.perf_counter() - t0, 2))
    return row


def run(args: argparse.Namespace) -> int:
    row = run_demo(args.out, args.seed)
    outcome = "SUCCESS: every free cell cleared" if row["success"] else f"FAILURE ({row['end']} limit reached)"
    print(f"demo: generated:{args.seed} dungeon, {row['n']} agents, Durham planner, unknown map, unbounded evader")
    print(f"outcome: {outcome}; trajectory length {row['trajectory_length']:.1f} m, {row['steps']} steps, "
          f"cleared {100 * row['cleared_rate']:.1f} %, explored {100 * row['explored_rate']:.1f} %")
    print(f"wrote {row['gif']} ({row['frames']} frames) and {row['png']} in {row['demo_wall_s']:.1f} s")
    return 0

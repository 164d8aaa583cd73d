"""``viper-sim demo``: the whole pipeline on one command, ``missions/demo.yaml``.

A generated dungeon, the recommended planner's decisions, three Crazyflies flying the
plan in MuJoCo on their own optical-flow odometry with a UWB position fix (conservative clearing),
simulated evaders, and a report
folder (``--out``, default ``out/demo``) with ``summary.json`` written last.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from viper_sim.cli_args import output_dir
from viper_sim.errors import ConfigError

DEMO_MISSION = Path(__file__).resolve().parents[1] / "missions" / "demo.yaml"


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="the demo mission: generated map, recommended planner, 3 Crazyflies on "
                              "flow odometry and a UWB fix in MuJoCo, report into out/demo")
    p.add_argument("--out", type=output_dir, default="out/demo", help="report folder (default out/demo)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of missions/demo.yaml, e.g. --set flight.fidelity=ideal (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def demo_mission(overrides: dict | None = None):
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.missions.mission import Mission

    if not DEMO_MISSION.is_file():
        raise ConfigError(f"{DEMO_MISSION}: the demo mission file is missing from this install "
                          "(install the project from its checkout: pip install -e .).")
    return Mission.from_file(DEMO_MISSION, overrides)


def run(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.missions.cli_missions import parse_set_option, run_mission_and_print

    mission = demo_mission(dict(parse_set_option(o) for o in args.overrides))
    sp = mission.spec
    print(f"demo: {DEMO_MISSION.name}: generated dungeon (seed {sp.map.seed}), {sp.team.size} x {sp.team.airframe}, "
          f"planner {sp.planner}, fidelity {sp.flight.fidelity}, arena scale {sp.flight.arena_scale:g}", flush=True)
    return run_mission_and_print(mission, args.out, args.quiet)

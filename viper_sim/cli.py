"""The ``viper-sim`` command.

Each layer contributes its sub-commands through a ``register(subparsers)`` function
in its own ``cli_*.py`` module, listed in ``COMMAND_MODULES``. Errors of the
project's own types become one message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from viper_sim.errors import ViperError

# Each module defines register(subparsers); add yours here.
COMMAND_MODULES = [
    "viper_sim.maps.cli_maps",
    "viper_sim.estimation.cli_odometry",
    "viper_sim.sim.cli_scene",
    "viper_sim.control.cli_tune",
    "viper_sim.learning.cli_train",
    "viper_sim.evaluation.cli_eval",
    "viper_sim.viz.cli_render",
    "viper_sim.demo",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="viper-sim", description="Drone pursuit-evasion: maps, planners, MuJoCo flight, MAVLink.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except ViperError as exc:
        print(f"viper-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("viper-sim: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())

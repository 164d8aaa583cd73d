"""``viper-sim campaign MISSION.yaml --seeds 0:50 --vary KEY=V1,V2 ... --out DIR`` and ``campaign --report DIR``."""

from __future__ import annotations

import argparse
from pathlib import Path

from viper_sim.cli_args import flags, output_dir
from viper_sim.errors import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "campaign", help="run a mission over seeds x varied keys (in parallel, resumable) and tabulate the outcomes",
        description="Every combination of the --vary values times every seed, each an ordinary mission run with its "
        "own report folder under DIR/runs/; a killed campaign resumes where it stopped when run again with the same "
        "arguments. Prints a table per combination (true success with a 95 % interval, cleared rates, false "
        "clearance, position error, length, times) and the sim-to-real gap; DIR/campaign.json (written last) "
        "holds it for scripts.")
    p.add_argument("mission", nargs="?", help="mission YAML file (see missions/README.md), or a campaign file "
                   "(top level campaign: mission, seeds, combinations, vary, set, workers; see campaign_demo.yaml)")
    p.add_argument("--seeds", default=None, help="START:STOP (0:50 = 0..49), one seed, or a list 0,3,9 "
                   "(default: the campaign file's, else 0:10)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="a mission key (any --set accepts) and its values, e.g. --vary flight.fidelity=ideal,mujoco "
                   "(repeatable: every combination runs)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field in every run (repeatable)")
    p.add_argument("--seed-keys", default=None, help="the mission keys each run's seed is written to, comma "
                   "separated (default: seed; add map.seed for a new map per seed)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, help="local worker processes (default: the campaign "
                       "file's, else 1)")
    where.add_argument("--ray", dest="ray_address", default=None, metavar="ADDRESS",
                       help="run on the Ray cluster at ADDRESS (ray://host:10001, or 'local'); the cluster reads the "
                       "mission file at the same path and sends each report back")
    p.add_argument("--out", type=output_dir, default=None, help="campaign folder (default out/campaign)")
    p.add_argument("--report", metavar="DIR", default=None, help="print the table of the campaign in DIR again")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=campaign_cmd)


def campaign_cmd(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.missions.campaign import (
        Campaign,
        CampaignPlan,
        format_campaign,
        parse_seeds,
        parse_vary,
        read_campaign,
        read_campaign_file,
    )
    from viper_sim.missions.cli_missions import parse_set_option

    if args.report is not None:
        if args.mission is not None:
            raise ConfigError("campaign --report DIR prints a finished campaign; give no mission file with it.")
        print(format_campaign(read_campaign(args.report)))
        return 0
    if args.mission is None:
        raise ConfigError("campaign: give a mission file (viper-sim campaign MISSION.yaml --seeds 0:10 ...) or "
                          "--report DIR.")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"campaign --workers {args.workers}: expected at least 1.")
    seed_keys = tuple(k.strip() for k in (args.seed_keys or "").split(",") if k.strip())
    if args.seed_keys is not None and not seed_keys:
        raise ConfigError("campaign --seed-keys: expected at least one mission key, e.g. seed.")
    # a campaign file gives the defaults; the options add to it (--vary, --set) or replace it (--seeds, ...)
    kw = read_campaign_file(args.mission) if Path(args.mission).is_file() else None
    kw = kw or {"mission": args.mission, "seeds": parse_seeds("0:10"), "listed": [], "vary": [], "sets": {},
                "seed_keys": ("seed",), "workers": 1}
    with flags({"seeds": "--seeds", "vary": "--vary"}):  # the library names the value, the command line the flag
        seeds = parse_seeds(args.seeds) if args.seeds is not None else kw["seeds"]
        varied = [parse_vary(v) for v in args.vary]
    plan = CampaignPlan.build(kw["mission"], seeds,
                              kw["vary"] + varied,
                              {**kw["sets"], **dict(parse_set_option(o) for o in args.overrides)},
                              seed_keys or kw["seed_keys"], kw["listed"])
    out = Path(args.out or "out/campaign")
    workers = args.workers if args.workers is not None else kw["workers"]
    result = Campaign(plan, out, workers, args.ray_address, progress=not args.quiet).run()
    print(format_campaign(result))
    print(f"campaign: {out}/ (campaign.json, campaign_table.txt, campaign_outcomes.png, runs/)")
    return 0

"""``viper-sim train --config FILE [--resume]``, ``viper-sim ship-policy RUN OUT`` and
``viper-sim export-onnx POLICY OUT``."""

from __future__ import annotations

import argparse
import sys

from viper_sim.cli_args import check_ray_address, int_in, output_dir, output_file
from viper_sim.errors import ConfigError
from viper_sim.io_atomic import check_output_path
from viper_sim.planners.choices import ATTENTION_FORMS
from viper_sim.typed_config import replace_path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the graph-attention policy (imitation warm start + discrete SAC)",
        description="Train the policy; every setting lives in the YAML config (see configs/train/).",
    )
    p.add_argument("--config", required=True, help="training config YAML (e.g. configs/train/cpu_small.yaml)")
    p.add_argument("--resume", action="store_true", help="continue the run in the config's run_dir from its checkpoint")
    p.add_argument(
        "--ray-address", default=None, help="join this Ray cluster for the rollout workers (default: a local one)"
    )
    p.add_argument(
        "--max-rounds",
        type=int_in(1),
        default=None,
        help="stop after this many rounds in this session (a checkpoint is written)",
    )
    p.set_defaults(func=_train)

    s = subparsers.add_parser(
        "ship-policy",
        help="copy a run's best (or latest) policy into policies/NAME/policy.pt (no replay, no optimiser)",
    )
    s.add_argument("run_dir", help="training run folder (runs/NAME)")
    s.add_argument("out_dir", type=output_dir, help="destination folder, e.g. policies/NAME")
    s.add_argument("--which", choices=["best", "latest"], default="best")
    s.add_argument(
        "--attention",
        choices=ATTENTION_FORMS,
        default=None,
        help="attention form stored for inference (same outputs; default: as trained)",
    )
    s.set_defaults(func=_ship)

    e = subparsers.add_parser("export-onnx", help="export a policy file to ONNX (onnxruntime-ready)")
    e.add_argument("policy", help="policies/NAME or a policy.pt file")
    e.add_argument("out", type=output_file, help="output .onnx path")
    e.set_defaults(func=_export)


def _train(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.learning.config import load_train_config
    from viper_sim.learning.trainer import Trainer

    cfg = load_train_config(args.config)
    _check_expert(cfg.imitation.expert, args.config)
    check_output_path(cfg.run_dir, "dir")  # before the trainer creates anything there
    check_ray_address(args.ray_address)
    if args.ray_address:
        cfg = replace_path(cfg, "rollout.ray_address", args.ray_address)
    trainer = Trainer(cfg, resume=args.resume, log=lambda s: print(s, flush=True))
    trainer.run(max_rounds=args.max_rounds)
    if args.max_rounds is not None:
        trainer.save()
    print(
        f"checkpoint: {trainer.ckpt_path}  policies: {trainer.run_dir / 'policy_latest.pt'}, "
        f"{trainer.run_dir / 'policy_best.pt'}",
        file=sys.stderr,
    )
    return 0


def _check_expert(spec: str, config_path: str) -> None:
    """The expert is built inside the rollout workers; refuse a bad spec here, before run_dir exists."""
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.planners import make_planner

    if spec == "lookahead" or spec.startswith("lookahead:"):
        pull = spec.partition(":")[2]
        try:
            ok = not pull or float(pull) >= 0
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(
                f"{config_path}: imitation.expert {spec!r}: expected lookahead or lookahead:PULL "
                f"with PULL a non-negative number."
            )
        return
    try:
        make_planner(spec)
    except ConfigError as exc:
        raise ConfigError(f"{config_path}: imitation.expert: {exc}") from None


def _ship(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.planners.policy_planner import load_policy_file, save_policy_file

    net, meta = load_policy_file(Path(args.run_dir) / f"policy_{args.which}.pt")
    if args.attention:
        net.cfg = dataclasses.replace(net.cfg, attention=args.attention)
    meta = dict(meta, network=net.cfg.to_dict(), shipped_from=f"{args.run_dir}/policy_{args.which}.pt")
    path = save_policy_file(Path(args.out_dir) / "policy.pt", net, meta)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


def _export(args: argparse.Namespace) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.planners.onnx_export import export_onnx
    from viper_sim.planners.policy_planner import load_policy_file

    net, _ = load_policy_file(args.policy)
    path = export_onnx(net, args.out)
    print(f"wrote {path}")
    return 0

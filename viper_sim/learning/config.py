"""The training configuration: one YAML file holds every setting (see configs/train/).

``run_dir`` is relative to the current directory; ``maps.viper_dir`` is taken from the
current directory when it exists there, else from the config file's folder.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import yaml

from viper_sim.errors import ConfigError

DEFAULTS: dict = {
    "name": "policy",
    "seed": 0,
    "run_dir": "runs/policy",
    "torch_threads": 1,
    "train_attention": "auto",  # attention form of training updates: auto | dense | gather (same outputs)
    "network": {"embed_dim": 64, "n_layers": 4, "n_heads": 4, "ff_dim": 256},
    "critic_network": {"embed_dim": 64, "n_layers": 3, "n_heads": 4, "ff_dim": 256},
    "world": {"evader_speed": None, "max_steps": 128, "max_length": 1000.0},
    "maps": {"viper_dir": None},
    # Curriculum stages, in order: a stage applies while episode < until_episode.
    # maps: generated (tiles: map sizes to draw from, in 5 m tiles, even) or viper (ids: [first, last], <= 3900).
    "curriculum": [{"until_episode": 1_000_000_000, "maps": "generated", "tiles": [20], "n_agents": [4, 4]}],
    "imitation": {"expert": "durham", "episodes": 100, "beta_start": 1.0, "beta_end": 0.2, "dataset_size": 20000, "batch_size": 32, "updates_per_round": 40, "lr": 1e-3,
                  # Warm start: behaviour-clone on the labelled dataset of another run's checkpoint first.
                  "warm_start_from": None, "warm_start_updates": 0},
    "sac": {
        "episodes": 0,
        "gamma": 1.0,
        "tau": 0.005,
        "lr_actor": 2e-5,
        "lr_critic": 2e-5,
        "lr_alpha": 2e-5,
        "init_alpha": 0.1,
        "target_entropy_scale": 0.01,
        "bc_weight": 0.0,
        "grad_clip": 10.0,
        "batch_size": 64,
        "replay_size": 10000,
        "learning_starts": 5000,
        "updates_per_round": 8,
    },
    "rollout": {"num_workers": 1, "episodes_per_round": 2, "ray_address": None},
    "validation": {"every_rounds": 10, "maps": [], "n_agents": [4]},
    "checkpoint": {"every_seconds": 300, "every_rounds": 0},
    "logging": {"tensorboard": True},
}


def _merge(base: dict, override: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in override.items():
        if k not in base:
            raise ConfigError(f"{where}: unknown setting {k!r}; expected one of {sorted(base)}.")
        if isinstance(base[k], dict) and k not in ("network", "critic_network", "world"):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}.{k}: expected a mapping, got {v!r}.")
            out[k] = _merge(base[k], v, f"{where}.{k}")
        elif k in ("network", "critic_network", "world"):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}.{k}: expected a mapping, got {v!r}.")
            out[k] = dict(base[k], **v)
        else:
            out[k] = v
    return out


def _resolve(path_value: str | None, config_dir: Path) -> str | None:
    """An existing path as given (absolute or from the current directory), else from the config's folder."""
    if not path_value:
        return path_value
    p = Path(os.path.expanduser(str(path_value)))
    if p.is_absolute() or p.exists() or not (config_dir / p).exists():
        return str(p)
    return str(config_dir / p)


def load_train_config(path: str | os.PathLike) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such training config file.")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]}).") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of settings at the top level.")
    cfg = _merge(DEFAULTS, raw, str(path))
    cfg["maps"]["viper_dir"] = _resolve(cfg["maps"]["viper_dir"], path.parent)
    cfg["imitation"]["warm_start_from"] = _resolve(cfg["imitation"]["warm_start_from"], path.parent)
    validate_train_config(cfg, str(path))
    return cfg


def validate_train_config(cfg: dict, where: str = "config") -> None:
    from viper_sim.planners.policy_net import PolicyNetConfig
    from viper_sim.pursuit import WorldConfig

    PolicyNetConfig.from_dict(cfg["network"])
    PolicyNetConfig.from_dict(cfg["critic_network"])
    try:
        WorldConfig(**cfg["world"])
    except TypeError as exc:
        raise ConfigError(f"{where}: world: {exc}.") from None
    stages = cfg["curriculum"]
    if not isinstance(stages, list) or not stages:
        raise ConfigError(f"{where}: curriculum must be a non-empty list of stages.")
    for i, st in enumerate(stages):
        kind = st.get("maps")
        if kind not in ("generated", "viper"):
            raise ConfigError(f"{where}: curriculum[{i}].maps must be 'generated' or 'viper', got {kind!r}.")
        if kind == "viper":
            lo, hi = st.get("ids", [1, 3900])
            if not (1 <= int(lo) <= int(hi) <= 3900):
                raise ConfigError(f"{where}: curriculum[{i}].ids {[lo, hi]} must lie within 1..3900 (maps 3901..4000 are the held-out test set).")
            if not cfg["maps"]["viper_dir"]:
                raise ConfigError(f"{where}: curriculum[{i}] uses ViPER maps but maps.viper_dir is not set.")
        if kind == "generated":
            tiles = st.get("tiles", [20])
            if not isinstance(tiles, list) or not tiles or any(int(t) < 8 or int(t) % 2 for t in tiles):
                raise ConfigError(f"{where}: curriculum[{i}].tiles must be a list of even map sizes >= 8 tiles (5 m each), got {tiles!r}.")
        lo, hi = st.get("n_agents", [4, 4])
        if not 1 <= int(lo) <= int(hi):
            raise ConfigError(f"{where}: curriculum[{i}].n_agents {[lo, hi]} must be [min, max] with 1 <= min <= max.")
    for spec in cfg["validation"]["maps"]:
        if str(spec).startswith("viper:") and int(str(spec).split(":")[1]) > 3900:
            raise ConfigError(f"{where}: validation map {spec} is in the held-out test set (3901..4000); validate on 1..3900 or generated maps.")
    ws = cfg["imitation"]["warm_start_from"]
    if int(cfg["imitation"]["warm_start_updates"]) > 0 and not ws:
        raise ConfigError(f"{where}: imitation.warm_start_updates is {cfg['imitation']['warm_start_updates']} but imitation.warm_start_from (a training checkpoint) is not set.")
    for key in ("episodes", "dataset_size", "batch_size", "updates_per_round", "warm_start_updates"):
        if int(cfg["imitation"][key]) < 0:
            raise ConfigError(f"{where}: imitation.{key} must be >= 0, got {cfg['imitation'][key]}.")
    if int(cfg["rollout"]["episodes_per_round"]) < 1:
        raise ConfigError(f"{where}: rollout.episodes_per_round must be >= 1.")

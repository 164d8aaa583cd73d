"""The training configuration: one YAML file holds every setting (see configs/train/).

:class:`TrainConfig` is a frozen dataclass tree built by :func:`viper_sim.typed_config.from_dict`,
so an unknown key, a wrong type or an out-of-range number is refused in one sentence naming
the file and the dotted field (``train.yaml: imitation.episodes must be an integer, got 'ten'.``).
A group left out of the file, or a key left out of a group, takes the defaults below.

``run_dir`` is relative to the current directory; ``maps.viper_dir`` and
``imitation.warm_start_from`` are taken from the current directory when they exist there,
else from the config file's folder. Checkpoints store the config as a plain mapping
(:func:`viper_sim.typed_config.to_dict`), so they load with ``weights_only=True``.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from viper_sim.errors import ConfigError
from viper_sim.learning.sac import SACKnobs
from viper_sim.planners.policy_net import AttentionForm, PolicyNetConfig
from viper_sim.pursuit.config import WorldConfig
from viper_sim.typed_config import Checked, bounds, from_dict, read_yaml_mapping

VIPER_TRAIN_IDS = (1, 3900)  # ViPER maps 3901..4000 are the held-out test set: never trained or validated on
MAX_EPISODES = 1_000_000_000
MIN_SOFT_TEMPERATURE = 1e-4  # imitation.soft_target_temperature: 0 (off) or at least this


@dataclass(frozen=True)
class MapsConfig(Checked):
    WHAT = "maps"

    viper_dir: str | None = None  # folder of the ViPER training PNGs (needed by viper curriculum stages)


def viper_map_id(spec: str) -> int | None:
    """N of a ``viper:N`` map spec, else None."""
    kind, _, rest = spec.partition(":")
    return int(rest) if kind == "viper" and rest.isdigit() else None


@dataclass(frozen=True)
class CurriculumStage(Checked):
    """A stage applies while ``episode < until_episode`` (stages in order; the last one goes on)."""

    WHAT = "curriculum stage"

    until_episode: int = field(default=MAX_EPISODES, metadata=bounds(0, MAX_EPISODES))
    maps: Literal["generated", "viper"] = "generated"
    tiles: tuple[int, ...] = field(default=(20,), metadata=bounds(8, 200))  # generated map sizes, in 5 m tiles, even
    ids: tuple[int, int] = field(default=VIPER_TRAIN_IDS, metadata=bounds(*VIPER_TRAIN_IDS))  # viper: [first, last]
    n_agents: tuple[int, int] = field(default=(4, 4), metadata=bounds(1, 64))  # team size drawn from [min, max]

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.tiles or any(t % 2 for t in self.tiles):
            raise ConfigError(f"tiles must be a non-empty list of even map sizes >= 8 tiles (5 m each), "
                              f"got {list(self.tiles)}.")
        if self.ids[0] > self.ids[1]:
            raise ConfigError(f"ids {list(self.ids)} must be [first, last] with first <= last.")
        if self.n_agents[0] > self.n_agents[1]:
            raise ConfigError(f"n_agents {list(self.n_agents)} must be [min, max] with min <= max.")


@dataclass(frozen=True)
class ImitationConfig(Checked):
    WHAT = "imitation"

    expert: str = "durham"  # planner spec, "lookahead[:PULL]" (expert.py), "search[:OPTIONS]" (search_teacher.py)
    episodes: int = field(default=100, metadata=bounds(0, MAX_EPISODES))
    beta_start: float = field(default=1.0, metadata=bounds(0, 1))  # DAgger: share of steps the expert drives
    beta_end: float = field(default=0.2, metadata=bounds(0, 1))
    dataset_size: int = field(default=20000, metadata=bounds(1, 10_000_000))
    batch_size: int = field(default=32, metadata=bounds(1, 65536))
    updates_per_round: int = field(default=40, metadata=bounds(0, 1_000_000))
    lr: float = field(default=1e-3, metadata=bounds(0, 1, lo_open=True))
    # Warm start: behaviour-clone on the labelled dataset of another run's checkpoint first.
    warm_start_from: str | None = None
    warm_start_updates: int = field(default=0, metadata=bounds(0, 100_000_000))
    # Or start the actor from a shipped policy file (policy.pt or its folder) with the same network.
    init_policy: str | None = None
    # > 0: imitate softmax(expert's per-slot scores / T) instead of its single label. Experts with
    # scores: lookahead (reward units: 1e-3 per cell, 1/30 and the pull per metre) and policy:PATH
    # (log-probabilities: T = 1 is the teacher network's own distribution).
    soft_target_temperature: float = field(default=0.0, metadata=bounds(0, 1e3))

    def __post_init__(self) -> None:
        super().__post_init__()
        t = self.soft_target_temperature
        if 0 < t < MIN_SOFT_TEMPERATURE:
            raise ConfigError(f"soft_target_temperature {t:g}: expected 0 (the expert's labels) or at least "
                              f"{MIN_SOFT_TEMPERATURE:g} (smaller overflows the softmax).")
        scored = self.expert == "lookahead" or self.expert.startswith(("lookahead:", "policy:"))
        if t > 0 and not scored:
            raise ConfigError(f"soft_target_temperature is {t:g} but expert "
                              f"{self.expert!r} gives no per-slot scores (use lookahead[:PULL] or policy:PATH, "
                              "or 0 for its labels).")
        if self.warm_start_updates > 0 and not self.warm_start_from:
            raise ConfigError(f"warm_start_updates is {self.warm_start_updates} but "
                              "warm_start_from (a training checkpoint) is not set.")


@dataclass(frozen=True)
class SacSection(SACKnobs):
    """The SAC phase: the learner's knobs (:class:`viper_sim.learning.sac.SACKnobs`, defined once) and its
    schedule."""

    episodes: int = field(default=0, metadata=bounds(0, MAX_EPISODES))
    batch_size: int = field(default=64, metadata=bounds(1, 65536))
    replay_size: int = field(default=10000, metadata=bounds(1, 10_000_000))
    learning_starts: int = field(default=5000, metadata=bounds(0, 100_000_000))
    updates_per_round: int = field(default=8, metadata=bounds(0, 1_000_000))


@dataclass(frozen=True)
class RolloutConfig(Checked):
    WHAT = "rollout"

    num_workers: int = field(default=1, metadata=bounds(0, 1024))  # 0: episodes run in the trainer's process
    episodes_per_round: int = field(default=2, metadata=bounds(1, 100_000))
    ray_address: str | None = None  # join this Ray cluster (default: start a local one)


@dataclass(frozen=True)
class ValidationConfig(Checked):
    WHAT = "validation"

    every_rounds: int = field(default=10, metadata=bounds(0, 1_000_000))  # 0: never
    maps: tuple[str, ...] = ()  # map specs, e.g. "viper:3881" or "generated:SEED:TILES"
    n_agents: tuple[int, ...] = field(default=(4,), metadata=bounds(1, 64))
    # starts per map and team size: 20 maps x 1 start cannot tell checkpoints apart (one map is 5 points)
    runs_per_map: int = field(default=1, metadata=bounds(1, 1000))

    def __post_init__(self) -> None:
        super().__post_init__()
        for spec in self.maps:
            viper_id = viper_map_id(spec)
            if viper_id is not None and viper_id > VIPER_TRAIN_IDS[1]:
                raise ConfigError(f"map {spec} is in the held-out test set (3901..4000); "
                                  "validate on 1..3900 or generated maps.")


@dataclass(frozen=True)
class CheckpointConfig(Checked):
    WHAT = "checkpoint"

    every_seconds: float = field(default=300.0, metadata=bounds(0, 1e7))
    every_rounds: int = field(default=0, metadata=bounds(0, 1_000_000))  # 0: by time only


@dataclass(frozen=True)
class LoggingConfig(Checked):
    WHAT = "logging"

    tensorboard: bool = True


@dataclass(frozen=True)
class TrainConfig(Checked):
    WHAT = "training config"

    name: str = "policy"
    seed: int = field(default=0, metadata=bounds(0, 2**31 - 1))
    run_dir: str = "runs/policy"
    torch_threads: int = field(default=1, metadata=bounds(1, 256))
    train_attention: AttentionForm = "auto"  # attention form of updates (same outputs)
    network: PolicyNetConfig = field(default_factory=lambda: PolicyNetConfig(embed_dim=64, n_layers=4, n_heads=4,
                                                                             ff_dim=256))
    critic_network: PolicyNetConfig = field(default_factory=lambda: PolicyNetConfig(embed_dim=64, n_layers=3, n_heads=4,
                                                                                    ff_dim=256))
    world: WorldConfig = field(default_factory=WorldConfig)  # n_agents comes from the curriculum
    maps: MapsConfig = field(default_factory=MapsConfig)
    curriculum: tuple[CurriculumStage, ...] = (CurriculumStage(),)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    sac: SacSection = field(default_factory=SacSection)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.curriculum:
            raise ConfigError("curriculum must be a non-empty list of stages.")
        for i, stage in enumerate(self.curriculum):
            if stage.maps == "viper" and not self.maps.viper_dir:
                raise ConfigError(f"curriculum[{i}] uses ViPER maps but maps.viper_dir is not set.")
        # Checkpoints are chosen on the validation maps: they must be maps the run never trains on.
        for j, spec in enumerate(self.validation.maps):
            viper_id = viper_map_id(spec)
            for i, stage in enumerate(self.curriculum):
                if viper_id is not None and stage.maps == "viper" and stage.ids[0] <= viper_id <= stage.ids[1]:
                    raise ConfigError(f"validation.maps[{j}] {spec} is also a training map (curriculum[{i}] ids "
                                      f"{stage.ids[0]}..{stage.ids[1]}); validate on maps the run never trains on.")

    @property
    def total_episodes(self) -> int:
        return self.imitation.episodes + self.sac.episodes

    def stage(self, episode: int) -> CurriculumStage:
        """The curriculum stage that applies to ``episode``."""
        return next((s for s in self.curriculum if episode < s.until_episode), self.curriculum[-1])


def _resolve(path_value: str | None, config_dir: Path) -> str | None:
    """An existing path as given (absolute or from the current directory), else from the config's folder."""
    if not path_value:
        return path_value
    p = Path(os.path.expanduser(str(path_value)))
    if p.is_absolute() or p.exists() or not (config_dir / p).exists():
        return str(p)
    return str(config_dir / p)


def train_config_from_dict(mapping: dict, where: str = "config", config_dir: Path | None = None) -> TrainConfig:
    """A TrainConfig from a mapping; relative paths are resolved against ``config_dir`` as described above."""
    cfg = from_dict(TrainConfig, mapping, where)
    if config_dir is None:
        return cfg
    return dataclasses.replace(
        cfg,
        maps=dataclasses.replace(cfg.maps, viper_dir=_resolve(cfg.maps.viper_dir, config_dir)),
        imitation=dataclasses.replace(cfg.imitation,
                                      warm_start_from=_resolve(cfg.imitation.warm_start_from, config_dir),
                                      init_policy=_resolve(cfg.imitation.init_policy, config_dir)),
    )


def load_train_config(path: str | os.PathLike) -> TrainConfig:
    """Read, check and resolve a training YAML; every problem is one ConfigError naming the file and field."""
    path = Path(path)
    raw = read_yaml_mapping(path, "training config")
    return train_config_from_dict(raw, str(path), path.parent)

"""Atomic training checkpoints that resume exactly.

A training checkpoint (``runs/NAME/checkpoint.pt``, git-ignored) holds everything a
resumed run needs: the config, the learner (networks, target networks, optimisers,
temperature, update count), the replay buffer contents, the trainer's counters and
every random state (numpy Generator, torch, Python). It is written through
:func:`viper_sim.io_atomic.atomic_path`, so killing the process at any moment leaves
the previous checkpoint intact. The previous one is also kept as ``checkpoint.prev.pt``.

The *shipped* policy file (``policies/NAME/policy.pt``) is much smaller: only the
policy network's config and weights plus a few facts about its training; see
:func:`viper_sim.planners.policy_planner.save_policy_file`.
"""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch

from viper_sim.errors import CheckpointError
from viper_sim.io_atomic import atomic_path

TRAINING_FORMAT = "viper-sim-training/1"


def rng_states(np_rng: np.random.Generator) -> dict:
    return {"numpy": np_rng.bit_generator.state, "torch": torch.get_rng_state(), "python": random.getstate()}


def restore_rng_states(state: dict, np_rng: np.random.Generator) -> None:
    np_rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])


def save_training_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` (plus the format tag) atomically; keep the previous file as .prev."""
    path = Path(path)
    payload = dict(payload, format=TRAINING_FORMAT)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
        if path.exists():
            _keep_previous(path)
    return path


def _keep_previous(path: Path) -> None:
    """Keep the current checkpoint as NAME.prev.pt without ever removing NAME.pt itself."""
    prev = path.with_name(path.stem + ".prev" + path.suffix)
    with atomic_path(prev) as tmp:
        tmp.unlink()
        try:
            os.link(path, tmp)  # a second name for the same bytes: instant, no copy
        except OSError:
            shutil.copy2(path, tmp)


def load_training_checkpoint(path: str | os.PathLike) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no training checkpoint there; start without --resume or point run_dir at an existing run.")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a torn or foreign file
        raise CheckpointError(f"{path}: cannot read the training checkpoint ({type(exc).__name__}: {exc}).") from None
    if not isinstance(payload, dict) or payload.get("format") != TRAINING_FORMAT:
        raise CheckpointError(f"{path}: not a viper-sim training checkpoint (expected format {TRAINING_FORMAT!r}).")
    return payload

"""Atomic training checkpoints that resume exactly.

A training checkpoint (``runs/NAME/checkpoint.pt``, git-ignored) holds everything a
resumed run needs: the config, the learner (networks, target networks, optimisers,
temperature, update count), the replay buffer contents, the trainer's counters and
every random state (numpy Generator, torch, Python). It is written through
:func:`viper_sim.io_atomic.atomic_path`, so killing the process at any moment leaves
the previous checkpoint intact. The previous one is also kept as ``checkpoint.prev.pt``.

Checkpoints are read with :func:`viper_sim.torch_io.load_plain_torch_file`
(``torch.load(weights_only=True)``): a file crafted by someone else can hold only
tensors, numbers, strings, lists, tuples and dicts, never code that runs on load.
Numpy arrays (the replay items) are stored as marked tensors (:func:`to_plain_data`).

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
from viper_sim.torch_io import from_plain_data, load_plain_torch_file, to_plain_data

TRAINING_FORMAT = "viper-sim-training/1"
# What a resume reads (Trainer.state()); warm_updates_done is optional (older checkpoints lack it).
RESUME_KEYS = (
    "config",
    "learner",
    "dataset",
    "replay",
    "episodes_done",
    "rounds_done",
    "wall_seconds",
    "best_score",
    "recent",
    "history",
    "validations",
    "rng",
)


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove ``.NAME.*.tmp`` files that a killed atomic write left in ``folder``; return them."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = sorted(folder.glob(".*.tmp"))
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def rng_states(np_rng: np.random.Generator) -> dict:
    return {"numpy": np_rng.bit_generator.state, "torch": torch.get_rng_state(), "python": random.getstate()}


def restore_rng_states(state: dict, np_rng: np.random.Generator) -> None:
    np_rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])


def save_training_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` (plus the format tag) atomically; keep the previous file as .prev."""
    path = Path(path)
    payload = to_plain_data(dict(payload, format=TRAINING_FORMAT))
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


def load_training_checkpoint(path: str | os.PathLike, require: tuple[str, ...] = ()) -> dict:
    """The checkpoint's payload (plain data, numpy arrays restored); ``require``: keys it must hold
    (``RESUME_KEYS`` for a resume), refused in one sentence when missing."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no training checkpoint there; start without --resume or point run_dir at an existing run."
        )
    payload = load_plain_torch_file(path, "training checkpoint")
    if not isinstance(payload, dict) or payload.get("format") != TRAINING_FORMAT:
        raise CheckpointError(f"{path}: not a viper-sim training checkpoint (expected format {TRAINING_FORMAT!r}).")
    missing = [k for k in require if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: the training checkpoint lacks {', '.join(missing)}.")
    return from_plain_data(payload)

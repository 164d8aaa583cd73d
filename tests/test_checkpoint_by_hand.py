"""Training checkpoints (learning/checkpoint.py): the round trip of everything a resume needs, the
previous file kept, refusing wrong files with one sentence that names the file, and loading that
never runs code from the file (weights_only)."""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from viper_sim.errors import CheckpointError
from viper_sim.learning.checkpoint import (
    RESUME_KEYS,
    TRAINING_FORMAT,
    load_training_checkpoint,
    remove_stale_temporaries,
    restore_rng_states,
    rng_states,
    save_training_checkpoint,
)


def test_everything_comes_back_with_its_type(tmp_path):
    arr = np.arange(12, dtype=np.int16).reshape(3, 4)
    payload = {
        "config": {"name": "run", "lr": 3e-4, "layers": [1, 2], "pair": (1, "a")},
        "replay": {"items": [{"obs": arr, "reward": np.float32(0.5), "done": np.bool_(True)}], "next_slot": 1},
        "weights": torch.linspace(0, 1, 5),
        "best_score": None,
    }
    p = save_training_checkpoint(tmp_path / "ck.pt", payload)
    assert p == tmp_path / "ck.pt" and p.is_file()
    got = load_training_checkpoint(p)
    assert got["format"] == TRAINING_FORMAT == "viper-sim-training/1"
    assert got["config"] == {"name": "run", "lr": 3e-4, "layers": [1, 2], "pair": (1, "a")}
    item = got["replay"]["items"][0]
    assert isinstance(item["obs"], np.ndarray) and item["obs"].dtype == np.int16
    assert np.array_equal(item["obs"], arr)
    assert item["reward"] == 0.5 and item["done"] is True
    assert got["replay"]["next_slot"] == 1 and got["best_score"] is None
    assert torch.equal(got["weights"], torch.linspace(0, 1, 5))
    assert "format" not in payload  # the caller's dict is left alone


def test_a_read_only_array_is_saved_too(tmp_path):
    arr = np.arange(6.0)
    arr.setflags(write=False)
    save_training_checkpoint(tmp_path / "ck.pt", {"a": arr})
    assert np.array_equal(load_training_checkpoint(tmp_path / "ck.pt")["a"], arr)


def test_the_previous_checkpoint_is_kept_and_only_that(tmp_path):
    p = tmp_path / "checkpoint.pt"
    save_training_checkpoint(p, {"x": 1})
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.pt"]  # nothing to keep the first time
    save_training_checkpoint(p, {"x": 2})
    save_training_checkpoint(p, {"x": 3})
    assert load_training_checkpoint(p)["x"] == 3
    assert load_training_checkpoint(tmp_path / "checkpoint.prev.pt")["x"] == 2
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


def test_require_names_every_missing_key_in_one_sentence(tmp_path):
    p = tmp_path / "ck.pt"
    save_training_checkpoint(p, {"config": {}, "learner": {}})
    assert load_training_checkpoint(p, require=("config", "learner"))["config"] == {}
    with pytest.raises(CheckpointError) as e:
        load_training_checkpoint(p, require=RESUME_KEYS)
    msg = str(e.value)
    assert msg.startswith(f"{p}: the training checkpoint lacks dataset, replay, episodes_done")
    assert msg.endswith("validations, rng.") and "config" not in msg.split("lacks")[1]
    assert RESUME_KEYS[0] == "config" and "rng" in RESUME_KEYS and "replay" in RESUME_KEYS


def test_a_missing_file_and_a_folder_are_refused_naming_the_path(tmp_path):
    with pytest.raises(CheckpointError, match="no training checkpoint there; start without --resume"):
        load_training_checkpoint(tmp_path / "none.pt")
    (tmp_path / "dir.pt").mkdir()
    with pytest.raises(CheckpointError, match="no training checkpoint there"):
        load_training_checkpoint(tmp_path / "dir.pt")


@pytest.mark.parametrize("payload", [{"x": 1}, {"format": "viper-sim-training/0", "x": 1}, [1, 2, 3]])
def test_a_torch_file_of_another_kind_is_not_a_training_checkpoint(tmp_path, payload):
    p = tmp_path / "other.pt"
    torch.save(payload, p)
    with pytest.raises(CheckpointError) as e:
        load_training_checkpoint(p)
    assert str(e.value) == f"{p}: not a viper-sim training checkpoint (expected format 'viper-sim-training/1')."


class _Boom:
    def __reduce__(self):
        return (os.system, ("echo ran > " + str(Path(os.environ["VIPER_TEST_MARK"])),))


def test_a_file_that_would_run_code_is_refused_before_running_it(tmp_path, monkeypatch):
    mark = tmp_path / "ran.txt"
    monkeypatch.setenv("VIPER_TEST_MARK", str(mark))
    p = tmp_path / "evil.pt"
    with open(p, "wb") as fh:
        torch.save({"format": TRAINING_FORMAT, "x": _Boom()}, fh)
    with pytest.raises(CheckpointError, match=r"refused to load the training checkpoint: it holds Python objects"):
        load_training_checkpoint(p)
    assert not mark.exists()
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps({"format": TRAINING_FORMAT}, protocol=2))
    with pytest.raises(CheckpointError, match=str(raw)):
        load_training_checkpoint(raw)


def test_stale_temporaries_are_removed_and_named(tmp_path):
    (tmp_path / ".checkpoint.pt.abc.tmp").write_bytes(b"x")
    (tmp_path / ".policy.pt.1.tmp").write_bytes(b"y")
    (tmp_path / "checkpoint.pt").write_bytes(b"keep")
    (tmp_path / "visible.tmp").write_bytes(b"keep")  # not a hidden temporary
    gone = remove_stale_temporaries(tmp_path)
    assert [g.name for g in gone] == [".checkpoint.pt.abc.tmp", ".policy.pt.1.tmp"]
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.pt", "visible.tmp"]
    assert remove_stale_temporaries(tmp_path / "absent") == []
    assert remove_stale_temporaries(tmp_path / "checkpoint.pt") == []  # a file, not a folder


def test_random_states_round_trip_through_a_checkpoint(tmp_path):
    rng = np.random.default_rng(3)
    torch.manual_seed(4)
    random.seed(5)
    rng.random(7)
    save_training_checkpoint(tmp_path / "ck.pt", {"rng": rng_states(rng)})
    want = (rng.random(3).tolist(), torch.rand(3).tolist(), [random.random() for _ in range(3)])
    other = np.random.default_rng(99)
    torch.manual_seed(100)
    random.seed(101)
    restore_rng_states(load_training_checkpoint(tmp_path / "ck.pt")["rng"], other)
    assert (other.random(3).tolist(), torch.rand(3).tolist(), [random.random() for _ in range(3)]) == want


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def test_the_previous_checkpoint_is_copied_where_hard_links_fail(tmp_path, monkeypatch):
    """A filesystem without hard links (os.link raises OSError): NAME.prev.pt is a copy, the same bytes."""
    import viper_sim.learning.checkpoint as ck

    def no_links(*args, **kwargs):
        raise OSError(1, "Operation not permitted")

    p = tmp_path / "checkpoint.pt"
    save_training_checkpoint(p, {"x": 1})
    before = p.read_bytes()
    monkeypatch.setattr(ck.os, "link", no_links)
    save_training_checkpoint(p, {"x": 2})
    prev = tmp_path / "checkpoint.prev.pt"
    assert prev.read_bytes() == before and load_training_checkpoint(prev)["x"] == 1
    assert load_training_checkpoint(p)["x"] == 2
    assert os.stat(prev).st_ino != os.stat(p).st_ino
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


def test_a_stale_temporary_removed_by_someone_else_first_is_no_error(tmp_path, monkeypatch):
    """Two trainers cleaning one folder: a temporary that vanishes between the listing and its removal is
    simply gone (a listing that names it after it went stands in for the race)."""
    (tmp_path / ".checkpoint.pt.a.tmp").write_bytes(b"x")
    gone_already = tmp_path / ".checkpoint.pt.b.tmp"
    real_glob = Path.glob

    def racing_glob(self, pattern):
        return [*real_glob(self, pattern), gone_already]

    monkeypatch.setattr(Path, "glob", racing_glob)
    removed = remove_stale_temporaries(tmp_path)
    assert [g.name for g in removed] == [".checkpoint.pt.a.tmp", ".checkpoint.pt.b.tmp"]
    assert list(tmp_path.iterdir()) == []

"""The trainer's episode plan (learning/trainer.py ``Trainer.episode_spec``) worked out by hand: DAgger's
beta falls linearly from beta_start at the first imitation episode to beta_end at the last; the SAC
phase follows, privileged (the critic's ground-truth graph), without the expert unless behaviour
cloning continues there; each episode's map and team size are drawn from the curriculum stage it
falls in, from its index alone."""

from __future__ import annotations

import pytest

from viper_sim.learning.config import train_config_from_dict
from viper_sim.learning.trainer import Trainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def trainer(tmp_path, **over) -> Trainer:
    cfg = {
        "name": "plan", "seed": 5, "run_dir": str(tmp_path / "run"), "torch_threads": 1,
        "network": {"embed_dim": 8, "n_layers": 0, "n_heads": 1, "ff_dim": 8},
        "critic_network": {"embed_dim": 8, "n_layers": 0, "n_heads": 1, "ff_dim": 8},
        "curriculum": [{"until_episode": 40, "maps": "generated", "tiles": [8, 12], "n_agents": [2, 3]},
                       {"until_episode": 1000, "maps": "viper", "ids": [10, 12], "n_agents": [4, 4]}],
        "maps": {"viper_dir": str(tmp_path)},
        "imitation": {"expert": "lookahead", "episodes": 41, "beta_start": 1.0, "beta_end": 0.2},
        "sac": {"episodes": 30},
        "rollout": {"num_workers": 0},
        "validation": {"maps": ["generated:5:8"], "n_agents": [2]},
    }
    for k, v in over.items():
        cfg[k] = dict(cfg[k], **v) if isinstance(v, dict) else v
    return Trainer(train_config_from_dict(cfg), log=lambda *a: None)


def test_beta_falls_linearly_over_the_imitation_episodes_then_sac_is_privileged(tmp_path):
    t = trainer(tmp_path)
    assert t.total_episodes == 71
    specs = [t.episode_spec(e) for e in range(71)]
    assert [s.episode for s in specs] == list(range(71))
    for e in range(41):  # beta = 1 - 0.8 e / 40
        assert specs[e].beta == pytest.approx(1.0 - 0.8 * e / 40, abs=1e-12), e
        assert specs[e].expert == "lookahead" and not specs[e].privileged and t.phase(e) == "imitation"
    assert specs[0].beta == 1.0 and specs[20].beta == pytest.approx(0.6) and specs[40].beta == pytest.approx(0.2)
    for e in range(41, 71):
        s = specs[e]
        assert s.beta == 0.0 and s.privileged and t.phase(e) == "sac"
        assert s.expert is None  # no behaviour cloning in the SAC phase by default
    assert not any(s.expert_scores for s in specs)  # hard labels by default


def test_the_curriculum_stage_decides_map_and_team_size(tmp_path):
    t = trainer(tmp_path)
    specs = [t.episode_spec(e) for e in range(71)]
    early, late = specs[:40], specs[40:]
    assert {s.n_agents for s in early} == {2, 3}  # both ends of [2, 3] are drawn
    tiles = {s.map_spec.split(":")[2] for s in early}
    assert all(s.map_spec.startswith("generated:") for s in early) and tiles == {"8", "12"}
    assert {s.n_agents for s in late} == {4}
    assert {s.map_spec for s in late} == {"viper:10", "viper:11", "viper:12"}  # both ends of [10, 12]
    assert len({s.seed for s in specs}) == 71  # every episode its own world seed
    assert len({s.map_spec for s in early}) == 40  # and its own generated map


def test_an_episodes_plan_depends_on_its_index_and_the_run_seed_only(tmp_path):
    a = trainer(tmp_path / "a")
    b = trainer(tmp_path / "b")
    assert [a.episode_spec(e) for e in (0, 17, 55)] == [b.episode_spec(e) for e in (0, 17, 55)]
    b.episodes_done = 30  # where the run is does not matter
    assert b.episode_spec(17) == a.episode_spec(17)
    c = trainer(tmp_path / "c", seed=6)
    assert c.episode_spec(17) != a.episode_spec(17)


def test_soft_targets_and_cloning_during_sac_bring_the_expert_along(tmp_path):
    t = trainer(tmp_path, imitation={"soft_target_temperature": 0.5}, sac={"bc_weight": 0.1})
    imitation, sac = t.episode_spec(3), t.episode_spec(50)
    assert imitation.expert_scores and imitation.expert == "lookahead"
    assert sac.expert == "lookahead" and sac.beta == 0.0 and sac.privileged and sac.expert_scores


def test_one_imitation_episode_has_beta_start(tmp_path):
    t = trainer(tmp_path, imitation={"episodes": 1, "beta_start": 0.7, "beta_end": 0.1})
    assert t.episode_spec(0).beta == pytest.approx(0.7)
    assert t.phase(0) == "imitation" and t.phase(1) == "sac"


def _items(keys: str):
    import numpy as np

    graphs = {}
    out = []
    for k in keys:
        if k not in graphs:
            f = np.full((2, 8), float(ord(k)), np.float32)
            nb = -np.ones((2, 25), np.int16)
            nb[:, 12] = [0, 1]
            graphs[k] = (f, nb)
        out.append({"obs_features": graphs[k][0], "obs_neighbors": graphs[k][1]})
    return out


def test_team_encoder_imitation_batches_are_whole_team_steps(tmp_path):
    """Items A A A B B C C C D: team steps of 3, 2, 3 and 1 (mean 2.25). A batch of about 8 rows is
    round(8 / 2.25) = round(3.56) = 4 whole team steps; SAC batches and the paper layout draw 8 single rows."""
    import numpy as np

    team = trainer(tmp_path / "t", network={"agent_features": "decoder"})
    team.dataset.extend(_items("AAABBCCCD"))
    groups = {0: [0, 1, 2], 3: [3, 4], 5: [5, 6, 7], 8: [8]}
    for _ in range(20):
        idx = team._batch_indices(team.dataset, 8, "imitation").tolist()
        picked, pos = [], 0
        while pos < len(idx):
            g = groups[idx[pos]]  # every pick starts a team step and takes all of it
            assert idx[pos:pos + len(g)] == g
            picked.append(idx[pos])
            pos += len(g)
        assert len(picked) == 4
    assert len(team._batch_indices(team.dataset, 8, "sac")) == 8
    paper = trainer(tmp_path / "p")
    paper.dataset.extend(_items("AAABBCCCD"))
    assert len(paper._batch_indices(paper.dataset, 8, "imitation")) == 8
    # new items make new team steps: the groups follow the buffer
    team.dataset.extend(_items("EEEEEE"))  # one team step cut at 5: E5 + E1
    seen = set()
    for _ in range(60):
        seen.update(team._batch_indices(team.dataset, 9, "imitation").tolist())
    assert {9, 14} <= seen and np.all(np.array(sorted(seen)) < 15)


# ---------------------------------------------------------------- the round, the reports and the checkpoints
# (issue 27's mutation survivors). A stand-in pool hands back episodes written by hand, a stand-in writer
# records TensorBoard's scalars; the expected values are worked out from the rules in trainer.py's docstrings.


class _Writer:
    def __init__(self):
        self.calls = []

    def add_scalar(self, tag, value, step):
        self.calls.append((tag, value, step))


class _Pool:
    def __init__(self, results):
        self.results, self.specs = results, []

    def run(self, state_dict, specs):
        self.specs.extend(specs)
        return self.results(specs) if callable(self.results) else self.results


def _stats(success, length, cleared, reward=0.0, share=0.5):
    return {"success": success, "length": length, "cleared_rate": cleared, "reward": reward,
            "expert_share": share}


def test_a_round_keeps_labelled_states_including_action_zero_and_times_itself(tmp_path, monkeypatch):
    """expert_action -1 means "no label"; action 0 is a real label. Privileged states go to the replay too.
    The round's clock is the difference of two perf_counter readings (a fake clock: 100 then 103.5 s)."""
    import itertools
    import time

    t = trainer(tmp_path, rollout={"num_workers": 0, "episodes_per_round": 2}, imitation={"updates_per_round": 0})
    eps = [{"transitions": [{"expert_action": 0}, {"expert_action": -1}], "stats": _stats(1.0, 10.0, 1.0)},
           {"transitions": [{"expert_action": 3, "priv_features": 1}, {"expert_action": -1, "priv_features": 2}],
            "stats": _stats(0.0, 30.0, 0.5)}]
    t.pool = _Pool(eps)
    clock = itertools.count(100.0, 3.5)
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    row = t.train_round()
    assert [s.episode for s in t.pool.specs] == [0, 1]
    assert [tr["expert_action"] for tr in t.dataset.items] == [0, 3]
    assert [tr["priv_features"] for tr in t.replay.items] == [1, 2]
    assert row["round_seconds"] == 3.5 and t.wall_seconds == 3.5
    assert row["round"] == 1 and row["episodes"] == 2 and row["phase"] == "imitation"
    assert row["success_recent"] == 0.5 and row["length_recent"] == 20.0 and row["cleared_recent"] == 0.75
    assert row["dataset"] == 2 and row["replay"] == 2


def test_the_round_row_reports_alpha_and_lets_the_updates_entries_win(tmp_path):
    from collections import deque

    t = trainer(tmp_path)
    t.recent = deque([_stats(1.0, 10.0, 1.0, 2.0), _stats(0.0, 20.0, 0.0, -1.0)], maxlen=20)
    results = [{"stats": {"expert_share": 0.25}}, {"stats": {"expert_share": 0.75}}]
    row = t._round_row(results, {}, 2.0)
    assert row["policy/alpha"] == t.learner.alpha
    assert row["reward_recent"] == 0.5 and row["expert_share"] == 0.5 and row["round_seconds"] == 2.0
    assert t._round_row(results, {"policy/alpha": 0.01}, 2.0)["policy/alpha"] == 0.01


def test_updates_run_exactly_the_number_asked_and_average_their_stats(tmp_path, monkeypatch):
    monkeypatch.setattr("viper_sim.learning.trainer.collate_transitions", lambda items, prefixes=None: items)
    t = trainer(tmp_path)
    assert t._updates("imitation", n=1) == {}  # an empty dataset: nothing to learn from
    t.dataset.extend(_items("AB"))
    seen = []

    def bc(batch):
        seen.append(batch)
        return {"loss/bc": float(len(seen))}

    t.learner.bc_update = bc
    assert t._updates("imitation", n=0) == {} and seen == []
    assert t._updates("imitation", n=1) == {"loss/bc": 1.0} and len(seen) == 1
    seen.clear()
    assert t._updates("imitation", n=3) == {"loss/bc": 2.0} and len(seen) == 3  # mean of 1, 2, 3


def test_validation_episodes_and_starts_are_numbered_by_run_map_and_team_size(tmp_path):
    """Episode 10^7 (r + 1) + 100 i + k and seed 1000 + i + 100000 r for run r, map i, team size k."""
    maps = ["generated:5:8", "generated:6:8"]
    t = trainer(tmp_path, validation={"maps": maps, "n_agents": [2, 3], "runs_per_map": 2})
    t.run_dir.mkdir(parents=True)
    t.pool = _Pool(lambda specs: [{"stats": _stats(1.0, 10.0, 1.0)} for _ in specs])
    t.validate()
    got = {(s.episode, s.map_spec, s.n_agents, s.seed) for s in t.pool.specs}
    want = {(10_000_000 * (r + 1) + 100 * i + k, maps[i], n, 1000 + i + 100_000 * r)
            for r in range(2) for i in range(2) for k, n in enumerate([2, 3])}
    assert got == want and len(t.pool.specs) == 8
    assert {20_000_101, 101_001} <= {x for g in got for x in (g[0], g[3])}  # r = 1, i = 1, k = 1 written out
    assert all(s.greedy and not s.privileged and not s.record for s in t.pool.specs)


def test_the_latest_policy_file_carries_the_last_validation(tmp_path):
    from viper_sim.planners.policy_planner import load_policy_file

    t = trainer(tmp_path)
    t.save()
    assert load_policy_file(t.run_dir / "policy_latest.pt")[1]["validation"] is None
    val = {"round": 2, "episodes": 4, "success_rate": 0.5, "mean_length": 12.0, "cleared_rate": 0.75}
    t.validations = [{"round": 1}, val]
    t.save()
    assert load_policy_file(t.run_dir / "policy_latest.pt")[1]["validation"] == val


def test_a_resume_refuses_another_seed_a_checkpoint_lacking_a_key_and_a_bad_stored_config(tmp_path):
    import dataclasses
    import re

    from viper_sim.errors import CheckpointError, ConfigError
    from viper_sim.learning.checkpoint import load_training_checkpoint, save_training_checkpoint

    t = trainer(tmp_path)
    t.save()
    with pytest.raises(CheckpointError, match=re.escape(
            f"{t.ckpt_path}: its seed 5 differs from the config's 6; a run resumes only with the same network "
            "and seed.")):
        Trainer(dataclasses.replace(t.cfg, seed=6), resume=True, log=lambda *a: None)
    payload = load_training_checkpoint(t.ckpt_path)
    del payload["history"]
    save_training_checkpoint(t.ckpt_path, payload)
    with pytest.raises(CheckpointError, match="lacks history"):
        Trainer(t.cfg, resume=True, log=lambda *a: None)
    payload["history"] = []
    payload["config"]["bogus"] = 1
    save_training_checkpoint(t.ckpt_path, payload)
    with pytest.raises(ConfigError, match=re.escape(f"{t.ckpt_path}: config.bogus")):
        Trainer(t.cfg, resume=True, log=lambda *a: None)


def test_the_warm_start_logs_and_records_every_chunk_and_saves_at_its_end(tmp_path):
    """25 warm-start updates in chunks of WARM_CHUNK = 20: 20 then 5; TensorBoard gets the chunk's stats at the
    updates done so far; with the save interval far away, the only save is the one at the end."""
    import time

    t = trainer(tmp_path, imitation={"warm_start_updates": 25, "warm_start_from": "x.pt"})
    lines, saves, chunks = [], [], []
    t.log = lines.append
    t.writer = _Writer()
    t._updates = lambda kind, n: chunks.append((kind, n)) or {"loss/bc": 0.5, "bc/accuracy": 0.25}
    t.save = lambda: saves.append(t.warm_updates_done)
    t._warm_start(time.monotonic(), 1e9)
    assert chunks == [("imitation", 20), ("imitation", 5)] and t.warm_updates_done == 25
    assert saves == [25]
    assert t.writer.calls == [("warm_start/bc", 0.5, 20), ("warm_start/accuracy", 0.25, 20),
                              ("warm_start/bc", 0.5, 25), ("warm_start/accuracy", 0.25, 25)]
    assert " warm start 20/25 updates | bc 0.5 | accuracy 0.25 | " in lines[0] and "25/25" in lines[1]


def test_the_round_report_line_and_its_tensorboard_scalars(tmp_path):
    """71 episodes, 11 done, one per round at 60 s: eta 60 x 60 s = 60 min."""
    import re

    t = trainer(tmp_path, rollout={"num_workers": 0, "episodes_per_round": 1})
    t.run_dir.mkdir(parents=True)
    t.episodes_done, t.rounds_done = 11, 3
    lines = []
    t.log = lines.append
    t.writer = _Writer()
    row = {"round": 3, "episodes": 11, "phase": "imitation", "success_recent": 0.5, "length_recent": 12.0,
           "cleared_recent": 0.75, "loss/bc": 0.125, "bc/accuracy": 0.75, "loss/actor": 1.5, "round_seconds": 60.0,
           "flag": True}
    val = {"success_rate": 0.25, "mean_length": 40.0, "cleared_rate": 0.5, "best": True}
    t._report(row, val)
    assert re.fullmatch(r"\[\d\d:\d\d:\d\d\] round 3 ep 11/71 imitation \| success 0.50 len 12 m cleared 0.75 \| "
                        r"bc 0.125 \| accuracy 0.75 \| actor 1.5 \| 60 s/round, eta 60 min\n"
                        r"    validation: success 0.25 len 40 m cleared 0.50 \(best\)", lines[0]), lines[0]
    assert {c[2] for c in t.writer.calls} == {3}
    assert {c[0] for c in t.writer.calls} == {"train/episodes", "train/success_recent", "train/length_recent",
                                              "train/cleared_recent", "loss/bc", "bc/accuracy", "loss/actor",
                                              "train/round_seconds", "validation/success_rate",
                                              "validation/mean_length", "validation/cleared_rate"}
    t._report(row, dict(val, best=False))
    assert lines[1].endswith("\n    validation: success 0.25 len 40 m cleared 0.50")


# ---------------------------------------------------------------- survivors of the mutation run (sixth session)


def test_the_sac_groups_knobs_reach_the_learner(tmp_path):
    t = trainer(tmp_path, sac={"episodes": 30, "gamma": 0.9, "tau": 0.02, "lr_actor": 3e-4, "init_alpha": 0.5})
    c = t.learner.cfg
    assert (c.gamma, c.tau, c.lr_actor, c.init_alpha) == (0.9, 0.02, 3e-4, 0.5)


def test_a_policy_files_metadata_names_updates_and_wall_seconds_to_a_tenth(tmp_path):
    t = trainer(tmp_path)
    t.wall_seconds = 12.36
    t.learner.updates = 17
    t.episodes_done, t.rounds_done = 9, 4
    meta = t._policy_meta()
    assert {k: meta[k] for k in ("config_name", "episodes", "updates", "rounds", "wall_seconds", "validation")} == \
        {"config_name": "plan", "episodes": 9, "updates": 17, "rounds": 4, "wall_seconds": 12.4, "validation": None}


class _RecordingWriter:
    made: list = []

    def __init__(self, logdir, **kw):
        self.made.append((logdir, kw))

    def add_scalar(self, *a, **k):
        pass

    def close(self):
        pass


@pytest.mark.parametrize("rounds_done, purge", [(0, None), (3, 3)])
def test_a_run_writes_its_config_in_the_config_order_and_purges_tensorboard_past_a_resume(tmp_path, monkeypatch,
                                                                                          rounds_done, purge):
    """A resumed run (3 rounds done) asks TensorBoard to drop events logged after round 3 by the killed session;
    a fresh run purges nothing. config.yaml keeps the config's own key order (name first), not sorted."""
    import torch.utils.tensorboard
    import yaml

    monkeypatch.setattr(torch.utils.tensorboard, "SummaryWriter", _RecordingWriter)
    _RecordingWriter.made = []
    t = trainer(tmp_path)
    t.rounds_done = rounds_done
    t.run(max_rounds=0)
    assert _RecordingWriter.made == [(str(t.run_dir / "tb"), {"purge_step": purge})]
    text = (t.run_dir / "config.yaml").read_text()
    keys = list(yaml.safe_load(text))
    assert keys[0] == "name" and keys != sorted(keys)
    assert text.startswith("name: plan\n")

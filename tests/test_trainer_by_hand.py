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

"""Critic, discrete SAC, replay buffer and checkpoint files, on synthetic transitions."""

import numpy as np
import pytest
import torch
from policy_synthetic import synthetic_transitions

from viper_sim.errors import CheckpointError
from viper_sim.learning.checkpoint import load_training_checkpoint, save_training_checkpoint
from viper_sim.learning.critic import CriticNet, critic_inputs
from viper_sim.learning.replay import ReplayBuffer, collate_transitions
from viper_sim.learning.sac import SACConfig, SACLearner
from viper_sim.planners.policy_net import PolicyNetConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PolicyNetConfig(embed_dim=16, n_layers=2, n_heads=2, ff_dim=32)


def test_collate_pads_graphs_and_teams():
    trs = synthetic_transitions(5, seed=0, n_agents=3)
    trs[1] = dict(trs[1], priv_others_current=trs[1]["priv_others_current"][:1],
                  priv_others_next=trs[1]["priv_others_next"][:1])
    b = collate_transitions(trs)
    n_max = max(len(t["obs_features"]) for t in trs)
    assert b["obs_features"].shape == (5, n_max, 8)
    assert b["obs_neighbors"].dtype == torch.int64
    assert b["obs_node_mask"].sum(1).tolist() == [len(t["obs_features"]) for t in trs]
    assert b["priv_others_mask"].tolist()[1] == [True, False]  # a smaller team is padded and masked
    assert b["priv_others_mask"][0].all()


def test_critic_gives_one_q_per_valid_neighbour_slot():
    torch.manual_seed(0)
    critic = CriticNet(TINY)
    b = collate_transitions(synthetic_transitions(4, seed=1))
    q = critic(*critic_inputs(b, "priv"))
    assert q.shape == (4, 25)
    slots = b["priv_neighbors"][torch.arange(4), b["priv_current"]]
    assert torch.all(q[slots < 0] == 0)
    assert q[slots >= 0].abs().sum() > 0
    # The critic reads the other agents' moves: changing where they go changes Q.
    b2 = dict(b, priv_others_next=(b["priv_others_next"] + 1) % b["priv_node_mask"].sum(1, keepdim=True))
    assert not torch.allclose(critic(*critic_inputs(b2, "priv")), q)


def test_sac_updates_are_finite_and_critic_loss_falls_on_a_fixed_batch():
    # gamma 0: the critic target is the reward itself, so its loss must fall on a fixed batch.
    learner = SACLearner(TINY, TINY, SACConfig(lr_actor=1e-3, lr_critic=3e-3, lr_alpha=1e-2, gamma=0.0, tau=0.05),
                         seed=0)
    batch = collate_transitions(synthetic_transitions(16, seed=2))
    alpha0 = learner.alpha
    first = learner.sac_update(batch)
    for _ in range(25):
        last = learner.sac_update(batch)
    assert all(np.isfinite(v) for v in last.values())
    assert last["loss/critic"] < 0.5 * first["loss/critic"]
    assert learner.alpha != alpha0  # the temperature is learned
    assert learner.updates == 26
    discounted = SACLearner(TINY, TINY, SACConfig(gamma=1.0), seed=0).sac_update(batch)
    assert all(np.isfinite(v) for v in discounted.values())
    assert discounted["loss/critic"] != pytest.approx(first["loss/critic"])  # gamma reaches the target
    # Targets moved towards the critics but are not equal (Polyak).
    p_c = next(learner.critics.parameters())
    p_t = next(learner.target_critics.parameters())
    assert not torch.equal(p_c, p_t)


def test_bc_update_lowers_imitation_loss():
    learner = SACLearner(TINY, TINY, SACConfig(lr_bc=3e-3), seed=0)
    batch = collate_transitions(synthetic_transitions(16, seed=3), ("obs",))
    first = learner.bc_update(batch)["loss/bc"]
    for _ in range(30):
        last = learner.bc_update(batch)
    assert last["loss/bc"] < 0.5 * first
    assert last["bc/accuracy"] > 0.8


def test_state_dict_round_trip_gives_an_identical_next_update(tmp_path):
    cfg = SACConfig(lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3)
    a = SACLearner(TINY, TINY, cfg, seed=0)
    buf = ReplayBuffer(50)
    buf.extend(synthetic_transitions(20, seed=4))
    rng = np.random.default_rng(0)
    for _ in range(3):
        a.sac_update(buf.sample(8, rng))
    save_training_checkpoint(tmp_path / "ck.pt",
                             {"learner": a.state_dict(), "replay": buf.state_dict(), "rng": rng.bit_generator.state})
    next_a = a.sac_update(buf.sample(8, rng))

    st = load_training_checkpoint(tmp_path / "ck.pt")
    b = SACLearner(TINY, TINY, cfg, seed=123)  # different init: everything must come from the file
    b.load_state_dict(st["learner"])
    buf_b = ReplayBuffer(1)
    buf_b.load_state_dict(st["replay"])
    rng_b = np.random.default_rng()
    rng_b.bit_generator.state = st["rng"]
    next_b = b.sac_update(buf_b.sample(8, rng_b))
    assert next_a == next_b
    for x, y in zip(a.state_dict()["policy"].values(), b.state_dict()["policy"].values()):
        assert torch.equal(x, y)
    assert a.alpha == b.alpha


def test_replay_ring_overwrites_oldest():
    buf = ReplayBuffer(3)
    for i in range(5):
        buf.add({"i": i})
    assert len(buf) == 3 and sorted(t["i"] for t in buf.items) == [2, 3, 4]
    assert buf.total_added == 5


def test_checkpoint_is_atomic_and_keeps_previous(tmp_path):
    p = tmp_path / "checkpoint.pt"
    save_training_checkpoint(p, {"x": 1})
    save_training_checkpoint(p, {"x": 2})
    assert load_training_checkpoint(p)["x"] == 2
    assert load_training_checkpoint(tmp_path / "checkpoint.prev.pt")["x"] == 1
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]  # no temp files left
    p.write_bytes(b"torn")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_training_checkpoint(p)
    with pytest.raises(CheckpointError, match="no training checkpoint"):
        load_training_checkpoint(tmp_path / "missing.pt")


def test_critic_gather_and_dense_attention_agree():
    torch.manual_seed(5)
    critic = CriticNet(TINY).eval()
    b = collate_transitions(synthetic_transitions(3, seed=6))
    with torch.no_grad():
        q_g = critic(*critic_inputs(b, "priv"), form="gather")
        q_d = critic(*critic_inputs(b, "priv"), form="dense")
        q_auto = critic(*critic_inputs(b, "priv"), form="auto")
    torch.testing.assert_close(q_g, q_d, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(q_auto, q_d)


def test_critic_warm_up_leaves_the_actor_and_temperature_alone_then_hands_over():
    learner = SACLearner(TINY, TINY, SACConfig(lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-2, actor_starts=2), seed=0)
    batch = collate_transitions(synthetic_transitions(8, seed=5))
    actor0 = [p.detach().clone() for p in learner.policy.parameters()]
    critic0 = [p.detach().clone() for p in learner.critics.parameters()]
    alpha0 = learner.alpha
    for _ in range(2):
        stats = learner.sac_update(batch)
        assert np.isfinite(stats["loss/actor"])  # reported during the warm-up too
    assert all(torch.equal(a, b) for a, b in zip(actor0, learner.policy.parameters()))
    assert learner.alpha == alpha0
    assert not all(torch.equal(a, b) for a, b in zip(critic0, learner.critics.parameters()))
    learner.sac_update(batch)  # the third update trains the actor
    assert not all(torch.equal(a, b) for a, b in zip(actor0, learner.policy.parameters()))
    assert learner.alpha != alpha0
    # The count survives a checkpoint (a resumed run does not warm up again), and BC updates do not count.
    learner.bc_update(collate_transitions(synthetic_transitions(4, seed=6), ("obs",)))
    again = SACLearner(TINY, TINY, SACConfig(actor_starts=2), seed=1)
    again.load_state_dict(learner.state_dict())
    assert (again.sac_updates, again.updates) == (3, 4)

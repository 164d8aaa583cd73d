"""The policy planner's file handling and its sampler (planners/policy_planner.py), by hand: the
inverse-CDF draw for given uniforms, padding never drawn, every refusal of a bad policy file in one
sentence naming the file, the argmax rule and the loop breaker's tie order."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_synthetic import FakeObservation, lattice_graph
from torch import nn

from viper_sim.errors import CheckpointError
from viper_sim.planners.policy_net import MASKED_LOGIT, PolicyNet, PolicyNetConfig, gather_nodes
from viper_sim.planners.policy_planner import (
    POLICY_FILE,
    POLICY_FORMAT,
    PolicyPlanner,
    load_policy_file,
    resolve_policy_path,
    sample_slots,
    save_policy_file,
)
from viper_sim.pursuit.graph import STAY_SLOT

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PolicyNetConfig(embed_dim=8, n_layers=1, n_heads=2, ff_dim=8)


class FixedU:
    """A stand-in generator whose random(n) returns the given uniforms."""

    def __init__(self, *u):
        self.u = np.asarray(u, float)

    def random(self, n):
        assert n == len(self.u)
        return self.u


def _row(**p):
    r = np.zeros(25)
    for k, v in p.items():
        r[int(k[1:])] = v
    return r


def test_sampling_is_the_inverse_cdf_of_the_uniform():
    """Probabilities 0.2 (slot 3), 0.5 (slot 7), 0.3 (slot 12): cumulative 0.2, 0.7, 1.0. A uniform in
    [0, 0.2) draws 3, [0.2, 0.7) draws 7, [0.7, 1) draws 12."""
    p = _row(s3=0.2, s7=0.5, s12=0.3)
    probs = np.stack([p] * 6)
    got = sample_slots(probs, FixedU(0.05, 0.19, 0.2001, 0.69, 0.7001, 0.999))
    assert got.dtype == np.int64 and got.tolist() == [3, 3, 7, 7, 12, 12]


def test_a_uniform_of_zero_draws_the_first_real_slot():
    p = _row(s3=0.2, s7=0.5, s12=0.3)
    assert sample_slots(p[None], FixedU(0.0)).tolist() == [3]


def test_sampling_never_draws_a_padding_slot():
    """Rows whose probabilities sum to a little less than 1 (round-off) and a uniform of almost 1:
    the draw is scaled to the row's total, and lands on the last real slot, never on the zeros after
    it. A first slot of probability 0 is skipped: 0.1 of the total lands on slot 5."""
    p = _row(s0=0.0, s5=0.25, s6=0.75 - 1e-7)
    got = sample_slots(np.stack([p, p]), FixedU(0.9999999999, 0.1))
    assert got.tolist() == [6, 5]
    q = _row(s24=1.0)
    assert sample_slots(q[None], FixedU(0.5)).tolist() == [24]


def test_seeded_sampling_follows_its_probabilities():
    rng = np.random.default_rng(0)
    probs = np.stack([_row(s1=0.25, s13=0.75)] * 4000)
    got = sample_slots(probs, rng)
    assert set(got.tolist()) == {1, 13}
    # 4000 draws of p = 0.25: 1000 expected, standard deviation 27.4; 150 is more than 5 of them
    assert abs(int((got == 1).sum()) - 1000) < 150


class Ranked(nn.Module):
    """Logits: slot k gets k / 10, stay gets 5 (the likeliest); padding masked."""

    cfg = PolicyNetConfig(embed_dim=8, n_layers=0, n_heads=1, ff_dim=8)

    def forward(self, features, neighbors, node_mask, current, form=None, graph_of=None):
        slots = gather_nodes(neighbors, current.view(-1, 1)).squeeze(1)
        logits = 0.1 * torch.arange(25, dtype=torch.float32).expand(len(current), 25).clone()
        logits[:, STAY_SLOT] = 5.0
        return logits.masked_fill(slots < 0, MASKED_LOGIT)


def test_argmax_then_loop_breaker_tie_order_by_agent_then_slot():
    """Two agents on one graph at nodes whose highest valid slot is the same: the likeliest alternative
    to staying is that slot for both, with equal probability: the lower agent is moved first, then,
    at the third visit, the other agent with the same slot."""
    f, nb, _ = lattice_graph(7, 7, seed=3, block=0.0, keep=1.0)
    # two interior nodes: every slot valid, so both agents' best alternative is slot 24
    inner = [i for i in range(len(f)) if (nb[i] >= 0).all()]
    a, b = inner[0], inner[1]
    obs = [FakeObservation(f, nb, a, 0, [a, b]), FakeObservation(f, nb, b, 1, [a, b])]
    planner = PolicyPlanner(policy=Ranked())
    planner.reset(0)
    assert planner.plan(obs).tolist() == [STAY_SLOT, STAY_SLOT]
    assert planner.plan(obs).tolist() == [24, STAY_SLOT]
    assert planner.plan(obs).tolist() == [STAY_SLOT, 24]
    assert planner.plan(obs).tolist() == [23, STAY_SLOT]
    assert planner.loops_broken == 3


def test_planner_needs_a_path_or_a_network():
    with pytest.raises(CheckpointError, match="PolicyPlanner needs a policy path"):
        PolicyPlanner()


def test_a_saved_policy_comes_back_equal_with_its_facts(tmp_path):
    torch.manual_seed(0)
    net = PolicyNet(TINY)
    p = save_policy_file(tmp_path / "pol" / POLICY_FILE, net, meta={"episodes": np.int64(3), "score": 0.5})
    assert p == tmp_path / "pol" / POLICY_FILE
    for where in (tmp_path / "pol", p):  # the folder or the file
        loaded, meta = load_policy_file(where)
        assert meta == {"episodes": 3, "score": 0.5} and isinstance(meta["episodes"], int)
        assert loaded.cfg == TINY and not loaded.training
        for (k, v), (k2, v2) in zip(net.state_dict().items(), loaded.state_dict().items()):
            assert k == k2 and torch.equal(v, v2)
    raw = torch.load(p, weights_only=True)
    assert raw["format"] == POLICY_FORMAT == "viper-sim-policy/1"
    assert set(raw) == {"format", "network", "state_dict", "meta"}
    planner = PolicyPlanner(tmp_path / "pol")
    assert planner.path == str(tmp_path / "pol") and planner.meta == {"episodes": 3, "score": 0.5}
    assert not planner.sample and planner.break_loops


def _write(path, payload):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return path


def test_every_bad_policy_file_is_one_sentence_naming_it(tmp_path):
    torch.manual_seed(0)
    net = PolicyNet(TINY)
    good = {"format": POLICY_FORMAT, "network": TINY.to_dict(), "state_dict": net.state_dict(), "meta": {}}
    cases = [
        ({"hello": 1}, "not a viper-sim policy file (expected format 'viper-sim-policy/1')."),
        ({"format": POLICY_FORMAT}, "the policy file lacks network and state_dict."),
        ({"format": POLICY_FORMAT, "network": TINY.to_dict()}, "the policy file lacks state_dict."),
        (dict(good, state_dict={"w": [1.0]}), "state_dict must map parameter names to tensors."),
        (dict(good, meta=[1, 2]), "meta must be a mapping, got list."),
    ]
    for i, (payload, tail) in enumerate(cases):
        p = _write(tmp_path / str(i) / POLICY_FILE, payload)
        with pytest.raises(CheckpointError) as e:
            load_policy_file(p)
        assert str(e.value) == f"{p}: {tail}"
    p = _write(tmp_path / "bad_cfg" / POLICY_FILE, dict(good, network={"embed_dim": 8, "depth": 3}))
    with pytest.raises(CheckpointError, match=r"network\.depth is not a known setting"):
        load_policy_file(p)
    other = PolicyNetConfig(embed_dim=16, n_layers=1, n_heads=2, ff_dim=8)
    p = _write(tmp_path / "mismatch" / POLICY_FILE, dict(good, network=other.to_dict()))
    with pytest.raises(CheckpointError, match="the weights do not match the network config it declares"):
        load_policy_file(p)
    no_meta = dict(good)
    del no_meta["meta"]
    assert load_policy_file(_write(tmp_path / "no_meta" / POLICY_FILE, no_meta))[1] == {}


def test_resolve_policy_path(tmp_path):
    (tmp_path / "pol").mkdir()
    (tmp_path / "pol" / POLICY_FILE).write_bytes(b"x")
    assert resolve_policy_path(tmp_path / "pol") == tmp_path / "pol" / POLICY_FILE
    assert resolve_policy_path(tmp_path / "pol" / POLICY_FILE) == tmp_path / "pol" / POLICY_FILE
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=r"no policy file there \(expected a policy.pt or a folder holding one\)"):
        resolve_policy_path(tmp_path / "empty")
    with pytest.raises(CheckpointError, match=f"{tmp_path / 'absent.pt'}: no policy file there"):
        resolve_policy_path(tmp_path / "absent.pt")


def test_a_team_encoder_shares_its_pass_only_when_the_agents_see_one_graph():
    """Two agents on different graphs (one has discovered more): each row's probabilities are the
    network's own for that row, never another row's encoding."""
    torch.manual_seed(1)
    net = PolicyNet(PolicyNetConfig(embed_dim=8, n_layers=1, n_heads=2, ff_dim=8, agent_features="decoder")).eval()
    with torch.no_grad():
        net.encoder.slot_bias.normal_(0.0, 1.0)
    f, nb, _ = lattice_graph(4, 5, seed=7, keep=0.7)
    g, gnb, _ = lattice_graph(5, 5, seed=8, keep=0.7)
    obs = [FakeObservation(f, nb, 2, 0, [2, 3]), FakeObservation(g, gnb, 3, 1, [2, 3])]
    got = PolicyPlanner(policy=net).action_probabilities(obs)
    for i, o in enumerate(obs):
        alone = PolicyPlanner(policy=net).action_probabilities([o])[0]
        np.testing.assert_allclose(got[i], alone, atol=1e-6)


# ---------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:08 (5083c27), each checked against its mutants in the kept
# copy: the RECOMMENDED pointer's refusals, the alias in the "no policy file" sentence, the "policy file" and
# torch's own first line in the load sentences, rows that do not sum to 1, the last slot, the planner's
# defaults, its seeded sampling through plan, the log-probabilities, and the loop breaker's memory per observation.

def test_the_recommended_pointer_must_name_one_folder(tmp_path):
    from viper_sim.planners.policy_planner import recommended_policy_dir
    for bad in ("a\\b", "a/b", ".", "..", ""):
        (tmp_path / "RECOMMENDED").write_text(bad + "\n")
        with pytest.raises(CheckpointError) as e:
            recommended_policy_dir(tmp_path)
        assert str(e.value) == (f"{tmp_path / 'RECOMMENDED'}: expected one policy folder name (e.g. cpu_small), "
                                f"got {bad!r}.")
    (tmp_path / "RECOMMENDED").write_text(" cpu_small\n")
    assert recommended_policy_dir(tmp_path) == tmp_path / "cpu_small"


def test_the_recommended_alias_names_the_folder_it_stands_for(tmp_path, monkeypatch):
    from viper_sim.planners import policy_planner
    monkeypatch.setattr(policy_planner, "recommended_policy_dir", lambda: tmp_path / "gone")
    with pytest.raises(CheckpointError) as e:
        resolve_policy_path("recommended")
    assert str(e.value) == (f"recommended ({tmp_path / 'gone'}): no policy file there (expected a policy.pt or a "
                            "folder holding one).")
    (tmp_path / "empty").mkdir()
    monkeypatch.setattr(policy_planner, "recommended_policy_dir", lambda: tmp_path / "empty")
    with pytest.raises(CheckpointError) as e:
        resolve_policy_path("recommended")
    assert str(e.value).startswith(f"recommended ({tmp_path / 'empty'}): no policy file there")
    with pytest.raises(CheckpointError) as e:  # any other name is given back as written
        resolve_policy_path(tmp_path / "empty")
    assert str(e.value).startswith(f"{tmp_path / 'empty'}: no policy file there")


def test_the_load_sentences_name_a_policy_file_and_torchs_first_line(tmp_path):
    p = tmp_path / "pol" / POLICY_FILE
    p.parent.mkdir()
    p.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match=r"(cannot read|refused to load) the policy file\b"):
        load_policy_file(p)
    torch.manual_seed(0)
    net = PolicyNet(TINY)
    other = PolicyNetConfig(embed_dim=16, n_layers=1, n_heads=2, ff_dim=8)
    q = _write(tmp_path / "mismatch" / POLICY_FILE,
               {"format": POLICY_FORMAT, "network": other.to_dict(), "state_dict": net.state_dict(), "meta": {}})
    with pytest.raises(RuntimeError) as torch_says:
        PolicyNet(other).load_state_dict(net.state_dict())
    first = str(torch_says.value).splitlines()[0]
    with pytest.raises(CheckpointError) as e:
        load_policy_file(q)
    assert str(e.value) == f"{q}: the weights do not match the network config it declares ({first})."


def test_sampling_scales_the_uniform_by_the_rows_total():
    """A row summing to 2: 0.4 (slot 3), 1.0 (slot 7), 0.6 (slot 12): u x 2 against 0.4, 1.4, 2.0."""
    p = _row(s3=0.4, s7=1.0, s12=0.6)
    assert sample_slots(np.stack([p] * 3), FixedU(0.1, 0.25, 0.75)).tolist() == [3, 7, 12]


def test_the_last_slot_can_be_drawn():
    p = _row(s23=0.5, s24=0.5)
    assert sample_slots(np.stack([p] * 2), FixedU(0.25, 0.9)).tolist() == [23, 24]


def _net():
    torch.manual_seed(3)
    net = PolicyNet(PolicyNetConfig(embed_dim=8, n_layers=1, n_heads=2, ff_dim=8, agent_features="decoder")).eval()
    with torch.no_grad():
        net.encoder.slot_bias.normal_(0.0, 1.0)
    return net


def _obs(seed=7, current=2):
    f, nb, _ = lattice_graph(4, 5, seed=seed, keep=0.7)
    return [FakeObservation(f, nb, current, 0, [current])]


def test_a_planner_built_from_a_network(monkeypatch):
    torch.set_num_threads(2)
    planner = PolicyPlanner(policy=_net())
    assert torch.get_num_threads() == 1  # one intra-op thread by default
    assert planner.meta == {} and planner.path is None and not planner.sample and planner.loops_broken == 0
    assert PolicyPlanner(policy=_net(), sample=True).sample is True
    torch.set_num_threads(2)
    PolicyPlanner(policy=_net(), threads=None)
    assert torch.get_num_threads() == 2  # None: torch's setting left alone
    torch.set_num_threads(1)


def test_a_sampling_planner_draws_from_its_seeded_generator():
    net, obs = _net(), _obs()
    probs = PolicyPlanner(policy=net).action_probabilities(obs * 6)
    expect = sample_slots(probs, np.random.default_rng(11))
    planner = PolicyPlanner(policy=net, sample=True, seed=11)
    assert planner.plan(obs * 6).tolist() == expect.tolist()
    planner.reset(11)
    assert planner.plan(obs * 6).tolist() == expect.tolist()
    assert len(set(PolicyPlanner(policy=net, sample=True, seed=11).plan(obs * 40).tolist())) > 1  # really drawn


def test_plan_with_scores_gives_the_log_probabilities_and_minus_infinity_off_the_moves():
    net, obs = _net(), _obs()
    planner = PolicyPlanner(policy=net)
    probs = planner.action_probabilities(obs)
    slots, scores = PolicyPlanner(policy=net).plan_with_scores(obs)
    mask = obs[0].action_mask
    assert (~mask).any() and (probs[0, ~mask] == 0).all()
    assert np.isneginf(scores[0, ~mask]).all()
    np.testing.assert_allclose(scores[0, mask], np.log(probs[0, mask]), rtol=1e-6)
    assert slots.tolist() == [int(np.argmax(probs[0]))]


def test_the_loop_breaker_remembers_each_observation_on_its_own():
    net = _net()
    a, b = _obs(seed=7), _obs(seed=9, current=3)
    planner = PolicyPlanner(policy=net)
    first_a, first_b = planner.plan(a), planner.plan(b)  # two different observations: no loop yet
    assert planner.loops_broken == 0
    assert first_a.tolist() == [int(np.argmax(planner.action_probabilities(a)[0]))]
    assert first_b.tolist() == [int(np.argmax(planner.action_probabilities(b)[0]))]
    assert planner.plan(a).tolist() != first_a.tolist() and planner.loops_broken == 1  # a seen again


def test_load_policy_planner_builds_the_planner_of_a_file(tmp_path):
    from viper_sim.planners.policy_planner import load_policy_planner
    save_policy_file(tmp_path / "pol" / POLICY_FILE, _net(), meta={"episodes": 2})
    planner = load_policy_planner(tmp_path / "pol", sample=True, seed=4)
    assert isinstance(planner, PolicyPlanner) and planner.sample and planner.meta == {"episodes": 2}
    assert planner.path == str(tmp_path / "pol")


def test_a_planner_without_a_path_or_a_network_is_one_sentence():
    with pytest.raises(CheckpointError) as e:
        PolicyPlanner()
    assert str(e.value) == "PolicyPlanner needs a policy path (policies/NAME) or a policy network."

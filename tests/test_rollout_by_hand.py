"""Rollouts (learning/rollout.py): map specs and their refusals, the expert factory, the helpers that
index and share arrays, and the transitions of one short episode checked against the episode itself
(each agent's next observation is its next step's observation, the other agents' next nodes are where
they went, DAgger with beta 1 executes exactly the expert's labels)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viper_sim.errors import ConfigError
from viper_sim.learning.expert import LookaheadExpert
from viper_sim.learning.rollout import (
    EpisodeSpec,
    _Dedup,
    _index_map,
    load_training_map,
    make_expert,
    run_episode,
)
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.planners.policy_net import PolicyNet, PolicyNetConfig

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PolicyNetConfig(embed_dim=8, n_layers=0, n_heads=1, ff_dim=8)


def test_map_specs_and_their_refusals():
    a = load_training_map("generated:3:10", None)
    assert np.array_equal(a.cells, generate_dungeon(3, tiles=10).cells)
    b = load_training_map("generated:4", None)  # tiles default to 20
    assert np.array_equal(b.cells, generate_dungeon(4, tiles=20).cells)
    for bad in (0, 3901, 4000):
        with pytest.raises(ConfigError, match=f"training map viper:{bad}: only ViPER maps 1..3900 may be used for "
                                              r"training \(3901..4000 are held out\)\."):
            load_training_map(f"viper:{bad}", "/nowhere")
    with pytest.raises(ConfigError, match="maps.viper_dir is not set but the curriculum asks for ViPER maps."):
        load_training_map("viper:1", None)
    with pytest.raises(ConfigError, match=r"map spec 'maze:1': expected 'viper:ID' or 'generated:SEED:TILES'\."):
        load_training_map("maze:1", None)


def test_make_expert_builds_teachers_and_planners_without_their_loop_breaker(tmp_path):
    from viper_sim.planners.policy_planner import save_policy_file
    from viper_sim.pursuit import World, WorldConfig

    world = World(generate_dungeon(3, tiles=10), WorldConfig(n_agents=2), seed=0)
    e = make_expert("lookahead:0.7", world)
    assert isinstance(e, LookaheadExpert) and e.world is world and e.pull == 0.7
    assert make_expert("durham", world).name == "durham"
    torch.manual_seed(0)
    save_policy_file(tmp_path / "p" / "policy.pt", PolicyNet(TINY))
    planner = make_expert(f"policy:{tmp_path / 'p'}", world)
    assert planner.break_loops is False  # a label depends on the observation only


def test_index_map_by_hand():
    lookup = _index_map(np.array([50, 20, 90, 70]))
    assert lookup([90, 50, 70, 20]).tolist() == [2, 0, 3, 1]
    assert lookup(np.array([20])).tolist() == [1]
    for missing in ([60], [10], [100]):
        with pytest.raises(ValueError, match="missing from the privileged graph"):
            lookup(missing)


def test_dedup_shares_equal_arrays_read_only_and_keeps_dtypes_apart():
    d = _Dedup()
    a = d(np.arange(6).reshape(2, 3), np.int16)
    b = d(np.arange(6).reshape(2, 3).astype(np.int64), np.int16)
    c = d(np.arange(6).reshape(2, 3), np.float32)
    e = d(np.arange(6).reshape(3, 2), np.int16)
    assert a is b and a.dtype == np.int16 and not a.flags.writeable
    assert c is not a and c.dtype == np.float32
    assert e is not a and e.shape == (3, 2)
    src = np.zeros(4)
    f = d(src, np.float32)
    src[0] = 9.0  # a later change to the source never reaches the shared copy
    assert f[0] == 0.0


@pytest.fixture
def episode():
    # function-scoped on purpose: mutation testing runs, for a mutant, only the tests that called its function,
    # and a module-scoped fixture's calls count for the first test that used it alone
    torch.manual_seed(0)
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=7, map_spec="generated:3:10", n_agents=3, seed=2, beta=1.0, expert="lookahead",
                       privileged=True, record=True, expert_scores=True)
    return spec, run_episode(spec, net, {"max_steps": 5})


def test_transitions_are_the_episode_agent_by_agent(episode):
    spec, out = episode
    st, tr = out["stats"], out["transitions"]
    n, steps = spec.n_agents, st["steps"]
    assert 2 <= steps <= 5 and len(tr) == n * steps
    assert st["episode"] == 7 and st["map"] == "generated:3:10" and st["n_agents"] == 3
    # DAgger with beta 1: every step executes the expert's labels
    assert st["expert_share"] == 1.0
    assert all(t["action"] == t["expert_action"] for t in tr)
    assert all(t["expert_scores"].shape == (25,) and t["expert_scores"][t["action"]] > -np.inf for t in tr)
    # the team shares one reward per step; the stats add them up once per step
    rewards = [tr[s * n]["reward"] for s in range(steps)]
    assert all(tr[s * n + i]["reward"] == rewards[s] for s in range(steps) for i in range(n))
    assert st["reward"] == pytest.approx(sum(rewards))
    assert [tr[s * n]["done"] for s in range(steps)] == [False] * (steps - 1) + [True]
    agreement = st["expert_agreement"]
    assert 0.0 <= agreement <= 1.0
    for s in range(steps - 1):
        for i in range(n):
            now, nxt = tr[s * n + i], tr[(s + 1) * n + i]
            # my next observation is my next step's observation
            assert nxt["obs_current"] == now["next_obs_current"]
            assert np.array_equal(nxt["obs_features"], now["next_obs_features"])
            assert np.array_equal(nxt["obs_neighbors"], now["next_obs_neighbors"])
            # the action moves me to the node I observe next (no conflicts in an expert's joint move)
            nb = now["obs_neighbors"][now["obs_current"], now["action"]]
            assert nb >= 0
            # the ground-truth graph: the others now, after their move, and the same at the next step
            assert np.array_equal(nxt["priv_others_current"], now["priv_others_next"])
            assert np.array_equal(now["next_priv_others_current"], now["priv_others_next"])
            assert np.array_equal(now["next_priv_others_next"], nxt["priv_others_next"])
            assert now["next_priv_current"] == nxt["priv_current"]
    for t in tr:
        assert len(t["priv_others_current"]) == n - 1 and t["priv_others_current"].dtype == np.int64


def test_the_others_are_the_other_agents_in_index_order(episode):
    spec, out = episode
    tr, n = out["transitions"], spec.n_agents
    first = tr[:n]
    mine = [t["priv_current"] for t in first]
    for i, t in enumerate(first):
        assert t["priv_others_current"].tolist() == [mine[j] for j in range(n) if j != i]


def test_without_recording_there_are_no_transitions_and_beta_zero_never_executes_the_expert():
    torch.manual_seed(0)
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=2, seed=1, beta=0.0, expert="lookahead",
                       privileged=False, record=False)
    out = run_episode(spec, net, {"max_steps": 3})
    assert out["transitions"] == [] and out["stats"]["expert_share"] == 0.0
    assert out["stats"]["steps"] == 3
    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=2, seed=1, privileged=False)
    out = run_episode(spec, net, {"max_steps": 2})
    assert out["stats"]["expert_agreement"] is None
    assert all(t["expert_action"] == -1 and "priv_features" not in t for t in out["transitions"])
    assert all("expert_scores" not in t for t in out["transitions"])


def test_an_episode_replays_exactly_from_its_spec():
    torch.manual_seed(1)
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=0, map_spec="generated:5:10", n_agents=2, seed=4, privileged=False)
    a = run_episode(spec, net, {"max_steps": 6})
    b = run_episode(spec, net, {"max_steps": 6})
    assert [t["action"] for t in a["transitions"]] == [t["action"] for t in b["transitions"]]
    c = run_episode(EpisodeSpec(episode=0, map_spec="generated:5:10", n_agents=2, seed=5, privileged=False),
                    net, {"max_steps": 6})
    assert [t["action"] for t in a["transitions"]] != [t["action"] for t in c["transitions"]]


def test_soft_targets_need_an_expert_that_scores_its_moves():
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=2, seed=1, expert="durham",
                       expert_scores=True)
    with pytest.raises(ConfigError, match="expert 'durham' gives no per-slot scores for soft imitation targets"):
        run_episode(spec, net, {"max_steps": 2})


def test_the_stats_are_the_episode_replayed_in_a_fresh_world():
    """Replaying the recorded joint moves in a fresh world of the same map and seed gives the same first
    observations, the same rewards and the metrics the stats report."""
    from viper_sim.pursuit import World, WorldConfig

    torch.manual_seed(2)
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=3, map_spec="generated:6:10", n_agents=2, seed=8, privileged=False)
    out = run_episode(spec, net, {"max_steps": 6})
    st, tr = out["stats"], out["transitions"]
    n = 2
    world = World(load_training_map("generated:6:10", None), WorldConfig(n_agents=2, max_steps=6), seed=8)
    obs = world.reset(seed=8)
    for i in range(n):
        assert np.array_equal(tr[i]["obs_features"], obs[i].features) and tr[i]["obs_current"] == obs[i].current
    total = 0.0
    for s in range(st["steps"]):
        res = world.step([tr[s * n + i]["action"] for i in range(n)])
        total += float(res.reward)
        assert tr[s * n]["reward"] == pytest.approx(float(res.reward))
        assert tr[s * n]["done"] == bool(res.done)
    assert world.done
    m = world.metrics
    assert st["length"] == pytest.approx(float(m["trajectory_length"]))
    assert st["cleared_rate"] == pytest.approx(float(m["cleared_rate"]))
    assert st["steps"] == int(m["steps"]) and st["success"] == bool(world.success)
    assert st["reward"] == pytest.approx(total)
    assert st["expert_share"] == 0.0 and st["seconds"] >= 0.0


# --------------------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the (partial) run of 18 December 15:18 (4071c09), checked against their mutants in the
# kept copy.

def test_make_expert_builds_the_search_teacher_for_search_specs():
    from viper_sim.learning.search_teacher import SearchTeacher
    from viper_sim.pursuit import World, WorldConfig

    world = World(generate_dungeon(3, tiles=10), WorldConfig(n_agents=2), seed=0)
    for spec in ("search", "search:depth=2"):
        teacher = make_expert(spec, world)
        assert isinstance(teacher, SearchTeacher), spec


def test_a_node_missing_from_the_privileged_graph_is_one_sentence():
    with pytest.raises(ValueError) as e:
        _index_map(np.array([50, 20]))([60])
    assert str(e.value) == "an agent node is missing from the privileged graph"


def test_dedup_copies_a_source_already_of_its_dtype():
    d = _Dedup()
    src = np.zeros(4, np.float32)  # already contiguous float32: the first candidate is the source itself
    f = d(src, np.float32)
    assert src.flags.writeable and f is not src
    src[0] = 9.0
    assert f[0] == 0.0


def test_a_bad_world_setting_is_named_under_world():
    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=2, seed=0, beta=0.0, expert="lookahead")
    with pytest.raises(ConfigError, match=r"^world\.max_steps must be"):
        run_episode(spec, PolicyNet(TINY).eval(), {"max_steps": 0})


def test_transitions_store_compact_dtypes(episode):
    _, out = episode
    tr = out["transitions"][0]
    assert tr["expert_scores"].dtype == np.float32
    for k in ("obs_neighbors", "next_obs_neighbors", "priv_neighbors", "next_priv_neighbors"):
        assert tr[k].dtype == np.int16, k
    for k in ("obs_features", "priv_features"):
        assert tr[k].dtype == np.float32, k


def test_a_viper_map_is_read_from_the_folder_given(tmp_path):
    from viper_sim.maps import OccupancyMap, save_viper_png

    free = np.zeros((6, 8), bool)
    free[1:5, 1:7] = True
    save_viper_png(OccupancyMap.from_free(free), tmp_path / "5.png")
    occ = load_training_map("viper:5", str(tmp_path))
    assert occ.shape == (6, 8) and occ.free.sum() == 24
    with pytest.raises(ConfigError) as e:
        load_training_map("viper:5", None)
    assert str(e.value) == "maps.viper_dir is not set but the curriculum asks for ViPER maps."


# --------------------------------------------------------------------------- sixth session (issue 27's mutation run)
# Ray's own cluster does not start in mutation testing's forked children (tests/run_mutation.py leaves the Ray test
# out there), so the pool's Ray path is pinned here against a recording stand-in for the `ray` module: the same
# calls, run in this process.


class _FakeRay:
    def __init__(self):
        self.started = None
        self.put_objects, self.killed, self.actors = [], [], []

    def is_initialized(self):
        return self.started is not None

    def init(self, **kw):
        self.started = kw

    def remote(self, **options):
        ray = self

        def wrap(cls):
            class Actor:
                def __init__(self, *args):
                    self.args, self.options, self.obj = args, options, cls(*args)

                    class Method:
                        def remote(_, *a):
                            return ("future", self.obj.run(*a))
                    self.run = Method()

            class Factory:
                def remote(self, *args):
                    a = Actor(*args)
                    ray.actors.append(a)
                    return a
            return Factory()
        return wrap

    def put(self, obj):
        self.put_objects.append(obj)
        return obj

    def get(self, futures):
        assert all(f[0] == "future" for f in futures)
        return [f[1] for f in futures]

    def kill(self, actor):
        self.killed.append(actor)


def test_the_ray_pool_starts_its_workers_splits_the_specs_and_returns_them_in_episode_order(monkeypatch):
    import sys

    from viper_sim.learning.rollout import RolloutPool

    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    torch.manual_seed(3)
    net = PolicyNet(TINY).eval()
    policy_cfg, world_cfg = TINY.to_dict(), {"max_steps": 3}
    pool = RolloutPool(2, policy_cfg, world_cfg, "/maps", torch_threads=1)
    # a local cluster with one CPU per worker, no dashboard, worker logs kept off the driver
    assert fake.started == {"num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
    assert len(pool.actors) == 2
    for a in pool.actors:
        assert a.options == {"num_cpus": 1}
        assert a.args == (policy_cfg, world_cfg, "/maps", 1)
    specs = [EpisodeSpec(episode=e, map_spec="generated:3:10", n_agents=2, seed=e, privileged=False)
             for e in (0, 1, 2)]
    weights = net.state_dict()
    out = pool.run(weights, specs)
    # the workers got specs 0, 2 and 1 (round robin); the results come back in episode order, as in-process
    assert [r["stats"]["episode"] for r in out] == [0, 1, 2]
    local = RolloutPool(0, policy_cfg, world_cfg, None).run(weights, specs)
    for r, q in zip(out, local):
        assert {k: v for k, v in r["stats"].items() if k != "seconds"} == \
            {k: v for k, v in q["stats"].items() if k != "seconds"}
    (sent,) = fake.put_objects  # the weights go to the object store once, as detached copies
    assert sent.keys() == weights.keys() and all(torch.equal(sent[k], weights[k]) for k in weights)
    assert all(sent[k] is not weights[k] for k in weights)
    actors = list(pool.actors)
    pool.close()
    assert fake.killed == actors and pool.actors == []


def test_the_ray_pool_joins_a_cluster_by_address_and_does_not_start_ray_twice(monkeypatch):
    import sys

    from viper_sim.learning.rollout import RolloutPool

    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    RolloutPool(1, TINY.to_dict(), {}, None, ray_address="10.0.0.5:6379")
    assert fake.started == {"address": "10.0.0.5:6379", "log_to_driver": False}
    fake.started = {"already": True}
    RolloutPool(1, TINY.to_dict(), {}, None)
    assert fake.started == {"already": True}  # an initialised Ray is joined, not started again


def test_zero_workers_play_in_process_with_this_process_torch_threads(monkeypatch):
    import sys

    from viper_sim.learning.rollout import RolloutPool

    monkeypatch.setitem(sys.modules, "ray", None)  # importing ray would fail: 0 workers must not need it
    torch.set_num_threads(2)
    try:
        pool = RolloutPool(0, TINY.to_dict(), {}, None, torch_threads=5)
        assert pool.ray is None and torch.get_num_threads() == 2  # this process's count, not 5 and not 1
    finally:
        torch.set_num_threads(1)
    pool.close()


def test_an_in_process_pool_reads_viper_maps_from_the_folder_given(tmp_path):
    from viper_sim.learning.rollout import RolloutPool
    from viper_sim.maps import save_viper_png

    save_viper_png(generate_dungeon(3, tiles=10), tmp_path / "5.png")
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=0, map_spec="viper:5", n_agents=2, seed=0, privileged=False)
    (out,) = RolloutPool(0, TINY.to_dict(), {"max_steps": 2}, str(tmp_path)).run(net.state_dict(), [spec])
    assert out["stats"]["map"] == "viper:5" and out["stats"]["steps"] == 2


def test_the_expert_and_the_episode_are_seeded_from_the_spec(monkeypatch):
    import viper_sim.learning.rollout as rollout

    seeds = {}
    real_make_expert, real_runner = rollout.make_expert, rollout.EpisodeRunner

    def recording_expert(spec, world):
        e = real_make_expert(spec, world)
        reset = e.reset
        e.reset = lambda seed=None: (seeds.setdefault("expert", seed), reset(seed))[1]
        return e

    class RecordingRunner(real_runner):
        def reset(self, seed=None, **kw):
            seeds["runner"] = seed
            return super().reset(seed=seed, **kw)

    monkeypatch.setattr(rollout, "make_expert", recording_expert)
    monkeypatch.setattr(rollout, "EpisodeRunner", RecordingRunner)
    net = PolicyNet(TINY).eval()
    spec = EpisodeSpec(episode=0, map_spec="generated:3:10", n_agents=2, seed=11, expert="lookahead",
                       privileged=False)
    import time

    t0 = time.perf_counter()
    out = run_episode(spec, net, {"max_steps": 2})
    elapsed = time.perf_counter() - t0
    assert seeds == {"expert": 11, "runner": 11}
    assert 0.0 <= out["stats"]["seconds"] <= elapsed

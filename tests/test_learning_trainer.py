"""The training loop on the real 2D world (tiny generated maps): files, exact resume after
a kill, Ray workers, config errors."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from viper_sim.cli import main as cli_main
from viper_sim.errors import CheckpointError, ConfigError
from viper_sim.learning.checkpoint import load_training_checkpoint
from viper_sim.learning.config import load_train_config
from viper_sim.learning.replay import collate_transitions
from viper_sim.learning.rollout import EpisodeSpec, RolloutPool
from viper_sim.learning.trainer import Trainer
from viper_sim.planners.registry import make_planner
from viper_sim.typed_config import to_dict

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_config(tmp_path: Path, run: str, **over) -> Path:
    cfg = {
        "name": "tiny",
        "seed": 3,
        "run_dir": str(tmp_path / run),
        "torch_threads": 1,
        "network": {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32},
        "critic_network": {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32},
        "world": {"max_steps": 5},
        "curriculum": [{"until_episode": 1000, "maps": "generated", "tiles": [8], "n_agents": [2, 3]}],
        "imitation": {"expert": "greedy", "episodes": 2, "batch_size": 8, "updates_per_round": 2, "dataset_size": 100},
        "sac": {"episodes": 4, "batch_size": 8, "replay_size": 200, "learning_starts": 10, "updates_per_round": 2,
                "lr_actor": 1e-3, "lr_critic": 1e-3, "lr_alpha": 1e-3},
        "rollout": {"num_workers": 0, "episodes_per_round": 1},
        "validation": {"every_rounds": 3, "maps": ["generated:5:8"], "n_agents": [2]},
        "checkpoint": {"every_seconds": 1000, "every_rounds": 1},
        "logging": {"tensorboard": True},
    }
    for k, v in over.items():
        cfg[k] = dict(cfg[k], **v) if isinstance(v, dict) else v
    path = tmp_path / f"{run}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _learner_tensors(trainer: Trainer) -> dict:
    st = trainer.learner.state_dict()
    out = {f"policy.{k}": v for k, v in st["policy"].items()}
    out.update({f"critics.{k}": v for k, v in st["critics"].items()})
    out.update({f"target.{k}": v for k, v in st["target_critics"].items()})
    out["log_alpha"] = st["log_alpha"]
    return out


def test_training_run_writes_checkpoint_policies_logs(tmp_path):
    cfg = load_train_config(tiny_config(tmp_path, "a"))
    trainer = Trainer(cfg)
    trainer.run()
    run = Path(cfg.run_dir)
    names = {p.name for p in run.iterdir()}
    assert {"checkpoint.pt", "checkpoint.prev.pt", "policy_latest.pt", "policy_best.pt", "progress.log", "config.yaml",
            "tb"} <= names
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())
    rows = (run / "progress.log").read_text().splitlines()
    assert len(rows) == 6 == trainer.rounds_done
    assert trainer.episodes_done == 6 and len(trainer.validations) == 2
    phases = [h["phase"] for h in trainer.history]
    assert phases == ["imitation"] * 2 + ["sac"] * 4
    assert "loss/bc" in trainer.history[0] and "loss/critic" in trainer.history[-1]
    assert len(trainer.dataset) > 0 and len(trainer.replay) > 0
    # the shipped-policy file is small and runs as a planner
    assert (run / "policy_latest.pt").stat().st_size < 200_000
    planner = make_planner(f"policy:{run / 'policy_best.pt'}")
    assert planner.meta["episodes"] > 0
    with pytest.raises(CheckpointError, match="--resume"):
        Trainer(cfg)  # a second fresh run never overwrites a checkpoint


def test_kill_at_any_moment_then_resume_gives_identical_next_update(tmp_path):
    # A long run in a subprocess, checkpointing every round; SIGKILL it mid-run.
    cfg_path = tiny_config(tmp_path, "killed", sac={"episodes": 400})
    ckpt = tmp_path / "killed" / "checkpoint.pt"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "viper_sim", "train", "--config", str(cfg_path)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if ckpt.exists() and load_training_checkpoint(ckpt)["rounds_done"] >= 3:
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # Nothing saved is lost: the checkpoint on disk is whole.
    saved = load_training_checkpoint(ckpt)
    k = saved["rounds_done"]
    assert k >= 3

    resumed = Trainer(load_train_config(cfg_path), resume=True)
    assert resumed.rounds_done == k
    at_checkpoint = {name: t.clone() for name, t in _learner_tensors(resumed).items()}
    resumed.run(max_rounds=1)
    # the round after the checkpoint really updates the learner, so the equality below is not vacuous
    assert any(not torch.equal(t, at_checkpoint[name]) for name, t in _learner_tensors(resumed).items())

    reference = Trainer(load_train_config(tiny_config(tmp_path, "reference", sac={"episodes": 400})))
    reference.run(max_rounds=k + 1)
    assert reference.rounds_done == resumed.rounds_done == k + 1
    a, b = _learner_tensors(resumed), _learner_tensors(reference)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    strip = lambda h: {key: v for key, v in h.items() if "seconds" not in key}  # noqa: E731
    assert strip(resumed.history[-1]) == strip(reference.history[-1])
    assert resumed.history[-1]["phase"] == "sac" and "loss/critic" in resumed.history[-1]
    assert resumed.rng.bit_generator.state == reference.rng.bit_generator.state
    # Determinism can only be checked against a second run; that it can fail: another seed, other weights.
    other = Trainer(load_train_config(tiny_config(tmp_path, "other_seed", seed=4, sac={"episodes": 400})))
    other.run(max_rounds=k + 1)
    c = _learner_tensors(other)
    assert any(not torch.equal(c[name], b[name]) for name in b)
    assert other.rng.bit_generator.state != reference.rng.bit_generator.state


def test_ray_workers_play_the_same_episodes_as_in_process(tmp_path):
    cfg = load_train_config(tiny_config(tmp_path, "ray"))
    trainer = Trainer(cfg)
    specs = [trainer.episode_spec(e) for e in range(3)]
    weights = trainer.learner.policy.state_dict()
    local = RolloutPool(0, trainer.policy_cfg.to_dict(), to_dict(cfg.world), None).run(weights, specs)
    pool = RolloutPool(2, trainer.policy_cfg.to_dict(), to_dict(cfg.world), None)
    try:
        remote = pool.run(weights, specs)
    finally:
        pool.close()
        import ray

        ray.shutdown()
    assert [r["stats"]["episode"] for r in remote] == [0, 1, 2]
    for x, y in zip(local, remote):
        drop = lambda s: {k: v for k, v in s.items() if k != "seconds"}  # noqa: E731
        assert drop(x["stats"]) == drop(y["stats"])
        assert [t["action"] for t in x["transitions"]] == [t["action"] for t in y["transitions"]]
        assert all(np.array_equal(t1["obs_features"], t2["obs_features"])
                   for t1, t2 in zip(x["transitions"], y["transitions"]))


def test_dagger_episode_labels_every_state_with_the_expert(tmp_path):
    cfg = load_train_config(tiny_config(tmp_path, "dagger"))
    trainer = Trainer(cfg)
    pool = RolloutPool(0, trainer.policy_cfg.to_dict(), to_dict(cfg.world), None)
    spec = EpisodeSpec(episode=0, map_spec="generated:11:8", n_agents=3, seed=5, beta=1.0, expert="greedy",
                       privileged=True)
    res = pool.run(trainer.learner.policy.state_dict(), [spec])[0]
    trs = res["transitions"]
    assert len(trs) == 3 * res["stats"]["steps"]
    assert all(t["expert_action"] == t["action"] for t in trs)  # beta 1: the expert drove
    for t in trs:
        assert t["obs_neighbors"][t["obs_current"], t["action"]] >= 0
        # the action's direction exists in the ground-truth graph too
        assert t["priv_neighbors"][t["priv_current"], t["action"]] >= 0
        assert len(t["priv_others_current"]) == 2


def test_soft_target_episodes_carry_the_experts_slot_scores_on_its_moves_only(tmp_path):
    cfg = load_train_config(tiny_config(tmp_path, "soft", imitation={"expert": "lookahead",
                                                                      "soft_target_temperature": 0.1}))
    trainer = Trainer(cfg)
    spec = trainer.episode_spec(0)
    assert spec.expert_scores and spec.expert == "lookahead"
    pool = RolloutPool(0, trainer.policy_cfg.to_dict(), to_dict(cfg.world), None)
    spec = EpisodeSpec(episode=0, map_spec="generated:11:8", n_agents=3, seed=5, beta=1.0, expert="lookahead",
                       privileged=False, expert_scores=True)
    res = pool.run(trainer.learner.policy.state_dict(), [spec])[0]
    trs = res["transitions"]
    assert trs and res["stats"]["expert_agreement"] is not None  # scored labels count as labels too
    for t in trs:
        s, valid = t["expert_scores"], t["obs_neighbors"][t["obs_current"]] >= 0
        assert s.shape == (25,) and np.all(np.isneginf(s[~valid]))
        assert np.isfinite(s[t["expert_action"]])  # the label is one of the scored moves
    batch = collate_transitions(trs[:4], ("obs",))
    assert batch["expert_scores"].shape == (4, 25)
    # a policy teacher scores its moves by log-probability (tests/test_policy_loop_breaker.py)
    ok = load_train_config(tiny_config(tmp_path, "soft_policy", imitation={"expert": "policy:policies/cpu_small",
                                                                           "soft_target_temperature": 1.0}))
    assert ok.imitation.soft_target_temperature == 1.0
    with pytest.raises(ConfigError, match="soft_target_temperature 1e-09: expected 0 .* at least 0.0001"):
        load_train_config(tiny_config(tmp_path, "soft_tiny", imitation={"expert": "lookahead",
                                                                         "soft_target_temperature": 1e-9}))
    with pytest.raises(ConfigError, match="soft_target_temperature"):
        load_train_config(tiny_config(tmp_path, "soft_bad", imitation={"expert": "search",
                                                                        "soft_target_temperature": 0.1}))


def test_config_errors_are_one_clear_sentence(tmp_path):
    with pytest.raises(ConfigError, match="held-out"):
        load_train_config(tiny_config(tmp_path, "bad1", validation={"maps": ["viper:3950"]}))
    p = tmp_path / "bad2.yaml"
    p.write_text("sac: {learning_rate: 1}\n")
    with pytest.raises(ConfigError, match="sac.learning_rate is not a known setting"):
        load_train_config(p)
    p.write_text("curriculum: [{maps: viper, ids: [3800, 4000]}]\nmaps: {viper_dir: /tmp}\n")
    with pytest.raises(ConfigError, match="1..3900"):
        load_train_config(p)


def test_cli_train_and_export_onnx(tmp_path, capsys):
    cfg_path = tiny_config(tmp_path, "cli", imitation={"episodes": 1}, sac={"episodes": 1},
                           validation={"every_rounds": 0})
    assert cli_main(["train", "--config", str(cfg_path)]) == 0
    assert cli_main(["train", "--config", str(cfg_path)]) == 2  # would overwrite: refused, one line
    assert "--resume" in capsys.readouterr().err
    out = tmp_path / "p.onnx"
    assert cli_main(["export-onnx", str(tmp_path / "cli" / "policy_latest.pt"), str(out)]) == 0
    assert out.stat().st_size > 1000


def _bc_loss_on(trainer: Trainer) -> float:
    from viper_sim.learning.replay import collate_transitions, policy_inputs, policy_kwargs

    batch = collate_transitions(trainer.dataset.items, ("obs",))
    with torch.no_grad():
        logits = trainer.learner.policy(*policy_inputs(batch), **policy_kwargs(batch))
    return float(torch.nn.functional.cross_entropy(logits, batch["expert_action"]))


def test_warm_start_copies_a_runs_labels_into_a_team_encoder_and_resumes_exactly(tmp_path, monkeypatch):
    monkeypatch.setattr(Trainer, "WARM_CHUNK", 2)
    source = Trainer(load_train_config(tiny_config(tmp_path, "source", sac={"episodes": 0},
                                                   validation={"every_rounds": 0})))
    source.run()
    src_ckpt = tmp_path / "source" / "checkpoint.pt"
    n_labels = len(source.dataset)
    assert n_labels > 10

    def warm(run: str, updates: int) -> Path:
        return tiny_config(tmp_path, run, network={"agent_features": "decoder"}, sac={"episodes": 0},
                           validation={"every_rounds": 0},
                           imitation={"warm_start_from": str(src_ckpt), "warm_start_updates": updates, "lr": 3e-3},
                           checkpoint={"every_seconds": 0})

    untrained = Trainer(load_train_config(warm("untrained", 0)))  # same seed: the reference's starting weights
    untrained.dataset.extend(source.dataset.items)
    before = _bc_loss_on(untrained)
    reference = Trainer(load_train_config(warm("reference", 30)))
    reference.run(max_rounds=0)
    assert reference.warm_updates_done == 30 and reference.episodes_done == 0
    assert len(reference.dataset) == n_labels  # the labels came along, the source run is untouched
    assert _bc_loss_on(reference) < 0.8 * before

    stopped = Trainer(load_train_config(warm("stopped", 16)))
    stopped.run(max_rounds=0)
    assert load_training_checkpoint(tmp_path / "stopped" / "checkpoint.pt")["warm_updates_done"] == 16
    resumed = Trainer(load_train_config(warm("stopped", 30)), resume=True)
    resumed.run(max_rounds=0)
    a, b = _learner_tensors(resumed), _learner_tensors(reference)
    for name in a:
        assert torch.equal(a[name], b[name]), name
    assert resumed.rng.bit_generator.state == reference.rng.bit_generator.state


def test_warm_start_needs_a_source(tmp_path):
    with pytest.raises(ConfigError, match="warm_start_from"):
        load_train_config(tiny_config(tmp_path, "nosrc", imitation={"warm_start_updates": 5}))
    missing = tiny_config(tmp_path, "missing", imitation={
        "warm_start_updates": 5, "warm_start_from": str(tmp_path / "none" / "checkpoint.pt")})
    with pytest.raises(CheckpointError, match="warm_start_from: .* is not a training checkpoint file"):
        Trainer(load_train_config(missing)).run()


def test_team_step_groups_follow_consecutive_equal_encoder_inputs():
    from policy_synthetic import lattice_graph

    from viper_sim.learning.replay import team_step_groups

    f, nb, _ = lattice_graph(4, 4, seed=1)
    g, gnb, _ = lattice_graph(4, 5, seed=2)

    def item(feats, nbrs, dx=0.0):
        x = feats.copy()
        x[:, 0] += dx  # agent columns differ between teammates
        return {"obs_features": x, "obs_neighbors": nbrs.astype(np.int16)}

    items = ([item(f, nb, i) for i in range(3)] + [item(g, gnb, i) for i in range(2)] + [item(f, nb)]
             + [item(g, gnb, i) for i in range(7)])
    groups = [list(x) for x in team_step_groups(items, max_size=5)]
    assert groups == [[0, 1, 2], [3, 4], [5], [6, 7, 8, 9, 10], [11, 12]]


def test_init_policy_starts_the_actor_from_a_shipped_file_and_refuses_another_network(tmp_path):
    from viper_sim.planners.policy_net import PolicyNet, PolicyNetConfig
    from viper_sim.planners.policy_planner import save_policy_file

    net_cfg = {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32}
    torch.manual_seed(123)  # weights unlike the trainer's own seed-3 initialisation
    shipped = PolicyNet(PolicyNetConfig(**net_cfg))
    save_policy_file(tmp_path / "shipped" / "policy.pt", shipped)
    fresh = Trainer(load_train_config(tiny_config(tmp_path, "fresh")))
    started = Trainer(load_train_config(tiny_config(tmp_path, "init", imitation={
        "init_policy": str(tmp_path / "shipped")})))
    for name, value in shipped.state_dict().items():
        assert torch.equal(started.learner.policy.state_dict()[name], value), name
    assert not all(torch.equal(fresh.learner.policy.state_dict()[k], v) for k, v in shipped.state_dict().items())
    # A resumed run keeps its own weights: the checkpoint, not the file, is where it stands.
    started.run(max_rounds=1)
    trained = {k: v.clone() for k, v in started.learner.policy.state_dict().items()}
    resumed = Trainer(load_train_config(tiny_config(tmp_path, "init", imitation={
        "init_policy": str(tmp_path / "shipped")})), resume=True)
    for name, value in trained.items():
        assert torch.equal(resumed.learner.policy.state_dict()[name], value), name
    wrong = tiny_config(tmp_path, "wrong", network=dict(net_cfg, embed_dim=32),
                        imitation={"init_policy": str(tmp_path / "shipped")})
    with pytest.raises(CheckpointError, match="init_policy: .* must be the same"):
        Trainer(load_train_config(wrong))
    assert not (tmp_path / "wrong").exists()
    under_a_file = tiny_config(tmp_path, "nofile",
                               imitation={"init_policy": str(tmp_path / "shipped" / "policy.pt" / "x")})
    with pytest.raises(CheckpointError, match=r"^imitation.init_policy: .*no policy file there"):
        Trainer(load_train_config(under_a_file))
    assert not (tmp_path / "nofile").exists()


def test_the_best_policy_is_chosen_by_the_validation_maps_alone(tmp_path):
    """policy_best.pt follows the scripted validation scores, whatever the training episodes did."""
    cfg = load_train_config(tiny_config(tmp_path, "choice", sac={"episodes": 0}, imitation={"episodes": 8},
                                        validation={"every_rounds": 2, "maps": ["generated:5:8", "generated:6:8"]}))
    trainer = Trainer(cfg)
    real_pool = trainer._pool()
    scripted = iter([0.5, 1.0, 0.5, 1.0])  # success of each validation: best at the second, tie later
    seen_maps: list[set] = []

    class ScriptedValidation:
        def run(self, state_dict, specs):
            if all(s.episode >= 10_000_000 for s in specs):
                seen_maps.append({s.map_spec for s in specs})
                ok = next(scripted)
                return [{"stats": {"success": ok, "length": 100.0, "cleared_rate": ok}} for _ in specs]
            return real_pool.run(state_dict, specs)

        def close(self):
            real_pool.close()

    trainer.pool = ScriptedValidation()
    trainer.run()
    assert trainer.rounds_done == 8 and len(trainer.validations) == 4
    assert seen_maps == [{"generated:5:8", "generated:6:8"}] * 4  # only the validation maps decide
    best = make_planner(f"policy:{Path(cfg.run_dir) / 'policy_best.pt'}")
    assert best.meta["rounds"] == 4  # the first 1.0, not the later tie nor the last round
    assert [v.get("best", False) for v in trainer.validations] == [True, True, False, False]


def test_validation_plays_every_start_of_every_map_and_team_size(tmp_path):
    """runs_per_map starts per (map, team size): distinct seeds, the first start as with one run."""
    cfg = load_train_config(tiny_config(tmp_path, "starts", sac={"episodes": 0}, imitation={"episodes": 2},
                                        validation={"every_rounds": 1, "maps": ["generated:5:8", "generated:6:8"],
                                                    "n_agents": [2, 3], "runs_per_map": 3}))
    trainer = Trainer(cfg)
    seen: list = []

    class Recording:
        def run(self, state_dict, specs):
            seen.extend(specs)
            return [{"stats": {"success": 1.0, "length": 1.0, "cleared_rate": 1.0}} for _ in specs]

        def close(self):
            pass

    trainer.pool = Recording()
    trainer.validate()
    assert len(seen) == 2 * 2 * 3
    assert len({s.episode for s in seen}) == 12 and min(s.episode for s in seen) >= 10_000_000
    assert len({(s.map_spec, s.n_agents, s.seed) for s in seen}) == 12
    assert all(s.greedy and not s.record for s in seen)
    starts = {(s.map_spec, s.n_agents): set() for s in seen}
    for s in seen:
        starts[(s.map_spec, s.n_agents)].add(s.seed)
    assert all(len(v) == 3 for v in starts.values())
    assert {s.seed for s in seen if s.episode < 20_000_000} == {1000, 1001}  # start 0: the one-run seeds

"""Median time of one team decision of the learned policy on the CPU.

A team of 4 explores a generated 100 m map (the project's own dungeon generator) with
the greedy planner until the known graph holds about 300 nodes; then the policy
planner decides for all 4 agents (one padded batch of 4 graphs) many times.

    python benchmarks/policy_inference.py [--policy policies/NAME] [--threads 1] [--runs 50]

Without --policy it uses the recommended shipped policy (the folder policies/RECOMMENDED
names; see policies/README.md), or, when that is absent, a randomly initialised network of
configs/train/cpu_small.yaml's size.
For a team-shared encoder (``agent_features: decoder``) it also times the same network
with one encoder pass per agent, interleaved, and prints the ratio.
It also prints a floor: the decision's matrix-multiply work (counted by torch's
FlopCounterMode; the attention's own products are not counted) divided by this core's rate
on a matrix product of the network's shape: at that rate no attention form decides faster.
Last line: ``policy_team_decision_n4: X ms``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from viper_sim.errors import CheckpointError  # noqa: E402
from viper_sim.maps.dungeon import generate_dungeon  # noqa: E402
from viper_sim.planners.base import BeliefView  # noqa: E402
from viper_sim.planners.policy_net import ATTENTION_FORMS, PolicyNet, PolicyNetConfig, collate_observations  # noqa: E402
from viper_sim.planners.policy_planner import RECOMMENDED_ALIAS, PolicyPlanner  # noqa: E402
from viper_sim.planners.registry import make_planner  # noqa: E402
from viper_sim.pursuit import World, WorldConfig  # noqa: E402


def observations_with_about(n_nodes: int, seed: int = 0):
    occ = generate_dungeon(seed)
    world = World(occ, WorldConfig(n_agents=4), seed=seed)
    obs = world.reset(seed=seed)
    greedy = make_planner("greedy")
    greedy.reset(seed)
    while len(obs[0].node_ids) < n_nodes and not world.done:
        obs = world.step(greedy.plan(obs, BeliefView(world))).observations
    return obs


def default_policy() -> PolicyPlanner:
    try:
        return PolicyPlanner(RECOMMENDED_ALIAS)
    except CheckpointError as exc:
        print(f"no recommended policy ({exc}); timing a randomly initialised network instead")
    import yaml

    net_cfg = yaml.safe_load((REPO / "configs/train/cpu_small.yaml").read_text())["network"]
    return PolicyPlanner(policy=PolicyNet(PolicyNetConfig.from_dict(net_cfg)))


def matmul_floor_ms(planner: PolicyPlanner, obs) -> tuple[float, float]:
    """(GFLOP of the decision's linear layers, ms at this core's median matmul rate)."""
    from torch.utils.flop_counter import FlopCounterMode

    d, ff = planner.policy.cfg.embed_dim, planner.policy.cfg.ff_dim

    with FlopCounterMode(display=False) as counter:
        planner.plan(obs)
    gflop = counter.get_total_flops() / 1e9
    a, w = torch.randn(len(obs) * len(obs[0].node_ids), d), torch.randn(d, ff)
    rates = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(50):
            a @ w
        rates.append(50 * 2 * a.shape[0] * d * ff / (time.perf_counter() - t0) / 1e9)
    rate = statistics.median(rates)
    return gflop, gflop / rate * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default=None)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the 2 cores here are shared: 1 is steadier)")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--nodes", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    planner = PolicyPlanner(args.policy) if args.policy else default_policy()
    obs = observations_with_about(args.nodes)
    cfg = planner.policy.cfg
    print(f"graph nodes: {len(obs[0].node_ids)}, agents: {len(obs)}, network d={cfg.embed_dim} "
          f"layers={cfg.n_layers} heads={cfg.n_heads} ff={cfg.ff_dim}, torch threads {args.threads}")
    # Every attention form, interleaved so machine noise hits them alike; the headline is the policy's own form.
    forms = list(ATTENTION_FORMS)
    times: dict[str, list[float]] = {f: [] for f in forms}
    for rep in range(args.runs + 5):
        for form in forms:
            planner.attention = form
            t0 = time.perf_counter()
            planner.plan(obs)
            if rep >= 5:
                times[form].append((time.perf_counter() - t0) * 1000.0)
    planner.attention = None
    if cfg.team_encoder:
        # The same decision with the encoder run once per agent (what the paper's layout must do).
        b = collate_observations(obs)
        net_in = (b["features"], b["neighbors"], b["node_mask"], b["current"])
        shared = torch.zeros(len(obs), dtype=torch.int64)
        paths = {"one encoder pass for the team": shared, "one encoder pass per agent": None}
        ptimes: dict[str, list[float]] = {k: [] for k in paths}
        with torch.inference_mode():
            for rep in range(args.runs + 5):
                for name, graph_of in paths.items():
                    t0 = time.perf_counter()
                    planner.policy(*net_in, graph_of=graph_of)
                    if rep >= 5:
                        ptimes[name].append((time.perf_counter() - t0) * 1000.0)
        med = {k: statistics.median(v) for k, v in ptimes.items()}
        for k, v in med.items():
            print(f"  network only, {k}: median {v:.2f} ms")
        print("  per-agent passes / shared pass: "
              f"{med['one encoder pass per agent'] / med['one encoder pass for the team']:.2f}x")
    for form in forms:
        t = sorted(times[form])
        print(f"  attention {form:6s}: median {statistics.median(t):.2f} ms, min {t[0]:.2f}, "
              f"p90 {t[int(0.9 * len(t))]:.2f} over {len(t)} runs")
    gflop, floor = matmul_floor_ms(planner, obs)
    print(f"  matrix products outside attention: {gflop:.3f} GFLOP per decision; at this core's matmul "
          f"rate that alone is {floor:.1f} ms (a floor for any attention form)")
    print(f"policy_team_decision_n4: {statistics.median(times[cfg.attention]):.1f} ms")


if __name__ == "__main__":
    main()

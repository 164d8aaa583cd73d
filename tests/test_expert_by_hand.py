"""The one-step lookahead expert (learning/expert.py) and the teacher specs (learning/search_teacher.py),
worked out by hand on a one-row corridor.

Corridor 0..14 of 1 m cells, 1 m node spacing, range 2 m, sensing every 1 m, one agent at 2: it has
cleared 0..4 (the nodes 5..14 stand in contaminated space). The expert's score of a move is
reward_per_cell * (newly cleared - recontaminated) - reward_per_metre * step length - pull * (graph
distance from the target node to the nearest contaminated node), with the world's defaults 1e-3 and
1/30 and a pull of 0.3 per metre:

- to 4 (slot 14): senses 2..6 on the way, newly {5, 6}; S = F(t) & F(t+1) = 2..4 guards 0, 1; 2 m;
  distance from 4 to 5: 1 m. Score 0.002 - 2/30 - 0.3 = -0.36467.
- to 3 (slot 13): newly {5}, 1 m, distance 2 m: 0.001 - 1/30 - 0.6 = -0.63233.
- stay (slot 12): nothing, distance 3 m: -0.9.
- to 1 (slot 11): S = 0..3, so 4 leaves the guard and is lost to the contamination next to it; the
  swept cells 0..3 stay cleared; 1 m, distance 4 m: -0.001 - 1/30 - 1.2.
- to 0 (slot 10): S = 0..2; 3 and 4 are flooded, then 3 is seen again en route from 1: 4 lost; 2 m,
  distance 5 m: -0.001 - 2/30 - 1.5.
"""

from __future__ import annotations

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.learning.expert import LookaheadExpert
from viper_sim.learning.search_teacher import SearchTeacher, TeacherPlanner, teacher_factory
from viper_sim.maps.occupancy import OccupancyMap
from viper_sim.planners import BeliefView
from viper_sim.planners.search import SearchSettings
from viper_sim.pursuit import World, WorldConfig


def corridor_world(start_col: int = 2, n_agents: int = 1, length: int = 15) -> tuple[World, list]:
    free = np.ones((1, length), bool)
    w = World(OccupancyMap.from_free(free, cell_size=1.0, name="row"),
              WorldConfig(n_agents=n_agents, sensor_range=2.0, node_spacing=1.0, sense_spacing=1.0,
                          frontier_block=1), seed=0)
    ids = np.flatnonzero(w.layout.valid)
    by_col = {int(w.layout.cell_rc[i][1]): int(i) for i in ids}
    starts = [by_col[start_col + 3 * a] for a in range(n_agents)]
    return w, w.reset(start_nodes=starts)


EXPECTED = {14: 0.002 - 2 / 30 - 0.3, 13: 0.001 - 1 / 30 - 0.6, 12: -0.9,
            11: -0.001 - 1 / 30 - 1.2, 10: -0.001 - 2 / 30 - 1.5}


def test_every_slots_score_by_hand_and_the_best_is_chosen():
    w, obs = corridor_world()
    expert = LookaheadExpert(w)
    slots, table = expert.plan_with_scores(obs)
    assert slots.tolist() == [14]
    assert np.flatnonzero(np.isfinite(table[0])).tolist() == [10, 11, 12, 13, 14]
    for k, want in EXPECTED.items():
        assert table[0, k] == pytest.approx(want, abs=1e-9), k
    assert expert.plan(obs).tolist() == [14]


def test_equal_scores_keep_the_first_slot_found():
    """Agent at 7 of 0..14: west two (to 5) and east two (to 9) are mirror images, equal scores. The
    ascent moves only on a strict improvement, so the first of them in slot order stays: slot 10."""
    w, obs = corridor_world(start_col=7)
    slots, table = LookaheadExpert(w).plan_with_scores(obs)
    assert table[0, 10] == pytest.approx(table[0, 14], abs=1e-12) and table[0, 10] > table[0, 12]
    assert slots.tolist() == [10]


def test_without_the_pull_the_metre_penalty_keeps_the_agent_in_place():
    """pull 0: to 4 scores 0.002 - 2/30 < 0 = staying, so the expert stays (the pull is what moves it)."""
    w, obs = corridor_world()
    slots, table = LookaheadExpert(w, pull_per_metre=0.0).plan_with_scores(obs)
    assert slots.tolist() == [12]
    assert table[0, 12] == 0.0 and table[0, 14] == pytest.approx(0.002 - 2 / 30, abs=1e-12)


def test_the_distance_to_contamination_by_hand_and_zero_when_all_is_clear():
    w, _ = corridor_world()
    d = LookaheadExpert(w)._distance_to_contamination()
    cols = {int(w.layout.cell_rc[i][1]): float(d[i]) for i in np.flatnonzero(w.layout.valid)}
    assert cols == {c: float(max(0, 5 - c)) for c in range(15)}
    small, _ = corridor_world(start_col=2, length=5)  # 0..4, all seen from 2
    assert not (~small.cleared).any()
    e = LookaheadExpert(small)
    ds = e._distance_to_contamination()
    assert np.all(ds[np.flatnonzero(small.layout.valid)] == 0.0)
    slots, table = e.plan_with_scores(small.observe())
    assert slots.tolist() == [12] and table[0, 12] == 0.0  # nothing to gain, every move costs metres


def test_two_agents_never_share_a_node_and_ascent_only_improves():
    """Agents at 2 and 5: a joint move putting both on one node scores -inf; the chosen joint move's
    score is at least that of everybody staying."""
    w, obs = corridor_world(start_col=2, n_agents=2)
    e = LookaheadExpert(w, passes=2)
    e.reset(0)
    slots, table = e.plan_with_scores(obs)
    nb1 = obs[1].neighbors[obs[1].current]
    chosen0 = obs[0].node_ids[obs[0].neighbors[obs[0].current, slots[0]]]
    for k in np.flatnonzero(nb1 >= 0):
        if obs[1].node_ids[nb1[k]] == chosen0:
            assert np.isneginf(table[1, k])
    stay = LookaheadExpert(w, passes=0)
    _, stay_table = stay.plan_with_scores(obs)
    assert table[0, slots[0]] >= stay_table[0, 12] - 1e-12
    assert table[0, slots[0]] == table[1, slots[1]]


def test_teacher_specs():
    w, obs = corridor_world()
    assert isinstance(teacher_factory("search")(w), SearchTeacher)
    assert teacher_factory("search")(w).search.settings == SearchSettings()
    assert teacher_factory("search:depth=2,beam=4")(w).search.settings == SearchSettings(2, 4, 3, 0.3)
    la = teacher_factory("lookahead")(w)
    assert isinstance(la, LookaheadExpert) and la.pull == 0.3
    assert teacher_factory("lookahead:0.5")(w).pull == 0.5
    with pytest.raises(ConfigError, match=r"teacher 'lookahead:x': expected lookahead or lookahead:PULL with PULL a "
                                          r"number\."):
        teacher_factory("lookahead:x")
    with pytest.raises(ConfigError, match=r"teacher 'oracle': expected search\[:depth=D,beam=B,branch=K,pull=P\] "
                                          r"or lookahead\[:PULL\]\."):
        teacher_factory("oracle")
    with pytest.raises(ConfigError, match="names a teacher"):
        from viper_sim.planners import make_planner

        make_planner("teacher:")


def test_the_teacher_planner_reads_the_true_world_and_rebinds_to_a_new_one():
    w, obs = corridor_world()
    p = TeacherPlanner("lookahead")
    assert p.name == "teacher:lookahead" and p.needs_belief
    with pytest.raises(ConfigError, match="belief view"):
        p.plan(obs)
    assert p.plan(obs, BeliefView(w)).tolist() == [14]
    w2, obs2 = corridor_world(start_col=12)  # the mirror image: at 12 of 0..14, the way west
    p.reset(0)
    assert p.plan(obs2, BeliefView(w2)).tolist() == [10]
    w3, obs3 = corridor_world(start_col=7)
    assert p.plan(obs3, BeliefView(w3)).tolist() == [10]  # a new world without a reset: bound to it too


# ---------------------------------------------------------------- survivors of the mutation run (fourth session)


def pocket_world() -> World:
    """A 12 x 12 room (free cells 1..10) whose north-east corner, cells (9..10, 9..10), is walled off by the
    cells (8, 8..10) and (8..10, 8). At spacing 1.2 m (3 cells) the lattice is 4 x 4 on cells 1, 4, 7, 10:
    node 15, the last, sits in the pocket with no edge out of it. One agent at node 0 with a 20 m range sees
    all of the big room (the 3 x 3 wall block only shadows the pocket) and never the pocket."""
    free = np.zeros((12, 12), dtype=bool)
    free[1:11, 1:11] = True
    free[8, 8:11] = False
    free[8:11, 8] = False
    w = World(OccupancyMap.from_free(free, cell_size=0.4), WorldConfig(n_agents=1, node_spacing=1.2,
                                                                           sensor_range=20.0), seed=0)
    w.reset(start_nodes=[0])
    return w


def test_with_no_contamination_reachable_each_slot_scores_only_its_length():
    """All the contamination (the pocket) is out of the ground-truth graph's reach: no pull, nothing to clear
    or lose, so every slot scores -reward_per_metre x its length and the expert stays (score 0)."""
    w = pocket_world()
    assert int(w.cleared.sum()) == 95 - 4 and not w.cleared[9:11, 9:11].any()
    slots, table = LookaheadExpert(w).plan_with_scores(w.observe())
    assert slots.tolist() == [12]
    per_metre = w.config.reward_per_metre
    for k in range(25):
        dr, dc = k // 5 - 2, k % 5 - 2
        if dr >= 0 and dc >= 0:                         # node 0 is the lattice's south-west corner
            assert table[0, k] == pytest.approx(-per_metre * 1.2 * np.hypot(dr, dc), abs=1e-12)
        else:
            assert table[0, k] == -np.inf
    assert table[0, 12] == 0.0


def test_the_expert_does_one_pass_by_default():
    assert LookaheadExpert(pocket_world()).passes == 1


# ---------------------------------------------------------------- survivors of the mutation run (sixth session)


def test_the_teacher_planner_keeps_its_spec_and_hands_its_seed_to_one_teacher_per_episode():
    """The one-step teacher draws its agent order from its generator (``rng.permutation`` each pass), so the
    planner's seed must reach it, and one teacher serves a whole episode: after two plans its generator has
    drawn exactly what a LookaheadExpert reset with the same seed draws in two plans on the same world."""
    w, obs = corridor_world(start_col=2, n_agents=2)
    p = TeacherPlanner("lookahead")
    assert p.spec == "lookahead"
    p.reset(7)
    p.plan(obs, BeliefView(w))
    first = p._teacher
    p.plan(obs, BeliefView(w))
    assert p._teacher is first  # bound once for this world, not rebuilt every decision
    reference = LookaheadExpert(w)
    reference.reset(7)
    reference.plan(obs)
    reference.plan(obs)
    assert p._teacher.rng.permutation(20).tolist() == reference.rng.permutation(20).tolist()


def test_a_teacher_planner_refuses_options_it_does_not_take():
    """The registry hands its keyword options on; a teacher takes none, so one is refused, not ignored."""
    from viper_sim.planners import make_planner

    with pytest.raises(TypeError, match="break_loops"):
        make_planner("teacher:lookahead", break_loops=False)


def test_the_empty_teacher_names_both_forms_in_its_sentence():
    from viper_sim.planners import make_planner

    with pytest.raises(ConfigError) as e:
        make_planner("teacher:")
    assert str(e.value) == ("planner 'teacher:' names a teacher: teacher:search[:OPTIONS] or "
                            "teacher:lookahead[:PULL].")

"""The episode loop by hand, on a stand-in world whose every call is recorded: which world steps on which
positions (believed for the planner's world, true for the truth world), the conservative margins (k x the
arrival's sigma, exactly, or none), false clearance (believed cleared AND NOT truly cleared), the failed
agents held, each end and its reason (a mover's end wins over a limit hit in the same step; the first stop
wins), the ends of the world's limits at their boundaries, traces and the on_decision calls."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from viper_sim.episode.runner import (
    MOVER_END_REASONS,
    Arrival,
    EpisodeRunner,
    IdealMover,
    end_reason,
    truth_config,
)
from viper_sim.pursuit import WorldConfig
from viper_sim.pursuit.config import AgentFailure

N = 2
NODES = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0], [8.0, 0.0]])


@dataclass
class FakeWorld:
    """Records every call; its cleared cells after step k are ``cleared_at[k]`` (a (2, 3) bool grid)."""

    cleared_at: dict = field(default_factory=dict)
    max_steps: int = 100
    max_length: float = 1e9
    done_at: int | None = None   # step after which the world says done (a limit)
    success_at: int | None = None
    fail_at: dict = field(default_factory=dict)  # step -> (n,) bool agents whose failure triggers then
    calls: list = field(default_factory=list)

    def __post_init__(self):
        self.config = SimpleNamespace(max_steps=self.max_steps, max_length=self.max_length, n_agents=N)
        self.layout = SimpleNamespace(xy=NODES)

    def reset(self, start_nodes=None, seed=None):
        self.calls.append(("reset", None if start_nodes is None else list(start_nodes), seed))
        self.agent_nodes = np.array([0, 1] if start_nodes is None else start_nodes)
        self.agent_xy = NODES[self.agent_nodes].copy()
        self.failed_agents = np.zeros(N, bool)
        self.k, self.length, self.done, self.success = 0, 0.0, False, False
        self.cleared = np.zeros((2, 3), bool)
        self._metrics()
        return ["obs0"]

    def _metrics(self):
        self.metrics = {"trajectory_length": self.length, "cleared_rate": self.cleared.mean(), "steps": self.k}

    def apply_failures(self, also=None):
        self.calls.append(("apply_failures", None if also is None else np.asarray(also).tolist()))
        trig = self.fail_at.get(self.k + 1)
        if trig is not None:
            self.failed_agents |= np.asarray(trig, bool)
        if also is not None:
            self.failed_agents |= np.asarray(also, bool)
        return self.failed_agents

    def resolve_actions(self, actions):
        return np.asarray(actions) + 1   # slot a -> node a + 1: a mapping the runner must go through

    def _advance(self, xy):
        self.length += float(np.max(np.linalg.norm(np.asarray(xy) - self.agent_xy, axis=1)))
        self.agent_xy = np.asarray(xy, float).copy()
        self.k += 1
        self.cleared = np.asarray(self.cleared_at.get(self.k, self.cleared), bool)
        self.success = self.success_at == self.k
        self.done = self.success or self.done_at == self.k
        self._metrics()
        return SimpleNamespace(observations=[f"obs{self.k}"], done=self.done, info=dict(self.metrics))

    def step(self, actions):
        self.calls.append(("step", np.asarray(actions).tolist()))
        return self._advance(NODES[self.resolve_actions(actions)])

    def step_to(self, xy, margins=None):
        self.calls.append(("step_to", np.asarray(xy).tolist(), None if margins is None else list(margins)))
        return self._advance(xy)


class Scripted:
    """Arrives at target + true_off (true) and target + bel_off (believed), with sigma; ends where told."""

    name, teleports = "scripted", False

    def __init__(self, true_off=None, bel_off=None, sigma=None, end_at=None, start_end=None):
        self.true_off, self.bel_off, self.sigma = true_off or {}, bel_off or {}, sigma
        self.end_at, self.start_end = end_at or {}, start_end
        self.k, self.moves, self.timings = 0, [], {}

    def start(self, xy):
        self.started = np.asarray(xy).copy()
        end, detail = self.start_end or (None, "")
        return Arrival(xy.copy(), xy.copy(), 0.5, end, detail)

    def move(self, targets, hold):
        self.k += 1
        self.moves.append((np.asarray(targets).copy(), np.asarray(hold).copy()))
        hold[:] = True   # the runner must have handed in its own copy
        z = np.zeros_like(targets)
        end, detail = self.end_at.get(self.k, (None, ""))
        return Arrival(targets + self.true_off.get(self.k, z), targets + self.bel_off.get(self.k, z), 1.0, end,
                       detail, believed_sigma=None if self.sigma is None else np.asarray(self.sigma, float))

    def close(self):
        pass


def _runner(world=None, truth=None, mover=None, **kw):
    world = world or FakeWorld()
    decide_calls = []

    def decide(obs):
        decide_calls.append(list(obs))
        return np.array([0, 1])   # slots 0, 1 -> nodes 1, 2

    r = EpisodeRunner(world, decide, mover or Scripted(), truth, **kw)
    r.decide_calls = decide_calls
    return r


def _step_to_calls(world):
    return [c for c in world.calls if c[0] == "step_to"]


def test_the_planner_world_steps_on_believed_and_the_truth_world_on_true_positions():
    world, truth = FakeWorld(), FakeWorld()
    mover = Scripted(true_off={1: np.array([[0.5, 0.0], [0.0, -0.25]])}, bel_off={1: np.array([[0.0, 1.0],
                                                                                                [0.0, 0.0]])})
    r = _runner(world, truth, mover)
    assert r.reset(start_nodes=[3, 0], seed=7) == ["obs0"]
    # the truth world starts on the nodes the planner's world chose, with the same seed
    assert truth.calls[0] == ("reset", [3, 0], 7) and world.calls[0] == ("reset", [3, 0], 7)
    assert mover.started.tolist() == NODES[[3, 0]].tolist()
    out = r.step()
    targets = NODES[[1, 2]]   # through resolve_actions
    assert mover.moves[0][0].tolist() == targets.tolist()
    assert _step_to_calls(world) == [("step_to", (targets + [[0.0, 1.0], [0.0, 0.0]]).tolist(), None)]
    assert _step_to_calls(truth) == [("step_to", (targets + [[0.5, 0.0], [0.0, -0.25]]).tolist(), None)]
    assert out.step == 1 and out.observations == ["obs0"] and r.observations == ["obs1"]
    assert out.actions.tolist() == [0, 1] and out.arrival is not None
    assert out.true_metrics == truth.metrics
    assert r.decide_calls == [["obs0"]]


@pytest.mark.parametrize("k, sigma, margins", [(3.0, [0.1, 0.25], [0.3, 0.75]), (2.0, [0.0, 1.5], [0.0, 3.0]),
                                               (0.0, [0.4, 0.4], [0.0, 0.0])])
def test_conservative_margins_are_k_times_the_arrival_sigma(k, sigma, margins):
    world = FakeWorld()
    r = _runner(world, FakeWorld(), Scripted(sigma=sigma), clearing_k=k)
    r.reset()
    out = r.step()
    got = _step_to_calls(world)[0][2]
    assert got == pytest.approx(margins) and out.margins.tolist() == pytest.approx(margins)


def test_no_margins_when_nominal_or_when_the_mover_gives_no_sigma():
    for k, sigma in ((None, [0.1, 0.2]), (3.0, None)):
        world, truth = FakeWorld(), FakeWorld()
        r = _runner(world, truth, Scripted(sigma=sigma), clearing_k=k)
        r.reset()
        out = r.step()
        assert _step_to_calls(world)[0][2] is None and out.margins is None
        # the truth world always senses nominally
        assert _step_to_calls(truth)[0][2] is None


def test_false_clearance_is_believed_cleared_and_not_truly_cleared():
    b = np.array([[1, 1, 0], [1, 0, 0]], bool)
    t = np.array([[1, 0, 1], [0, 0, 0]], bool)
    world, truth = FakeWorld(cleared_at={1: b, 2: b}), FakeWorld(cleared_at={1: t, 2: b})
    r = _runner(world, truth)
    r.reset()
    out = r.step()
    assert out.false_clear_mask.tolist() == [[False, True, False], [True, False, False]]
    assert out.false_clear_cells == 2
    out = r.step()
    assert out.false_clear_cells == 0 and not out.false_clear_mask.any()


def test_no_truth_world_no_false_clearance():
    r = _runner(FakeWorld(cleared_at={1: np.ones((2, 3), bool)}), None)
    r.reset()
    out = r.step()
    assert out.false_clear_cells == 0 and out.false_clear_mask is None and out.true_metrics is None


def test_a_finished_truth_world_is_not_stepped_again_but_still_compared():
    world = FakeWorld(cleared_at={2: np.ones((2, 3), bool)})
    truth = FakeWorld(done_at=1, cleared_at={1: np.array([[1, 0, 0], [0, 0, 0]], bool)})
    r = _runner(world, truth)
    r.reset()
    r.step()
    out = r.step()
    assert len(_step_to_calls(truth)) == 1
    assert out.false_clear_cells == 5
    # and a finished truth world gets no failures applied
    assert sum(c[0] == "apply_failures" for c in truth.calls) == 1


def test_failed_agents_are_held_and_copied_to_the_truth_world():
    world, truth = FakeWorld(fail_at={2: [False, True]}), FakeWorld()
    mover = Scripted()
    r = _runner(world, truth, mover)
    r.reset()
    r.step()
    r.step()
    assert [h.tolist() for _, h in mover.moves] == [[False, False], [False, True]]
    # the truth world fails exactly the agents the planner's world failed, never on its own
    assert [c[1] for c in truth.calls if c[0] == "apply_failures"] == [[False, False], [False, True]]
    assert world.failed_agents.tolist() == [False, True]   # the mover's writes to hold went to a copy


@pytest.mark.parametrize("reason", MOVER_END_REASONS)
def test_a_mover_s_end_stops_after_its_step_even_when_a_limit_is_hit_too(reason):
    world = FakeWorld(done_at=2)
    r = _runner(world, FakeWorld(), Scripted(end_at={2: (reason, "what happened")}))
    r.reset()
    r.step()
    assert not r.done and r.end is None
    out = r.step()
    assert r.done and r.end == reason and r.end_detail == "what happened"
    assert out.step == 2 and len(_step_to_calls(world)) == 2   # the world still updated from where they are
    assert r.run() == reason   # nothing more to play


def test_an_end_on_take_off_ends_the_episode_before_any_step():
    r = _runner(FakeWorld(), FakeWorld(), Scripted(start_end=("crash", "drone 0 hit wall on take-off")))
    r.reset()
    assert r.done and r.end == "crash" and r.end_detail == "drone 0 hit wall on take-off"
    assert r.start_arrival.flight_s == 0.5
    assert r.run() == "crash"


def test_the_world_s_own_end_is_named_when_no_mover_ended_it():
    world = FakeWorld(success_at=3)
    r = _runner(world, FakeWorld())
    r.reset()
    assert r.run() == "success" and r.end == "success" and r.end_detail == ""
    assert world.k == 3


def test_the_first_stop_wins_and_reset_clears_it():
    world = FakeWorld()
    r = _runner(world, FakeWorld())
    r.reset()
    r.stop("wall_time", "limits.wall_time_s = 1 s passed")
    r.stop("interrupted", "Ctrl-C")
    assert r.done and (r.end, r.end_detail) == ("wall_time", "limits.wall_time_s = 1 s passed")
    r.reset()
    assert not r.done and r.end is None and r.end_detail == ""


def test_traces_and_on_decision():
    seen = []
    world = FakeWorld(done_at=2, cleared_at={1: np.array([[1, 1, 1], [0, 0, 0]], bool),
                                             2: np.array([[1, 1, 1], [1, 1, 1]], bool)})
    r = _runner(world, FakeWorld(), on_decision=lambda w, obs, a: seen.append((list(obs),
                                                                               None if a is None else a.tolist())))
    r.reset()
    assert r.trace_length == [0.0] and r.trace_cleared == [0.0]
    outs = []
    assert r.run(on_outcome=outs.append) == "other"   # done without success, under both limits
    assert [o.step for o in outs] == [1, 2]
    assert seen == [(["obs0"], [0, 1]), (["obs1"], [0, 1]), (["obs2"], None)]
    # starts (0, 0), (4, 0) -> nodes 1, 2 = (4, 0), (0, 4): moves of 4 and 5.657; then none
    assert r.trace_length == pytest.approx([0.0, np.hypot(4, 4), np.hypot(4, 4)])
    assert r.trace_cleared == [0.0, 0.5, 1.0]


def test_a_teleporting_mover_lets_the_world_step():
    world = FakeWorld()
    r = EpisodeRunner(world, lambda obs: np.array([1, 0]), IdealMover())
    r.reset(seed=1)
    out = r.step()
    assert ("step", [1, 0]) in world.calls and not _step_to_calls(world)
    assert not any(c[0] == "apply_failures" for c in world.calls)   # the world's step applies them itself
    assert out.arrival is None and out.false_clear_mask is None and out.false_clear_cells == 0
    assert r.start_arrival is None
    with pytest.raises(ValueError, match="teleporting mover needs no truth world"):
        EpisodeRunner(FakeWorld(), lambda obs: np.array([0, 0]), IdealMover(), FakeWorld()).reset()


def test_ideal_mover_arrives_exactly_on_copies():
    xy = np.array([[1.0, 2.0], [3.0, 4.0]])
    a = IdealMover().move(xy, np.zeros(2, bool))
    assert a.true_xy.tolist() == xy.tolist() and a.believed_xy.tolist() == xy.tolist()
    assert a.true_xy is not xy and a.believed_xy is not a.true_xy and a.end is None and a.believed_sigma is None
    s = IdealMover().start(xy)
    assert s.true_xy.tolist() == xy.tolist() and s.flight_s == 0.0


def _finished(success=False, length=0.0, steps=0, max_length=100.0, max_steps=10):
    return SimpleNamespace(success=success, metrics={"trajectory_length": length, "steps": steps},
                           config=SimpleNamespace(max_length=max_length, max_steps=max_steps))


def test_end_reason_at_the_boundaries_of_the_limits():
    assert end_reason(_finished(success=True, length=500.0, steps=99)) == "success"
    assert end_reason(_finished(length=100.0001)) == "length"
    assert end_reason(_finished(length=100.0, steps=3)) == "other"   # at the budget is not over it
    assert end_reason(_finished(length=100.0, steps=10)) == "steps"
    assert end_reason(_finished(steps=9)) == "other"
    assert end_reason(_finished(steps=11)) == "steps"
    assert end_reason(_finished(length=200.0, steps=10)) == "length"   # length is said before steps


def test_truth_config_lifts_the_limits_and_failures_only():
    cfg = WorldConfig(n_agents=3, sensor_range=8.0, max_steps=20, max_length=300.0,
                      failures=(AgentFailure(agent=1, at_step=2),))
    t = truth_config(cfg)
    assert t.max_steps >= 10**9 and t.max_length >= 1e18 and t.failures == ()
    assert (t.n_agents, t.sensor_range) == (3, 8.0)
    assert cfg.max_steps == 20 and len(cfg.failures) == 1   # the planner's config untouched



# ---------------------------------------------------------------- fifth session (issue 27's mutation run)
# Written for survivors of the run of 18 December 15:13 (cdee935), each checked against its mutants in the kept
# copy: the step's four timings on a fake clock, on_decision's world, a world done at reset, the default detail,
# the teleporting refusal's sentence, and the ideal mover's float copies and timings.

class FakeClock:
    def __init__(self, wall, cpu):
        self.wall, self.cpu = list(wall), list(cpu)

    def perf_counter(self):
        return self.wall.pop(0)

    def process_time(self):
        return self.cpu.pop(0)


@pytest.mark.parametrize("teleport", [True, False])
def test_the_step_timings_are_the_differences_of_its_clock_readings(monkeypatch, teleport):
    import viper_sim.episode.runner as runner_module
    # decide 0.5 s (10.0 -> 10.5), move 0.25 s (-> 10.75), world 1.0 s (-> 11.75); world cpu 3.0 -> 3.25
    clock = FakeClock([10.0, 10.5, 10.75, 11.75], [3.0, 3.25])
    r = EpisodeRunner(FakeWorld(), lambda obs: np.array([1, 0]), IdealMover()) if teleport else _runner()
    r.reset()
    monkeypatch.setattr(runner_module, "time", clock)
    out = r.step()
    assert (out.plan_s, out.move_s, out.world_s, out.world_cpu_s) == (0.5, 0.25, 1.0, 0.25)
    assert clock.wall == [] and clock.cpu == []


def test_on_decision_is_handed_the_planner_world():
    seen = []
    world = FakeWorld(done_at=1)
    r = _runner(world, FakeWorld(), on_decision=lambda w, obs, a: seen.append(w))
    r.reset()
    r.run()
    assert len(seen) == 2 and all(w is world for w in seen)


def test_a_world_done_at_reset_ends_by_its_own_reason_without_a_step():
    world = FakeWorld()
    r = _runner(world, FakeWorld())
    r.reset()
    world.done, world.success = True, True
    assert r.run() == "success" and not _step_to_calls(world)


def test_a_stop_without_a_detail_has_an_empty_one():
    r = _runner(FakeWorld(), FakeWorld())
    r.reset()
    r.stop("interrupted")
    assert (r.end, r.end_detail) == ("interrupted", "")


def test_the_teleporting_refusal_is_one_sentence():
    r = EpisodeRunner(FakeWorld(), lambda obs: np.array([0, 0]), IdealMover(), FakeWorld())
    with pytest.raises(ValueError) as e:
        r.reset()
    assert str(e.value) == "a teleporting mover needs no truth world (true and believed states are the same)"


def test_the_ideal_mover_gives_float_copies_for_both_positions_and_no_timings():
    m = IdealMover()
    assert m.timings == {}
    ints = np.array([[1, 2], [3, 4]])
    for a in (m.start(ints), m.move(ints, np.zeros(2, bool))):
        assert a.true_xy.dtype == float and a.believed_xy.dtype == float
        assert a.believed_xy.tolist() == [[1.0, 2.0], [3.0, 4.0]] and a.believed_xy is not a.true_xy

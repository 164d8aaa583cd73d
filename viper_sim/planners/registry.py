"""The planner registry: a planner spec (``NAME`` or ``NAME:ARGUMENT``) -> a planner.

``PLANNERS`` maps each name to a factory ``factory(argument, **kw) -> Planner``; the
argument is the text after the first colon (``None`` without one). Factories import their
planner module when called, so a spec costs only the planner it names (the policy
planner needs torch). Add a planner by adding one factory here.

Specs: ``recommended`` (the planner :data:`RECOMMENDED_PLANNER` names), ``durham``, ``greedy``,
``random``, ``search[:depth=D,beam=B,branch=K,pull=P,explore=E]`` and the two shipped settings of
that search, ``search-fast[:OPTIONS]`` and ``search-deep[:OPTIONS]`` (``planners/search.py``; the options
may add ``filter=POLICY,topk=K``, a network that picks the moves the search tries: ``candidate_filter.py``),
``policy:PATH`` (a policy file or a ``policies/NAME`` folder; ``policy:recommended`` is
the policy ``policies/RECOMMENDED`` names; each agent takes its most likely move) and
``policy-sampled:PATH`` (the same network, each move drawn from its probabilities with the
generator :meth:`Planner.reset` seeds, so a run is still repeatable) and ``teacher:search[:OPTIONS]`` /
``teacher:lookahead[:PULL]`` (the privileged DAgger teachers measured as planners: ``viper_sim.learning``
fills that entry with :func:`register_planner`, since planners never import learning).

:func:`resolve_planner` resolves a spec once (name looked up, argument checked by building the
planner, a file argument located): the :class:`PlannerChoice` it returns is what a checked
mission holds; ``make_planner`` is the same lookup for callers that only want a planner.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from viper_sim.errors import ConfigError
from viper_sim.planners.base import Planner

PlannerFactory = Callable[..., Planner]


def _no_argument(name: str, argument: str | None) -> None:
    if argument is not None:
        raise ConfigError(f"planner {name!r} takes no argument, got {name}:{argument}.")


def _durham(argument: str | None, **kw) -> Planner:
    from viper_sim.planners.durham import DurhamPlanner

    _no_argument("durham", argument)
    return DurhamPlanner(**kw)


def _greedy(argument: str | None, **kw) -> Planner:
    from viper_sim.planners.greedy import GreedyPlanner

    _no_argument("greedy", argument)
    return GreedyPlanner(**kw)


def _random(argument: str | None, **kw) -> Planner:
    from viper_sim.planners.random_planner import RandomPlanner

    _no_argument("random", argument)
    return RandomPlanner(**kw)


def _search_with(name: str):
    """A factory for the belief search with the named shipped settings (``search.SHIPPED``), its options
    (``NAME:depth=D,...``) applied over them."""

    def factory(argument: str | None, **kw) -> Planner:
        from viper_sim.planners.candidate_filter import PolicyCandidateFilter, split_filter_options
        from viper_sim.planners.search import SHIPPED, SearchPlanner, parse_search_options

        spec = name if argument is None else f"{name}:{argument}"
        spec, filter_path, top_k = split_filter_options(spec, name)
        settings = parse_search_options(spec, name, SHIPPED[name])
        cf = None if filter_path is None else PolicyCandidateFilter(filter_path, top_k)
        return SearchPlanner(settings, candidate_filter=cf, **kw)

    return factory


# The recommended planner: the best planner validated on maps 3881-3900 (never on held-out maps) that decides
# within 1 s for a team of 4 on the project's 2-core machine (the paper: world update and planning under 1 s on
# the drones' ground computer). The measurements behind the choice: results/planner_tuning/README.md.
RECOMMENDED_PLANNER = "search-fast"


def _recommended(argument: str | None, **kw) -> Planner:
    _no_argument("recommended", argument)
    return make_planner(RECOMMENDED_PLANNER, **kw)


def _policy(argument: str | None, **kw) -> Planner:
    from viper_sim.planners.policy_planner import PolicyPlanner

    if not argument:
        raise ConfigError("planner 'policy:' needs a checkpoint path, e.g. policy:policies/NAME.")
    return PolicyPlanner(argument, **kw)


def _policy_sampled(argument: str | None, **kw) -> Planner:
    if not argument:
        raise ConfigError("planner 'policy-sampled:' needs a checkpoint path, e.g. policy-sampled:policies/NAME.")
    return _policy(argument, sample=True, **kw)


def _teacher(argument: str | None, **kw) -> Planner:
    raise ConfigError(f"planner 'teacher:{argument or ''}' is a DAgger teacher of viper_sim.learning; "
                      "import viper_sim.learning.search_teacher to register it.")


PLANNERS: dict[str, PlannerFactory] = {
    "durham": _durham,
    "greedy": _greedy,
    "random": _random,
    "search": _search_with("search"),
    "search-fast": _search_with("search-fast"),
    "search-deep": _search_with("search-deep"),
    "recommended": _recommended,
    "policy": _policy,
    "policy-sampled": _policy_sampled,
    "teacher": _teacher,  # filled by viper_sim.learning.search_teacher (register_planner)
}
# planners whose argument is a file (a policy file or folder); resolve_planner locates it
FILE_ARGUMENT_PLANNERS = ("policy", "policy-sampled")


def register_planner(name: str, factory: PlannerFactory) -> None:
    """Fill the entry ``name`` of :data:`PLANNERS` from a higher layer (``viper_sim.learning`` registers its
    teachers under ``teacher``); the name must already be listed, so the set of names never depends on
    what was imported."""
    if name not in PLANNERS:
        raise ConfigError(f"planner {name!r} is not an entry of the registry; add it to PLANNERS first.")
    PLANNERS[name] = factory


@dataclass(frozen=True)
class PlannerChoice:
    """A planner spec resolved once: ``spec`` with a file argument located, the registry's ``factory``,
    the ``planner`` built while checking it (used, not thrown away) and :meth:`build` for more."""

    spec: str
    name: str
    argument: str | None
    factory: PlannerFactory
    planner: Planner

    def build(self, **kw) -> Planner:
        return self.factory(self.argument, **kw)


def _lookup(spec: str) -> tuple[str, PlannerFactory, str | None]:
    spec = str(spec).strip()
    name, sep, argument = spec.partition(":")
    factory = PLANNERS.get(name)
    if factory is None:
        raise ConfigError(f"unknown planner {spec!r}; expected recommended, durham, greedy, random, "
                          "search[:OPTIONS], search-fast[:OPTIONS], search-deep[:OPTIONS], policy:PATH, "
                          "policy-sampled:PATH, teacher:search[:OPTIONS] or teacher:lookahead[:PULL].")
    return name, factory, argument if sep else None


def resolve_planner(spec: str, base_dir: str | Path | None = None) -> PlannerChoice:
    """Look a spec up, locate a file argument (the current folder first, then ``base_dir``) and build the
    planner once; ConfigError (or the planner's own error) when any of it fails."""
    name, factory, argument = _lookup(spec)
    if name in FILE_ARGUMENT_PLANNERS and argument and base_dir is not None:
        # deferred: policy_planner imports torch, which the factory below loads anyway for a policy spec
        from viper_sim.planners.policy_planner import RECOMMENDED_ALIAS

        path = Path(argument).expanduser()
        beside = Path(base_dir) / path
        if argument != RECOMMENDED_ALIAS and not path.is_absolute() and not path.exists() and beside.exists():
            argument = str(beside)
    planner = factory(argument)
    return PlannerChoice(name if argument is None else f"{name}:{argument}", name, argument, factory, planner)


def make_planner(spec: str, **kw) -> Planner:
    """Build the planner a spec names (see the module docstring); keyword arguments go to its constructor."""
    _, factory, argument = _lookup(spec)
    return factory(argument, **kw)

"""A network as the belief search's candidate filter (issue 22, item 4): ``search-fast:filter=PATH,topk=K``.

The search's first level scores every neighbour slot of every agent (coordinate ascent, about 20 previews
an agent); most are moves the network already rates unlikely. With a filter the search only tries, for
each agent, the ``top_k`` slots the policy network rates most likely (its probabilities on the agent's own
observation), so it previews about ``top_k`` moves an agent instead of ~20, and the search still decides
among them by its own values. The loop breaker's alternatives are taken from the unfiltered moves, so a
team the filter would hold in a loop still gets out.

Contract: :meth:`PolicyCandidateFilter.restrict` maps the (n, 25) lattice ids of the moves the real graph
allows (-1: none) to the same array with every slot outside an agent's top-k set to -1; it never adds a move.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from viper_sim.errors import ConfigError


class PolicyCandidateFilter:
    """Keeps each agent's ``top_k`` most probable slots under the policy at ``path`` (a policy file or a
    ``policies/NAME`` folder, ``recommended`` for the recommended network)."""

    def __init__(self, path: str, top_k: int = 4):
        if not isinstance(top_k, int) or isinstance(top_k, bool) or not 1 <= top_k <= 25:
            raise ConfigError(f"search filter topk = {top_k!r}: expected an integer from 1 to 25.")
        # deferred: the policy planner imports torch, which a search without a filter never needs
        from viper_sim.planners.policy_planner import PolicyPlanner

        self.policy = PolicyPlanner(path, break_loops=False)
        self.path = str(path)
        self.top_k = top_k

    def restrict(self, observations: Sequence, allowed: np.ndarray) -> np.ndarray:
        probs = self.policy.action_probabilities(observations)
        order = np.argsort(-probs, axis=1, kind="stable")[:, : self.top_k]  # ties: slot order
        keep = np.zeros(probs.shape, dtype=bool)
        np.put_along_axis(keep, order, True, axis=1)
        keep &= probs > 0  # a padded slot is never a move, whatever its rank
        return np.where(keep, allowed, -1)


def split_filter_options(spec: str, prefix: str) -> tuple[str, str | None, int]:
    """``PREFIX:depth=1,filter=PATH,topk=K`` -> (``PREFIX:depth=1``, PATH or None, K): the filter's two
    options taken out of a search spec, the rest left for ``search.parse_search_options``."""
    rest = spec[len(prefix):]
    if not rest.startswith(":"):
        return spec, None, 4
    kept, path, top_k = [], None, None
    for item in rest[1:].split(","):
        key, _, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if key == "filter":
            if not value:
                raise ConfigError(f"planner {spec!r}: filter= needs a policy path (or recommended).")
            path = value
        elif key == "topk":
            try:
                top_k = int(value)
            except ValueError:
                raise ConfigError(f"planner {spec!r}: topk={value!r} is not an integer.") from None
        else:
            kept.append(item)
    if top_k is not None and path is None:
        raise ConfigError(f"planner {spec!r}: topk= needs filter=PATH as well.")
    return (prefix + (":" + ",".join(kept) if kept else "")), path, 4 if top_k is None else top_k

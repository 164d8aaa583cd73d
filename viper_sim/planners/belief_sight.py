"""Sensor footprints on the team's belief, with the world's own ray fan and gap sealing.

Two transparency grids:

- *certain*: only known-free cells let sight through (unknown and occupied block),
  the world's rule for belief line of sight. A frontier cell in such a footprint
  is seen from there (up to the rare diagonal-gap case described in README.md).
- *optimistic*: only known-occupied cells block. Used to estimate how much area a
  view would newly clear, counting unknown space as if it were free.

Footprints are remembered across planning steps: a footprint only depends on the
sealed transparency within R cells of its origin (R = sensor range in cells), so after
each belief update only origins within R + 2 cells of a cell whose sealed transparency
changed are recomputed (sealing can carry one belief change along a chain of diagonal
gaps, so the belief's own changes are not enough). In known maps the belief never
changes and nothing is recomputed.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import ndimage

from viper_sim.pursuit.visibility import VisibilityFan, seal_diagonal_gaps

KINDS = ("certain", "optimistic")


@lru_cache(maxsize=8)
def _fan(radius_cells: float, shape: tuple[int, int]) -> VisibilityFan:
    return VisibilityFan(radius_cells, shape)


class BeliefSight:
    """Footprints from map cells on the latest belief given to :meth:`update`."""

    def __init__(self) -> None:
        self._belief: np.ndarray | None = None
        self._radius = None
        self._cache: dict[tuple[str, int, int], np.ndarray] = {}
        self._sealed: dict[str, np.ndarray] = {}  # kind -> transparency after gap sealing (rows, cols)
        self._padded: dict[str, np.ndarray] = {}  # kind -> the same, padded for the fan

    def update(self, belief: np.ndarray, sensor_range_cells: float, free_value, occupied_value) -> "BeliefSight":
        belief = np.asarray(belief)
        key = (float(sensor_range_cells), belief.shape)
        self._free_value, self._occupied_value = free_value, occupied_value
        if self._belief is None or self._radius != key:
            self._cache.clear()
            self._sealed.clear()
            self._padded.clear()
            self._radius = key
            self.fan = _fan(key[0], belief.shape)
        elif (belief != self._belief).any():
            # A footprint depends on the sealed transparency within R of its origin. Sealing can carry one
            # belief change along a whole chain of diagonal gaps, so forget footprints near a change of the
            # sealed grid, not of the belief.
            size = 2 * (self.fan.R + 2) + 1
            for kind in list(self._sealed):
                sealed = seal_diagonal_gaps(self._transparent(kind, belief))
                changed = sealed != self._sealed[kind]
                if changed.any():
                    dirty = ndimage.maximum_filter(changed.view(np.uint8), size=size, mode="constant") > 0
                    for k in [k for k in self._cache if k[0] == kind and dirty[k[1], k[2]]]:
                        del self._cache[k]
                    self._sealed[kind] = sealed
                    self._padded[kind] = self.fan.padded(sealed)
        self._belief = belief.copy()
        return self

    def _transparent(self, kind: str, belief: np.ndarray) -> np.ndarray:
        if kind == "certain":
            return belief == self._free_value
        return belief != self._occupied_value

    def _grid(self, kind: str) -> np.ndarray:
        if kind not in self._padded:
            self._sealed[kind] = seal_diagonal_gaps(self._transparent(kind, self._belief))
            self._padded[kind] = self.fan.padded(self._sealed[kind])
        return self._padded[kind]

    def footprints(self, kind: str, cells_rc) -> list[np.ndarray]:
        """Flat cell indices seen from each (row, col); kind 'certain' or 'optimistic'."""
        rc = np.asarray(cells_rc, dtype=np.int64).reshape(-1, 2)
        out: list[np.ndarray | None] = [None] * len(rc)
        todo = []
        for i, (r, c) in enumerate(rc.tolist()):
            hit = self._cache.get((kind, r, c))
            if hit is None:
                todo.append(i)
            else:
                out[i] = hit
        if todo:
            uniq, inv = np.unique(rc[todo], axis=0, return_inverse=True)
            fps = self.fan.footprints(self._grid(kind), uniq)
            for (r, c), fp in zip(uniq.tolist(), fps):
                fp.setflags(write=False)
                self._cache[(kind, r, c)] = fp
            for i, u in zip(todo, np.asarray(inv).reshape(-1).tolist()):
                out[i] = fps[u]
        return out  # type: ignore[return-value]

    def certain(self, cells_rc) -> list[np.ndarray]:
        return self.footprints("certain", cells_rc)

    def optimistic(self, cells_rc) -> list[np.ndarray]:
        return self.footprints("optimistic", cells_rc)


def sight_for(view, sight: BeliefSight | None = None, belief: np.ndarray | None = None) -> BeliefSight:
    """``sight`` (or a new BeliefSight) updated to the current belief of a BeliefView (or to ``belief``, a
    planning copy of it, such as the belief search's with its proven walls)."""
    from viper_sim.pursuit import BELIEF_FREE, BELIEF_OCCUPIED

    sight = sight if sight is not None else BeliefSight()
    return sight.update(view.belief if belief is None else belief, view.sensor_range / view.grid.cell_size,
                        BELIEF_FREE, BELIEF_OCCUPIED)

"""Simulated evaders that move only within contaminated space, as in the paper's hardware test.

They live in the *true* world (where the drones really are): an evader's cell is always
contaminated there, so it is a place where an evader could be that the team has not
ruled out. Kinds:

- ``random_walk``: each decision step it takes up to ``speed_m_per_step`` worth of
  random 4-neighbour moves through contaminated cells (seeded);
- ``worst_case``: it knows everything and moves arbitrarily fast: during each step it
  moves to where contamination remains (after the step it sits in the contaminated cell
  farthest from every agent; ties: lowest cell index).

Detection: the world clears a contaminated cell only by seeing it (recontamination can
only add contamination), so an evader whose cell is cleared after a step was seen by an
agent during that step. It is then detected at that step and place; the nearest agent
is named as the one that saw it. A worst-case evader is seen only when the step leaves
no contaminated cell to flee to (detected at the cell it held before that step), that
is exactly when the team truly succeeded, never before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viper_sim.errors import ConfigError

_NEIGHBOURS = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)])


@dataclass
class Evader:
    index: int
    kind: str
    speed_cells: int  # random walk: moves per decision step
    cell: tuple[int, int] | None = None  # (row, col); None once detected
    detected_step: int | None = None
    detected_xy: tuple[float, float] | None = None
    detected_by: int | None = None


class SimulatedEvaders:
    def __init__(self, specs, occ, seed: int):
        self.occ = occ
        self.rng = np.random.default_rng([int(seed), 31])
        self.evaders: list[Evader] = []
        for s in specs:
            cells = max(1, int(np.ceil(s.speed_m_per_step / occ.cell_size - 1e-9)))
            for _ in range(s.count):
                self.evaders.append(Evader(len(self.evaders), s.kind, cells))
        self.detections: list[dict] = []

    def __len__(self) -> int:
        return len(self.evaders)

    @staticmethod
    def contaminated(world) -> np.ndarray:
        return world.free & ~world.cleared

    def place(self, world) -> None:
        """Initial positions after the world's reset: anywhere contaminated (random walk: a seeded draw)."""
        cont = self.contaminated(world)
        cells = np.argwhere(cont)
        for e in self.evaders:
            if not len(cells):
                e.cell = None  # nothing contaminated: the start view cleared everything
                continue
            if e.kind == "worst_case":
                e.cell = self._farthest(cont, world.agent_xy)
            else:
                e.cell = tuple(int(v) for v in cells[self.rng.integers(len(cells))])

    def update(self, world, step: int) -> list[dict]:
        """After a decision step of ``world`` (the true world): detect, then move the others. Returns new detections."""
        cont = self.contaminated(world)
        new = []
        agents = np.asarray(world.agent_xy, float)
        for e in self.evaders:
            if e.cell is None or e.detected_step is not None:
                continue
            # a worst-case evader moves during the step (arbitrarily fast) to wherever stays contaminated:
            # it is seen only once no contaminated cell is left; any other evader is seen where it stands
            seen = not cont.any() if e.kind == "worst_case" else not cont[e.cell]
            if seen:
                xy = self.occ.cell_to_world(np.asarray(e.cell))
                by = int(np.argmin(np.linalg.norm(agents - xy[None, :], axis=1)))
                e.detected_step, e.detected_xy, e.detected_by = int(step), (float(xy[0]), float(xy[1])), by
                d = {"evader": e.index, "kind": e.kind, "step": int(step), "x": e.detected_xy[0], "y": e.detected_xy[1],
                     "cell": [int(e.cell[0]), int(e.cell[1])], "nearest_agent": by}
                self.detections.append(d)
                new.append(d)
                continue
            if e.kind == "worst_case":
                e.cell = self._farthest(cont, agents)
            else:
                e.cell = self._walk(e.cell, cont, e.speed_cells)
        return new

    def steer(self, index: int, xy, world) -> None:
        """Move evader ``index`` to the map point ``xy`` (callbacks); it must be contaminated there."""
        e = self.evaders[index]
        rc = tuple(int(v) for v in self.occ.world_to_cell(np.asarray(xy, float)))
        if not (0 <= rc[0] < self.occ.rows and 0 <= rc[1] < self.occ.cols) or not self.contaminated(world)[rc]:
            raise ConfigError(f"evader {index}: {list(xy)} is not contaminated space; an evader moves only there.")
        e.cell = rc

    def positions_xy(self) -> list[tuple[float, float] | None]:
        return [None if e.cell is None or e.detected_step is not None
                else tuple(float(v) for v in self.occ.cell_to_world(np.asarray(e.cell))) for e in self.evaders]

    def _farthest(self, cont: np.ndarray, agent_xy) -> tuple[int, int] | None:
        cells = np.argwhere(cont)
        if not len(cells):
            return None
        xy = self.occ.cell_to_world(cells)
        d = np.min(np.linalg.norm(xy[:, None, :] - np.asarray(agent_xy, float)[None, :, :], axis=2), axis=1)
        return tuple(int(v) for v in cells[int(np.argmax(d))])

    def _walk(self, cell, cont: np.ndarray, moves: int):
        r, c = cell
        rows, cols = cont.shape
        for _ in range(moves):
            options = [(r + dr, c + dc) for dr, dc in _NEIGHBOURS
                       if 0 <= r + dr < rows and 0 <= c + dc < cols and cont[r + dr, c + dc]]
            if not options:
                break
            r, c = options[self.rng.integers(len(options))]
        return (int(r), int(c))

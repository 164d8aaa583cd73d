"""The safety check (mavlink/safety.py) against an independent reference, on random maps (Hypothesis).

For any map, arena scale, margin and straight segment: ``check_plan`` never approves a segment that
crosses a wall cell (or leaves the map), nor one that passes closer to a wall than the margin (or than
its own end points already are); and it does not refuse a segment that the reference finds clearly
safe. The reference samples the segment every 1/50 of a cell and measures the exact distance from each
sample to every occupied cell's square and to the map's edge (cell (r, c) is the square of side h
centred on (origin_x + c h, origin_y + r h), the convention written in maps/occupancy.py): a sampled
minimum is never below the true one and at most half a sample step above it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from viper_sim.errors import PlanRefused
from viper_sim.maps import OccupancyMap
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.safety import SafetyLimits, check_plan

ALT = 1.0  # every waypoint flies at 1 m, inside the altitude band below: only the walls decide


def random_map(seed: int, rows: int, cols: int, walled: bool, cell: float, origin) -> OccupancyMap:
    rng = np.random.default_rng(seed)
    cells = np.zeros((rows, cols), np.uint8)
    if walled:
        cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 1
    for _ in range(int(rng.integers(1, 4))):  # a few rectangular blocks
        h, w = rng.integers(1, 4), rng.integers(1, 4)
        r, c = rng.integers(1, rows - h), rng.integers(1, cols - w)
        cells[r:r + h, c:c + w] = 1
    for r, c in rng.integers(0, [rows, cols], size=(int(rng.integers(0, 4)), 2)):  # and single cells
        cells[r, c] = 1
    return OccupancyMap(cells, cell_size=cell, origin=origin, name=f"random{seed}")


def wall_distance(m: OccupancyMap, pts: np.ndarray) -> np.ndarray:
    """Exact distance (map metres) from each point (k, 2) to the nearest occupied square or the map's edge;
    0 for a point inside an occupied square or off the map."""
    h = m.cell_size
    x0, y0 = m.origin[0] - h / 2, m.origin[1] - h / 2          # the map's outer edge
    x1, y1 = x0 + m.cols * h, y0 + m.rows * h
    inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    edge = np.min([pts[:, 0] - x0, x1 - pts[:, 0], pts[:, 1] - y0, y1 - pts[:, 1]], axis=0)
    best = np.where(inside, edge, 0.0)
    occ = np.argwhere(m.cells != 0)
    if len(occ):
        centre = np.column_stack([m.origin[0] + occ[:, 1] * h, m.origin[1] + occ[:, 0] * h])
        lo, hi = centre - h / 2, centre + h / 2
        gap = np.maximum(np.maximum(lo[None] - pts[:, None], pts[:, None] - hi[None]), 0.0)
        best = np.minimum(best, np.hypot(gap[..., 0], gap[..., 1]).min(axis=1))
    return best


def inside_a_wall(m: OccupancyMap, pts: np.ndarray, eps: float = 1e-9) -> bool:
    """Does any point lie strictly inside an occupied square or strictly off the map (touching is not inside)?"""
    h = m.cell_size
    x0, y0 = m.origin[0] - h / 2, m.origin[1] - h / 2
    x1, y1 = x0 + m.cols * h, y0 + m.rows * h
    off = (pts[:, 0] < x0 - eps) | (pts[:, 0] > x1 + eps) | (pts[:, 1] < y0 - eps) | (pts[:, 1] > y1 + eps)
    occ = np.argwhere(m.cells != 0)
    if len(occ):
        centre = np.column_stack([m.origin[0] + occ[:, 1] * h, m.origin[1] + occ[:, 0] * h])
        inside = (np.abs(pts[:, None, :] - centre[None]) < h / 2 - eps).all(axis=2).any(axis=1)
        off |= inside
    return bool(off.any())


def segment_samples(a, b, step: float) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    rows=st.integers(6, 16),
    cols=st.integers(6, 16),
    walled=st.booleans(),
    cell=st.sampled_from([0.2, 0.4, 1.0]),
    origin=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    scale=st.sampled_from([0.04, 0.1, 0.5, 1.0, 2.0]),
    margin_cells=st.one_of(st.just(0.0), st.floats(0.0, 1.0)),  # no margin: only the walls themselves
    picks=st.tuples(st.integers(-1, 400), st.integers(-1, 400)),
    ends=st.tuples(*[st.floats(0.0, 1.0)] * 4),
)
def test_an_approved_segment_never_crosses_or_grazes_a_wall_at_the_arena_scale(
        seed, rows, cols, walled, cell, origin, scale, margin_cells, picks, ends):
    m = random_map(seed, rows, cols, walled, cell, origin)
    margin_map = margin_cells * cell
    limits = SafetyLimits(margin_m=margin_map * scale, alt_min_m=0.5, alt_max_m=1.5)
    frame = ArenaFrame(scale, np.zeros((1, 3)))
    # end points: mostly in free cells (anywhere in the cell), sometimes anywhere near the map
    free = np.argwhere(m.cells == 0)
    pick = [free[k % len(free)] if k >= 0 else None for k in picks]
    lo, span = np.array(origin) - cell, np.array([cols, rows]) * cell + cell
    a, b = (m.cell_to_world(rc) + (np.array(off) - 0.5) * cell if rc is not None else lo + np.array(off) * span
            for rc, off in zip(pick, (ends[:2], ends[2:])))
    step = cell / 50
    samples = segment_samples(a, b, step)
    dist = wall_distance(m, samples)
    end_clear = wall_distance(m, np.array([a, b]))
    needed = min(margin_map, *end_clear)                          # a start near a wall may leave it
    plan = [np.array([[*a, ALT], [*b, ALT]])]
    try:
        check_plan(plan, m, frame, limits)
        approved = True
    except PlanRefused:
        approved = False
    event("approved" if approved else "refused")
    if approved:
        assert not inside_a_wall(m, samples), "approved a segment through a wall cell or off the map"
        # a margin below the other checks' 1e-9 m tolerance is no margin (Hypothesis drew 1e-57 cells in CI)
        assert dist.min() > 0.0 or margin_map <= 1e-9, "approved a segment touching a wall despite the margin"
        assert end_clear.min() >= margin_map - 1e-9, "approved a waypoint inside the margin"
        assert dist.min() >= needed - 1e-9, "approved a segment closer to a wall than the margin"
    # no false alarm: clearly clear of walls by more than the sampling error -> approved
    if end_clear.min() > margin_map + 1e-6 and dist.min() > margin_map + step:
        assert approved, "refused a segment the reference finds clear of every wall"


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    scale=st.sampled_from([0.04, 0.25, 1.0, 3.0]),
    frac=st.tuples(*[st.floats(0.0, 1.0)] * 4),
)
def test_a_segment_whose_samples_touch_a_wall_cell_is_always_refused(seed, scale, frac):
    """The converse, on maps dense with walls: any segment with a sample in an occupied cell is refused,
    whatever the arena scale and even with no margin at all."""
    rng = np.random.default_rng(seed)
    cells = (rng.random((12, 12)) < 0.25).astype(np.uint8)
    m = OccupancyMap(cells, cell_size=0.4, origin=(0.0, 0.0), name="dense")
    a = np.array(frac[:2]) * 11 * 0.4
    b = np.array(frac[2:]) * 11 * 0.4
    samples = segment_samples(a, b, 0.4 / 50)
    rc = m.world_to_cell(samples)
    crosses = (m.cells[rc[:, 0], rc[:, 1]] != 0).any()
    event("crosses a wall cell" if crosses else "misses every wall cell")
    if not crosses:
        return
    with pytest.raises(PlanRefused):
        check_plan([np.array([[*a, ALT], [*b, ALT]])], m, ArenaFrame(scale, np.zeros((1, 3))),
                   SafetyLimits(margin_m=0.0, alt_min_m=0.5, alt_max_m=1.5))

"""Frontiers, recontamination spread and frontier points (clearing.py), on small grids."""

import numpy as np

from viper_sim.pursuit.clearing import frontier_mask, frontier_points, spread_bounded, spread_steps, spread_unbounded


def test_frontier_is_cleared_boundary_without_obstacles():
    free = np.ones((5, 8), dtype=bool)
    free[:, 4] = False  # wall column
    cleared = np.zeros_like(free)
    cleared[:, :3] = True
    f = frontier_mask(cleared, free)
    assert f[:, 2].all() and f.sum() == 5
    # a cleared region bounded only by the wall has no frontier
    cleared[:, :4] = True
    assert not frontier_mask(cleared, free).any()


def test_unbounded_flood_stops_at_guard_and_walls():
    free = np.ones((6, 12), dtype=bool)
    free[:, 8] = False
    cont = np.zeros_like(free)
    cont[:, 0] = True
    passable = free.copy()
    passable[:, 4] = False  # guarded column
    out = spread_unbounded(cont, passable)
    assert out[:, :4].all() and not out[:, 4:].any()
    passable[2, 4] = True  # one unguarded cell: everything up to the wall floods
    out = spread_unbounded(cont, passable)
    assert out[:, :8].sum() == 6 * 8 - 5 and not out[:, 9:].any()


def test_bounded_spread_reach():
    free = np.ones((3, 60), dtype=bool)
    cont = np.zeros_like(free)
    cont[:, 0] = True
    out = spread_bounded(cont, free, 10)
    assert out[:, :11].all() and not out[:, 11:].any()
    assert spread_steps(20.0, 0.4) == 50 and spread_steps(0.8, 0.4) == 2 and spread_steps(1.0, 0.4) == 3
    # open space: the reach contains the Euclidean disc and exceeds it by at most 12 %
    cont = np.zeros((81, 81), dtype=bool)
    cont[40, 40] = True
    out = spread_bounded(cont, np.ones_like(cont), 30)
    rr, cc = np.mgrid[-40:41, -40:41]
    d = np.hypot(rr, cc)
    assert out[d <= 30].all()
    assert d[out].max() <= 30 * 1.12


def test_bounded_spread_does_not_cut_corners_or_cross_guard():
    free = np.ones((10, 10), dtype=bool)
    # obstacle cells touching at a corner: (4,4) and (5,5); spread may not pass diagonally between them
    passable = np.zeros_like(free)
    passable[:5, :5] = True
    passable[5:, 5:] = True
    cont = np.zeros_like(free)
    cont[0, 0] = True
    out = spread_bounded(cont, passable, 40)
    assert out[:5, :5].all() and not out[5:, 5:].any()
    # matches the unbounded flood when the bound is large
    rng = np.random.default_rng(3)
    for _ in range(20):
        passable = rng.random((20, 20)) > 0.3
        cont = np.zeros_like(passable)
        cont[rng.integers(20), rng.integers(20)] = True
        a = spread_bounded(cont, passable, 400)
        b = spread_unbounded(cont, passable)
        assert np.array_equal(a, b)


def test_frontier_points_one_per_tile_uncovered_preferred():
    f = np.zeros((9, 9), dtype=bool)
    f[0, :] = True  # 9 cells in 3 tiles
    unc = np.zeros_like(f)
    unc[0, 5] = True
    pts, pu = frontier_points(f, unc, 3)
    assert len(pts) == 3
    assert pts.tolist() == [[0, 0], [0, 5], [0, 6]]
    assert pu.tolist() == [False, True, False]
    pts, pu = frontier_points(np.zeros_like(f), unc, 3)
    assert pts.shape == (0, 2) and pu.shape == (0,)

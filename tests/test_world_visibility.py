"""Line of sight: footprints, wall occlusion, diagonal gaps, segment tests."""

import numpy as np
import pytest

from viper_sim.pursuit.visibility import VisibilityFan, seal_diagonal_gaps, segments_clear, supercover_offsets


def _disc(radius, shape, origin):
    rr, cc = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (rr - origin[0]) ** 2 + (cc - origin[1]) ** 2 <= radius * radius + 1e-9


@pytest.mark.parametrize("radius", [3.0, 7.5, 12.0, 50.0])
def test_open_room_sees_whole_disc(radius):
    shape = (120, 120)
    fan = VisibilityFan(radius, shape)
    pad = fan.padded(np.ones(shape, dtype=bool))
    origin = (60, 60)
    (fp,) = fan.footprints(pad, [origin])
    seen = np.zeros(shape[0] * shape[1], dtype=bool)
    seen[fp] = True
    assert np.array_equal(seen.reshape(shape), _disc(radius, shape, origin))


def test_footprint_clipped_at_map_edge_and_batched_equals_single():
    shape = (30, 40)
    fan = VisibilityFan(10.0, shape)
    rng = np.random.default_rng(1)
    free = rng.random(shape) > 0.25
    pad = fan.padded(seal_diagonal_gaps(free))
    origins = np.array([[0, 0], [29, 39], [15, 20], [3, 37]] * 20)  # > 64 origins: several bit batches
    batch = fan.footprints(pad, origins)
    for o, fp in zip(origins, batch):
        (single,) = fan.footprints(pad, [o])
        assert np.array_equal(np.sort(fp), np.sort(single))
        assert fp.min() >= 0 and fp.max() < shape[0] * shape[1]
        r, c = np.divmod(fp, shape[1])
        assert ((r - o[0]) ** 2 + (c - o[1]) ** 2 <= 100).all()


def test_wall_blocks_sight():
    shape = (40, 40)
    free = np.ones(shape, dtype=bool)
    free[:, 20] = False  # a full-height wall, one cell thick
    fan = VisibilityFan(15.0, shape)
    pad = fan.padded(seal_diagonal_gaps(free))
    for origin in [(20, 10), (0, 19), (39, 5), (20, 19)]:
        (fp,) = fan.footprints(pad, [origin])
        r, c = np.divmod(fp, shape[1])
        assert c.max() == 20  # the wall itself is seen ...
        assert (c <= 20).all()  # ... nothing behind it


def test_diagonal_wall_does_not_leak():
    # a wall of cells touching only at corners: 8-connected lines could slip through
    shape = (40, 40)
    free = np.ones(shape, dtype=bool)
    for i in range(40):
        free[i, i] = False
    sealed = seal_diagonal_gaps(free)
    # sealing makes the obstacle 4-connected and keeps the diagonal itself
    assert not sealed[np.arange(40), np.arange(40)].any()
    fan = VisibilityFan(30.0, shape)
    pad = fan.padded(sealed)
    for origin in [(30, 5), (20, 2), (39, 30)]:
        (fp,) = fan.footprints(pad, [origin])
        r, c = np.divmod(fp, shape[1])
        below = r > c  # the origin's side of the diagonal
        # every seen cell is on the origin's side or on the (sealed) wall band
        assert (below | ~sealed[r, c]).all()
        assert not (r < c - 1).any()


def test_door_lets_sight_through_a_cone_only():
    shape = (40, 40)
    free = np.ones(shape, dtype=bool)
    free[20, :] = False
    free[20, 19:21] = True  # two-cell door
    fan = VisibilityFan(18.0, shape)
    pad = fan.padded(seal_diagonal_gaps(free))
    (fp,) = fan.footprints(pad, [(10, 20)])
    r, c = np.divmod(fp, shape[1])
    beyond = r > 20
    assert beyond.any()  # sees through the door
    # beyond the door the seen cells lie in a cone: their column spread grows with distance
    assert np.abs(c[beyond & (r == 22)] - 20).max() <= 3
    assert not ((r == 25) & (c < 12)).any()


def test_supercover_touches_every_crossed_cell_and_is_symmetric():
    rng = np.random.default_rng(0)
    for _ in range(200):
        dr, dc = (int(v) for v in rng.integers(-12, 13, size=2))
        cells = supercover_offsets(dr, dc)
        assert tuple(cells[0]) == (0, 0) and tuple(cells[-1]) == (dr, dc)
        back = supercover_offsets(-dr, -dc)
        assert {tuple(x) for x in cells} == {(dr + a, dc + b) for a, b in back}
        # dense samples of the segment all fall in listed cells (corners excepted by tolerance)
        t = np.linspace(0, 1, 2001)
        pts = np.stack([t * dr, t * dc], axis=1)
        rc = np.floor(pts + 0.5 + 1e-9).astype(int)
        listed = {tuple(x) for x in cells}
        assert all(tuple(x) in listed for x in rc)
        # 4-connected: consecutive cells differ by one step in one axis (or repeat at corners)
        steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
        assert (steps <= 2).all()


def test_segments_clear():
    free = np.ones((20, 20), dtype=bool)
    free[10, 0:15] = False
    flat = free.ravel()
    a = np.array([[5, 5], [5, 5], [5, 18], [0, 0]])
    b = np.array([[15, 5], [5, 15], [15, 18], [0, 0]])
    assert segments_clear(flat, 20, a, b).tolist() == [False, True, True, True]


def _geometric_visibility(free, origin, radius, samples=300):
    """Reference: a cell is seen when the straight segment between cell centres crosses
    only free cells before it (dense sampling)."""
    rows, cols = free.shape
    R = int(radius)
    dr, dc = np.mgrid[-R : R + 1, -R : R + 1]
    keep = dr * dr + dc * dc <= radius * radius
    r, c = origin[0] + dr[keep], origin[1] + dc[keep]
    ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    r, c = r[ok], c[ok]
    t = (np.arange(samples) + 0.5) / samples
    pr = np.floor(origin[0] + t[None, :] * (r - origin[0])[:, None] + 0.5).astype(int)
    pc = np.floor(origin[1] + t[None, :] * (c - origin[1])[:, None] + 0.5).astype(int)
    at_end = (pr == r[:, None]) & (pc == c[:, None])
    vis = np.zeros(free.shape, dtype=bool)
    vis[r, c] = (free[np.clip(pr, 0, rows - 1), np.clip(pc, 0, cols - 1)] | at_end).all(axis=1)
    return vis


def test_footprint_matches_geometric_line_of_sight():
    rng = np.random.default_rng(5)
    shape = (70, 70)
    free = np.ones(shape, dtype=bool)
    free[[0, -1], :] = False
    free[:, [0, -1]] = False
    for _ in range(25):  # axis-aligned blocks, like ViPER tiles
        r, c = rng.integers(2, 62, size=2)
        free[r : r + rng.integers(2, 7), c : c + rng.integers(2, 7)] = False
    fan = VisibilityFan(20.0, shape)
    pad = fan.padded(seal_diagonal_gaps(free))
    missing = extra = total = 0
    for origin in np.argwhere(free)[rng.choice(int(free.sum()), 12, replace=False)]:
        (fp,) = fan.footprints(pad, [origin])
        seen = np.zeros(free.size, dtype=bool)
        seen[fp] = True
        seen = seen.reshape(shape)
        ref = _geometric_visibility(free, origin, 20.0)
        missing += int((ref & ~seen).sum())
        extra += int((seen & ~ref).sum())
        total += int(ref.sum())
    # the fan sees (almost) everything a centre-to-centre line sees, plus a few cells
    # that are only partly visible
    assert missing <= 0.01 * total
    assert extra <= 0.08 * total


def test_line_table_equals_segments_clear():
    from viper_sim.pursuit.visibility import LineTable

    rng = np.random.default_rng(2)
    free = rng.random((80, 90)) > 0.1
    a = rng.integers(20, 60, size=(500, 2))
    b = a + rng.integers(-20, 21, size=(500, 2))
    lt = LineTable(20, 90)
    got = lt.clear(free.ravel(), a, b)
    assert np.array_equal(got, segments_clear(free.ravel(), 90, a, b))
    assert got.any() and not got.all()


def test_a_range_past_the_map_diagonal_sees_the_whole_open_room_and_fits_in_memory():
    """1000 m on a 12 x 9 m open room (0.5 m cells): nothing blocks, so every cell is seen from a
    corner; the fan is cut at the map's diagonal (a full 2000-cell fan would need gigabytes)."""
    shape = (18, 24)
    fan = VisibilityFan(1000.0 / 0.5, shape)
    assert fan.R <= int(np.hypot(*shape)) + 1
    transparent = np.ones(shape, bool)
    fp = fan.footprints(fan.padded(transparent), np.array([[0, 0]]))[0]
    assert np.array_equal(np.sort(fp), np.arange(shape[0] * shape[1]))

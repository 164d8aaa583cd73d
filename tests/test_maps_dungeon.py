"""The seeded dungeon generator: determinism, constraints, islands, rasterisation."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from viper_sim.errors import ConfigError
from viper_sim.maps import count_islands, free_components, generate_dungeon, has_obstacle_border, validate_map
from viper_sim.maps.dungeon import check_dungeon, rasterise_tiles


def test_same_seed_same_bytes_different_seeds_differ():
    a, b = generate_dungeon(11), generate_dungeon(11)
    assert a.cells.tobytes() == b.cells.tobytes() and a.start == b.start
    others = [generate_dungeon(s).cells.tobytes() for s in (12, 13)]
    assert a.cells.tobytes() not in others and others[0] != others[1]


def test_seed_zero_is_pinned_across_machines():
    # The generator promises identical cells for a seed on every machine. If you change the
    # generator on purpose, update these digests (and say so: saved seeds then mean other maps).
    m = generate_dungeon(0)
    assert hashlib.sha256(m.cells.tobytes()).hexdigest() == (
        "e38bfb0c41ee11ae1d7b6fcda7b952bdef00d87baa1ff9ae0bb8e3e0bb5f5dc8")
    assert m.start == (181, 18)


def _assert_viper_like(m, islands, free_range=(0.34, 0.51)):
    assert check_dungeon(m, islands=islands, free_range=free_range) is None
    assert free_range[0] <= m.free_fraction <= free_range[1]
    assert free_components(m)[1] == 1
    assert count_islands(m) == islands
    assert has_obstacle_border(m)
    r, c = m.start
    assert (m.cells[r - 5 : r + 6, c - 5 : c + 6] == 0).all()  # the centre of a free 5 m tile, i.e. inside a room
    validate_map(m, require_start=True)


def test_constraints_hold_over_twenty_seeds():
    fractions = []
    for seed in range(100, 120):
        m = generate_dungeon(seed)
        assert m.shape == (250, 250) and m.cell_size == 0.4 and m.size_m == (100.0, 100.0)
        _assert_viper_like(m, islands=1)
        fractions.append(m.free_fraction)
    assert np.ptp(fractions) > 0.04  # the free fraction is drawn across the range, not one value


def test_tile_structure_like_viper():
    m = generate_dungeon(5)
    centres = np.floor((np.arange(20) + 0.5) * 12.5).astype(int)
    tiles = m.cells[np.ix_(centres, centres)] == 0
    # 1-tile border
    assert not tiles[0].any() and not tiles[-1].any() and not tiles[:, 0].any() and not tiles[:, -1].any()
    f = tiles.astype(int)
    a, b, c, d = f[:-1, :-1], f[:-1, 1:], f[1:, :-1], f[1:, 1:]
    assert not np.any((a == d) & (b == c) & (a != b))  # no diagonal-only contacts
    p = np.pad(f, 1)
    degree = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:]
    assert not np.any(tiles & (degree <= 1))  # no dead-end corridors


@pytest.mark.parametrize("islands", [0, 3])
def test_island_count_honoured_on_100m_maps(islands):
    for seed in (1, 2):
        _assert_viper_like(generate_dungeon(seed, islands=islands), islands)


def test_large_complex_map_with_several_islands():
    m = generate_dungeon(4, tiles=40, islands=6)
    assert m.shape == (500, 500) and m.size_m == (200.0, 200.0)
    _assert_viper_like(m, islands=6)


def test_custom_free_range_and_cell_size():
    m = generate_dungeon(8, free_range=(0.40, 0.44))
    _assert_viper_like(m, 1, (0.40, 0.44))
    m = generate_dungeon(8, cell_size=0.5, tiles=20)
    assert m.shape == (200, 200) and m.cell_size == 0.5
    assert check_dungeon(m, islands=1, free_range=(0.34, 0.51)) is None


def test_rasterisation_is_min_pooling_over_tiles():
    tiles = np.array([[1, 0], [1, 1]], bool)  # 1 m tiles, 0.4 m cells: 2.5 cells per tile
    cells = rasterise_tiles(tiles, 1.0, 0.4)
    assert cells.shape == (5, 5)
    # cell index 2 straddles both tiles, so it is free only where both tiles are free
    expected_free = np.array(
        [
            [1, 1, 0, 0, 0],
            [1, 1, 0, 0, 0],
            [1, 1, 0, 0, 0],
            [1, 1, 1, 1, 1],
            [1, 1, 1, 1, 1],
        ],
        bool,
    )
    assert np.array_equal(cells == 0, expected_free)


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        ({"tiles": 3}, "tiles must be an integer >= 5"),
        ({"islands": -1}, "islands must be a non-negative"),
        ({"islands": 40}, "do not fit"),
        ({"free_range": (0.5, 0.4)}, "free_range must satisfy"),
        ({"free_range": (0.3, 0.9)}, "above 0.62"),
        ({"tile_size": 5.0, "cell_size": 0.3}, "whole number of cells"),
        ({"room_sizes": (0, 3)}, "room_sizes"),
    ],
)
def test_bad_parameters_raise_config_error(kwargs, expected):
    with pytest.raises(ConfigError, match=expected):
        generate_dungeon(0, **kwargs)
    with pytest.raises(ConfigError, match="seed"):
        generate_dungeon(-1)


def test_a_missed_draw_is_retried_with_a_derived_seed(monkeypatch):
    import viper_sim.maps.dungeon as dungeon

    real = dungeon._grow_tiles
    calls = []

    def fail_first(rng, *args):
        calls.append(1)
        return None if len(calls) == 1 else real(rng, *args)

    monkeypatch.setattr(dungeon, "_grow_tiles", fail_first)
    m = dungeon.generate_dungeon(0)
    assert len(calls) == 2
    _assert_viper_like(m, islands=1)
    monkeypatch.setattr(dungeon, "_grow_tiles", real)
    assert m.cells.tobytes() != dungeon.generate_dungeon(0).cells.tobytes()  # attempt 1 draws another map


def test_no_draw_meeting_the_constraints_is_a_map_error(monkeypatch):
    import viper_sim.maps.dungeon as dungeon
    from viper_sim.errors import MapError

    monkeypatch.setattr(dungeon, "_grow_tiles", lambda *a: None)
    with pytest.raises(MapError, match=r"generated:5: no dungeon with 1 island\(s\)"):
        dungeon.generate_dungeon(5)

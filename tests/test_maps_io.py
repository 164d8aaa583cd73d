"""Map files: ViPER PNG format, generic PNGs, .npy, validation errors, shared maps."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from viper_sim.errors import MapError
from viper_sim.maps import (
    OccupancyMap,
    count_islands,
    free_components,
    generate_dungeon,
    has_obstacle_border,
    load_map,
    save_npy,
    save_viper_png,
)
from viper_sim.maps.io import GREGORIN_SENSOR_RANGE, viper_image


def shared_maps_dir() -> Path:
    """The shared map folder (env VIPER_SHARED_MAPS, else ../shared/maps beside the repo); skip when absent."""
    env = os.environ.get("VIPER_SHARED_MAPS")
    d = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "maps"
    if not (d / "viper_train").is_dir():
        pytest.skip(f"shared ViPER maps not found at {d}")
    return d


def _write_grey(path: Path, px: np.ndarray) -> Path:
    Image.fromarray(px.astype(np.uint8)).save(path)
    return path


def _room(rows=8, cols=10) -> np.ndarray:
    """ViPER-palette picture: obstacle frame of 2 px, free inside."""
    px = np.full((rows, cols), 127, np.uint8)
    px[2:-2, 2:-2] = 195
    return px


# ---------------------------------------------------------------- ViPER format semantics


def test_min_pooling_and_orientation_on_a_handmade_png(tmp_path):
    px = np.full((8, 12), 127, np.uint8)
    px[2:6, 2:10] = 195  # free block: image rows 2-5, cols 2-9 -> cells rows 1-2, cols 1-4
    px[3, 7] = 127  # one obstacle pixel makes its whole 2x2 cell an obstacle (min-pooling)
    px[2:4, 2:4] = 208  # 2x2 px marker in the top-left corner of the free block
    m = load_map(_write_grey(tmp_path / "tiny.png", px))
    assert m.shape == (4, 6)
    assert m.cell_size == 0.4
    image_free = np.array(
        [
            [0, 0, 0, 0, 0, 0],
            [0, 1, 1, 0, 1, 0],  # image row 1 (pixels 2-3): cell col 3 holds the obstacle pixel (3, 7)
            [0, 1, 1, 1, 1, 0],
            [0, 0, 0, 0, 0, 0],
        ],
        dtype=bool,
    )
    # the top image row is the north edge: cells row 0 is the bottom image row
    assert np.array_equal(m.free, image_free[::-1])
    assert m.start == (2, 1)  # marker at image cell (1, 1) -> cells row 4 - 1 - 1
    assert m.origin == (0.2, 0.2)
    assert np.allclose(m.start_xy, (0.2 + 0.4 * 1, 0.2 + 0.4 * 2))


def test_marker_centre_after_pooling(tmp_path):
    px = _room(20, 20)
    px[4:9, 6:11] = 208  # 5 x 5 px block: centre pixel (6, 8) -> image cell (3, 4)
    m = load_map(_write_grey(tmp_path / "m.png", px))
    assert m.start == (10 - 1 - 3, 4)
    assert m.free[m.start]


def test_generated_map_round_trips_through_viper_png(tmp_path):
    occ = generate_dungeon(3)
    path = save_viper_png(occ, tmp_path / "g.png")
    with Image.open(path) as im:
        assert im.mode == "L" and im.size == (500, 500)
        assert set(np.unique(np.asarray(im)).tolist()) == {127, 195, 208}
    back = load_map(path)
    assert np.array_equal(back.cells, occ.cells)
    assert back.start == occ.start
    assert back.cell_size == occ.cell_size and back.origin == occ.origin
    assert [p.name for p in tmp_path.iterdir()] == ["g.png"]  # no temp file left behind


def test_round_trip_with_start_next_to_a_wall_and_large_map(tmp_path):
    free = np.zeros((6, 9), bool)
    free[1:5, 1:8] = True
    # corner cell: marker shrinks to the cell itself
    occ = OccupancyMap.from_free(free, start=(1, 7), origin=(0.2, 0.2))
    back = load_map(save_viper_png(occ, tmp_path / "w.png"))
    assert np.array_equal(back.cells, occ.cells) and back.start == (1, 7)
    big = generate_dungeon(1, tiles=40, islands=4)
    back = load_map(save_viper_png(big, tmp_path / "big.png"))
    assert back.shape == (500, 500) and np.array_equal(back.cells, big.cells) and back.start == big.start


def test_viper_image_marker_block_only_on_free_cells():
    occ = generate_dungeon(7)
    img = viper_image(occ)[::2, ::2][::-1]  # back to cell resolution, row 0 south
    marker = img == 208
    assert marker[occ.start]
    assert (occ.cells[marker] == 0).all()
    rr, cc = np.nonzero(marker)
    side = rr.max() - rr.min() + 1
    assert side == cc.max() - cc.min() + 1 and marker.sum() == side * side
    assert side in (11, 13)  # a square of up to 13 x 13 cells (26 px), centred on the start, inside a room


def test_npy_bool_and_uint8_and_save_npy(tmp_path):
    free = np.zeros((5, 7), bool)
    free[1:4, 1:6] = True
    np.save(tmp_path / "b.npy", free)
    m = load_map(tmp_path / "b.npy", start=(2, 3), cell_size=0.25)
    assert np.array_equal(m.free, free) and m.start == (2, 3) and m.cell_size == 0.25
    save_npy(m, tmp_path / "c.npy")
    raw = np.load(tmp_path / "c.npy")
    assert raw.dtype == np.uint8 and np.array_equal(raw, m.cells)
    assert np.array_equal(load_map(tmp_path / "c.npy").cells, m.cells)


def test_generic_png_one_pixel_per_cell(tmp_path):
    rgb = np.zeros((6, 9, 3), np.uint8)
    rgb[1:5, 1:8] = 255  # white free, black walls
    path = tmp_path / "bw.png"
    Image.fromarray(rgb).save(path)
    m = load_map(path, cell_size=1.0)
    assert m.shape == (6, 9) and m.cell_size == 1.0
    assert m.free.sum() == 4 * 7 and m.start is None
    assert m.free_fraction == pytest.approx(28 / 54)
    with pytest.raises(MapError, match="no free space"):
        load_map(path, free_threshold=256)  # nothing is that bright


def test_gregorin_names_get_their_sensor_range(tmp_path):
    path = _write_grey(tmp_path / "map5_deblurred.png", _room())
    assert load_map(path).sensor_range == GREGORIN_SENSOR_RANGE
    assert load_map(path, sensor_range=12.0).sensor_range == 12.0
    assert load_map(_write_grey(tmp_path / "other.png", _room())).sensor_range is None


# ---------------------------------------------------------------- errors: one MapError naming the file


def _bad_inputs(tmp_path: Path):
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"this is not a png")
    yield garbage, {}, "cannot read the PNG"
    yield tmp_path / "missing.png", {}, "no such map file"
    txt = tmp_path / "map.txt"
    txt.write_text("#")
    yield txt, {}, "unknown map file type"
    np.save(tmp_path / "cube.npy", np.zeros((3, 3, 3), bool))
    yield tmp_path / "cube.npy", {}, "expected a 2D"
    np.save(tmp_path / "float.npy", np.zeros((4, 4), float))
    yield tmp_path / "float.npy", {}, "unsupported array dtype float64"
    np.save(tmp_path / "twos.npy", np.full((4, 4), 2, np.uint8))
    yield tmp_path / "twos.npy", {}, "only 0 .free. and 1"
    broken_npy = tmp_path / "broken.npy"
    broken_npy.write_bytes(b"\x93NUMPY garbage")
    yield broken_npy, {}, "cannot read the .npy"
    yield _write_grey(tmp_path / "solid.png", np.full((10, 10), 127)), {}, "no free space"
    yield _write_grey(tmp_path / "nostart.png", _room()), {"require_start": True}, "no start cell"
    yield _write_grey(tmp_path / "wall.png", _room()), {"start": (0, 0)}, "inside an obstacle"
    yield _write_grey(tmp_path / "outside.png", _room()), {"start": (40, 1)}, "outside"
    two = _room(12, 12)
    two[:, 6:8] = 127
    yield _write_grey(tmp_path / "two.png", two), {}, "2 disconnected regions"
    ragged = _room(16, 16)
    ragged[4:8, 4:8] = 208
    ragged[10, 10] = 208
    yield _write_grey(tmp_path / "ragged.png", ragged), {}, "solid rectangular block"
    deep = tmp_path / "deep.png"
    Image.fromarray(np.full((8, 8), 30000, np.uint16)).save(deep)
    yield deep, {}, "not supported"


def test_each_bad_input_gives_one_map_error_naming_the_file(tmp_path):
    cases = list(_bad_inputs(tmp_path))
    assert len(cases) == 14
    for path, kwargs, expected in cases:
        with pytest.raises(MapError, match=expected) as info:
            load_map(path, **kwargs)
        msg = str(info.value)
        assert msg.startswith(str(path)), msg
        assert "\n" not in msg and msg.endswith("."), msg


def test_disconnected_allowed_when_asked(tmp_path):
    two = _room(12, 12)
    two[:, 6:8] = 127
    m = load_map(_write_grey(tmp_path / "two.png", two), require_connected=False)
    assert free_components(m)[1] == 2


def test_topology_helpers_on_a_handmade_ring():
    free = np.zeros((7, 7), bool)
    free[1:6, 1:6] = True
    free[3, 3] = False  # one pillar -> one island, free space one loop
    m = OccupancyMap.from_free(free)
    assert count_islands(m) == 1 and free_components(m)[1] == 1 and has_obstacle_border(m)
    free[2, 2] = False  # touches the pillar diagonally: still one 8-connected island
    assert count_islands(OccupancyMap.from_free(free)) == 1
    free[3, 1:3] = False  # a wall joins the pillar to the outer obstacle: no island left
    m = OccupancyMap.from_free(free)
    assert count_islands(m) == 0 and free_components(m)[1] == 1
    free[3, 0] = True
    m = OccupancyMap.from_free(free)
    assert not has_obstacle_border(m)


# ---------------------------------------------------------------- the shared maps (skipped when absent)


def test_shared_viper_maps_sample():
    d = shared_maps_dir() / "viper_train"
    names = [f"{k}.png" for k in range(1, 4001, 200)]
    for name in names:
        m = load_map(d / name, require_start=True)
        assert m.shape == (250, 250), name
        assert m.start is not None and m.free[m.start], name
        # 34-51 % of the 0.2 m pixels are free; min-pooling the 12.5-cell tiles loses up to
        # 1.4 points, so at 0.4 m cells all 4000 lie in 33.3-49.9 %
        assert 0.33 <= m.free_fraction <= 0.51, (name, m.free_fraction)
        assert free_components(m)[1] == 1, name
        assert count_islands(m) == 1, name
        assert has_obstacle_border(m), name


def test_shared_special_maps_load():
    d = shared_maps_dir() / "special"
    if not d.is_dir():
        pytest.skip("no special maps")
    expected_start = {"2passages.png", "3passages.png", "4passages.png", "complex.png", "corridor.png", "exp2.png",
                      "train12.png"}
    for path in sorted(d.glob("*.png")):
        m = load_map(path)
        assert free_components(m)[1] == 1, path.name
        assert (m.start is not None) == (path.name in expected_start), path.name
        if path.stem.endswith("_deblurred"):
            assert m.sensor_range == GREGORIN_SENSOR_RANGE
    complex_map = load_map(d / "complex.png")
    assert complex_map.shape == (500, 500)  # 1000 px at 0.2 m -> 200 m at 0.4 m cells

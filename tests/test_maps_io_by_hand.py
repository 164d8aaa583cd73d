"""maps/io.py by hand: the ViPER-family test at exactly 90 % of pixels within 1 grey level, the free threshold
at 161, start markers (grey 208 with chroma <= 2, or chroma > 60), pooling factors and their refusals, odd sizes
padded with obstacle on the far (south / east) edges, the 4096 x 4096 size limit read from headers, the marker
square save_viper_png draws, orientation (image top = north = last cell row), origins, file-type dispatch, and
the one-sentence errors that name the file.

Every picture is a few dozen pixels drawn here; the expected cells follow from the module docstring's rules.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from viper_sim.errors import MapError
from viper_sim.maps import OccupancyMap, load_map, save_npy, save_viper_png
from viper_sim.maps.io import (
    GREGORIN_MAPS,
    GREGORIN_SENSOR_RANGE,
    MAX_MAP_PIXELS,
    _check_map_size,
    save_map,
    viper_image,
)


def grey_png(path: Path, px) -> Path:
    Image.fromarray(np.asarray(px, dtype=np.uint8)).save(path)
    return path


def rgb_png(path: Path, px) -> Path:
    Image.fromarray(np.asarray(px, dtype=np.uint8), mode="RGB").save(path)
    return path


def refusal(path, **kwargs) -> str:
    with pytest.raises(MapError) as e:
        load_map(path, **kwargs)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg and msg.endswith("."), msg
    return msg


# --- ViPER family or generic ----------------------------------------------------------------------------

def _ninety(background: int, others: int) -> np.ndarray:
    """10 x 10 px: ``others`` pixels of grey 150 (far from 127 and 195) in the top rows, the rest ``background``."""
    px = np.full((10, 10), background, dtype=np.uint8)
    px.ravel()[:others] = 150
    return px


@pytest.mark.parametrize("background, others, viper", [
    (195, 10, True),    # 90 of 100 pixels at 195: ViPER family, 2 x 2 pooling
    (195, 11, False),   # 89 %: a generic picture, one pixel per cell
    (196, 10, True),    # within one grey level of 195
    (194, 10, True),
    (197, 10, False),   # two levels off
    (193, 10, False),
])
def test_the_viper_family_is_90_percent_of_pixels_within_one_grey_level(tmp_path, background, others, viper):
    m = load_map(grey_png(tmp_path / "p.png", _ninety(background, others)))
    assert m.shape == ((5, 5) if viper else (10, 10))
    if viper:
        # image rows 0-1 hold the grey-150 pixels (obstacle, < 161): the top cell row, i.e. the last map row
        assert not m.free[4].any() and m.free[:4].all()
    else:  # image row 0 is map row 9; the eleventh grey-150 pixel, image (1, 0), is map cell (8, 0)
        assert not m.free[9].any() and m.free[:8].all() and m.free[8, 1:].all()
        assert m.free[8, 0] == (others < 11)


def test_obstacle_grey_within_one_level_counts_too(tmp_path):
    px = np.full((10, 10), 128, dtype=np.uint8)  # obstacle grey + 1
    px[2:8, 2:8] = 194  # free grey - 1
    px[0, :4] = 150  # 4 % other
    m = load_map(grey_png(tmp_path / "q.png", px))
    assert m.shape == (5, 5) and m.free.sum() == 9  # cells (1-3, 1-3)
    px[:, :] = 129  # two levels off the obstacle grey
    px[2:8, 2:8] = 195
    m = load_map(grey_png(tmp_path / "r.png", px))
    assert m.shape == (10, 10) and m.free.sum() == 36


def test_the_free_threshold_is_161_inclusive_and_can_be_set(tmp_path):
    px = np.zeros((4, 6), dtype=np.uint8)  # a generic picture: one pixel per cell
    px[1:3, 1:3] = 161
    px[1:3, 3:5] = 160
    path = grey_png(tmp_path / "t.png", px)
    m = load_map(path, require_connected=False)
    assert m.free.sum() == 4 and m.free[1:3, 1:3].all() and not m.free[1:3, 3:5].any()
    m = load_map(path, free_threshold=160)
    assert m.free.sum() == 8
    assert "no free space" in refusal(path, free_threshold=162)


def test_anti_aliased_viper_edges_pool_with_the_threshold(tmp_path):
    px = np.full((8, 8), 127, dtype=np.uint8)
    px[2:6, 2:6] = 195
    px[2, 2] = 161  # an edge pixel bright enough: free
    px[2, 4] = 160  # one level darker: its cell is an obstacle
    m = load_map(grey_png(tmp_path / "aa.png", px))
    # image cells (1, 1), (1, 2), (2, 1), (2, 2); the image's cell row 1 is map row 4 - 1 - 1 = 2
    assert m.shape == (4, 4) and m.free[2, 1] and not m.free[2, 2] and m.free[1, 1:3].all()


# --- start markers --------------------------------------------------------------------------------------

def _rgb_room(n=12):
    px = np.full((n, n, 3), 127, dtype=np.uint8)
    px[2:-2, 2:-2] = 195
    return px


@pytest.mark.parametrize("colour, marker", [
    ((255, 255, 0), True),    # yellow, as in 2passages.png
    ((255, 0, 0), True),      # red, as in complex.png
    ((231, 200, 170), True),  # chroma 61
    ((230, 200, 170), False),  # chroma 60: not coloured enough, read as grey 200
    ((208, 208, 208), True),  # ViPER's grey marker
    ((209, 208, 206), False),  # grey 208 but chroma 3
])
def test_marker_colours(tmp_path, colour, marker):
    px = _rgb_room()
    px[4:8, 6:8] = colour  # 4 x 2 px block, rows 4-7, cols 6-7: centre (6, 7) px -> image cell (3, 3)
    m = load_map(rgb_png(tmp_path / "c.png", px))
    assert m.shape == (6, 6)
    if marker:
        assert m.start == (6 - 1 - 3, 3) and m.free[m.start]
    else:
        assert m.start is None
    assert m.free[1:5, 1:5].all()  # marker pixels are free space, and so is grey 200


def test_a_generic_picture_has_no_marker(tmp_path):
    px = np.zeros((6, 6), dtype=np.uint8)
    px[1:5, 1:5] = 255
    px[2:4, 2:4] = 208  # would be a ViPER marker; here simply bright (free)
    m = load_map(grey_png(tmp_path / "g.png", px))
    assert m.shape == (6, 6) and m.start is None and m.free.sum() == 16


def test_a_marker_that_is_no_rectangle_is_refused_with_its_bounding_box(tmp_path):
    px = np.full((12, 12), 127, dtype=np.uint8)
    px[2:10, 2:10] = 195
    px[3:5, 3:5] = 208
    px[6, 7] = 208
    msg = refusal(grey_png(tmp_path / "bad.png", px))
    assert msg.endswith(": the start marker pixels (5) do not form one solid rectangular block "
                        "(their bounding box is rows 3-6, columns 3-7).")


# --- pooling factors and sizes --------------------------------------------------------------------------

def test_pixels_per_cell_overrides_the_choice(tmp_path):
    px = np.full((8, 8), 127, dtype=np.uint8)
    px[2:6, 2:6] = 195
    path = grey_png(tmp_path / "v.png", px)
    assert load_map(path).shape == (4, 4)
    one = load_map(path, pixels_per_cell=1)
    assert one.shape == (8, 8) and one.free.sum() == 16
    # 4 x 4 px cells: every block holds frame pixels, so nothing is free
    assert "no free space (every one of its 2 x 2 cells" in refusal(path, pixels_per_cell=4)
    generic = np.zeros((6, 6), dtype=np.uint8)
    generic[:, :] = 255
    g = load_map(grey_png(tmp_path / "w.png", generic), pixels_per_cell=3)
    assert g.shape == (2, 2) and g.free.all()


def test_pooling_by_four_keeps_an_obstacle_pixel(tmp_path):
    px = np.full((8, 8), 195, dtype=np.uint8)
    px[1, 6] = 127  # image block (0, 1) of 4 x 4 px
    m = load_map(grey_png(tmp_path / "f.png", px), pixels_per_cell=4)
    assert m.shape == (2, 2)
    assert m.free.tolist() == [[True, True], [True, False]]  # image row 0 is map row 1


@pytest.mark.parametrize("ppc, shown", [(0, "0"), (-2, "-2"), (1.5, "1.5")])
def test_a_bad_pooling_factor_is_refused(tmp_path, ppc, shown):
    path = grey_png(tmp_path / "b.png", np.full((4, 4), 195))
    msg = refusal(path, pixels_per_cell=ppc)
    assert msg == f"{path}: pixels_per_cell must be a positive integer, got {shown}."


def test_a_picture_smaller_than_one_cell_is_refused(tmp_path):
    path = grey_png(tmp_path / "s.png", np.full((3, 5), 195))
    assert refusal(path, pixels_per_cell=4) == f"{path}: the image is 5 x 3 px, too small for 4 x 4 px cells."
    three = load_map(path, pixels_per_cell=3)  # 5 px wide: padded to 6, the east cell holds padding
    assert three.free.tolist() == [[True, False]]


def test_odd_sizes_pad_the_far_edges_with_obstacle(tmp_path):
    m = load_map(grey_png(tmp_path / "h.png", np.full((5, 6), 195)))  # odd height
    # image rows 4 (and the padded row 5) form the bottom cell row: map row 0, an obstacle
    assert m.shape == (3, 3) and not m.free[0].any() and m.free[1:].all()
    m = load_map(grey_png(tmp_path / "w.png", np.full((6, 5), 195)))  # odd width: the east column
    assert m.shape == (3, 3) and not m.free[:, 2].any() and m.free[:, :2].all()


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A valid 1 x 1 grey PNG whose header then claims ``width`` x ``height`` (CRC fixed)."""
    grey_png(path, np.zeros((1, 1)))
    data = bytearray(path.read_bytes())
    ihdr = data.index(b"IHDR")
    data[ihdr + 4: ihdr + 12] = struct.pack(">II", width, height)
    body = bytes(data[ihdr: ihdr + 4 + 13])
    data[ihdr + 17: ihdr + 21] = struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    path.write_bytes(bytes(data))
    return path


def test_the_size_limit_is_4096_squared_read_from_the_header(tmp_path):
    assert MAX_MAP_PIXELS == 4096 * 4096
    _check_map_size("x", (4096, 4096), "pixels")  # exactly the limit: allowed
    _check_map_size("x", (1, 4096 * 4096), "cells")
    with pytest.raises(MapError) as e:
        _check_map_size("x", (4096, 4097), "pixels")
    assert str(e.value) == ("x: 4096 x 4097 pixels is larger than the 16,777,216 pixels a map may have "
                            "(4096 x 4096); refused before decoding.")
    big = _png_header_only(tmp_path / "bomb.png", 4097, 4096)
    assert refusal(big) == (f"{big}: 4096 x 4097 pixels is larger than the 16,777,216 pixels a map may have "
                            "(4096 x 4096); refused before decoding.")
    huge = _png_header_only(tmp_path / "huge.png", 40000, 40000)
    assert "refused before decoding" in refusal(huge)
    arr = np.lib.format.open_memmap(tmp_path / "big.npy", mode="w+", dtype=np.uint8, shape=(4097, 4096))
    del arr
    assert refusal(tmp_path / "big.npy") == (f"{tmp_path / 'big.npy'}: 4097 x 4096 cells is larger than the "
                                             "16,777,216 cells a map may have (4096 x 4096); refused before decoding.")


# --- .npy ------------------------------------------------------------------------------------------------

def test_npy_cells_are_read_as_they_are(tmp_path):
    cells = np.ones((4, 5), dtype=np.uint8)
    cells[1:3, 1:4] = 0
    cells[1, 1] = 1
    np.save(tmp_path / "a.npy", cells)
    m = load_map(tmp_path / "a.npy", cell_size=0.5)
    assert np.array_equal(m.cells, cells)  # row 0 south, no flip
    assert m.cell_size == 0.5 and m.origin == (0.25, 0.25) and m.start is None and m.sensor_range is None
    upper = tmp_path / "b.NPY"
    np.save(tmp_path / "b.npy", cells)
    (tmp_path / "b.npy").rename(upper)
    assert np.array_equal(load_map(upper).cells, cells)
    assert load_map(upper).origin == (0.2, 0.2)


def test_npy_bad_values_are_listed(tmp_path):
    arr = np.array([[0, 1, 2, 3], [7, 9, 200, 255]], dtype=np.uint8)
    np.save(tmp_path / "v.npy", arr)
    assert refusal(tmp_path / "v.npy") == (f"{tmp_path / 'v.npy'}: a uint8 map must hold only 0 (free) and "
                                           "1 (occupied), found values [2, 3, 7, 9, 200].")
    np.save(tmp_path / "e.npy", np.zeros((0, 3), dtype=bool))
    assert refusal(tmp_path / "e.npy") == f"{tmp_path / 'e.npy'}: expected a 2D (rows, cols) array, got shape (0, 3)."
    np.save(tmp_path / "i.npy", np.zeros((3, 3), dtype=np.int64))
    assert refusal(tmp_path / "i.npy") == (f"{tmp_path / 'i.npy'}: unsupported array dtype int64; expected bool "
                                           "(True = free) or uint8 (0 free, 1 occupied).")


# --- writing ---------------------------------------------------------------------------------------------

def _ring_map(start):
    free = np.zeros((9, 9), dtype=bool)
    free[1:8, 1:8] = True
    return OccupancyMap.from_free(free, start=start, origin=(0.2, 0.2))


@pytest.mark.parametrize("start, k", [((4, 4), 3), ((2, 4), 1), ((1, 4), 0), ((3, 5), 2)])
def test_the_marker_is_the_largest_free_square_around_the_start(start, k):
    img = viper_image(_ring_map(start))
    assert img.shape == (18, 18) and img.dtype == np.uint8
    cells = img[::2, ::2][::-1]  # back to cell resolution, row 0 south
    assert (img[::2, ::2] == img[1::2, 1::2]).all()  # each cell is 2 x 2 identical pixels
    r, c = start
    expected = np.where(_ring_map(start).free, 195, 127)
    expected[r - k: r + k + 1, c - k: c + k + 1] = 208
    assert np.array_equal(cells, expected)


def test_viper_image_is_north_up():
    free = np.ones((3, 4), dtype=bool)
    free[0, 0] = False  # the south-west corner
    img = viper_image(OccupancyMap.from_free(free))
    assert img.shape == (6, 8)
    assert (img[4:6, 0:2] == 127).all()  # bottom-left of the picture
    assert (img[:4] == 195).all() and (img[4:, 2:] == 195).all()


def test_written_maps_read_back_identically(tmp_path):
    occ = _ring_map((3, 5))
    for name in ("m.png", "m.PNG", "m.npy"):
        path = save_map(occ, tmp_path / name)
        assert path == tmp_path / name
        back = load_map(path)
        assert np.array_equal(back.cells, occ.cells) and back.start == (occ.start if name != "m.npy" else None)
        assert back.origin == (0.2, 0.2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.PNG", "m.npy", "m.png"]  # no temporaries left
    assert np.load(tmp_path / "m.npy").dtype == np.uint8
    with Image.open(tmp_path / "m.png") as im:
        assert im.mode == "L" and im.size == (18, 18)
    with pytest.raises(MapError) as e:
        save_map(occ, tmp_path / "m.txt")
    assert str(e.value) == f"{tmp_path / 'm.txt'}: unknown map file type '.txt'; expected .png or .npy."
    assert not (tmp_path / "m.txt").exists()
    assert save_viper_png(occ, tmp_path / "direct.bin") == tmp_path / "direct.bin"
    assert save_npy(occ, tmp_path / "direct.dat") == tmp_path / "direct.dat"
    assert np.array_equal(np.load(tmp_path / "direct.dat"), occ.cells)


# --- names, sensor ranges, errors ------------------------------------------------------------------------

def test_every_gregorin_map_name_gets_its_sensor_range(tmp_path):
    assert GREGORIN_MAPS == {"cm1_deblurred", "cm2_deblurred", "cm3_deblurred", "cm4_deblurred", "map5_deblurred",
                             "map6_deblurred"}
    cells = np.zeros((4, 4), dtype=np.uint8)
    for stem in sorted(GREGORIN_MAPS):
        np.save(tmp_path / f"{stem}.npy", cells)
        assert load_map(tmp_path / f"{stem}.npy").sensor_range == GREGORIN_SENSOR_RANGE == 7.98
    np.save(tmp_path / "cm7_deblurred.npy", cells)
    assert load_map(tmp_path / "cm7_deblurred.npy").sensor_range is None
    assert load_map(tmp_path / "cm7_deblurred.npy", sensor_range=3.5).sensor_range == 3.5


def test_errors_name_the_file_in_one_sentence(tmp_path):
    assert refusal(tmp_path / "none.png") == f"{tmp_path / 'none.png'}: no such map file."
    assert refusal(tmp_path) == f"{tmp_path}: no such map file."  # a folder is no map file
    odd = tmp_path / "map.TXT"
    odd.write_text("x")
    assert refusal(odd) == f"{odd}: unknown map file type '.TXT'; expected .png or .npy."
    solid = grey_png(tmp_path / "solid.png", np.full((4, 6), 127))
    assert refusal(solid) == (f"{solid}: the map has no free space (every one of its 2 x 3 cells is an "
                              "obstacle).")
    room = np.full((8, 8), 127, dtype=np.uint8)
    room[2:6, 2:6] = 195
    path = grey_png(tmp_path / "room.png", room)
    assert refusal(path, require_start=True) == (f"{path}: the map has no start cell (no start marker in the file "
                                                 "and no start given).")
    assert load_map(path, start=(1, 1), require_start=True).start == (1, 1)


def test_other_picture_modes_are_converted(tmp_path):
    rgba = np.zeros((6, 6, 4), dtype=np.uint8)
    rgba[..., 3] = 255
    rgba[1:5, 1:5, :3] = 255
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "a.png")
    m = load_map(tmp_path / "a.png")
    assert m.shape == (6, 6) and m.free.sum() == 16
    pal = Image.fromarray(np.where(np.pad(np.ones((4, 4), bool), 1), 255, 0).astype(np.uint8)).convert("P")
    pal.save(tmp_path / "p.png")
    assert load_map(tmp_path / "p.png").free.sum() == 16
    la = Image.fromarray(np.where(np.pad(np.ones((4, 4), bool), 1), 255, 0).astype(np.uint8)).convert("LA")
    la.save(tmp_path / "la.png")
    assert load_map(tmp_path / "la.png").free.sum() == 16


# --- fifth session (issue 27's mutation run) ------------------------------------------------------------------------
# Written for survivors of the run of 18 December 15:04 (80a5ea0), each checked against its mutant in the kept copy.

def test_grey_208_with_a_chroma_of_exactly_2_is_a_marker(tmp_path):
    px = _rgb_room()
    px[4:8, 6:8] = (207, 208, 209)  # mean 208, chroma 2: the grey marker's tolerance, inclusive
    m = load_map(rgb_png(tmp_path / "c.png", px))
    assert m.start == (6 - 1 - 3, 3)


def test_an_rgba_picture_keeps_its_colour_marker(tmp_path):
    px = np.concatenate([_rgb_room(), np.full((12, 12, 1), 255, np.uint8)], axis=2)
    px[4:8, 6:8, :3] = (255, 0, 0)
    Image.fromarray(px, mode="RGBA").save(tmp_path / "a.png")
    assert load_map(tmp_path / "a.png").start == (6 - 1 - 3, 3)


def test_a_float_picture_is_refused(tmp_path):
    Image.fromarray(np.full((6, 6), 200.0, np.float32), mode="F").save(tmp_path / "f.tif")
    (tmp_path / "f.png").write_bytes((tmp_path / "f.tif").read_bytes())  # a TIFF under a .png name
    assert refusal(tmp_path / "f.png").endswith("F images are not supported; expected an 8-bit grey or RGB PNG.")


def test_a_one_pixel_marker_is_in_the_cell_holding_its_centre(tmp_path):
    px = np.full((12, 12), 127, dtype=np.uint8)
    px[2:10, 2:10] = 195
    px[5, 5] = 208  # centre (5.5, 5.5) px -> (2.75, 2.75) cells: image cell (2, 2), map row 6 - 1 - 2
    assert load_map(grey_png(tmp_path / "o.png", px)).start == (3, 2)


def test_the_marker_square_may_touch_column_and_row_0():
    free = np.ones((9, 9), dtype=bool)
    for start, square in (((4, 1), (slice(3, 6), slice(0, 3))), ((1, 4), (slice(0, 3), slice(3, 6)))):
        cells = viper_image(OccupancyMap.from_free(free, start=start))[::2, ::2][::-1]
        expected = np.full((9, 9), 195)
        expected[square] = 208  # k = 1: the 3 x 3 square from row or column 0
        assert np.array_equal(cells, expected)


def test_a_cmyk_picture_keeps_its_colour_marker(tmp_path):
    px = _rgb_room()
    px[4:8, 6:8] = (255, 0, 0)
    Image.fromarray(px, mode="RGB").convert("CMYK").save(tmp_path / "c.tif")  # PIL's CMYK round-trips RGB exactly
    (tmp_path / "c.png").write_bytes((tmp_path / "c.tif").read_bytes())
    assert load_map(tmp_path / "c.png").start == (6 - 1 - 3, 3)


def test_one_unmarked_pixel_beside_the_marker_is_still_a_viper_picture(tmp_path):
    # 1 x 2 px: a marker pixel and a free one (195): ViPER-family (100 % of the rest within 1 level), so 2 x 2 px
    # cells, and the picture is too small for one
    assert refusal(grey_png(tmp_path / "t.png", [[208, 195]])).endswith("too small for 2 x 2 px cells.")

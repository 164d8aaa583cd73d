"""``viper-sim maps generate`` and ``viper-sim maps show``."""

from __future__ import annotations

import numpy as np
from PIL import Image

from viper_sim.cli import main
from viper_sim.maps import generate_dungeon, load_map
from viper_sim.maps.render import FREE_RGB, OBSTACLE_RGB, START_RGB, render_map_png


def test_generate_writes_maps_that_load_back(tmp_path, capsys):
    out = tmp_path / "maps"
    assert main(["maps", "generate", "--seed", "4", "--count", "2", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("[1/2]") and "1 island(s)" in lines[1]
    assert sorted(p.name for p in out.iterdir()) == ["map_4.png", "map_5.png"]
    for seed in (4, 5):
        back = load_map(out / f"map_{seed}.png")
        ref = generate_dungeon(seed)
        assert np.array_equal(back.cells, ref.cells) and back.start == ref.start
        assert f"free {100 * ref.free_fraction:.1f} %" in lines[seed - 4]


def test_generate_npy_with_islands(tmp_path, capsys):
    assert main(["maps", "generate", "--seed", "9", "--out", str(tmp_path), "--islands", "2", "--format", "npy"]) == 0
    cells = np.load(tmp_path / "map_9.npy")
    assert np.array_equal(cells, generate_dungeon(9, islands=2).cells)
    assert "2 island(s)" in capsys.readouterr().out


def test_show_prints_facts_and_renders(tmp_path, capsys):
    occ = generate_dungeon(2)
    main(["maps", "generate", "--seed", "2", "--out", str(tmp_path)])
    capsys.readouterr()
    png = tmp_path / "pic.png"
    assert main(["maps", "show", str(tmp_path / "map_2.png"), "--out", str(png), "--scale", "3"]) == 0
    text = capsys.readouterr().out
    assert "250 x 250 cells of 0.4 m (100.0 m x 100.0 m)" in text
    assert f"free {100 * occ.free_fraction:.1f} %, 1 island(s), start {occ.start}" in text
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape == (750, 750, 3)
    r, c = occ.start
    assert tuple(img[(249 - r) * 3 + 1, c * 3 + 1]) == START_RGB  # north up: cell row r is image row 249 - r
    assert tuple(img[0, 0]) == OBSTACLE_RGB
    fr, fc = np.argwhere(occ.free)[0]
    assert tuple(img[(249 - fr) * 3, fc * 3]) == FREE_RGB


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"nope")
    assert main(["maps", "show", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("viper-sim: error: ") and str(bad) in err and "\n" not in err and "Traceback" not in err
    assert main(["maps", "generate", "--tiles", "3", "--out", str(tmp_path)]) == 2
    assert "--tiles must be an integer in [5, 1000], got '3'" in capsys.readouterr().err
    assert main(["maps", "generate", "--count", "0", "--out", str(tmp_path)]) == 2


def test_render_is_atomic_and_sized(tmp_path):
    occ = generate_dungeon(1)
    path = render_map_png(occ, tmp_path / "r.png", scale=1)
    assert Image.open(path).size == (250, 250)
    assert [p.name for p in tmp_path.iterdir()] == ["r.png"]


def test_survey_summarises_a_folder_and_reports_bad_files(tmp_path, capsys):
    assert main(["maps", "generate", "--seed", "0", "--count", "3", "--out", str(tmp_path), "--islands", "2"]) == 0
    capsys.readouterr()
    assert main(["maps", "survey", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"{tmp_path}: 3 of 3 maps loaded, 0 errors, 3 with a start" in out
    assert "shapes 250x250: 3;" in out and "free components (4-connected) 1: 3; islands 2: 3" in out
    (tmp_path / "map_9.png").write_bytes(b"junk")
    assert main(["maps", "survey", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "3 of 4 maps loaded, 1 errors" in out and f"error: {tmp_path / 'map_9.png'}: cannot read the PNG" in out
    assert main(["maps", "survey", str(tmp_path / "nope")]) == 2

"""``viper-sim demo``: one episode end to end, with a GIF and a final frame."""

from __future__ import annotations

from PIL import Image

from viper_sim.cli import main


def test_demo_writes_a_gif_and_a_png_and_prints_the_outcome(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--seed", "0"]) == 0
    out = capsys.readouterr().out
    assert "outcome:" in out and "trajectory length" in out and "steps" in out
    gif, png = tmp_path / "demo_episode.gif", tmp_path / "demo_final.png"
    steps = int(out.split(" steps")[0].rsplit(",", 1)[1])
    assert steps > 0 and ("SUCCESS" in out or "FAIL" in out)
    with Image.open(gif) as im:
        assert im.n_frames == steps + 1
    with Image.open(png) as im:
        assert im.size == (500, 500)

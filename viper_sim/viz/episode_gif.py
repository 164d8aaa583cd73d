"""Play and record an episode as frames (one per decision step); write them as a GIF and PNGs.

:func:`render_episode` is what ``viper-sim render-episode`` and ``viper-sim demo`` call.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from viper_sim.errors import ConfigError, MapError
from viper_sim.io_atomic import atomic_path
from viper_sim.viz.frames import FrameRenderer, next_node_xy

MAX_FRAME_BYTES = 2 * 2**30  # all frames of one episode are held in memory (RGB) until the GIF is written


class EpisodeRecorder:
    """An ``on_step(world, observations, actions)`` callback for ``evaluation.harness.run_episode``.

    Called before every step with the chosen actions (drawn as lines to the next
    nodes) and once at the end with ``actions=None``.
    """

    def __init__(self, scale: int = 2, draw_graph: bool = True, frames_dir: str | Path | None = None) -> None:
        self.scale = scale
        self.draw_graph = draw_graph
        self.frames: list[Image.Image] = []
        self.trails: list[list] | None = None
        self.frames_dir = Path(frames_dir) if frames_dir is not None else None
        self._renderer: FrameRenderer | None = None

    def __call__(self, world, observations, actions) -> None:
        if self._renderer is None or self._renderer.world is not world:
            self._renderer = FrameRenderer(world, self.scale, self.draw_graph)
            self.trails = [[p] for p in np.asarray(world.agent_xy, dtype=float).tolist()]
        else:
            for i, p in enumerate(np.asarray(world.agent_xy, dtype=float).tolist()):
                if self.trails[i][-1] != p:
                    self.trails[i].append(p)
        nxt = next_node_xy(observations, actions) if actions is not None else None
        frame = self._renderer.render(self.trails, nxt)
        self.frames.append(frame)
        if self.frames_dir is not None:
            save_png(frame, self.frames_dir / f"frame_{len(self.frames) - 1:04d}.png")


def render_episode(map_source: str, planner: str, agents: int, seed: int = 0, run: int = 0, speed: str = "unbounded",
                   map_mode: str = "unknown", max_length: float | None = None, fail_at_explored: float | None = None,
                   scale: int = 2, draw_graph: bool = True, frames_dir: str | None = None, max_steps: int = 128):
    """Play one episode while recording frames; returns (result dict of run_episode, recorder).

    The map is loaded and checked first (usable for ``agents``, frames within ``MAX_FRAME_BYTES``),
    so a refused episode writes nothing.
    """
    from viper_sim.cli_args import check_work
    from viper_sim.evaluation.harness import EpisodeTask, EvalSettings, parse_speed, run_episode
    from viper_sim.evaluation.map_sources import load_map_source
    from viper_sim.maps.validate import evaluation_problem
    from viper_sim.pursuit import WorldConfig

    if agents < 1:
        raise ConfigError(f"--agents {agents}: expected a positive team size.")
    src = str(map_source)
    if not src.startswith("generated:"):
        p = Path(src)
        if not p.is_file():
            raise ConfigError(f"--map {src}: no such map file (or use generated:SEED).")
        key = p.stem
    else:
        key = src
    occ = load_map_source(src)
    problem = evaluation_problem(occ, n_agents=int(agents), node_spacing=WorldConfig().node_spacing)
    if problem is not None:
        raise MapError(f"{problem.rstrip('.')} (--agents {agents}).")
    check_work("the episode's frames", (int(max_steps) + 1) * occ.rows * occ.cols * scale**2 * 3, MAX_FRAME_BYTES,
               "bytes", "lower --scale or --max-steps")
    settings = EvalSettings(planner=planner, speed=parse_speed(speed), known_map=map_mode == "known",
                            max_length=max_length, max_steps=int(max_steps), fail_at_explored=fail_at_explored,
                            seed=seed)
    rec = EpisodeRecorder(scale=scale, draw_graph=draw_graph, frames_dir=frames_dir)
    result = run_episode(EpisodeTask(key, src, int(agents), int(run), settings), on_step=rec)
    return result, rec


def save_png(image: Image.Image, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
    return path


def save_gif(frames: list[Image.Image], path: str | Path, frame_ms: int = 200, hold_last_ms: int = 2000) -> Path:
    """Write frames as a looping GIF (the last frame held longer)."""
    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    durations = [frame_ms] * (len(frames) - 1) + [hold_last_ms]
    # one shared adaptive palette keeps colours stable from frame to frame
    picks = [frames[i] for i in sorted({0, len(frames) // 3, 2 * len(frames) // 3, len(frames) - 1})]
    strip = Image.new("RGB", (sum(f.size[0] for f in picks), max(f.size[1] for f in picks)))
    x = 0
    for f in picks:
        strip.paste(f, (x, 0))
        x += f.size[0]
    pal = strip.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    quant = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
    with atomic_path(path) as tmp:
        quant[0].save(tmp, format="GIF", save_all=True, append_images=quant[1:], duration=durations, loop=0,
                      optimize=False)
    return path

"""Bad input on every command, as a hostile or careless user gives it (issue 10).

Each row of ``CASES`` is (id, set-up, command line, word): the set-up writes the inputs
into a fresh folder, ``python -m viper_sim COMMAND...`` runs there, and the case passes
when the command exits with code 2, prints no ``Traceback``, writes exactly one line on
stderr and that line contains the word (the option, file or field at fault), and leaves
no file behind (the folder holds what the set-up put there, nothing more).

Speed: ``python -m viper_sim`` costs about a second of imports, times ~100 cases. So one
driver process imports the package once and forks one child per case; the child runs
``viper_sim`` exactly as ``python -m`` does (``runpy``, ``sys.argv``, exit code, stderr of
the process, an uncaught exception printed as a traceback). ``VIPER_BAD_INPUT_SLOW=1``
runs every case as its own ``python -m viper_sim`` subprocess instead.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "policies" / "cpu_small"
MARKER = "PAYLOAD_RAN"  # the pickled payloads below create this file when unpickled
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
LONG = "n" * 300  # a file name longer than any file system's 255 bytes

# --------------------------------------------------------------------------- inputs


class PickledPayload:
    """Unpickling this creates MARKER in the current folder: code run from a data file."""

    def __reduce__(self):
        return (open, (MARKER, "w"))


def _map(d: Path, name: str, rows: int, cols: int) -> None:
    cells = np.zeros((rows, cols), np.uint8)
    if rows > 2 and cols > 2:
        cells[[0, -1], :] = 1
        cells[:, [0, -1]] = 1
    np.save(d / name, cells)


def _bomb_png(d: Path, side: int = 30000) -> None:
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    (d / "bomb.png").write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\0" * 1000))
        + chunk(b"IEND", b"")
    )


def _policy(d: Path, name: str, payload) -> None:
    torch.save(payload, d / name)


def _evil_policy(d: Path, name: str = "evil.pt") -> None:
    _policy(d, name, {"format": "viper-sim-policy/1", "network": {}, "state_dict": {}, "meta": PickledPayload()})


def _train_yaml(d: Path, name: str = "train.yaml", **over) -> None:
    cfg = {
        "name": "tiny",
        "seed": 3,
        "run_dir": "run",
        "torch_threads": 1,
        "network": {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32},
        "critic_network": {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32},
        "world": {"max_steps": 3},
        "curriculum": [{"until_episode": 1000, "maps": "generated", "tiles": [8], "n_agents": [2, 2]}],
        "imitation": {"expert": "greedy", "episodes": 1, "batch_size": 4, "updates_per_round": 1, "dataset_size": 50},
        "sac": {"episodes": 1, "batch_size": 4, "replay_size": 50, "learning_starts": 10, "updates_per_round": 1},
        "rollout": {"num_workers": 0, "episodes_per_round": 1},
        "validation": {"every_rounds": 0, "maps": [], "n_agents": [2]},
        "checkpoint": {"every_seconds": 1000, "every_rounds": 1},
        "logging": {"tensorboard": False},
    }
    for dotted, value in over.items():
        *path, last = dotted.split("__")
        node = cfg
        for key in path:
            node = node[key]
        node[last] = value
    (d / name).write_text(yaml.safe_dump(cfg))


def _eval_dir(d: Path, name: str = "ev", **files) -> None:
    """An eval output folder with a valid summary; ``files`` replace its files (bytes, str or 'DIR')."""
    e = d / name
    e.mkdir()
    summary = {
        "planner": "durham",
        "map_mode": "unknown",
        "speed": "unbounded",
        "by_n": {"2": {"success_rate": 1.0, "mean_length": 10.0}},
    }
    contents = {"summary.json": json.dumps(summary), **files}
    for fname, content in contents.items():
        if content == "DIR":
            (e / fname).mkdir()
        elif isinstance(content, bytes):
            (e / fname).write_bytes(content)
        else:
            (e / fname).write_text(content)


def _file(name: str, content: bytes | str = "x\n"):
    def setup(d: Path) -> None:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content if isinstance(content, bytes) else content.encode())

    return setup


def _all(*setups):
    def setup(d: Path) -> None:
        for s in setups:
            s(d)

    return setup


def _dir(name: str):
    return lambda d: (d / name).mkdir(parents=True, exist_ok=True)


def _read_only_dir(d: Path) -> None:
    (d / "ro").mkdir()
    (d / "ro").chmod(0o555)


GARBAGE = bytes(range(256)) * 4
a_file = _file("afile")
a_dir = _dir("adir")
tiny_map = lambda d: _map(d, "tiny.npy", 15, 15)  # noqa: E731 - 6 m x 6 m: a few viewpoint nodes
one_cell = lambda d: _map(d, "one.npy", 1, 1)  # noqa: E731
evil = _evil_policy
run_with_evil_best = lambda d: (d / "run").mkdir() or _evil_policy(d, "run/policy_best.pt")  # noqa: E731
HIL = "hil --autopilot px4"
MISSION = REPO / "missions" / "demo.yaml"
STEPS_NAN = (  # a cut-off run's steps table whose last rate is NaN
    "step,trajectory_length_m,true_trajectory_length_m,believed_cleared_rate,true_cleared_rate,false_clear_cells\n"
    "1,2.0,2.0,nan,0.1,0\n"
)


def _report_dir(**over):
    """A mission report folder whose summary.json is a finished run's, with ``over`` replacing fields."""
    summary = {"mission": "m", "map": "dungeon", "team_size": 2, "airframe": "crazyflie2", "planner": "durham",
               "fidelity": "ideal", "success": True, "end": "cleared", "true_success": True, "steps": 3,
               "trajectory_length_m": 10.0, "true_trajectory_length_m": 10.0, "believed_cleared_rate": 1.0,
               "true_cleared_rate": 1.0, "false_clearance_steps": [], "max_false_clear_cells": 0, **over}
    return _file("rep/summary.json", json.dumps(summary))  # json writes NaN as the bare NaN Python reads back


EVAL = "eval --maps tiny.npy --agents 2 --max-steps 2 --no-plot --quiet"
RENDER = "render-episode --map tiny.npy --agents 2 --max-steps 2"
READ_ONLY = pytest.mark.skipif(IS_ROOT, reason="root writes into read-only folders")


def ro(case):
    return pytest.param(*case, id=case[0], marks=READ_ONLY)


# (id, set-up or None, command line, word the one-line message must contain)
CASES = [
    # ---- security: no code runs from a .pt file; no decompression bomb
    ("eval-policy-pickle", _all(evil, tiny_map), f"{EVAL} --planner policy:evil.pt --out o", "evil.pt"),
    ("export-onnx-pickle", evil, "export-onnx evil.pt o.onnx", "refused"),
    ("ship-policy-pickle", run_with_evil_best, "ship-policy run shipped", "refused"),
    ("render-policy-pickle", _all(evil, tiny_map), f"{RENDER} --planner policy:evil.pt --out o.gif", "refused"),
    (
        "train-resume-pickle",
        _all(
            _train_yaml,
            _dir("run"),
            lambda d: _policy(d, "run/checkpoint.pt", {"format": "viper-sim-training/1", "config": PickledPayload()}),
        ),
        "train --config train.yaml --resume",
        "refused",
    ),
    (
        "train-warm-start-pickle",
        _all(
            lambda d: _train_yaml(d, imitation__warm_start_from="evil_ckpt.pt", imitation__warm_start_updates=1),
            lambda d: _policy(d, "evil_ckpt.pt", {"format": "viper-sim-training/1", "dataset": PickledPayload()}),
        ),
        "train --config train.yaml",
        "refused",
    ),
    ("maps-show-bomb", _bomb_png, "maps show bomb.png", "4096"),
    # ---- 1. output paths
    ("maps-generate-out-under-file", a_file, "maps generate --tiles 5 --out afile/maps", "afile"),
    ("maps-generate-out-is-file", a_file, "maps generate --tiles 5 --out afile", "afile"),
    ("maps-generate-out-too-long", None, f"maps generate --tiles 5 --out {LONG}", "too long"),
    ro(("maps-generate-out-read-only", _read_only_dir, "maps generate --tiles 5 --out ro/maps", "ro")),
    ("maps-show-out-is-dir", _all(tiny_map, a_dir), "maps show tiny.npy --out adir", "adir"),
    ("maps-show-out-under-file", _all(tiny_map, a_file), "maps show tiny.npy --out afile/p.png", "afile"),
    ("maps-show-out-too-long", tiny_map, f"maps show tiny.npy --out {LONG}.png", "too long"),
    ("render-out-is-dir", _all(tiny_map, a_dir), f"{RENDER} --out adir", "adir"),
    ("render-final-png-under-file", _all(tiny_map, a_file), f"{RENDER} --out o.gif --final-png afile/f.png", "afile"),
    ("render-frames-is-file", _all(tiny_map, a_file), f"{RENDER} --out o.gif --frames afile", "afile"),
    ("plot-cleared-out-is-dir", _all(_eval_dir, a_dir), "plot-cleared ev --out adir", "adir"),
    ("plot-robustness-out-too-long", _eval_dir, f"plot-robustness --failure ev --baseline ev --out {LONG}", "too long"),
    (
        "train-run-dir-under-file",
        _all(a_file, lambda d: _train_yaml(d, run_dir="afile/run")),
        "train --config train.yaml",
        "afile",
    ),
    ("ship-policy-out-is-file", a_file, f"ship-policy {SHIPPED.parent} afile", "afile"),
    ("export-onnx-out-is-dir", a_dir, f"export-onnx {SHIPPED} adir", "adir"),
    ("export-onnx-out-under-file", a_file, f"export-onnx {SHIPPED} afile/p.onnx", "afile"),
    ("scene-out-is-dir", a_dir, "scene --seed 1 --out adir", "adir"),
    ("scene-out-too-long", None, f"scene --seed 1 --out {LONG}.xml", "too long"),
    ("tune-out-is-file", a_file, "tune step --out afile", "afile"),
    ("tune-out-under-file", a_file, "tune track --out afile/t", "afile"),
    ("odometry-out-is-file", a_file, "odometry --out afile", "afile"),
    ("odometry-out-too-long", None, f"odometry --out {LONG}", "too long"),
    ("demo-out-is-file", a_file, "demo --out afile", "afile"),
    ("demo-out-under-file", a_file, "demo --out afile/demo", "afile"),
    ("eval-out-is-file", _all(tiny_map, a_file), f"{EVAL} --out afile", "afile"),
    ("eval-out-too-long", tiny_map, f"{EVAL} --out {LONG}", "too long"),
    # ---- 2. numbers: declared ranges, named options; work limits
    ("render-scale-zero", tiny_map, f"{RENDER} --scale 0 --out o.gif", "--scale"),
    ("render-scale-negative", tiny_map, f"{RENDER} --scale -2 --out o.gif", "--scale"),
    ("render-frame-ms-zero", tiny_map, f"{RENDER} --frame-ms 0 --out o.gif", "--frame-ms"),
    ("render-frame-ms-negative", tiny_map, f"{RENDER} --frame-ms -5 --out o.gif", "--frame-ms"),
    (
        "render-frames-too-big",
        tiny_map,
        "render-episode --map tiny.npy --agents 2 --scale 16 --max-steps 100000 --out o.gif",
        "--scale",
    ),
    ("plot-cleared-max-length-nan", _eval_dir, "plot-cleared ev --max-length nan --out p.png", "--max-length"),
    ("plot-cleared-max-length-negative", _eval_dir, "plot-cleared ev --max-length -10 --out p.png", "--max-length"),
    ("tune-step-duration-negative", None, "tune step --duration -1 --out t", "--duration"),
    ("tune-step-duration-nan", None, "tune step --duration nan --out t", "--duration"),
    ("tune-step-duration-huge", None, "tune step --duration 1e9 --out t", "--duration"),
    ("tune-step-size-nan", None, "tune step --size nan --out t", "--size"),
    ("tune-step-height-nan", None, "tune step --height nan --out t", "--height"),
    ("tune-step-height-negative", None, "tune step --height -1 --out t", "--height"),
    ("tune-step-band-negative", None, "tune step --band -5 --out t", "--band"),
    ("tune-step-dt-tiny", None, "tune step --dt 1e-7 --out t", "--dt"),
    ("tune-track-laps-negative", None, "tune track --laps -1 --out t", "--laps"),
    ("tune-track-laps-nan", None, "tune track --laps nan --out t", "--laps"),
    ("tune-track-speed-inf", None, "tune track --speed inf --out t", "--speed"),
    ("tune-track-too-long", None, "tune track --laps 100 --size 50 --speed 0.01 --out t", "--laps"),
    (
        "tune-sweep-max-overshoot-nan",
        None,
        "tune sweep --grid attitude.kp.xy=6 --max-overshoot nan --out t",
        "--max-overshoot",
    ),
    ("odometry-length-inf", None, "odometry --length inf --out o", "--length"),
    ("odometry-speed-zero", None, "odometry --speed 0 --out o", "--speed"),
    ("odometry-waypoint-far", _file("far.json", "[[0, 0], [1e7, 0]]"), "odometry --path far.json --out o", "far.json"),
    ("scene-arena-scale-inf", None, "scene --seed 1 --arena-scale inf --out s.xml", "--arena-scale"),
    ("scene-arena-scale-tiny", None, "scene --seed 1 --arena-scale 1e-9 --out s.xml", "--arena-scale"),
    ("scene-arena-scale-no-room", None, "scene --seed 1 --arena-scale 0.001 --out s.xml", "--arena-scale"),
    ("scene-texture-seed-negative", None, "scene --seed 1 --texture-seed -1 --out s.xml", "--texture-seed"),
    ("maps-generate-tiles-huge", None, "maps generate --tiles 100000 --out m", "--tiles"),
    ("maps-generate-map-too-big", None, "maps generate --tiles 900 --out m", "--tiles"),
    ("maps-generate-tile-size-inf", None, "maps generate --tile-size inf --out m", "--tile-size"),
    ("maps-generate-free-min-nan", None, "maps generate --free-min nan --out m", "--free-min"),
    ("maps-show-scale-huge", tiny_map, "maps show tiny.npy --scale 100000", "--scale"),
    ("maps-survey-every-zero", _dir("maps"), "maps survey maps --every 0", "--every"),
    ("train-max-rounds-negative", _train_yaml, "train --config train.yaml --max-rounds -1", "--max-rounds"),
    ("eval-workers-zero", tiny_map, f"{EVAL} --workers 0 --out o", "--workers"),
    ("eval-seed-text", tiny_map, f"{EVAL} --seed abc --out o", "--seed"),
    # ---- 3. configs and files read back
    (
        "train-episodes-text",
        lambda d: _train_yaml(d, imitation__episodes="ten"),
        "train --config train.yaml",
        "episodes",
    ),
    ("train-n-heads-zero", lambda d: _train_yaml(d, network__n_heads=0), "train --config train.yaml", "n_heads"),
    (
        "train-embed-dim-text",
        lambda d: _train_yaml(d, network__embed_dim="big"),
        "train --config train.yaml",
        "embed_dim",
    ),
    ("train-curriculum-number", lambda d: _train_yaml(d, curriculum=[5]), "train --config train.yaml", "curriculum"),
    (
        "train-n-agents-number",
        lambda d: _train_yaml(d, curriculum=[{"until_episode": 10, "maps": "generated", "tiles": [8], "n_agents": 3}]),
        "train --config train.yaml",
        "n_agents",
    ),
    (
        "train-validation-maps-number",
        lambda d: _train_yaml(d, validation__maps=5),
        "train --config train.yaml",
        "validation.maps",
    ),
    ("train-seed-text", lambda d: _train_yaml(d, seed="abc"), "train --config train.yaml", "seed"),
    (
        "train-every-seconds-text",
        lambda d: _train_yaml(d, checkpoint__every_seconds="soon"),
        "train --config train.yaml",
        "every_seconds",
    ),
    (
        "train-num-workers-text",
        lambda d: _train_yaml(d, rollout__num_workers="two"),
        "train --config train.yaml",
        "num_workers",
    ),
    ("train-yaml-binary", _file("train.yaml", GARBAGE), "train --config train.yaml", "train.yaml"),
    ("tune-gains-binary", _file("gains.yaml", GARBAGE), "tune step --gains gains.yaml --out t", "gains.yaml"),
    ("tune-grid-binary", _file("grid.yaml", GARBAGE), "tune sweep --grid grid.yaml --out t", "grid.yaml"),
    ("odometry-waypoints-object", _file("wp.json", '{"x": 1}'), "odometry --path wp.json --out o", "wp.json"),
    ("odometry-waypoints-empty-json", _file("wp.json", ""), "odometry --path wp.json --out o", "wp.json"),
    ("odometry-waypoints-empty-csv", _file("wp.csv", ""), "odometry --path wp.csv --out o", "wp.csv"),
    ("odometry-waypoints-binary", _file("wp.csv", GARBAGE), "odometry --path wp.csv --out o", "wp.csv"),
    (
        "plot-summary-corrupt",
        lambda d: _eval_dir(d, **{"summary.json": "{"}),
        "plot-cleared ev --out p.png",
        "summary.json",
    ),
    (
        "plot-summary-empty",
        lambda d: _eval_dir(d, **{"summary.json": ""}),
        "plot-cleared ev --out p.png",
        "summary.json",
    ),
    (
        "plot-summary-wrong-shape",
        lambda d: _eval_dir(d, **{"summary.json": "[1, 2]"}),
        "plot-robustness --failure ev --baseline ev --out p.png",
        "summary.json",
    ),
    (
        "plot-summary-is-dir",
        lambda d: _eval_dir(d, **{"summary.json": "DIR"}),
        "plot-cleared ev --out p.png",
        "summary.json",
    ),
    ("plot-runs-binary", lambda d: _eval_dir(d, **{"runs.csv": GARBAGE}), "plot-cleared ev --out p.png", "runs.csv"),
    ("plot-runs-is-dir", lambda d: _eval_dir(d, **{"runs.csv": "DIR"}), "plot-cleared ev --out p.png", "runs.csv"),
    (
        "plot-trace-binary",
        lambda d: _eval_dir(d, **{"trace.jsonl": GARBAGE}),
        "plot-cleared ev --out p.png",
        "trace.jsonl",
    ),
    ("plot-eval-not-a-folder", a_file, "plot-cleared afile --out p.png", "afile"),
    (
        "eval-config-wrong-shape",
        _all(tiny_map, lambda d: _eval_dir(d, **{"eval_config.json": "[1]"})),
        f"{EVAL} --out ev",
        "eval_config.json",
    ),
    (
        "eval-config-is-dir",
        _all(tiny_map, lambda d: _eval_dir(d, **{"eval_config.json": "DIR"})),
        f"{EVAL} --out ev",
        "eval_config.json",
    ),
    (
        "eval-runs-binary",
        _all(tiny_map, lambda d: _eval_dir(d, **{"runs.csv": GARBAGE})),
        f"{EVAL} --out ev",
        "runs.csv",
    ),
    (
        "eval-trace-is-dir",
        _all(tiny_map, lambda d: _eval_dir(d, **{"trace.jsonl": "DIR"})),
        f"{EVAL} --out ev",
        "trace.jsonl",
    ),
    # ---- 4. policy files without the expected keys or with wrong-typed fields
    (
        "eval-policy-no-keys",
        _all(tiny_map, lambda d: _policy(d, "p.pt", {"format": "viper-sim-policy/1"})),
        f"{EVAL} --planner policy:p.pt --out o",
        "state_dict",
    ),
    (
        "export-policy-network-text",
        lambda d: _policy(
            d, "p.pt", {"format": "viper-sim-policy/1", "state_dict": {}, "network": {"embed_dim": "big"}}
        ),
        "export-onnx p.pt o.onnx",
        "embed_dim",
    ),
    ("export-policy-not-a-dict", lambda d: _policy(d, "p.pt", [1, 2, 3]), "export-onnx p.pt o.onnx", "p.pt"),
    ("export-policy-garbage", _file("p.pt", GARBAGE), "export-onnx p.pt o.onnx", "p.pt"),
    ("export-policy-is-dir", _dir("p.pt"), "export-onnx p.pt o.onnx", "p.pt"),
    (
        "export-policy-weights-wrong",
        lambda d: _policy(d, "p.pt", {"format": "viper-sim-policy/1", "network": {}, "state_dict": {"x": 1}}),
        "export-onnx p.pt o.onnx",
        "state_dict",
    ),
    # ---- 5. degenerate maps
    ("eval-map-one-cell", one_cell, "eval --maps one.npy --agents 2 --out o", "too small"),
    ("eval-map-team-too-big", tiny_map, "eval --maps tiny.npy --agents 30 --out o", "30 agents"),
    ("render-map-one-cell", one_cell, "render-episode --map one.npy --out o.gif", "too small"),
    # ---- 6. refused runs leave nothing behind (every case checks; these are the issue's own)
    ("eval-max-steps-zero", tiny_map, "eval --maps tiny.npy --agents 2 --max-steps 0 --out o", "--max-steps"),
    ("eval-max-length-inf", tiny_map, "eval --maps tiny.npy --agents 2 --max-length inf --out o", "--max-length"),
    ("eval-agents-too-many", tiny_map, "eval --maps tiny.npy --agents 99 --out o", "--agents"),
    (
        "train-unknown-expert",
        lambda d: _train_yaml(d, imitation__expert="nosuch"),
        "train --config train.yaml",
        "expert",
    ),
    (
        "train-unknown-field",
        lambda d: _train_yaml(d, sac__no_such_field=1),
        "train --config train.yaml",
        "no_such_field",
    ),
    # ---- 8. unreachable services
    ("eval-ray-unreachable", tiny_map, f"{EVAL} --ray-address 127.0.0.1:1 --out o", "127.0.0.1:1"),
    ("train-ray-unreachable", _train_yaml, "train --config train.yaml --ray-address 127.0.0.1:1", "127.0.0.1:1"),
    # ---- 9. the MAVLink and mission commands: ranges at parse time, output paths, mission fields, reports
    ("hil-count-zero", None, f"{HIL} --count 0", "--count"),
    ("hil-count-too-many", None, f"{HIL} --count 17", "--count"),
    ("hil-arena-scale-nan", None, f"{HIL} --arena-scale nan", "--arena-scale"),
    ("hil-wall-height-negative", None, f"{HIL} --wall-height -1", "--wall-height"),
    ("hil-port-base-privileged", None, f"{HIL} --port-base 80", "--port-base"),
    ("hil-port-base-huge", None, f"{HIL} --port-base 65530", "--port-base"),
    ("hil-late-timeout-nan", None, f"{HIL} --late-timeout nan", "--late-timeout"),
    ("hil-status-every-negative", None, f"{HIL} --status-every -1", "--status-every"),
    ("hil-duration-inf", None, f"{HIL} --duration inf", "--duration"),
    ("hil-seed-negative", None, f"{HIL} --seed -1", "--seed"),
    ("hil-tiles-huge", None, f"{HIL} --seed 1 --tiles 1000", "--tiles"),
    ("vehicle-count-too-many", None, "vehicle --count 65", "--count"),
    ("vehicle-speed-nan", None, "vehicle --speed nan", "--speed"),
    ("vehicle-speed-negative", None, "vehicle --speed -2", "--speed"),
    ("vehicle-arena-scale-negative", None, "vehicle --arena-scale -1", "--arena-scale"),
    ("vehicle-port-base-huge", None, "vehicle --port-base 70000", "--port-base"),
    ("vehicle-gcs-port-privileged", None, "vehicle --gcs-port 1", "--gcs-port"),
    ("vehicle-every-nan", None, "vehicle --every nan", "--every"),
    ("vehicle-duration-negative", None, "vehicle --duration -1", "--duration"),
    ("vehicle-seed-negative", None, "vehicle --seed -1", "--seed"),
    ("vehicle-tlog-dir-is-file", a_file, "vehicle --tlog-dir afile", "afile"),
    ("vehicle-tlog-dir-under-file", a_file, "vehicle --tlog-dir afile/logs", "afile"),
    ("run-out-under-file", a_file, f"run {MISSION} --out afile/report", "afile"),
    ("run-out-is-file", a_file, f"run {MISSION} --out afile", "afile"),
    ("run-out-too-long", None, f"run {MISSION} --out {LONG}", "too long"),
    ("run-arena-scale-nan", None, f"run {MISSION} --set flight.arena_scale=nan --out r", "flight.arena_scale"),
    ("run-team-size-negative", None, f"run {MISSION} --set team.size=-1 --out r", "team.size"),
    ("run-team-size-too-big", None, f"run {MISSION} --set team.size=99 --out r", "team.size"),
    ("validate-wall-height-nan", None, f"validate {MISSION} --set flight.wall_height_m=nan", "wall_height_m"),
    ("validate-map-seed-negative", None, f"validate {MISSION} --set map.seed=-1", "map.seed"),
    ("validate-map-tiles-huge", None, f"validate {MISSION} --set map.tiles=1000", "map.tiles"),
    ("validate-outputs-dir-under-file", a_file, f"validate {MISSION} --set outputs.dir=afile/report", "afile"),
    ("report-rate-nan", _report_dir(believed_cleared_rate=float("nan")), "report rep", "believed_cleared_rate"),
    ("report-length-negative", _report_dir(trajectory_length_m=-1.0), "report rep", "trajectory_length_m"),
    ("report-rate-out-of-range", _report_dir(true_cleared_rate=1.5), "report rep", "true_cleared_rate"),
    ("report-steps-fraction", _report_dir(steps=2.5), "report rep", "steps"),
    ("report-summary-not-object", _file("rep/summary.json", "[1, 2]"), "report rep", "summary.json"),
    ("report-summary-missing-keys", _file("rep/summary.json", '{"complete": true}'), "report rep", "missing"),
    ("report-steps-binary", _file("rep/steps.csv", GARBAGE), "report rep", "steps.csv"),
    ("report-steps-rate-nan", _file("rep/steps.csv", STEPS_NAN), "report rep", "believed_cleared_rate"),
]

# --------------------------------------------------------------------------- the driver

DRIVER = r"""
import json, os, runpy, signal, sys, time, traceback
import numpy, torch, PIL.Image, scipy.ndimage, yaml  # the heavy imports, once, before forking
import matplotlib; matplotlib.use("Agg")
import viper_sim.cli, viper_sim.evaluation.harness, viper_sim.planners, viper_sim.maps.io, viper_sim.learning.trainer
import viper_sim.estimation.odometry_flight
viper_sim.cli.build_parser()
torch.set_num_threads(1)
torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # its first use imports torch._dynamo (seconds)

def start(case):  # fork one child that runs the case as `python -m viper_sim ARGV` would; return its pid
    out, err = os.path.join(case["log"], "stdout"), os.path.join(case["log"], "stderr")
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        os.chdir(case["cwd"])
        for fd, path in ((1, out), (2, err)):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        signal.alarm(case["timeout"])  # a hang is a failure, not a stuck test run
        sys.argv = ["viper_sim", *case["argv"]]
        try:
            runpy.run_module("viper_sim", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:  # what the interpreter does with it
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:
            traceback.print_exc()
            code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)

def finish(case, status, seconds):
    out, err = os.path.join(case["log"], "stdout"), os.path.join(case["log"], "stderr")
    return {"rc": os.waitstatus_to_exitcode(status), "stdout": open(out, errors="replace").read(),
            "stderr": open(err, errors="replace").read(), "seconds": seconds}

cases = json.load(sys.stdin)
todo, running, results = list(cases), {}, {}
while todo or running:
    while todo and len(running) < 2:  # two at a time: the machine's two cores
        case = todo.pop(0)
        running[start(case)] = (case, time.perf_counter())
    pid, status = os.wait()
    case, t0 = running.pop(pid)
    results[case["id"]] = finish(case, status, time.perf_counter() - t0)
print(json.dumps(results))
"""


def _params():
    return [c if isinstance(c, type(pytest.param(None))) else pytest.param(*c, id=c[0]) for c in CASES]


def _case_id(case) -> str:
    return case.values[0] if hasattr(case, "values") else case[0]


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """Set up every case, run them all (one forking driver, or one process per case), return per-id results."""
    root = tmp_path_factory.mktemp("bad_input")
    cases, before = [], {}
    for param in _params():
        case_id, setup, command, _word = param.values
        if any(m.name == "skipif" and m.args and m.args[0] for m in param.marks):
            continue
        d, log = root / case_id / "cwd", root / case_id / "log"
        d.mkdir(parents=True)
        log.mkdir()
        if setup is not None:
            setup(d)
        before[case_id] = _listing(d)
        argv = command.split()
        cases.append({"id": case_id, "argv": argv, "cwd": str(d), "log": str(log), "timeout": 60})
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if os.environ.get("VIPER_BAD_INPUT_SLOW"):
        results = {}
        for c in cases:
            p = subprocess.run(
                [sys.executable, "-m", "viper_sim", *c["argv"]],
                cwd=c["cwd"],
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
            )
            results[c["id"]] = {"rc": p.returncode, "stdout": p.stdout, "stderr": p.stderr}
    else:
        p = subprocess.run(
            [sys.executable, "-c", DRIVER],
            input=json.dumps(cases),
            env=env,
            cwd=str(root),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 0, p.stderr[-3000:]
        results = json.loads(p.stdout.strip().splitlines()[-1])
    if os.environ.get("VIPER_BAD_INPUT_TIMES"):  # which cases cost the time
        for c in sorted(cases, key=lambda c: -results[c["id"]].get("seconds", 0))[:15]:
            print(f"{results[c['id']].get('seconds', 0):6.2f} s  {c['id']}")
    for c in cases:
        results[c["id"]]["cwd"] = c["cwd"]
        results[c["id"]]["before"] = before[c["id"]]
    return results


@pytest.mark.parametrize("case_id, setup, command, word", _params())
def test_bad_input_is_refused_in_one_line(outcomes, case_id, setup, command, word):
    r = outcomes[case_id]
    err = r["stderr"]
    assert "Traceback" not in err, err[-2000:]
    assert r["rc"] == 2, f"exit code {r['rc']}; stderr: {err[-1000:]}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err[-1500:]}"
    assert word in lines[0], f"{word!r} not in: {lines[0]}"
    cwd = Path(r["cwd"])
    assert not (cwd / MARKER).exists(), "the pickled payload ran"
    assert _listing(cwd) == r["before"], f"left behind: {sorted(_listing(cwd) - r['before'])}"


def test_maps_survey_reports_a_decompression_bomb_and_goes_on(tmp_path, capsys):
    # survey lists unreadable maps and exits 1 (its own contract); the bomb is one of them, not a crash.
    from viper_sim.cli import main

    _bomb_png(tmp_path)
    _map(tmp_path, "tiny.npy", 15, 15)
    assert main(["maps", "survey", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "bomb.png: the PNG header claims more than the 16,777,216 pixels" in out
    assert "1 of 2 maps loaded, 1 errors" in out


def test_the_table_covers_every_command():
    commands = {
        " ".join(_params_command(p).split()[:2])
        if _params_command(p).split()[0] in ("maps", "tune")
        else _params_command(p).split()[0]
        for p in _params()
    }
    assert commands >= {
        "maps generate",
        "maps show",
        "maps survey",
        "odometry",
        "scene",
        "tune step",
        "tune track",
        "tune sweep",
        "train",
        "ship-policy",
        "export-onnx",
        "eval",
        "render-episode",
        "plot-cleared",
        "plot-robustness",
        "demo",
        "hil",
        "vehicle",
        "run",
        "validate",
        "report",
    }


def _params_command(param) -> str:
    return param.values[2]


# --------------------------------------------------------------------------- security, in process


def test_the_pickled_payload_is_live_when_unpickled(tmp_path, monkeypatch):
    # Guards the table's pickle rows: the same file, loaded the unsafe way, does run code.
    monkeypatch.chdir(tmp_path)
    _evil_policy(tmp_path)
    torch.load(tmp_path / "evil.pt", weights_only=False)
    assert (tmp_path / MARKER).exists()


def test_policy_loading_refuses_code_and_runs_nothing(tmp_path, monkeypatch):
    from viper_sim.errors import CheckpointError
    from viper_sim.learning.checkpoint import load_training_checkpoint
    from viper_sim.planners.policy_planner import load_policy_file

    monkeypatch.chdir(tmp_path)
    _evil_policy(tmp_path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: refused to load the policy file") as info:
        load_policy_file(tmp_path / "evil.pt")
    assert "\n" not in str(info.value)
    _policy(tmp_path, "ckpt.pt", {"format": "viper-sim-training/1", "config": PickledPayload()})
    with pytest.raises(CheckpointError, match="refused to load the training checkpoint"):
        load_training_checkpoint(tmp_path / "ckpt.pt")
    assert not (tmp_path / MARKER).exists()


def test_plain_data_round_trip_keeps_numpy_arrays_and_scalars(tmp_path):
    from viper_sim.torch_io import from_plain_data, load_plain_torch_file, to_plain_data

    items = [
        {
            "f": np.arange(6, dtype=np.float32).reshape(2, 3),
            "m": np.array([True, False]),
            "r": np.float64(0.5),
            "t": (1, "a"),
            "k": torch.ones(2),
        }
    ]
    torch.save(to_plain_data(items), tmp_path / "x.pt")
    back = from_plain_data(load_plain_torch_file(tmp_path / "x.pt", "test file"))
    assert back[0]["f"].dtype == np.float32 and back[0]["f"].tolist() == items[0]["f"].tolist()
    assert back[0]["m"].dtype == bool and back[0]["r"] == 0.5 and back[0]["t"] == (1, "a")
    assert torch.equal(back[0]["k"], torch.ones(2))


# --------------------------------------------------------------------------- interrupted writes


def test_atomic_write_that_fails_leaves_no_temporary_and_no_new_folder(tmp_path):
    from viper_sim.errors import OutputError
    from viper_sim.io_atomic import atomic_path

    target = tmp_path / "new" / "deeper" / "f.txt"
    with pytest.raises(OutputError, match=r"f\.txt: cannot write there \(no space left on the device\)"):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_trainer_removes_stale_checkpoint_temporaries_on_start(tmp_path, monkeypatch):
    from viper_sim.learning.config import load_train_config
    from viper_sim.learning.trainer import Trainer

    monkeypatch.chdir(tmp_path)
    _train_yaml(tmp_path)
    (tmp_path / "run").mkdir()
    stale = tmp_path / "run" / ".checkpoint.pt.abc123.tmp"
    stale.write_bytes(b"\0" * 1000)  # what a kill during torch.save leaves
    logs = []
    Trainer(load_train_config(tmp_path / "train.yaml"), log=logs.append).run(max_rounds=0)
    assert not stale.exists()
    assert any("interrupted write" in s for s in logs)
    assert (tmp_path / "run" / "config.yaml").is_file()


def test_a_torn_last_line_in_runs_csv_and_trace_is_harmless_on_resume(tmp_path):
    from viper_sim.cli import main
    from viper_sim.evaluation.harness import read_runs, read_traces

    _map(tmp_path, "tiny.npy", 15, 15)
    out = tmp_path / "ev"
    argv = [
        "eval",
        "--maps",
        str(tmp_path / "tiny.npy"),
        "--agents",
        "2",
        "--runs-per-map",
        "2",
        "--max-steps",
        "2",
        "--no-plot",
        "--quiet",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    rows = read_runs(out / "runs.csv")
    assert len(rows) == 2
    # an interrupted session: the second run's lines cut off mid-write
    csv_lines = (out / "runs.csv").read_text().splitlines(keepends=True)
    (out / "runs.csv").write_text("".join(csv_lines[:-1]) + csv_lines[-1][:15])
    trace_lines = (out / "trace.jsonl").read_text().splitlines(keepends=True)
    (out / "trace.jsonl").write_text("".join(trace_lines[:-1]) + trace_lines[-1][:20])
    assert main(argv) == 0
    again = read_runs(out / "runs.csv")
    assert [(r["map"], r["n"], r["run"]) for r in again] == [(r["map"], r["n"], r["run"]) for r in rows]
    assert [r["trajectory_length"] for r in again] == [r["trajectory_length"] for r in rows]
    assert len(read_traces(out / "trace.jsonl")) == 2
    assert (out / "runs.csv").read_text().count("\n") == 3  # header + two whole rows, no torn fragment


def test_odometry_writes_its_summary_last(tmp_path, monkeypatch):
    """A reader can tell a complete output set: the summary appears only after the track and the plot."""
    from types import SimpleNamespace

    from viper_sim.estimation import odometry_flight
    from viper_sim.estimation.odometry_flight import OdometryFlightResult, write_outputs

    t = np.linspace(0.0, 2.0, 21)
    track = np.c_[0.1 * t, np.zeros_like(t), np.ones_like(t)]
    arrays = {"t": t, "true_position": track, "est_position": track + 0.01, "pos_var": np.full((len(t), 3), 1e-4)}
    summary = {
        "flow_mode": "analytic",
        "seed": 0,
        "flew_on": "estimate",
        "final_horizontal_error_m": 0.01,
        "rms_horizontal_error_m": 0.01,
        "error_pct_of_distance": 5.0,
        "horizontal_distance_m": 0.2,
        "sim_time_s": 2.0,
    }
    result = OdometryFlightResult(summary, SimpleNamespace(arrays=lambda: arrays), track, 1.0, 2.0, 1.0)
    order, summary_present = [], []
    real_json, real_atomic = odometry_flight.write_json_atomic, odometry_flight.atomic_path

    def spy_json(path, obj):
        order.append(Path(path).name)
        return real_json(path, obj)

    def spy_atomic(path):
        order.append(Path(path).name)
        summary_present.append((tmp_path / "odometry_summary.json").exists())
        return real_atomic(path)

    monkeypatch.setattr(odometry_flight, "write_json_atomic", spy_json)
    monkeypatch.setattr(odometry_flight, "atomic_path", spy_atomic)
    (tmp_path / "odometry_summary.json").write_text("{}")  # an older run's summary
    paths = write_outputs(result, tmp_path)
    assert order == ["odometry_track.csv", "odometry_paths.png", "odometry_summary.json"]
    assert summary_present == [False, False]  # the old summary never vouches for the new track or plot
    assert json.loads(paths["summary"].read_text())["sim_time_s"] > 0

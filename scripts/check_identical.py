"""Behaviour check for refactors: run a small fixed set of commands into a folder, or compare two such folders.

    PYTHONPATH=/tmp/before python scripts/check_identical.py run /tmp/ident/before --repo /tmp/before
    python scripts/check_identical.py run /tmp/ident/after
    python scripts/check_identical.py compare /tmp/ident/before /tmp/ident/after

``run`` executes, each as ``python -m viper_sim`` in the repository given (its own code on PYTHONPATH):

- ``scene``: the MJCF and floor texture of a generated map with 3 drones;
- ``mujoco``, ``mujoco_flow``: a 2-drone mission (missions/demo.yaml on a generated 8 x 8 tile map, 3 steps)
  flown in MuJoCo on the truth and on the flow/IMU/range EKF;
- ``eval_greedy``: ``viper-sim eval --planner greedy`` on 2 generated maps;
- ``odometry``: ``viper-sim odometry``, one Crazyflie flying a 2 m square on its flow EKF (track, plot, summary);
- ``handoff``: a 2-step mission through the MAVLink hand-off to simulated vehicles on MuJoCo physics
  (missions/hil_sim_vehicles.yaml), the .tlog files left out (they carry wall-clock timestamps). The vehicles
  run on the wall clock (telemetry rates, when a setpoint lands), so two runs of the same code differ by
  millimetres: its decisions (plan.csv), mission.yaml, status.json and detections.csv must match byte for byte,
  its trajectories number for number within TOLERANCE (times left out); its steps.csv, summary.json and stdout
  are not compared (a true position a millimetre either side of a sight line flips the true cleared rate and
  the false-clearance counts, so two runs of one commit differ there too).

``compare`` checks the two folders file by file: the same file names, the same bytes, except for wall-clock
fields, which are masked: in JSON (and the JSON lines of ``*.jsonl``) the keys named in WALL_CLOCK_KEYS, in CSV
the columns named there, in text the 'wall time ...' lines and 'real-time factor N x', and the run's own folder path.
Exit 0 when all match, 1 otherwise (a script, not a test: it runs the same commands on two checkouts, and the
"before" side must be an older commit's code, which a test of this tree cannot hold).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

# Fields that hold wall-clock time (or figures derived from it): masked in the comparison.
# (eval: summary.json and runs.csv wall_s; missions: summary.json timing_s; odometry: its summary's wall_time_s,
# real_time_factor and cpu_time_s.)
WALL_CLOCK_KEYS = frozenset({"wall_s", "timing_s", "wall_time_s", "real_time_factor", "cpu_time_s"})

MISSION = "missions/demo.yaml"
SMALL_MISSION = ["--set", "map.tiles=8", "--set", "map.seed=4", "--set", "team.size=2", "--set", "limits.max_steps=3",
                 "--set", "outputs.gif_2d=false", "--set", "outputs.video_3d=false", "--set", "outputs.plots=false",
                 "--set", "flight.arena_scale=0.2", "--set", "flight.wall_height_m=0.1"]

RUNS: dict[str, list[str]] = {
    "scene": ["scene", "--seed", "5", "--drones", "3", "--arena-scale", "0.05", "--out", "{out}/scene.xml"],
    "mujoco": ["run", MISSION, *SMALL_MISSION, "--set", "flight.fidelity=mujoco", "--out", "{out}", "--quiet"],
    "mujoco_flow": ["run", MISSION, *SMALL_MISSION, "--set", "flight.fidelity=mujoco+flow", "--out", "{out}",
                    "--quiet"],
    "eval_greedy": ["eval", "--planner", "greedy", "--agents", "2", "--maps", "generated:2", "--max-steps", "20",
                    "--seed", "3", "--out", "{out}", "--no-plot", "--quiet"],
    "odometry": ["odometry", "--path", "square", "--length", "2", "--seed", "1", "--out", "{out}"],
    "handoff": ["run", "missions/hil_sim_vehicles.yaml", "--set", "vehicles.model=mujoco", "--set", "team.size=2",
                "--set", "limits.max_steps=2", "--set", "vehicles.port_base=14960", "--set", "outputs.gif_2d=false",
                "--set", "outputs.video_3d=false", "--set", "outputs.plots=false", "--out", "{out}", "--quiet"],
}
SKIP_SUFFIXES = (".tlog",)
# Runs paced by the wall clock: (files compared number by number, absolute difference up to TOLERANCE map
# metres, the time fields named left out; files not compared); the others byte for byte.
WALL_PACED_RUNS = {"handoff": (("trajectories.csv",), ("steps.csv", "summary.json", "stdout.txt"))}
WALL_PACED_TIME_FIELDS = frozenset({"t_s"})
TOLERANCE = 0.05


def run_all(out: Path, repo: Path, only: list[str] | None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONHASHSEED="0", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    failed = 0
    for name, argv in RUNS.items():
        if only and name not in only:
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "viper_sim", *[a.replace("{out}", str(folder)) for a in argv]]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
        (folder / "stdout.txt").write_text(res.stdout)
        for p in folder.rglob("*"):
            if p.suffix in SKIP_SUFFIXES:
                p.unlink()
        print(f"{name}: exit {res.returncode} in {time.perf_counter() - t0:.1f} s", flush=True)
        if res.returncode != 0:
            failed += 1
            print(res.stderr[-2000:], file=sys.stderr)
    return 1 if failed else 0


def _strip(obj):
    if isinstance(obj, dict):
        return {k: ("<wall>" if k in WALL_CLOCK_KEYS else _strip(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def normalised(path: Path, root: Path) -> bytes:
    """The file's bytes with wall-clock fields masked (and the run folder's own path replaced)."""
    data = path.read_bytes()
    try:
        text = data.decode()
    except UnicodeDecodeError:
        return data
    text = text.replace(str(root.resolve()), "<ROOT>").replace(str(root), "<ROOT>")
    if path.suffix == ".json":
        return json.dumps(_strip(json.loads(text)), sort_keys=True, indent=1).encode()
    if path.suffix == ".jsonl":
        return "\n".join(json.dumps(_strip(json.loads(line)), sort_keys=True) for line in text.splitlines()
                         if line.strip()).encode()
    if path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(text)))
        if rows:
            masked = [i for i, h in enumerate(rows[0]) if h in WALL_CLOCK_KEYS]
            rows = [["<wall>" if i in masked else v for i, v in enumerate(r)] for r in rows]
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        return buf.getvalue().encode()
    if path.suffix in (".txt", ".md", ".log"):
        text = re.sub(r"wall time[^\n]*", "wall time <wall>", text)
        text = re.sub(r"real-time factor [0-9.]+x", "real-time factor <wall>", text)
        return text.encode()
    return data


def _numbers(path: Path) -> list:
    """The values of a CSV or JSON file as a flat list of (field, value), time fields left out."""
    out: list = []
    if path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(path.read_text())))
        for r in rows[1:]:
            out += [(h, v) for h, v in zip(rows[0], r) if h not in WALL_PACED_TIME_FIELDS | WALL_CLOCK_KEYS]
        return out

    def walk(key, obj):
        if key in WALL_PACED_TIME_FIELDS | WALL_CLOCK_KEYS:
            return
        if isinstance(obj, dict):
            for k, v in obj.items():
                walk(k, v)
        elif isinstance(obj, list):
            for v in obj:
                walk(key, v)
        else:
            out.append((key, obj))

    walk("", json.loads(path.read_text()))
    return out


def close_enough(pa: Path, pb: Path) -> bool:
    """Same fields, equal text values, numbers within TOLERANCE (wall-paced runs)."""
    na, nb = _numbers(pa), _numbers(pb)
    if [k for k, _ in na] != [k for k, _ in nb]:
        return False
    for (_, x), (_, y) in zip(na, nb):
        try:
            fx, fy = float(x), float(y)
        except (TypeError, ValueError):
            if x != y:
                return False
            continue
        if abs(fx - fy) > TOLERANCE:
            return False
    return True


def compare(a: Path, b: Path) -> int:
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    only = sorted(str(p) for p in fa ^ fb)
    differ, same = [], 0
    how: dict[str, str] = {}
    for rel in sorted(fa & fb):
        paced, unpaced = WALL_PACED_RUNS.get(rel.parts[0], ((), ()))
        if rel.name in unpaced:
            how[str(rel)] = "skipped (wall-paced run)"
            continue
        if rel.name in paced:
            ok, how[str(rel)] = close_enough(a / rel, b / rel), f"within {TOLERANCE:g}"
        else:
            ok = normalised(a / rel, a / rel.parts[0]) == normalised(b / rel, b / rel.parts[0])
            how[str(rel)] = "bytes"
        if ok:
            same += 1
        else:
            differ.append(str(rel))
    compared = sum(1 for h in how.values() if not h.startswith("skipped"))
    print(f"{compared} files compared: {same} match (wall-clock fields masked), {len(differ)} differ"
          f"{': ' + ', '.join(differ) if differ else ''}; {len(only)} in one folder only"
          f"{': ' + ', '.join(only) if only else ''}")
    for rel, h in how.items():
        print(f"  {'DIFFER' if rel in differ else 'match ' if not h.startswith('skipped') else '      '} {rel} ({h})")
    return 0 if not differ and not only else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    r.add_argument("--only", nargs="*", choices=sorted(RUNS))
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = p.parse_args(argv)
    if args.cmd == "run":
        return run_all(args.out, args.repo.resolve(), args.only)
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())

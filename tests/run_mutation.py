"""Mutation testing, one module at a time against its own test files (a developer's tool, not CI).

    nice -n 10 python tests/run_mutation.py io_atomic          # one module of the table below
    nice -n 10 python tests/run_mutation.py world --keep       # keep the scratch copy to inspect survivors
    nice -n 10 python tests/run_mutation.py durham --only '*_mutmut_*[05]'   # a 1-in-5 sample
    python tests/run_mutation.py --list                        # the modules and their test files

The project (``viper_sim/`` and ``tests/``) is copied into a scratch folder under the system
temp directory, a ``[tool.mutmut]`` section naming the module and its test files is written
into the copy's ``pyproject.toml``, and ``mutmut run`` works there, so the checkout never gets
a ``mutants/`` folder and other people's edits during a run change nothing. The last lines
printed are the counts and the surviving mutants (``mutmut show NAME`` in the kept copy prints
a mutant's diff). See tests/README.md for the scores and the survivors judged equivalent.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

def own(source: str, *tests: str) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """One module of viper_sim/ (``control/pid.py``) against its own test files (``test_x.py`` in tests/)."""
    return (f"viper_sim/{source}",), tuple(f"tests/{t}" for t in tests), ()


# module key -> (source files, their own test files, mutant-name globs or () for every function)
MODULES: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "world": (("viper_sim/pursuit/world.py",), ("tests/test_rules_by_hand.py", "tests/test_world_scenarios.py"), ()),
    "clearing": (("viper_sim/pursuit/clearing.py",),
                 ("tests/test_rules_by_hand.py", "tests/test_world_clearing.py"), ()),
    "visibility": (("viper_sim/pursuit/visibility.py",),
                   ("tests/test_rules_by_hand.py", "tests/test_world_visibility.py"), ()),
    "observation": (("viper_sim/pursuit/observation.py",), ("tests/test_rules_by_hand.py",), ()),
    "durham": (("viper_sim/planners/durham.py",), ("tests/test_durham_rules.py",), ()),
    "sac": (("viper_sim/learning/sac.py",), ("tests/test_learning_maths.py", "tests/test_learning_sac.py"), ()),
    "occupancy": (("viper_sim/maps/occupancy.py",), ("tests/test_rules_by_hand.py",), ()),
    "io_atomic": (("viper_sim/io_atomic.py",), ("tests/test_files_atomic.py",), ()),
    # the resume path only: reading, cleaning and rewriting the record files, and the run loop
    "harness_resume": (
        ("viper_sim/evaluation/harness.py", "viper_sim/evaluation/records.py"),
        ("tests/test_eval_resume.py",),
        tuple(f"viper_sim.evaluation.records.x_{f}__mutmut_*" for f in (
            "row_key", "_parse_row", "read_runs", "_read_runs", "rows_to_csv", "read_traces", "read_summary"))
        + ("viper_sim.evaluation.harness.xǁEvaluationǁrun__mutmut_*",),
    ),

    # --- issue 27: every module of the core packages, each against its own test files ---
    # pursuit
    "graph": own("pursuit/graph.py", "test_graph_by_hand.py", "test_graph_properties.py", "test_world_graph.py",
                 "test_rules_by_hand.py"),
    "pursuit_config": own("pursuit/config.py", "test_adapters_by_hand.py", "test_typed_config_properties.py",
                          "test_world_scenarios.py"),
    "gym_env": own("pursuit/gym_env.py", "test_adapters_by_hand.py", "test_world_adapters.py"),
    "pettingzoo_env": own("pursuit/pettingzoo_env.py", "test_adapters_by_hand.py", "test_world_adapters.py"),
    "spaces": own("pursuit/spaces.py", "test_adapters_by_hand.py", "test_world_adapters.py"),
    "scenarios": own("pursuit/scenarios.py", "test_adapters_by_hand.py", "test_world_scenarios.py"),
    # planners
    "greedy": own("planners/greedy.py", "test_greedy_by_hand.py", "test_planners.py"),
    "search": own("planners/search.py", "test_search_by_hand.py", "test_search_belief.py"),
    "policy_planner": own("planners/policy_planner.py", "test_policy_planner_by_hand.py", "test_policy_loop_breaker.py",
                          "test_policy_recommended.py"),
    "policy_net": own("planners/policy_net.py", "test_policy_net_by_hand.py", "test_policy_net.py"),
    "belief_sight": own("planners/belief_sight.py", "test_belief_sight_by_hand.py", "test_greedy_by_hand.py",
                        "test_search_belief.py"),
    # learning
    "rollout": own("learning/rollout.py", "test_rollout_by_hand.py", "test_policy_loop_breaker.py",
                   "test_learning_trainer.py"),
    "trainer": own("learning/trainer.py", "test_trainer_by_hand.py", "test_learning_trainer.py"),
    "replay": own("learning/replay.py", "test_replay_by_hand.py", "test_learning_sac.py"),
    "expert": own("learning/expert.py", "test_expert_by_hand.py", "test_learning_expert.py"),
    "search_teacher": own("learning/search_teacher.py", "test_expert_by_hand.py", "test_search_teacher.py"),
    "checkpoint": own("learning/checkpoint.py", "test_checkpoint_by_hand.py", "test_learning_sac.py"),
    # missions (the episode loop, which the missions runner used to own, lives in episode/runner.py)
    "runner": own("episode/runner.py", "test_episode_runner_by_hand.py", "test_episode_runner.py",
                  "test_episode_properties.py"),
    "movers": own("missions/movers.py", "test_movers_by_hand.py", "test_conservative_clearing.py"),
    "report": own("missions/report.py", "test_missions_report_by_hand.py", "test_missions_report.py"),
    "evaders": own("missions/evaders.py", "test_evaders_by_hand.py", "test_missions_evaders.py"),
    "spec": own("missions/spec.py", "test_missions_spec_by_hand.py", "test_missions_spec.py"),
    "mission": own("missions/mission.py", "test_mission_by_hand.py", "test_missions_run.py",
                   "test_mission_api_misuse.py"),
    "campaign": own("missions/campaign.py", "test_campaign_by_hand.py", "test_campaign.py"),
    # estimation
    "ekf": own("estimation/ekf.py", "test_ekf_by_hand.py", "test_ekf_properties.py", "test_estimation.py"),
    "flow_sensor": own("estimation/flow_sensor.py", "test_flow_sensor_by_hand.py", "test_sensors.py"),
    "odometry": own("estimation/odometry.py", "test_odometry_by_hand.py", "test_estimation.py"),
    "estimator_source": own("estimation/estimator_source.py", "test_estimator_source_by_hand.py", "test_odometry.py"),
    "attitude_filter": own("estimation/attitude_filter.py", "test_attitude_filter_by_hand.py",
                           "test_attitude_filter.py"),
    # control
    # the flight tests (test_control_flight.py) exercise pid.py too, but take minutes per mutant on 2 shared cores
    "pid": own("control/pid.py", "test_pid_by_hand.py", "test_control_pid_inner.py"),
    "geometric": own("control/geometric.py", "test_geometric_by_hand.py"),
    "mixer": own("control/mixer.py", "test_mixer_by_hand.py", "test_control_pid_inner.py"),
    "waypoints": own("control/waypoints.py", "test_waypoints_by_hand.py"),
    "attitude": own("control/attitude.py", "test_attitude_by_hand.py", "test_control_config.py"),
    "trajectories": own("control/trajectories.py", "test_trajectories_by_hand.py"),
    "tuning": own("control/tuning.py", "test_tuning_by_hand.py"),
    # sim
    "scene": own("sim/scene.py", "test_scene_by_hand.py", "test_sim_scene.py"),
    "multirotor": own("sim/multirotor.py", "test_multirotor_by_hand.py", "test_sim_physics.py"),
    "imu": own("sim/imu.py", "test_sim_sensors_by_hand.py", "test_sensors.py"),
    "rangefinder": own("sim/rangefinder.py", "test_sim_sensors_by_hand.py", "test_sensors.py"),
    "camera": own("sim/camera.py", "test_sim_sensors_by_hand.py", "test_sensors.py"),
    # mavlink
    "vehicle": (tuple(f"viper_sim/mavlink/vehicle/{f}.py" for f in (
                "commands", "offboard", "geofence", "state", "parameters", "telemetry", "mission", "fleet",
                "sim_vehicle")),
                ("tests/test_vehicle_by_hand.py", "tests/test_mavlink_vehicle.py"), ()),
    "link": own("mavlink/link.py", "test_link_by_hand.py", "test_mavlink_safety.py"),
    "safety": own("mavlink/safety.py", "test_safety_by_hand.py", "test_safety_properties.py", "test_mavlink_safety.py"),
    "handoff": own("mavlink/handoff.py", "test_handoff_by_hand.py", "test_mavlink_handoff.py"),
    "arena": own("mavlink/arena.py", "test_arena_by_hand.py", "test_mavlink_safety.py", "test_mavlink_align.py"),
    "arena_frame": own("sim/arena_frame.py", "test_arena_by_hand.py", "test_flight_stack.py"),
    "frames": own("mavlink/frames.py", "test_frames_by_hand.py", "test_mavlink_safety.py", "test_hil_sensors.py"),
    "px4_bridge": own("mavlink/px4_bridge.py", "test_hil_bridges_by_hand.py", "test_hil_px4.py"),
    "ardupilot_bridge": own("mavlink/ardupilot_bridge.py", "test_hil_bridges_by_hand.py", "test_hil_ardupilot.py"),
    "hil_sensors": own("mavlink/hil_sensors.py", "test_hil_by_hand.py", "test_hil_sensors.py"),
    "hil_motors": own("mavlink/hil_motors.py", "test_hil_by_hand.py", "test_hil_sensors.py"),
    "crazyflie_export": own("mavlink/crazyflie_export.py", "test_crazyflie_export_by_hand.py",
                            "test_export_properties.py", "test_mavlink_export.py"),
    # maps, configs, command lines
    "dungeon": own("maps/dungeon.py", "test_dungeon_by_hand.py", "test_maps_dungeon.py"),
    "maps_io": own("maps/io.py", "test_maps_io_by_hand.py", "test_maps_io.py"),
    "validate": own("maps/validate.py", "test_maps_validate_by_hand.py", "test_maps_dungeon.py"),
    "typed_config": own("typed_config.py", "test_typed_config.py", "test_typed_config_properties.py",
                        "test_typed_config_by_hand.py"),
    "cli_args": own("cli_args.py", "test_cli_args_by_hand.py"),
}


# Modules over about 400 mutants run a one-in-five sample unless --all is given (issue 27 allows at least one in
# five, named in the table): mutant names ending in 0 or 5. mutmut 3 makes about 1.4 to 1.8 mutants per source line
# here (world.py: 623 lines, 1101 mutants; durham.py: 264 lines, 426), so these are the modules over 250 lines,
# and pid.py (212 lines but 523 mutants: its gain folding is dense arithmetic).
ONE_IN_FIVE = "*_mutmut_*[05]"
SAMPLED: dict[str, str] = {key: ONE_IN_FIVE for key in (
    "world", "graph", "search", "policy_net", "rollout", "trainer", "report", "spec", "mission", "movers",
    "flow_sensor", "odometry", "tuning", "scene", "multirotor", "vehicle", "handoff", "px4_bridge",
    "ardupilot_bridge", "hil_sensors", "dungeon", "maps_io", "typed_config", "durham", "pid", "safety", "campaign",
    "frames")}


# Tests left out of a module's mutation runs, by pytest node id: Ray's local cluster does not start in mutmut's
# forked children (measured in the fifth session: the Ray test crashed or hung for 11 minutes per mutant), so a
# mutant that only Ray workers would show is not counted as caught there. The test still runs in CI.
RAY_TEST = "tests/test_learning_trainer.py::test_ray_workers_play_the_same_episodes_as_in_process"
DESELECT: dict[str, tuple[str, ...]] = {"rollout": (RAY_TEST,), "trainer": (RAY_TEST,)}


# Data the package reads from beside itself (gain files, airframes, mission files, configs, shipped policies):
# copied into the scratch folder and, through mutmut's also_copy, into its mutants/ tree where the tests run.
DATA_DIRS = ("controllers", "assets", "missions", "configs", "policies")


def mutmut_section(sources: tuple[str, ...], tests: tuple[str, ...], deselect: tuple[str, ...] = ()) -> str:
    quoted = ", ".join(f'"{t}"' for t in tests)
    left_out = "".join(f', "--deselect", "{t}"' for t in deselect)
    mutate = ", ".join(f'"{s}"' for s in sources)
    data = ", ".join(f'"{d}"' for d in DATA_DIRS if (ROOT / d).is_dir())
    return (
        "\n[tool.mutmut]\n"
        'source_paths = ["viper_sim"]\n'
        f"also_copy = [{data}]\n"
        f"only_mutate = [{mutate}]\n"
        f"pytest_add_cli_args_test_selection = [{quoted}]\n"
        f'pytest_add_cli_args = ["-p", "no:cacheprovider", "-p", "no:xdist", "-x"{left_out}]\n'
    )


def single_process(addopts_line: str) -> str:
    """The ``addopts = "..."`` line without pytest-xdist's options (``-n 2``, ``--dist loadfile``, ...).

    mutmut runs the tests in its own process and forks one child per mutant; xdist workers would
    run them elsewhere, on code mutmut does not switch. ``-p no:xdist`` (below) makes sure.
    """
    m = re.fullmatch(r'(addopts\s*=\s*)"(.*)"\s*', addopts_line)
    if m is None:
        return addopts_line  # not the one-string form; -p no:xdist still keeps mutmut in one process
    kept, tokens = [], iter(shlex.split(m.group(2)))
    for tok in tokens:
        if tok in ("-n", "--numprocesses", "--maxprocesses", "--dist"):
            next(tokens, None)  # and its value
        elif not re.match(r"(-n\S|--(numprocesses|maxprocesses|dist)=)", tok):
            kept.append(tok)
    return f'{m.group(1)}"{shlex.join(kept)}"'


def prepare(scratch: Path, sources: tuple[str, ...], tests: tuple[str, ...], deselect: tuple[str, ...] = ()) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "mutants", ".hypothesis")
    shutil.copytree(ROOT / "viper_sim", scratch / "viper_sim", ignore=ignore)
    shutil.copytree(ROOT / "tests", scratch / "tests", ignore=ignore)
    for d in DATA_DIRS:
        if (ROOT / d).is_dir():
            shutil.copytree(ROOT / d, scratch / d, ignore=ignore)
    # Hypothesis in the copy draws the same examples as CI but does not shrink a failure: a mutant that a
    # property kills is killed by the first failing example, and shrinking it took a minute per mutant here.
    conftest = scratch / "tests" / "conftest.py"
    load = 'settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))'
    text = conftest.read_text()
    if load in text:
        conftest.write_text(text.replace(load, 'from hypothesis import Phase  # noqa: E402\n'
                                         'settings.register_profile("mutation", derandomize=True, '
                                         'phases=[Phase.explicit, Phase.reuse, Phase.generate])\n' + load, 1))
    text = (ROOT / "pyproject.toml").read_text()
    text = re.sub(r"\n\[tool\.mutmut\][^\[]*", "\n", text)  # ours replaces any section already there
    text = re.sub(r"(?m)^(addopts\s*=.*)$", lambda m: single_process(m.group(1)), text)
    (scratch / "pyproject.toml").write_text(text + mutmut_section(sources, tests, deselect))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", nargs="?", choices=sorted(MODULES), help="which module to mutate")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copy (its path is printed)")
    ap.add_argument("--list", action="store_true", help="list the modules and their test files")
    ap.add_argument("--max-children", type=int, default=2, help="mutants tested in parallel (default 2)")
    ap.add_argument("--only", action="append", default=[], metavar="GLOB",
                    help="test only mutants whose names match (repeatable), e.g. a sample: --only '*_mutmut_*[05]'")
    ap.add_argument("--all", action="store_true", help="every mutant of a module that is sampled by default")
    ap.add_argument("--tests", nargs="+", metavar="FILE",
                    help="run against these test files instead of the module's own (a quicker subset: say so "
                         "in the table)")
    args = ap.parse_args(argv)
    if args.list or args.module is None:
        for key, (sources, tests, names) in MODULES.items():
            note = f"  ({len(names)} function globs)" if names else ""
            if key in SAMPLED:
                note += f"  (sampled: --only '{SAMPLED[key]}' unless --all)"
            for t in DESELECT.get(key, ()):
                note += f"  (without {t.split('::')[-1]})"
            print(f"{key:15s} {' '.join(sources):40s} {' '.join(tests)}{note}")
        return 0
    sources, tests, names = MODULES[args.module]
    if args.tests:
        tests = tuple(args.tests)
    if args.only and names:
        ap.error(f"--only samples a whole module; {args.module} already runs a selection of functions")
    if not names and not args.only and not args.all and args.module in SAMPLED:
        args.only = [SAMPLED[args.module]]
        print(f"{args.module}: a one-in-five sample ({SAMPLED[args.module]}); --all for every mutant")
    names = names or tuple(args.only)
    scratch = Path(tempfile.mkdtemp(prefix=f"viper-mutmut-{args.module}-"))
    try:
        prepare(scratch, sources, tests, DESELECT.get(args.module, ()))
        cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.max_children), *names]
        # LP_NUM_THREADS=0: Mesa's llvmpipe renders in the calling thread. Its worker threads do not survive
        # mutmut's fork, so a child that renders after the parent did waits on them for ever (measured: every
        # camera test "timed out", none was a kill).
        env = {**os.environ, "HYPOTHESIS_PROFILE": "mutation", "LP_NUM_THREADS": "0"}
        run = subprocess.run(cmd, cwd=scratch, env=env)
        res = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=scratch,
                             capture_output=True, text=True)
        statuses: dict[str, int] = {}
        survivors = []
        for line in res.stdout.splitlines():
            if ":" not in line:
                continue
            name, status = (s.strip() for s in line.rsplit(":", 1))
            if names and not any(fnmatch.fnmatch(name, pattern) for pattern in names):
                continue  # a function outside the selection (mutmut lists every mutant of the file)
            statuses[status] = statuses.get(status, 0) + 1
            if status == "survived":
                survivors.append(name)
        total = sum(statuses.values())
        killed = statuses.get("killed", 0) + statuses.get("timeout", 0)
        print("\n".join(f"survived: {s}" for s in survivors))
        print(f"statuses: {dict(sorted(statuses.items()))}")
        print(f"{args.module}: {killed}/{total} killed")
        if args.keep:
            print(f"scratch copy kept: {scratch}  (cd there; python -m mutmut show NAME)")
        return run.returncode
    finally:
        if not args.keep:
            shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

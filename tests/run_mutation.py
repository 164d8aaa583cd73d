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
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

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
}


def mutmut_section(sources: tuple[str, ...], tests: tuple[str, ...]) -> str:
    quoted = ", ".join(f'"{t}"' for t in tests)
    mutate = ", ".join(f'"{s}"' for s in sources)
    return (
        "\n[tool.mutmut]\n"
        'source_paths = ["viper_sim"]\n'
        f"only_mutate = [{mutate}]\n"
        f"pytest_add_cli_args_test_selection = [{quoted}]\n"
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-p", "no:xdist", "-x"]\n'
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


def prepare(scratch: Path, sources: tuple[str, ...], tests: tuple[str, ...]) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "mutants", ".hypothesis")
    shutil.copytree(ROOT / "viper_sim", scratch / "viper_sim", ignore=ignore)
    shutil.copytree(ROOT / "tests", scratch / "tests", ignore=ignore)
    text = (ROOT / "pyproject.toml").read_text()
    text = re.sub(r"\n\[tool\.mutmut\][^\[]*", "\n", text)  # ours replaces any section already there
    text = re.sub(r"(?m)^(addopts\s*=.*)$", lambda m: single_process(m.group(1)), text)
    (scratch / "pyproject.toml").write_text(text + mutmut_section(sources, tests))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", nargs="?", choices=sorted(MODULES), help="which module to mutate")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copy (its path is printed)")
    ap.add_argument("--list", action="store_true", help="list the modules and their test files")
    ap.add_argument("--max-children", type=int, default=2, help="mutants tested in parallel (default 2)")
    ap.add_argument("--only", action="append", default=[], metavar="GLOB",
                    help="test only mutants whose names match (repeatable), e.g. a sample: --only '*_mutmut_*[05]'")
    args = ap.parse_args(argv)
    if args.list or args.module is None:
        for key, (sources, tests, names) in MODULES.items():
            note = f"  ({len(names)} function globs)" if names else ""
            print(f"{key:15s} {' '.join(sources):40s} {' '.join(tests)}{note}")
        return 0
    sources, tests, names = MODULES[args.module]
    if args.only and names:
        ap.error(f"--only samples a whole module; {args.module} already runs a selection of functions")
    names = names or tuple(args.only)
    scratch = Path(tempfile.mkdtemp(prefix=f"viper-mutmut-{args.module}-"))
    try:
        prepare(scratch, sources, tests)
        cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.max_children), *names]
        run = subprocess.run(cmd, cwd=scratch)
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

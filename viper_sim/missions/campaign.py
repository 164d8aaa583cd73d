"""Mission campaigns: one mission file, every combination of some varied keys x many seeds.

``viper-sim campaign MISSION.yaml --seeds 0:50 --vary flight.fidelity=ideal,mujoco+flow --out DIR``
runs each (combination, seed) as an ordinary mission (``Mission.from_file(...).run``) into
its own report folder, in local worker processes or on a Ray cluster, and sums the reports
up into a table per combination, an outcome plot and the sim-to-real gap.

Files in ``DIR``:

- ``campaign_plan.json``: the mission file (path and SHA-256), ``--set`` overrides, the
  varied keys and their values, the seeds and the keys each seed is written to. A resumed
  campaign must have the same plan.
- ``runs/cNN/seed-SSSS/``: one mission report folder per run; combination NN is the
  NN-th of the product of the varied values, in the order given.
- ``campaign_table.txt``, ``campaign_outcomes.png`` and, written last, ``campaign.json``
  (the table, the gap, one record per run) for scripts.

Resuming: a run whose report holds a complete ``summary.json`` (the mission report writes
it last, atomically) is finished and never run again; any other run folder (a run killed
mid-way, or cut off by Ctrl-C) is torn, removed and run again. Local workers die with the
campaign (Linux: ``PR_SET_PDEATHSIG``), so a ``kill -9`` of the campaign leaves no run
going on behind the next one's back; ``campaign.lock`` refuses a second campaign on the
same folder while the first is alive.

Each run's seed is written to ``seed_keys`` (default: the mission's ``seed``: start
positions, sensor noise, evaders; add ``map.seed`` for a new map per seed). Campaign runs
default to ``outputs.gif_2d`` and ``outputs.video_3d`` off (``--set`` turns them back on).

Metrics: success with a 95 % Wilson interval; a run's trajectory length the paper's way
(a run that did not truly succeed counts as the length budget); false clearance as in
the mission report (cells believed cleared that truly are not). The sim-to-real gap
compares every combination with its ``flight.fidelity: ideal`` twin (same other values)
on the same seeds; the clearing comparison does the same for ``sensing.clearing``
against ``nominal``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.io_atomic import make_dirs, write_bytes_atomic, write_json_atomic, write_text_atomic

PLAN = "campaign_plan.json"
RESULT = "campaign.json"
TABLE = "campaign_table.txt"
PLOT = "campaign_outcomes.png"
LOCK = "campaign.lock"
RUNS = "runs"
SUMMARY = "summary.json"  # the mission report's (missions.report.SUMMARY)
# campaign runs skip the mission's GIFs unless --set asks for them (rendering is a fifth of a flown run)
RUN_DEFAULTS = {"outputs.gif_2d": False, "outputs.video_3d": False}
TIMING_FIELDS = ("mean_decision_s", "mean_wall_s", "wall_s_total")
Z95 = 1.959963984540054


# ----------------------------------------------------------------------------- the plan


def parse_seeds(text: str) -> list[int]:
    """``0:50`` (0..49), ``7`` or ``0,3,9``."""
    t = str(text).strip()
    try:
        if ":" in t:
            a, b = t.split(":", 1)
            seeds = list(range(int(a), int(b)))
        else:
            seeds = [int(x) for x in t.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"seeds {text!r}: expected START:STOP (0:50), one seed (7) or a list (0,3,9).") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds {text!r}: expected at least one seed, none negative, none twice.")
    return seeds


def parse_vary(text: str) -> tuple[str, list]:
    """``KEY=v1,v2,...``: each value read as ``--set`` reads one."""
    from viper_sim.missions.spec import parse_option_value

    key, sep, raw = str(text).partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip():
        raise ConfigError(f"vary {text!r}: expected KEY=V1,V2,..., e.g. flight.fidelity=ideal,mujoco.")
    values = [parse_option_value(v, f"vary {key}") for v in raw.split(",")]
    if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
        raise ConfigError(f"vary {text!r}: a value is given twice.")
    return key, values


@dataclass
class CampaignPlan:
    mission: str  # absolute path of the mission file
    seeds: list[int]
    vary: list[tuple[str, list]] = field(default_factory=list)
    sets: dict = field(default_factory=dict)
    seed_keys: tuple[str, ...] = ("seed",)
    mission_sha256: str = ""
    # listed combinations (a campaign file's ``combinations``), each crossed with the product of ``vary``
    listed: list[dict] = field(default_factory=list)

    @classmethod
    def build(cls, mission: str | os.PathLike, seeds: list[int], vary=(), sets=None, seed_keys=("seed",),
              listed=()):
        path = Path(mission)
        if not path.is_file():
            raise ConfigError(f"campaign: mission file {str(mission)!r} does not exist.")
        seeds = [int(x) for x in seeds]
        if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
            raise ConfigError(f"campaign: seeds {seeds[:10]}: expected at least one, none negative, none twice.")
        keys = [k for k, _ in vary]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"campaign: the varied keys name one twice ({', '.join(keys)}).")
        listed = [dict(c) for c in listed]
        both = set(keys) & {k for c in listed for k in c}
        if both:
            raise ConfigError(f"campaign: {', '.join(sorted(both))} is both in the listed combinations and varied.")
        clash = (set(keys) | set(sets or {}) | {k for c in listed for k in c}) & set(seed_keys)
        if clash:
            raise ConfigError(f"campaign: {', '.join(sorted(clash))} takes the run's seed; it cannot be varied or set.")
        sha = hashlib.sha256(path.read_bytes()).hexdigest()
        return cls(str(path.resolve()), list(seeds), [(k, list(v)) for k, v in vary], dict(sets or {}),
                   tuple(seed_keys), sha, listed)

    def combinations(self) -> list[dict]:
        """The listed combinations (or one empty one), each crossed with every combination of the varied
        values, the first key varying slowest."""
        keys = [k for k, _ in self.vary]
        product = [dict(zip(keys, vals)) for vals in itertools.product(*[v for _, v in self.vary])]
        return [{**base, **v} for base in (self.listed or [{}]) for v in product]

    def overrides(self, combo: dict, seed: int) -> dict:
        return {**RUN_DEFAULTS, **self.sets, **combo, **{k: int(seed) for k in self.seed_keys}}

    def to_dict(self) -> dict:
        return {"mission": self.mission, "mission_sha256": self.mission_sha256, "seeds": self.seeds,
                "listed": self.listed, "vary": [[k, v] for k, v in self.vary], "sets": self.sets,
                "seed_keys": list(self.seed_keys)}

    @classmethod
    def from_dict(cls, d: dict) -> "CampaignPlan":
        return cls(d["mission"], [int(s) for s in d["seeds"]], [(k, list(v)) for k, v in d["vary"]], dict(d["sets"]),
                   tuple(d["seed_keys"]), d.get("mission_sha256", ""), [dict(c) for c in d.get("listed", [])])


def read_campaign_file(path: str | os.PathLike) -> dict | None:
    """A campaign file (a YAML whose top level is ``campaign:``) as CampaignPlan.build keywords, or None
    for a mission file. Keys: ``mission`` (relative to the campaign file), ``seeds`` (``0:20``, a list
    or one seed), ``combinations`` (a list of {key: value}), ``vary`` ({key: [values]}), ``set``
    ({key: value}), ``seed_keys`` (a list), ``workers``."""
    from viper_sim.typed_config import read_yaml_mapping

    path = Path(path)
    data = read_yaml_mapping(path, "campaign or mission")
    if "campaign" not in data:
        return None
    c = data["campaign"]
    known = {"mission", "seeds", "combinations", "vary", "set", "seed_keys", "workers"}
    if not isinstance(c, dict) or set(c) - known or "mission" not in c:
        extra = sorted(set(c) - known) if isinstance(c, dict) else []
        raise ConfigError(f"{path.name}: campaign must be a mapping with mission and any of seeds, combinations, "
                          f"vary, set, seed_keys, workers" + (f"; unknown: {', '.join(extra)}" if extra else "") + ".")
    seeds = c.get("seeds", "0:10")
    combos = c.get("combinations", [])
    vary = c.get("vary", {})
    if not (isinstance(combos, list) and all(isinstance(x, dict) for x in combos)):
        raise ConfigError(f"{path.name}: campaign.combinations must be a list of {{key: value}} mappings.")
    if not (isinstance(vary, dict) and all(isinstance(v, list) and v for v in vary.values())):
        raise ConfigError(f"{path.name}: campaign.vary must map each key to a non-empty list of values.")
    workers = c.get("workers", 1)
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"{path.name}: campaign.workers = {workers!r}; expected an integer >= 1.")
    mission = Path(str(c["mission"]))
    return {"mission": mission if mission.is_absolute() else path.resolve().parent / mission,
            "seeds": parse_seeds(",".join(str(x) for x in seeds) if isinstance(seeds, list) else str(seeds)),
            "listed": combos, "vary": list(vary.items()), "sets": dict(c.get("set", {})),
            "seed_keys": tuple(c.get("seed_keys", ("seed",))), "workers": workers}


def combo_label(combo: dict) -> str:
    return " ".join(f"{k}={_fmt_value(v)}" for k, v in combo.items()) or "(the mission as written)"


def _fmt_value(v) -> str:
    return "null" if v is None else str(v).lower() if isinstance(v, bool) else str(v)


def _field(spec, key: str):
    value = spec
    for part in key.split("."):
        value = getattr(value, part)
    return value


def run_folder(out: Path, combo_index: int, seed: int) -> Path:
    return Path(out) / RUNS / f"c{combo_index:02d}" / f"seed-{seed:04d}"


def check_plan(plan: CampaignPlan) -> list[dict]:
    """Every combination loaded and checked (files, planner, cross-field rules) before anything runs;
    returns per combination what the table needs: its label and its length budget."""
    from viper_sim.missions.spec import check_mission, load_mission
    from viper_sim.pursuit.config import default_max_length

    path = Path(plan.mission)
    infos = []
    for i, combo in enumerate(plan.combinations()):
        try:
            spec = load_mission(path, plan.overrides(combo, plan.seeds[0]))
            checked = check_mission(spec, path.parent, path.name)
        except ConfigError as exc:
            raise ConfigError(f"campaign combination {i} ({combo_label(combo)}): {exc}") from None
        budget = spec.limits.max_length_m if spec.limits.max_length_m is not None else default_max_length(checked.occ)
        # labelled with the values as the mission took them (YAML's off, read as false, set noise: 'off')
        label = combo_label({k: _field(spec, k) for k in combo})
        infos.append({"index": i, "values": combo, "label": label, "fidelity": spec.flight.fidelity,
                      "length_budget_m": float(budget)})
    return infos


# ----------------------------------------------------------------------------- one run (in a worker)


def _die_with_parent() -> None:
    """A local worker is killed with its campaign (Linux), so no orphan run writes behind a resumed one."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def run_campaign_task(task: dict) -> dict:
    """One mission run. Local: the report is written in place. Shipped (Ray): written into a temporary
    folder on the worker and returned as bytes, the driver writes it (the cluster needs the mission file
    at the same path, but no shared output folder)."""
    import multiprocessing

    from viper_sim.missions.mission import Mission

    if task.get("local") and multiprocessing.parent_process() is not None:
        _die_with_parent()
    t0 = time.perf_counter()
    mission = Mission.from_file(task["mission"], task["overrides"])
    if not task.get("ship"):
        _stop_if_interrupted(mission.run(out=task["folder"], progress=False))
        return {"combo": task["combo"], "seed": task["seed"], "wall_s": time.perf_counter() - t0}
    tmp = Path(tempfile.mkdtemp(prefix="viper-campaign-"))
    try:
        _stop_if_interrupted(mission.run(out=tmp, progress=False))
        files = {str(p.relative_to(tmp)): p.read_bytes() for p in sorted(tmp.rglob("*")) if p.is_file()}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"combo": task["combo"], "seed": task["seed"], "wall_s": time.perf_counter() - t0, "files": files}


def _stop_if_interrupted(result) -> None:
    """A mission turns Ctrl-C into a partial report (a torn run, rerun on resume); the campaign stops too."""
    if result.summary.get("end") == "interrupted":
        raise KeyboardInterrupt


def _write_shipped(folder: Path, files: dict) -> None:
    """A shipped report written into its run folder, summary.json last (so it is complete or torn)."""
    make_dirs(folder)
    for name, data in files.items():
        if name != SUMMARY:
            make_dirs((folder / name).parent)
            write_bytes_atomic(folder / name, data)
    if SUMMARY in files:
        write_bytes_atomic(folder / SUMMARY, files[SUMMARY])


# ----------------------------------------------------------------------------- state of the runs


def finished_summary(folder: Path) -> dict | None:
    """The run's summary when the run finished (complete summary.json), else None."""
    p = Path(folder) / SUMMARY
    if not p.is_file():
        return None
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return s if isinstance(s, dict) and s.get("complete") and "true_success" in s else None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_lock(out: Path) -> Path:
    lock = out / LOCK
    try:
        pid = int(json.loads(lock.read_text())["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        pid = None
    if pid is not None and pid != os.getpid() and _pid_alive(pid):
        raise ConfigError(f"{out}: another campaign (pid {pid}) is running in this folder; wait for it or stop it.")
    write_json_atomic(lock, {"pid": os.getpid()})
    return lock


# ----------------------------------------------------------------------------- statistics


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    # exact ends: 0 successes give a lower bound of 0 and n give an upper bound of 1 (not rounding's 1e-17)
    return (0.0 if k == 0 else max(0.0, centre - half), 1.0 if k == n else min(1.0, centre + half))


def run_record(summary: dict, combo: int, seed: int, folder: str, budget: float) -> dict:
    """What the table needs of one mission summary."""
    drift = summary.get("drift") or {}
    t = summary.get("timing_s") or {}
    steps = int(summary["steps"])
    bound = summary.get("k_sigma_bound_failures")
    return {
        "combo": combo, "seed": seed, "folder": folder,
        "success": bool(summary["success"]), "true_success": bool(summary["true_success"]), "end": summary["end"],
        "believed_cleared_rate": float(summary["believed_cleared_rate"]),
        "true_cleared_rate": float(summary["true_cleared_rate"]),
        "false_clearance_steps": len(summary.get("false_clearance_steps") or []),
        "final_position_error_m": drift.get("final_error_m_mean"),
        "trajectory_length_m": float(summary["trajectory_length_m"]),
        # the paper's convention: a run that did not (truly) succeed counts as the length budget
        "length_counted_m": float(summary["trajectory_length_m"]) if summary["true_success"] else budget,
        "steps": steps,
        "decision_s": float(t.get("planning", 0.0)) / max(steps, 1),
        "wall_s": float(t.get("total", 0.0)),
        "bound_failure_agent_steps": None if not bound else int(bound["agent_steps"]),
        "agent_steps": None if not bound else int(bound["of_agent_steps"]),
    }


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def combination_stats(records: list[dict], info: dict, expected: int) -> dict:
    n = len(records)
    k_true = sum(r["true_success"] for r in records)
    k_bel = sum(r["success"] for r in records)
    lo, hi = wilson_interval(k_true, n)
    bound = [r for r in records if r["agent_steps"]]
    return {
        "index": info["index"], "label": info["label"], "values": info["values"], "fidelity": info["fidelity"],
        "runs": n, "runs_expected": expected,
        "true_successes": k_true, "true_success_rate": k_true / n if n else None,
        "true_success_ci95": [lo, hi] if n else None,
        "believed_successes": k_bel, "believed_success_rate": k_bel / n if n else None,
        "believed_not_true": sum(r["success"] and not r["true_success"] for r in records),
        "mean_true_cleared_rate": _mean(r["true_cleared_rate"] for r in records),
        "mean_believed_cleared_rate": _mean(r["believed_cleared_rate"] for r in records),
        "runs_with_false_clearance": sum(r["false_clearance_steps"] > 0 for r in records),
        "false_clearance_share": (sum(r["false_clearance_steps"] > 0 for r in records) / n) if n else None,
        "mean_false_clearance_steps": _mean(r["false_clearance_steps"] for r in records),
        "mean_final_position_error_m": _mean(r["final_position_error_m"] for r in records),
        "length_budget_m": info["length_budget_m"],
        "mean_length_m": _mean(r["length_counted_m"] for r in records),  # the paper's way
        "mean_length_reached_m": _mean(r["trajectory_length_m"] for r in records),
        "mean_steps": _mean(r["steps"] for r in records),
        "k_sigma_bound_failure_share": (sum(r["bound_failure_agent_steps"] for r in bound)
                                        / sum(r["agent_steps"] for r in bound)) if bound else None,
        "ends": {e: sum(r["end"] == e for r in records) for e in sorted({r["end"] for r in records})},
        "mean_decision_s": _mean(r["decision_s"] for r in records),
        "mean_wall_s": _mean(r["wall_s"] for r in records),
        "wall_s_total": float(sum(r["wall_s"] for r in records)),
    }


def paired_comparison(combos: list[dict], records: list[dict], key: str, baseline) -> list[dict]:
    """Every combination against its twin with ``key`` = ``baseline`` (all other varied values equal),
    on the seeds both ran: the drop in true success and the seeds whose outcome differs."""
    by = {}
    for r in records:
        by.setdefault(r["combo"], {})[r["seed"]] = r
    out = []
    for c in combos:
        if key not in c["values"] or c["values"][key] == baseline:
            continue
        twin_values = {**c["values"], key: baseline}
        twin = next((b for b in combos if b["values"] == twin_values), None)
        if twin is None:
            continue
        a, b = by.get(twin["index"], {}), by.get(c["index"], {})
        seeds = sorted(set(a) & set(b))
        if not seeds:
            continue
        lost = [s for s in seeds if a[s]["true_success"] and not b[s]["true_success"]]
        gained = [s for s in seeds if b[s]["true_success"] and not a[s]["true_success"]]
        base_rate = sum(a[s]["true_success"] for s in seeds) / len(seeds)
        rate = sum(b[s]["true_success"] for s in seeds) / len(seeds)
        la = float(np.mean([a[s]["length_counted_m"] for s in seeds]))
        lb = float(np.mean([b[s]["length_counted_m"] for s in seeds]))
        out.append({
            "key": key, "baseline": twin["label"], "combination": c["label"], "seeds": len(seeds),
            "baseline_true_success_rate": base_rate, "true_success_rate": rate,
            "true_success_drop": base_rate - rate,
            "seeds_lost": lost, "seeds_gained": gained,
            "seeds_outcome_differs": len(lost) + len(gained),
            "mean_length_change_m": lb - la,
            "mean_length_change_pct": 100 * (lb - la) / la if la > 0 else None,
            "mean_steps_change": float(np.mean([b[s]["steps"] - a[s]["steps"] for s in seeds])),
            "false_clearance_share": sum(b[s]["false_clearance_steps"] > 0 for s in seeds) / len(seeds),
            "baseline_false_clearance_share": sum(a[s]["false_clearance_steps"] > 0 for s in seeds) / len(seeds),
        })
    return out


def collect(out: Path, infos: list[dict] | None = None) -> dict:
    """The campaign's result from its plan and the run folders as they are (finished runs only);
    ``infos``: ``check_plan``'s answer when the caller has it."""
    out = Path(out)
    plan = read_plan(out)
    infos = check_plan(plan) if infos is None else infos
    records = []
    for info in infos:
        for seed in plan.seeds:
            folder = run_folder(out, info["index"], seed)
            s = finished_summary(folder)
            if s is not None:
                records.append(run_record(s, info["index"], seed, str(folder.relative_to(out)),
                                          info["length_budget_m"]))
    combos = [combination_stats([r for r in records if r["combo"] == i["index"]], i, len(plan.seeds)) for i in infos]
    total = len(infos) * len(plan.seeds)
    return {
        "plan": plan.to_dict(),
        "complete": len(records) == total, "runs_done": len(records), "runs_total": total,
        "combinations": combos,
        "sim_to_real_gap": paired_comparison(combos, records, "flight.fidelity", "ideal"),
        "clearing_comparison": paired_comparison(combos, records, "sensing.clearing", "nominal"),
        "runs": records,
    }


def table_without_timing(result: dict) -> list[dict]:
    """The per-combination table minus wall and decision times: what two runs of one campaign share."""
    return [{k: v for k, v in c.items() if k not in TIMING_FIELDS} for c in result["combinations"]]


# ----------------------------------------------------------------------------- text and plot


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _num(x, fmt=".1f") -> str:
    return "-" if x is None else format(x, fmt)


def format_campaign(result: dict) -> str:
    plan = result["plan"]
    lines = [f"campaign of {Path(plan['mission']).name}: {len(result['combinations'])} combination(s) x "
             f"{len(plan['seeds'])} seed(s) ({result['runs_done']}/{result['runs_total']} runs done)"]
    gap = result["sim_to_real_gap"]
    if gap:
        lines.append("sim-to-real gap (true success, paired by seed):")
        for g in gap:
            lines.append(f"  {g['combination']}: {_pct(g['true_success_rate'])} % vs "
                         f"{_pct(g['baseline_true_success_rate'])} % ideal = drop {_pct(g['true_success_drop'])} "
                         f"points; outcome differs on "
                         f"{g['seeds_outcome_differs']}/{g['seeds']} seeds (lost {len(g['seeds_lost'])}, gained "
                         f"{len(g['seeds_gained'])})")
    elif any("flight.fidelity" in c["values"] for c in result["combinations"]):
        lines.append("sim-to-real gap: no ideal twin with finished runs yet")
    else:
        lines.append("sim-to-real gap: vary flight.fidelity (with ideal) to measure it")
    head = (f"{'#':>3} {'true success % [95% CI]':>24} {'believed %':>10} {'cleared % true/bel':>18} "
            f"{'false-clear runs %':>18} {'FC steps':>8} {'pos err m':>9} {'length m':>9} {'steps':>6} "
            f"{'decide s':>8} {'wall s':>7}  combination")
    lines.append(head)
    for c in result["combinations"]:
        ci = c["true_success_ci95"]
        succ = "-" if c["runs"] == 0 else f"{_pct(c['true_success_rate'])} [{_pct(ci[0])}, {_pct(ci[1])}]"
        cleared = f"{_pct(c['mean_true_cleared_rate'])}/{_pct(c['mean_believed_cleared_rate'])}"
        lines.append(f"{c['index']:>3} {succ:>24} {_pct(c['believed_success_rate']):>10} {cleared:>18} "
                     f"{_pct(c['false_clearance_share']):>18} {_num(c['mean_false_clearance_steps']):>8} "
                     f"{_num(c['mean_final_position_error_m'], '.3f'):>9} {_num(c['mean_length_m']):>9} "
                     f"{_num(c['mean_steps']):>6} {_num(c['mean_decision_s'], '.3f'):>8} "
                     f"{_num(c['mean_wall_s']):>7}  {c['label']} ({c['runs']}/{c['runs_expected']} runs)")
    lines.append("length: the paper's way (a run that did not truly succeed counts as the budget); pos err: final "
                 "estimate error, arena metres, mean over agents; decide s: planning per step")
    bound = [c for c in result["combinations"] if c["k_sigma_bound_failure_share"] is not None]
    for c in bound:
        lines.append(f"k-sigma bound failed at {_pct(c['k_sigma_bound_failure_share'])} % of agent-steps: "
                     f"{c['label']}")
    for g in result["clearing_comparison"]:
        lines.append(f"clearing: {g['combination']} vs nominal on {g['seeds']} seeds: false-clearance runs "
                     f"{_pct(g['false_clearance_share'])} % vs {_pct(g['baseline_false_clearance_share'])} %, true "
                     f"success {_pct(g['true_success_rate'])} % vs {_pct(g['baseline_true_success_rate'])} %, length "
                     f"{_num(g['mean_length_change_pct'], '+.1f')} %, steps {_num(g['mean_steps_change'], '+.1f')}")
    if not result["complete"]:
        lines.append(f"(incomplete: {result['runs_done']} of {result['runs_total']} runs; rerun the same command "
                     "to resume)")
    return "\n".join(lines)


OUTCOMES = [("true success", "#2a9d8f"), ("believed only", "#e9c46a"), ("length", "#e76f51"),
            ("steps", "#f4a261"), ("crash", "#9b2226"), ("other", "#8d99ae")]


def _outcome(r: dict) -> str:
    if r["true_success"]:
        return "true success"
    if r["success"]:
        return "believed only"
    return r["end"] if r["end"] in ("length", "steps", "crash") else "other"


def plot_outcomes(result: dict, path: Path) -> None:
    """Per combination: the share of runs by outcome (stacked), and the true cleared rate of each run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from viper_sim.io_atomic import atomic_path

    combos = result["combinations"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 0.6 * len(combos) + 2.2), sharey=True,
                                 gridspec_kw={"width_ratios": [3, 2]})
    ys = np.arange(len(combos))
    left = np.zeros(len(combos))
    for name, colour in OUTCOMES:
        share = np.array([sum(_outcome(r) == name for r in result["runs"] if r["combo"] == c["index"])
                          / max(c["runs"], 1) for c in combos])
        ax.barh(ys, share, left=left, color=colour, label=name)
        left += share
    ax.set_yticks(ys, [f"{c['index']}: {c['label']}" for c in combos], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of runs")
    ax.legend(fontsize=7, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    for c, y in zip(combos, ys):
        vals = [r["true_cleared_rate"] for r in result["runs"] if r["combo"] == c["index"]]
        bx.scatter(vals, np.full(len(vals), y) + np.linspace(-0.2, 0.2, max(len(vals), 1))[:len(vals)], s=10,
                   color="#264653")
    bx.set_xlabel("true cleared rate at the end")
    bx.set_xlim(0, 1.02)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- the campaign


def read_plan(out: Path) -> CampaignPlan:
    p = Path(out) / PLAN
    if not p.is_file():
        raise ConfigError(f"{out}: no {PLAN}; not a campaign folder.")
    try:
        return CampaignPlan.from_dict(json.loads(p.read_text()))
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise ConfigError(f"{p}: not a campaign plan written by viper-sim.") from None


def read_campaign(out: str | os.PathLike) -> dict:
    """campaign.json of a finished campaign; for one cut off, the table of the runs finished so far."""
    out = Path(out)
    p = out / RESULT
    if p.is_file():
        try:
            return json.loads(p.read_text())
        except (ValueError, UnicodeDecodeError):
            raise ConfigError(f"{p}: not valid JSON (the file was not written by viper-sim).") from None
    return collect(out)


@dataclass
class Campaign:
    plan: CampaignPlan
    out: Path
    workers: int = 1
    ray_address: str | None = None
    progress: bool = True
    log: Callable[[str], None] = field(default=lambda s: print(s, file=sys.stderr, flush=True))
    ray_module: object = None  # tests hand in a stand-in for the ray package

    def run(self) -> dict:
        out = Path(self.out)
        infos = check_plan(self.plan)  # every combination valid before anything is written
        make_dirs(out)
        plan_path = out / PLAN
        if plan_path.exists():
            old, new = read_plan(out).to_dict(), self.plan.to_dict()
            # runs are independent per (combination, seed): seeds may change, the rest may not
            diff = [k for k in new if k != "seeds" and old.get(k) != new[k]]
            if diff:
                raise ConfigError(f"{out} holds a campaign with another plan ({', '.join(diff)} differ); rerun it "
                                  "with the same arguments to resume (other --seeds are fine) or choose another --out.")
        write_json_atomic(plan_path, self.plan.to_dict())
        lock = _take_lock(out)
        try:
            return self._run(out, infos)
        finally:
            lock.unlink(missing_ok=True)

    def _run(self, out: Path, infos: list[dict]) -> dict:
        ship = bool(self.ray_address)
        todo = []
        # seed by seed, every combination of one seed before the next seed: a campaign cut short (or read
        # while it runs) holds paired runs to compare, not all of one combination and none of the next
        for seed in self.plan.seeds:
            for info in infos:
                folder = run_folder(out, info["index"], seed)
                if finished_summary(folder) is not None:
                    continue  # finished: never run again
                if folder.exists():
                    shutil.rmtree(folder)  # torn: a run cut off before its summary
                todo.append({"mission": self.plan.mission, "overrides": self.plan.overrides(info["values"], seed),
                             "folder": str(folder), "combo": info["index"], "seed": seed, "ship": ship,
                             "local": not ship})
        total = len(infos) * len(self.plan.seeds)
        done0 = total - len(todo)
        (out / RESULT).unlink(missing_ok=True)  # campaign.json stands for a finished table only
        if self.progress:
            self.log(f"[campaign] {len(infos)} combination(s) x {len(self.plan.seeds)} seed(s) = {total} runs; "
                     f"{done0} already finished, {len(todo)} to run"
                     + (f" on Ray at {self.ray_address}" if ship else f" on {max(self.workers, 1)} worker(s)"))
        t0 = time.perf_counter()
        done_here = 0

        def on_result(res: dict) -> None:
            nonlocal done_here
            folder = run_folder(out, res["combo"], res["seed"])
            if "files" in res:
                _write_shipped(folder, res["files"])
            done_here += 1
            if self.progress:
                s = finished_summary(folder)
                what = ("?" if s is None else "success" if s["true_success"]
                        else "believed success" if s["success"] else f"fail ({s['end']})")
                el = time.perf_counter() - t0
                eta = el / done_here * (len(todo) - done_here)
                n_done = done0 + done_here
                bar = "#" * int(round(24 * n_done / total))
                self.log(f"[campaign] [{bar:<24}] {n_done}/{total} runs | {3600 * done_here / max(el, 1e-9):.0f} "
                         f"runs/h | ETA {_fmt_s(eta)} | c{res['combo']:02d} seed {res['seed']}: {what}")

        if todo:
            from viper_sim.evaluation.harness import dispatch_local, dispatch_ray

            if ship:
                dispatch_ray(todo, self.ray_address, on_result, ray_module=self.ray_module, fn=run_campaign_task)
            else:
                dispatch_local(todo, self.workers, on_result, fn=run_campaign_task)
        result = collect(out, infos)
        result["wall_s_this_session"] = round(time.perf_counter() - t0, 2)
        write_text_atomic(out / TABLE, format_campaign(result) + "\n")
        plot_outcomes(result, out / PLOT)
        write_json_atomic(out / RESULT, result)  # last: its presence means the table is final
        return result


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{(s % 3600) // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def run_campaign(mission, seeds, vary=(), sets=None, out="out/campaign", workers: int = 1,
                 ray_address: str | None = None, seed_keys=("seed",), progress: bool = True) -> dict:
    """The scripting entry point: ``run_campaign("missions/demo.yaml", range(10), [("sensing.clearing",
    ["nominal", "conservative"])], out="out/c")``."""
    if workers < 1:
        raise ConfigError(f"campaign: workers = {workers}; expected at least 1.")
    plan = CampaignPlan.build(mission, list(seeds), vary, sets, seed_keys)
    return Campaign(plan, Path(out), workers, ray_address, progress).run()

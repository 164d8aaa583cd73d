"""The house rules on imports, read from the source with ``ast`` (nothing is imported).

- No import circle among viper_sim's modules at module level; none at all (module level or
  inside functions) among the modules of ``planners/`` and ``control/``.
- A lower layer never imports a higher one (DESIGN.md): pursuit imports nothing of sim,
  mavlink, missions, planners or learning; planners never imports learning; sim never
  imports planners; nothing imports missions except missions itself and the CLI
  (``viper_sim/cli.py`` and the sub-command modules it lists), apart from the one episode
  loop (``missions.runner``) that DESIGN.md has evaluation and training use.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "viper_sim"

# DESIGN.md, "One episode loop": evaluation and training play episodes through the missions runner.
EPISODE_LOOP = "viper_sim.missions.runner"
EPISODE_LOOP_USERS = ("viper_sim.evaluation", "viper_sim.learning")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py"))}


def _resolve(name: str, level: int, current: str, is_package: bool) -> str:
    """The absolute module name of an import (relative imports resolved against ``current``)."""
    if level == 0:
        return name
    base = current.split(".") if is_package else current.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _known(name: str) -> str | None:
    """The viper_sim module an imported name lives in (a module, or the package that defines the name)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str) -> list[tuple[str, bool]]:
    """(imported viper_sim module, at module level?) for every import statement of ``module``."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    top_level = {id(node) for node in tree.body}
    # an import under if/try at module level still runs on import
    for node in tree.body:
        if isinstance(node, (ast.If, ast.Try)):
            top_level |= {id(n) for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom))}
    out = []
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", node.level, module, is_package)
            # ``from pkg import sub`` imports the submodule sub when there is one
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for t in targets:
            known = _known(t)
            if known is not None and known != module:
                out.append((known, id(node) in top_level))
    return out


IMPORTS = {m: imports_of(m) for m in MODULES}


def _cycles(nodes: set[str], module_level_only: bool) -> list[list[str]]:
    """Import circles among ``nodes`` (each found once, as a path that returns to its start)."""
    graph = {m: sorted({t for t, top in IMPORTS[m] if t in nodes and (top or not module_level_only)}) for m in nodes}
    found, state = [], {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = "open"
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == "open":
                found.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = "done"

    for m in sorted(nodes):
        if m not in state:
            visit(m, [])
    return found


def _in(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_the_walk_sees_the_project():
    assert {"viper_sim.planners.registry", "viper_sim.control.base", "viper_sim.pursuit.world"} <= set(MODULES)
    assert ("viper_sim.planners.base", True) in IMPORTS["viper_sim.planners.registry"]
    # imports inside functions are seen too (the registry imports each planner when asked for it)
    assert ("viper_sim.planners.durham", False) in IMPORTS["viper_sim.planners.registry"]


def test_no_import_circle_at_module_level():
    assert _cycles(set(MODULES), module_level_only=True) == []


@pytest.mark.parametrize("package", ["viper_sim.planners", "viper_sim.control"])
def test_no_import_circle_even_inside_functions(package):
    nodes = {m for m in MODULES if _in(m, package)}
    assert _cycles(nodes, module_level_only=False) == []


def test_the_planner_interface_is_a_leaf():
    planners = {m for m in MODULES if _in(m, "viper_sim.planners")}
    assert not [t for t, _ in IMPORTS["viper_sim.planners.base"] if t in planners]


RULES = [
    ("viper_sim.pursuit", ("viper_sim.sim", "viper_sim.mavlink", "viper_sim.missions", "viper_sim.planners",
                           "viper_sim.learning")),
    ("viper_sim.planners", ("viper_sim.learning",)),
    ("viper_sim.sim", ("viper_sim.planners",)),
]


@pytest.mark.parametrize("layer, forbidden", RULES, ids=[r[0].split(".")[-1] for r in RULES])
def test_a_lower_layer_never_imports_a_higher_one(layer, forbidden):
    bad = [(m, t) for m in MODULES if _in(m, layer) for t, _ in IMPORTS[m] if _in(t, *forbidden)]
    assert bad == []


def _cli_modules() -> set[str]:
    """viper_sim.cli and the sub-command modules of its COMMAND_MODULES list."""
    tree = ast.parse(MODULES["viper_sim.cli"].read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "COMMAND_MODULES" for t in node.targets):
            return {"viper_sim.cli", *ast.literal_eval(node.value)}
    raise AssertionError("viper_sim/cli.py has no COMMAND_MODULES list")


def test_only_missions_and_the_cli_import_missions():
    cli = _cli_modules()
    assert "viper_sim.maps.cli_maps" in cli
    bad = []
    for m in MODULES:
        if _in(m, "viper_sim.missions") or m in cli:
            continue
        for t, _ in IMPORTS[m]:
            if _in(t, "viper_sim.missions") and not (t == EPISODE_LOOP and _in(m, *EPISODE_LOOP_USERS)):
                bad.append((m, t))
    assert bad == []

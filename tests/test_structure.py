"""The house rules, checked on the source itself: file and function sizes, imports that run downwards only.

Rooms, from the top (CONVENTIONS.md): the CLIs and pgnn's Hydra plugin; training, reporting and the
benchmarks; callbacks; modules and data; sim; and the small shared pieces (errors, results format,
run directories, ...) that any room may use. A room imports its own level or lower, never higher.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60

CLIS = {"pgnn.train", "pgnn.generate", "pgnn.report", "pgnn.rollouts", "pgnn.sensitivity", "pgnn.export", "pgnn.bench"}
LEVELS = {  # room -> level; a module may import its own level or lower
    "cli": 5,
    "hydra_plugins": 5,
    "pgnn.training": 4,
    "pgnn.reporting": 4,
    "pgnn.benchmarks": 4,
    "pgnn.callbacks": 3,
    "pgnn.modules": 2,
    "pgnn.data": 2,
    "pgnn.sim": 1,
    "base": 0,  # pgnn.errors, pgnn.results, pgnn.run_dir, pgnn.atomic, pgnn.locks, ... and pgnn itself
}


def _sources() -> list[pathlib.Path]:
    return sorted([*(REPO / "pgnn").rglob("*.py"), *(REPO / "hydra_plugins").rglob("*.py")])


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _room(module: str) -> str:
    if module in CLIS:
        return "cli"
    if module.startswith("hydra_plugins"):
        return "hydra_plugins"
    for room in LEVELS:
        if module == room or module.startswith(room + "."):
            return room
    return "base"


def _imports(tree: ast.AST, module: str) -> list[str]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.level:
                package = module.split(".")[: -node.level] if node.level else []
                found.append(".".join([*package, node.module]))
            else:
                found.append(node.module)
                found += [f"{node.module}.{alias.name}" for alias in node.names]
    return [name for name in found if name.split(".")[0] in ("pgnn", "hydra_plugins")]


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(REPO)))
def test_module_fits_in_a_head(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_FILE_LINES, f"{path.name}: {lines} lines (at most {MAX_FILE_LINES})"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(REPO)))
def test_functions_are_short(path):
    tree = ast.parse(path.read_text())
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(REPO)))
def test_imports_run_downwards(path):
    module = _module_name(path)
    level = LEVELS[_room(module)]
    upward = []
    for name in _imports(ast.parse(path.read_text()), module):
        target = _room(name)
        own_cli = target == "cli" and (name == module or name.startswith(module + "."))
        if LEVELS[target] > level or (target == "cli" and not own_cli):
            upward.append(f"{name} ({target})")
    assert not upward, f"{module} ({_room(module)}) imports a higher room: {sorted(set(upward))}"


def test_nothing_imports_the_train_cli():
    importers = [
        _module_name(path)
        for path in _sources()
        if _module_name(path) != "pgnn.train"
        and any(
            name == "pgnn.train" or name.startswith("pgnn.train.")
            for name in _imports(ast.parse(path.read_text()), _module_name(path))
        )
    ]
    assert not importers, f"import pgnn.train (the CLI; use pgnn.training): {importers}"

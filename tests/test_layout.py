"""The shape of the house: which room may import which, and the project stands alone.

Dependencies point down: ``coordinator`` -> ``simworld``, ``agent`` -> ``wire``. ``agent`` and
``simworld`` never import each other; ``wire`` imports neither; zenoh is imported by the zenoh
adapter alone (and by the bare floor robot, which measures zenoh without it); the pure cores
draw nothing. Read from the source with ``ast``, so an import inside a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("agent", "simworld", "wire", "coordinator")
MAX_MODULE_LINES = 450  # "no module over about 400 lines" (source modules; tests hold many cases)


def modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            out[".".join(path.relative_to(REPO).with_suffix("").parts)] = path
    return out


def imports_of(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    pkg = path.relative_to(REPO).parts[0]
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(pkg if node.level else (node.module or ""))
    return {n.split(".")[0] for n in names if n}


FORBIDDEN = {
    "agent": {"simworld", "coordinator", "zenoh", "matplotlib"},
    "simworld": {"agent", "coordinator", "zenoh", "matplotlib"},
    "wire": {"agent", "simworld", "coordinator", "matplotlib"},
}
# the bare floor robot measures plain zenoh-python against the adapter (shoal bench floor --bare)
ZENOH_ADAPTERS = {"wire.zenoh_bus", "coordinator.bench.floor.bare"}
OUTSIDE = (("..", "shared"), ("shared", "reference"), ("shared", "paper"))  # split: this file is scanned too


@pytest.mark.parametrize("module", sorted(modules()))
def test_imports_point_down(module):
    room = module.split(".")[0]
    got = imports_of(modules()[module])
    forbidden = set(FORBIDDEN.get(room, set()))
    if module not in ZENOH_ADAPTERS:
        forbidden.add("zenoh")
    assert not got & forbidden, f"{module} imports {sorted(got & forbidden)}"


def test_no_module_is_too_long_to_read_in_one_sitting():
    long = {m: n for m, p in modules().items() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_the_project_points_at_nothing_outside_it():
    """A clone without the team's shared folder reads and runs completely."""
    hits = []
    for path in REPO.rglob("*"):
        if not path.is_file() or any(part in (".git", ".venv", "runs", "__pycache__") or part.endswith(".egg-info")
                                     for part in path.relative_to(REPO).parts):
            continue
        if path.suffix in (".png", ".gif", ".mp4", ".mcap", ".db3"):
            continue
        text = path.read_text(encoding="utf-8", errors="ignore")
        if any(f"{prefix}/{name}" in text for prefix, name in OUTSIDE):
            hits.append(str(path.relative_to(REPO)))
    assert not hits, f"files pointing outside the project: {hits}"

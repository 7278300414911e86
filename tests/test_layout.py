"""The package's floors follow the data flow: no module imports from a floor above its own."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "harness"
#: Floors, lowest first (README, Layout).  tools and progress are shared helpers on the ground floor.
FLOORS = ["tools", "progress", "model", "io", "physics", "scene", "render", "validate", "fit", "loop", "report",
          "api", "cli", "__main__"]


def _floor(module: str) -> int:
    part = module.split(".")[1] if module.count(".") else module
    return FLOORS.index(part)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(p for p in rel.parts if p != "__init__")
        if name != "harness":
            yield name, path


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("harness."):
            yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("harness."))


@pytest.mark.parametrize("name, path", list(_modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_no_import_runs_up_a_floor(name, path):
    own = _floor(name)
    upward = [m for m in _imports(path) if _floor(m) > own]
    assert not upward, f"{name} (floor {FLOORS[own]}) imports from higher floors: {upward}"


def test_every_module_is_on_a_floor():
    assert {n.split(".")[1] for n, _ in _modules()} <= set(FLOORS)

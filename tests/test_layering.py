"""The flight side never depends on the ground side or on the simulator: `autopilot/` is
what would fly the real vehicle, so it imports neither `sitl` nor `gcs_tools` (lazily or not)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imported_packages(path: Path) -> set[str]:
    """Top-level package names imported anywhere in a module (function-level imports too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_autopilot_imports_neither_sitl_nor_gcs_tools() -> None:
    modules = sorted((ROOT / "autopilot").rglob("*.py"))
    assert len(modules) > 20
    offenders = {str(p.relative_to(ROOT)): sorted(imported_packages(p) & {"sitl", "gcs_tools"}) for p in modules}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_sitl_does_not_import_gcs_tools() -> None:
    modules = sorted((ROOT / "sitl").rglob("*.py"))
    assert modules
    assert [str(p) for p in modules if "gcs_tools" in imported_packages(p)] == []

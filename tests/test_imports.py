"""controller/ is the pure core: it imports nothing from backends/ or app/."""

from __future__ import annotations

import ast
from pathlib import Path

CONTROLLER = Path(__file__).resolve().parents[1] / "controller"
FORBIDDEN = ("backends", "app")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            names.append("." * node.level + (node.module or ""))
    return names


def test_controller_imports_nothing_from_backends_or_app():
    files = sorted(CONTROLLER.rglob("*.py"))
    assert len(files) >= 5
    offenders = [
        f"{f.name}: {name}"
        for f in files
        for name in _imports(f)
        if name.split(".")[0] in FORBIDDEN or name.startswith("..")
    ]
    assert offenders == []


def test_the_walker_sees_a_forbidden_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from backends.base import Backend\nimport app.cli\n")
    assert [n for n in _imports(bad) if n.split(".")[0] in FORBIDDEN] == ["backends.base", "app.cli"]

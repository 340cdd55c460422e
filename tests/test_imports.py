"""The package's layering, read from the source: who may import whom, and no import circles.

- ``controller/`` is the pure core: it imports nothing from ``backends/`` or ``app/``.
- ``backends/`` import the core, never ``app/``.
- ``app/lab/`` (push tests, envelopes, tuning, benchmarks) builds on the core and the backends,
  never on the server or the command line.
- ``app/server/`` never imports the command line; ``app/cli/`` sits on top of everything.
- No module, at any depth of the package, takes part in an import circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("controller", "backends", "app", "robots", "research")

# Importer prefix -> module prefixes it may not import.
FORBIDDEN = {
    "controller": ("backends", "app", "research"),
    "backends": ("app", "research"),
    "robots": ("backends", "app", "research"),
    "app.lab": ("app.server", "app.cli", "research"),
    "app.server": ("app.cli", "research"),
    "app.cli": ("research",),
}


def module_name(path: Path, root: Path = REPO) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path, *, type_checking: bool = False, root: Path = REPO) -> list[str]:
    """Absolute names of the modules a file imports, anywhere in it (functions too), leaving
    out ``if TYPE_CHECKING:`` blocks unless asked. ``from a import b`` counts as ``a.b`` when
    ``a.b`` is a module of ours, else as ``a``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skipped: set[int] = set()
    if not type_checking:
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                skipped |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    me = module_name(path, root).split(".")
    package = me if path.name == "__init__.py" else me[:-1]
    names: list[str] = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            for a in node.names:
                full = f"{base}.{a.name}"
                names.append(full if _is_module(full, root) else base)
    return names


def _is_module(name: str, root: Path) -> bool:
    path = root.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def ours(root: Path = REPO) -> dict[str, Path]:
    files = [f for pkg in PACKAGES if (root / pkg).is_dir() for f in sorted((root / pkg).rglob("*.py"))]
    return {module_name(f, root): f for f in files}


def graph(root: Path = REPO) -> dict[str, set[str]]:
    """Module -> the modules of ours it imports (a package's import of a submodule included:
    importing ``a.b`` runs ``a/__init__.py`` first)."""
    mods = ours(root)
    out: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps = set()
        for imported in imports(path, root=root):
            parts = imported.split(".")
            for k in range(1, len(parts) + 1):
                prefix = ".".join(parts[:k])
                if prefix in mods and prefix != name and not name.startswith(prefix + "."):
                    deps.add(prefix)
        out[name] = deps
    return out


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return found


def violations(g: dict[str, set[str]]) -> list[str]:
    out = []
    for importer, deps in g.items():
        for prefix, banned in FORBIDDEN.items():
            if importer == prefix or importer.startswith(prefix + "."):
                out += [f"{importer} -> {d}" for d in sorted(deps)
                        if any(d == b or d.startswith(b + ".") for b in banned)]
    return out


def test_the_layers_import_only_downwards():
    g = graph()
    assert {"controller.balance", "app.server.runtime", "app.lab.pushtest", "app.cli.lab"} <= set(g)
    assert violations(g) == []


def test_no_module_takes_part_in_an_import_circle():
    g = graph()
    assert len(g) >= 40
    assert cycles(g) == []


def test_the_controller_imports_no_relative_or_outside_module():
    mods = ours()
    offenders = [f"{name}: {imp}" for name, path in mods.items() if name.startswith("controller")
                 for imp in imports(path, type_checking=True)
                 if imp.split(".")[0] in ("backends", "app", "research")]
    assert offenders == []


def test_the_walker_sees_a_forbidden_import_and_a_circle(tmp_path):
    for pkg in ("controller", "app", "app/cli"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "controller" / "core.py").write_text("from app.cli import main\n")
    (tmp_path / "app" / "cli" / "main.py").write_text("from ...controller import core\n")
    (tmp_path / "app" / "cli" / "flags.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import controller.core\n")
    g = graph(tmp_path)
    assert g["controller.core"] == {"app", "app.cli", "app.cli.main"}
    assert g["app.cli.main"] == {"controller", "controller.core"}
    assert g["app.cli.flags"] == set()
    assert "controller.core -> app.cli.main" in violations(g)
    assert ["app.cli.main", "controller.core"] in cycles(g)
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_of_the_product_is_over_500_lines():
    long = {name: n for name, path in ours().items() if name.split(".")[0] in ("app", "controller", "backends")
            and (n := len(path.read_text().splitlines())) > 500}
    assert long == {}


def test_nothing_edits_sys_path():
    files = [*REPO.glob("*.py"), *(f for d in (*PACKAGES, "tests", "examples") for f in (REPO / d).rglob("*.py"))]
    needles = tuple("sys.path." + verb for verb in ("insert", "append"))  # spelled so, not to match itself
    edits = [str(f.relative_to(REPO)) for f in files if f.exists() and any(s in f.read_text() for s in needles)]
    assert files and edits == []

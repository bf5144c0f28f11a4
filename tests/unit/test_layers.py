"""The package's import layers: data flows one way, and nothing edits sys.path."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "forcechains"


def _imports(path):
    """Absolute names of the forcechains modules a file imports (relative imports resolved)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    package = parts if path.name == "__init__.py" else parts[:-1]
    package = package[:-1] if package[-1] == "__init__" else package
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else ()
            mod = ".".join([*base, *(node.module.split(".") if node.module else [])])
            out |= {mod} | {f"{mod}.{a.name}" for a in node.names}
    return {m for m in out if m.split(".")[0] in ("forcechains", "apps")}


def _files(sub):
    return sorted((PACKAGE / sub).rglob("*.py"))


def test_bench_and_explorer_do_not_import_the_cli():
    for sub in ("bench", "explorer"):
        for path in _files(sub):
            bad = {m for m in _imports(path) if m.startswith(("forcechains.cli", "apps"))}
            assert not bad, f"{path.relative_to(PACKAGE.parent)} imports {sorted(bad)}"


def test_explorer_state_does_not_import_views_or_panel():
    for name in ("ensemble", "colours", "state"):
        path = PACKAGE / "explorer" / f"{name}.py"
        bad = {m for m in _imports(path) if m.startswith(("forcechains.explorer.views", "forcechains.explorer.app"))}
        assert not bad, f"{name}.py imports {sorted(bad)}"
        assert "import panel" not in path.read_text()


def test_nothing_touches_sys_path():
    for path in PACKAGE.rglob("*.py"):
        assert "sys.path" not in path.read_text(), path.relative_to(PACKAGE.parent)

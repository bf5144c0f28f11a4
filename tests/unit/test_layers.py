"""The package's import layers: data flows one way, and nothing edits sys.path."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "forcechains"


def _imports(path, root=PACKAGE.parent):
    """Absolute names of the forcechains modules a file imports (relative imports resolved)."""
    parts = path.relative_to(root).with_suffix("").parts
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


# The layers, bottom first. A module may import its own layer and those below, never one above;
# so no import cycle can span two layers. A name matches a module and its submodules.
LAYERS = (
    ("core", ("forcechains", "forcechains.errors", "forcechains._check", "forcechains._numba", "forcechains._text",
              "forcechains.records")),
    ("geometry, packings and contacts", ("forcechains.geometry", "forcechains._network_kernels",
                                         "forcechains._scaling_kernels", "forcechains.packing",
                                         "forcechains.contacts")),
    ("networks and subsystems", ("forcechains.network", "forcechains.subsystems")),
    ("scaling", ("forcechains.scaling", "forcechains.fss")),
    ("force sources and task kinds", ("forcechains.sources", "forcechains.spec", "forcechains.kinds",
                                      "forcechains.tasks", "forcechains.warmup")),
    ("storage", ("forcechains.io",)),
    ("studies", ("forcechains.correlations", "forcechains.data", "forcechains.figures", "forcechains.reproduce")),
    ("front ends", ("forcechains.cli", "forcechains.bench", "forcechains.explorer", "forcechains.batch",
                    "forcechains.__main__", "apps")),
)


def layer_of(module):
    """Index into LAYERS of a module name (its longest matching prefix), or None if unlisted."""
    best, depth = None, -1
    for k, (_, names) in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and name.count(".") > depth:
                best, depth = k, name.count(".")
    return best


def _module(path, root):
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def upward_imports(root):
    """(module, imported module, its layer, the imported layer) for every import that goes up a layer."""
    known = {_module(p, root) for p in root.rglob("*.py")}
    bad = []
    for path in sorted(root.rglob("*.py")):
        mod = _module(path, root)
        deps = set()
        for dep in _imports(path, root):
            while dep not in known and "." in dep:
                dep = dep.rsplit(".", 1)[0]  # `from .x import name` names x, not name
            deps.add(dep)
        for dep in sorted(deps & known):
            a, b = layer_of(mod), layer_of(dep)
            if a is not None and b is not None and b > a:
                bad.append((mod, dep, LAYERS[a][0], LAYERS[b][0]))
    return bad


def test_every_module_has_a_layer():
    root = PACKAGE.parent
    missing = [_module(p, root) for p in sorted(PACKAGE.rglob("*.py")) if layer_of(_module(p, root)) is None]
    assert not missing, f"modules without a layer in LAYERS: {missing}"


def test_no_import_goes_up_a_layer():
    bad = upward_imports(PACKAGE.parent)
    assert not bad, "upward imports: " + "; ".join(f"{m} ({a}) imports {d} ({b})" for m, d, a, b in bad)


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The check itself can fail: a copy of two modules where the lower one imports the CLI."""
    pkg = tmp_path / "forcechains"
    (pkg / "cli").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "cli" / "__init__.py").write_text("from ..network import sweep\n")
    (pkg / "network.py").write_text("def sweep():\n    from .cli import main\n")
    assert upward_imports(tmp_path) == [("forcechains.network", "forcechains.cli", "networks and subsystems",
                                         "front ends")]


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

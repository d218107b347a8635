"""The package's shape: no import cycles between afsi's modules, and the layers' rules."""

from __future__ import annotations

import ast
import pathlib

import afsi

ROOT = pathlib.Path(afsi.__file__).parent


def _module_name(path: pathlib.Path) -> str:
    parts = ("afsi",) + path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(name: str) -> set:
    """The afsi modules that ``name`` imports anywhere (module level or inside functions)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("afsi")}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            if not base.startswith("afsi"):
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub != "afsi._core":  # the extension module: it imports nothing of afsi
                    out.add(sub if sub in MODULES else base)
    return {m for m in out if m in MODULES and m != name}


def test_no_import_cycles():
    graph = {m: _imports(m) for m in MODULES}
    cycles = []
    state: dict = {}

    def visit(m, stack):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                cycles.append(stack[stack.index(n) :] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, f"import cycles: {[' -> '.join(c) for c in cycles]}"


def test_accuracy_and_run_layer_never_import_the_cli():
    for name in MODULES:
        if name != "afsi.cli":
            assert "afsi.cli" not in _imports(name), name


def test_back_ends_are_named_only_in_the_registry():
    """No module outside the back ends' own packages and their registry switches on a back end's
    name (the strings "skfem" and "dolfinx" as values compared against)."""
    for name, path in MODULES.items():
        if name.startswith("afsi.backends"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                for c in [node.left, *node.comparators]:
                    assert not (isinstance(c, ast.Constant) and c.value in ("skfem", "dolfinx")), f"{name}:{node.lineno}"


def test_the_physics_imports_no_back_end():
    """The equations are written against the Protocols: the physics modules import the registry
    of back ends (afsi.backends.base) at most, never a back end."""
    for name in ("afsi.fluid", "afsi.solid", "afsi.materials", "afsi.coupling", "afsi.integrators", "afsi.fsi"):
        bad = {m for m in _imports(name) if m.startswith("afsi.backends") and m not in ("afsi.backends", "afsi.backends.base")}
        assert not bad, f"{name} imports {sorted(bad)}"


def test_the_scikit_fem_spaces_are_the_fluid_spaces_protocol():
    from afsi.backends.base import BACKENDS, FluidSpaces

    spaces = BACKENDS["skfem"].fluid_spaces([0.0, 0.0], [1.0, 1.0], [4, 4], 2)
    assert isinstance(spaces, FluidSpaces)

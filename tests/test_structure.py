"""The shape of the source tree, read with ``ast`` (nothing imported, no JAX): small modules, short functions,
no import cycle, no private name used across modules, no shim module.

The modules are those of the installed package: ``jaxplan/`` as ``jaxplan``, ``kernels/`` as ``jaxplan.kernels``
and ``robot/`` as ``jaxplan.robot`` (pyproject.toml's package-dir). ``python tests/test_structure.py`` prints
every finding.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Source folder -> the package it is installed as (pyproject.toml, [tool.setuptools.package-dir]).
PACKAGES = {"jaxplan": "jaxplan", "kernels": "jaxplan.kernels", "robot": "jaxplan.robot"}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80

#: Functions over MAX_FUNCTION_LINES allowed for now (none: the four that issues 33 and 34 were splitting are
#: split). A listed function that is no longer too long fails the test, so the list can only shrink.
#: Keys: "module:qualified name".
LONG_FUNCTIONS_BEING_SPLIT: frozenset[str] = frozenset()


@dataclass(frozen=True)
class Module:
    name: str  # dotted, as installed
    path: Path
    tree: ast.Module
    is_package: bool  # an __init__.py

    @property
    def package(self) -> str:
        """The package relative imports of this module start from."""
        return self.name if self.is_package else self.name.rpartition(".")[0]


def modules() -> dict[str, Module]:
    """Every module of the installed package by dotted name."""
    out = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [package, *rel.parts]
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            name = ".".join(parts)
            out[name] = Module(name, path, ast.parse(path.read_text(), str(path)), is_package)
    return out


def _absolute(mod: Module, node: ast.ImportFrom) -> str:
    """The module a ``from ... import`` names, absolute."""
    if not node.level:
        return node.module or ""
    base = mod.package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def module_level_imports(mod: Module):
    """``(node, imported module names)`` of the imports that run when the module is imported: those outside
    functions, ``if TYPE_CHECKING:`` blocks left out."""
    stack = list(mod.tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            yield node, [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            yield node, [_absolute(mod, node)]
        else:
            stack.extend(ast.iter_child_nodes(node))


def import_graph(mods: dict[str, Module]) -> dict[str, set[str]]:
    """Module -> the modules of the package it imports at module level. ``from a import b`` with ``a.b`` a module
    counts as importing ``a.b``; an import of one of the module's own parent packages is left out (the parent is
    always initialised first, so that edge orders nothing)."""
    graph: dict[str, set[str]] = {name: set() for name in mods}
    for name, mod in mods.items():
        for node, targets in module_level_imports(mod):
            for target in targets:
                found = set()
                if isinstance(node, ast.ImportFrom):
                    found |= {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in mods}
                    if len(found) < len(node.names) and target in mods:
                        found.add(target)
                else:
                    while target and target not in mods:
                        target = target.rpartition(".")[0]
                    if target:
                        found.add(target)
                graph[name] |= {t for t in found if t != name and not name.startswith(t + ".")}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one cycle through it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_through(graph, set(c)) for c in comps]


def _cycle_through(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """One cycle inside a strongly connected component, as ``[a, b, ..., a]`` (breadth-first back to the start)."""
    start = min(comp)
    prev = {start: ""}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while prev[path[-1]]:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)


def functions(mod: Module):
    """``(qualified name, lines)`` of every function and method, nested ones too (decorators not counted)."""

    def walk(node: ast.AST, prefix: str):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                qual = prefix + child.name
                yield qual, child.end_lineno - child.lineno + 1
                yield from walk(child, qual + ".")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, prefix + child.name + ".")
            else:
                yield from walk(child, prefix)

    yield from walk(mod.tree, "")


def long_modules(mods: dict[str, Module]) -> list[str]:
    return [f"{m.path.relative_to(ROOT)}: {n} lines (at most {MAX_MODULE_LINES})"
            for m in mods.values() if (n := len(m.path.read_text().splitlines())) > MAX_MODULE_LINES]


def long_functions(mods: dict[str, Module]) -> dict[str, int]:
    """``"module:qualified name" -> lines`` of the functions over MAX_FUNCTION_LINES."""
    return {f"{m.name}:{q}": n for m in mods.values() for q, n in functions(m) if n > MAX_FUNCTION_LINES}


def private_imports(mods: dict[str, Module]) -> list[str]:
    """``from X import _name`` in one module of the package, X another module of it, ``_name`` not a module
    (a private module such as ``jaxplan._atomic`` is the package's own and may be imported inside it)."""
    out = []
    for m in mods.values():
        for node in ast.walk(m.tree):
            if not isinstance(node, ast.ImportFrom):
                continue
            source = _absolute(m, node)
            if source.split(".")[0] != "jaxplan" or source == m.name:
                continue
            for alias in node.names:
                n = alias.name
                if n.startswith("_") and not n.startswith("__") and f"{source}.{n}" not in mods:
                    out.append(f"{m.path.relative_to(ROOT)}:{node.lineno}: imports {n} from {source}")
    return out


def _is_reexport_only(stmt: ast.stmt) -> bool:
    """An import, ``__all__ = ...``, the docstring or ``from __future__``: what a shim's body is made of."""
    if isinstance(stmt, (ast.Import, ast.ImportFrom, ast.Pass)):
        return True
    if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
        return True
    if isinstance(stmt, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
        targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
        return all(isinstance(t, ast.Name) and t.id == "__all__" for t in targets)
    return False


def shims(mods: dict[str, Module]) -> list[str]:
    """Modules (not packages: an ``__init__.py`` is its package's front) whose body only imports and re-exports
    another module's names, and modules whose ``__all__`` lists a name imported from another module."""
    out = []
    for m in mods.values():
        if m.is_package:
            continue
        body = m.tree.body
        if any(isinstance(s, ast.ImportFrom) and s.module != "__future__" for s in body) and all(
                _is_reexport_only(s) for s in body):
            out.append(f"{m.path.relative_to(ROOT)}: only re-exports other modules' names")
            continue
        imported = {a.asname or a.name for s in body if isinstance(s, ast.ImportFrom) for a in s.names}
        for s in body:
            if isinstance(s, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in s.targets):
                names = {e.value for e in ast.walk(s.value) if isinstance(e, ast.Constant)}
                again = sorted(names & imported) + (["*..."] if any(isinstance(e, ast.Starred)
                                                                     for e in ast.walk(s.value)) else [])
                if again:
                    out.append(f"{m.path.relative_to(ROOT)}: __all__ re-exports {', '.join(again)}")
    return out


# ---------------------------------------------------------------------------------------------------- tests
MODS = modules()


def test_the_tree_is_read():
    """The walk finds the package as installed (a wrong root would make every check below pass vacuously)."""
    assert {"jaxplan", "jaxplan.planner", "jaxplan.kernels.step", "jaxplan.robot.api", "jaxplan.fill.plan",
            "jaxplan.layers.plan", "jaxplan.experiments.schema"} <= set(MODS)
    assert len(MODS) > 80
    assert max(n for m in MODS.values() for _, n in functions(m)) > 10


def test_no_module_over_600_lines():
    assert long_modules(MODS) == []


def test_no_function_over_80_lines():
    long = long_functions(MODS)
    assert sorted(set(long) - LONG_FUNCTIONS_BEING_SPLIT) == [], "functions over 80 lines"
    # the list of exceptions only shrinks: a function split (or renamed, or gone) leaves it
    assert sorted(LONG_FUNCTIONS_BEING_SPLIT - set(long)) == [], "no longer too long: remove from the list"


def test_no_import_cycle():
    assert [" -> ".join(c) for c in cycles(import_graph(MODS))] == []


def test_no_private_name_imported_across_modules():
    assert private_imports(MODS) == []


def test_no_shim_module():
    assert shims(MODS) == []


def test_the_checks_find_what_they_look_for():
    """Each check on a made-up tree: a cycle, a private import, a shim and a long function are found."""
    def mod(name, src, pkg=False):
        return Module(name, ROOT / (name.replace(".", "/") + ("/__init__.py" if pkg else ".py")), ast.parse(src), pkg)

    fake = {"jaxplan": mod("jaxplan", "from . import a\n", pkg=True),
            "jaxplan.a": mod("jaxplan.a", "from .b import f\nfrom jaxplan.c import _g\ndef h():\n    return f, _g\n"),
            "jaxplan.b": mod("jaxplan.b", "import jaxplan\nfrom . import a\ndef f():\n    from . import c\n"),
            "jaxplan.c": mod("jaxplan.c", '"""Shim."""\nfrom .b import f\n__all__ = ["f"]\n'),
            "jaxplan.d": mod("jaxplan.d", "def g():\n" + "    x = 1\n" * 90)}
    assert cycles(import_graph(fake)) == [["jaxplan.a", "jaxplan.b", "jaxplan.a"]]
    assert private_imports(fake) == ["jaxplan/a.py:2: imports _g from jaxplan.c"]
    assert shims(fake) == ["jaxplan/c.py: only re-exports other modules' names"]
    assert long_functions(fake) == {"jaxplan.d:g": 91}


if __name__ == "__main__":
    for what, found in (("long modules", long_modules(MODS)),
                        ("long functions", [f"{k}: {v}" for k, v in sorted(long_functions(MODS).items())]),
                        ("import cycles", [" -> ".join(c) for c in cycles(import_graph(MODS))]),
                        ("private imports", private_imports(MODS)), ("shims", shims(MODS))):
        print(f"{what}: {len(found)}")
        for line in found:
            print("  " + line)
    sys.exit(0)

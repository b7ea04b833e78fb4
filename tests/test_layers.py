"""The library's layers (issue 19 item 2): no import cycle, no module importing another's private name.

Walks the package's source with ``ast`` (nothing is imported). Both checks count every import,
module-level and function-level (a function-level import, there to keep torch or ``datasets`` off the
CLI's start, still ties its module to the other: a cycle through one is a cycle of the layers).
"""

from __future__ import annotations

import ast
from pathlib import Path

import zod_sam_dataset

PACKAGE = Path(zod_sam_dataset.__file__).parent
ROOT = PACKAGE.name

#: Cross-module private imports outside issue 19's builders work, left to the branches that own the
#: modules; remove an entry when its import goes.
KNOWN_PRIVATE: set[tuple[str, str, str]] = set()
#: Import cycles, likewise.
KNOWN_CYCLES: set[frozenset[str]] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _base(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute module a ``from`` import reads from."""
    if not node.level:
        return node.module or ""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for _ in range(node.level - 1):
        package = package.rsplit(".", 1)[0]
    return f"{package}.{node.module}" if node.module else package


def _imports(module: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, str | None, int]]:
    """(imported package module, name taken from it or None, line) of every import in ``module``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == ROOT]
        elif isinstance(node, ast.ImportFrom):
            base = _base(module, path, node)
            if base.split(".")[0] != ROOT:
                continue
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                found.append((submodule, None, node.lineno) if submodule in modules else (base, alias.name, node.lineno))
    return found


def _private(name: str | None) -> bool:
    return name is not None and name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports() -> set[tuple[str, str, str]]:
    """(importing module, imported module, private name) of every import of another module's private name."""
    modules = _modules()
    return {
        (module, target, name)
        for module, path in modules.items()
        for target, name, _ in _imports(module, path, modules)
        if _private(name) and target != module
    }


def import_cycles() -> set[frozenset[str]]:
    """The strongly connected components (of more than one module) of the import graph."""
    modules = _modules()
    graph = {m: sorted({t for t, _, _ in _imports(m, p, modules) if t in modules and t != m}) for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: set[frozenset[str]] = set()
    counter = 0
    for start in graph:  # Tarjan, iteratively
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.add(frozenset(component))
    return components



def test_no_module_imports_a_private_name_of_another():
    offenders = sorted(private_imports() - KNOWN_PRIVATE)
    assert offenders == [], "\n".join(f"{m} imports {name} from {t}" for m, t, name in offenders)


def test_no_import_cycle():
    cycles = import_cycles() - KNOWN_CYCLES
    assert not cycles, "\n".join(" <-> ".join(sorted(c)) for c in cycles)


def test_the_known_offenders_are_still_there():
    """A KNOWN entry that no longer holds is removed from the list (the lists only shrink)."""
    assert KNOWN_PRIVATE <= private_imports()
    assert KNOWN_CYCLES <= import_cycles()


def test_the_walk_sees_what_it_looks_for(tmp_path, monkeypatch):
    """The walk finds a private import and a cycle in a package made to hold them."""
    package = tmp_path / ROOT
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "a.py").write_text("from .b import VALUE\n\ndef f():\n    from ..c import _hidden\n")
    (package / "sub" / "b.py").write_text("from . import a\nVALUE = 1\n")
    (package / "c.py").write_text("_hidden = 2\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", package)
    assert private_imports() == {(f"{ROOT}.sub.a", f"{ROOT}.c", "_hidden")}
    assert import_cycles() == {frozenset({f"{ROOT}.sub.a", f"{ROOT}.sub.b"})}

"""The architecture's import rules: ``sim`` imports none of the other parts, ``learned``
and ``classical`` never import each other (nor ``compare``), and only ``compare`` may
import them all."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("sim", "learned", "classical", "compare")
ALLOWED = {"sim": set(), "learned": {"sim"}, "classical": {"sim"}, "compare": {"sim", "learned", "classical"}}


def imported_parts(path: Path) -> set[str]:
    """The top-level parts a module imports (absolute imports, anywhere in the file)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(PARTS)


@pytest.mark.parametrize("part", PARTS)
def test_a_part_imports_only_the_parts_below_it(part):
    bad = {}
    for f in sorted((ROOT / part).rglob("*.py")):
        extra = imported_parts(f) - ALLOWED[part] - {part}
        if extra:
            bad[str(f.relative_to(ROOT))] = sorted(extra)
    assert not bad, f"{part} may import only {sorted(ALLOWED[part]) or 'nothing of the others'}: {bad}"


def test_the_checker_sees_a_forbidden_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from compare.run import RunConfig\n    import classical.pipeline\n")
    assert imported_parts(f) == {"compare", "classical"}


# --------------------------------------------------------------------------- import cycles
def module_files(root: Path, parts=PARTS) -> dict[str, Path]:
    """``{dotted module name: file}`` for every module of ``parts`` under ``root`` (a
    package's ``__init__.py`` is the package's own name)."""
    out = {}
    for part in parts:
        for f in sorted((root / part).rglob("*.py")):
            rel = f.relative_to(root).with_suffix("")
            names = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(names)] = f
    return out


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """``{module: the modules of ``modules`` it imports}``, from every import statement in
    the file (module level, in functions, under ``if``): ``import a.b``, ``from a import b``
    (the submodule ``a.b`` when there is one, else ``a``) and relative imports
    (``from . import x``, ``from ..m import y``) resolved against the importing module's package."""
    graph = {}
    for name, f in modules.items():
        package = name if f.name == "__init__.py" else name.rpartition(".")[0]
        targets = []
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets += [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        edges = set()
        for t in targets:
            while t and t not in modules:  # a name inside a module: the module
                t = t.rpartition(".")[0]
            if t and t != name:
                edges.add(t)
        graph[name] = edges
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import cycle: one per strongly connected component of two or more modules, as
    a closed path ``[a, b, ..., a]`` through it (Tarjan's algorithm, then a shortest way
    back from the component's first module to itself)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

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
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:
        start = min(comp)
        prev: dict[str, str] = {}
        frontier = [start]
        while start not in prev:  # breadth first inside the component, back to start
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
            frontier = nxt
        path = [start]
        v = prev[start]
        while v != start:
            path.append(v)
            v = prev[v]
        cycles.append([start, *reversed(path[1:]), start])
    return sorted(cycles)


def test_no_import_cycles():
    cycles = import_cycles(import_graph(module_files(ROOT)))
    assert not cycles, "import cycles (function-level imports included): " + "; ".join(
        " -> ".join(c) for c in cycles)


def _package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return root


def test_the_checker_finds_a_planted_cycle(tmp_path):
    root = _package(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from .b import f\n",
        "pkg/b.py": "def f():\n    from . import c\n",  # function level, `from . import x`
        "pkg/c.py": "import pkg.sub.d\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/d.py": "from ..a import g\n",  # two levels up
        "pkg/e.py": "from pkg import f_mod\nfrom pkg.a import x\n",  # imports the cycle, not in it
        "pkg/f_mod.py": "",
    })
    graph = import_graph(module_files(root, ("pkg",)))
    assert graph["pkg.b"] == {"pkg.c"} and graph["pkg.sub.d"] == {"pkg.a"}
    assert graph["pkg.e"] == {"pkg.f_mod", "pkg.a"}
    assert import_cycles(graph) == [["pkg.a", "pkg.b", "pkg.c", "pkg.sub.d", "pkg.a"]]


def test_the_checker_finds_no_cycle_in_an_acyclic_package(tmp_path):
    root = _package(tmp_path, {
        "pkg/__init__.py": "from .a import f\n",
        "pkg/a.py": "from .b import g\n\n\ndef f():\n    import pkg.c\n",
        "pkg/b.py": "import os\n\ng = os.sep\n",
        "pkg/c.py": "from pkg.b import g\n",
    })
    graph = import_graph(module_files(root, ("pkg",)))
    assert graph["pkg"] == {"pkg.a"} and graph["pkg.a"] == {"pkg.b", "pkg.c"}
    assert import_cycles(graph) == []

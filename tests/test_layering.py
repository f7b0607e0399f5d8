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

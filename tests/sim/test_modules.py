"""The generator's and renderer's parts, and the two modules that re-export them."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

SIM = Path(__file__).resolve().parents[2] / "sim"
FACADES = {
    "sim.building": ("sim.building_config", "sim.floorplan", "sim.surfaces", "sim.furniture"),
    "sim.render": ("sim.camera", "sim.renderer", "sim.views", "sim.render_bench"),
}


def _sim_imports(path: Path) -> set[str]:
    """The ``sim`` modules a file imports, anywhere in it (function-level imports included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                names = [node.module] if node.module else [a.name for a in node.names]
                out |= {f"sim.{n}" for n in names}
            elif node.level == 0 and node.module and node.module.split(".")[0] == "sim":
                out.add(node.module)
                out |= {f"{node.module}.{a.name}" for a in node.names if node.module == "sim"}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "sim"}
    return out


@pytest.mark.parametrize("facade", sorted(FACADES))
def test_the_parts_never_import_the_module_that_re_exports_them(facade):
    for part in FACADES[facade]:
        path = SIM / f"{part.split('.')[1]}.py"
        assert facade not in _sim_imports(path), f"{part} imports {facade}"


def test_the_checker_sees_a_function_level_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from .render import Renderer\n    import sim.building\n")
    assert _sim_imports(f) == {"sim.render", "sim.building"}


@pytest.mark.parametrize("facade", sorted(FACADES))
def test_every_re_exported_name_is_the_part_s_own_object(facade):
    mod = importlib.import_module(facade)
    parts = [importlib.import_module(p) for p in FACADES[facade]]
    for name in mod.__all__:
        obj = getattr(mod, name)
        homes = [p for p in parts if name in vars(p)]
        assert homes or name in vars(mod), f"{facade}.{name} comes from outside its parts"
        for p in homes:
            assert vars(p)[name] is obj, f"{facade}.{name} is not {p.__name__}.{name}"

def test_every_furniture_item_of_a_room_plan_has_a_placer():
    from sim import furniture

    src = (SIM / "furniture.py").read_text()
    tree = ast.parse(src)
    furnish = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "furnish")
    planned = {t.elts[0].value for t in ast.walk(furnish)
               if isinstance(t, ast.Tuple) and len(t.elts) == 2 and isinstance(t.elts[0], ast.Constant)
               and isinstance(t.elts[0].value, str)}
    assert planned == set(furniture._PLACERS), planned ^ set(furniture._PLACERS)

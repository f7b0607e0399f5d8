"""`compare export` and `compare scenes import` together: round trips, PointNav files, a run on a scene."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from compare.cli import main
from sim.cache import Cache
from sim.export import export_mesh
from sim.scans import ImportConfig, from_habitat, habitat_yaw, pointnav_problem, read_pointnav, scene_card
from sim.scene_import import import_scene
from sim.world import load_world
from tests.seeds import WORLD_SEED

SPLIT = f"seeds:{WORLD_SEED}-{WORLD_SEED}"


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["glb", "obj", "ply"])
def test_a_generated_building_survives_export_and_import(world, tmp_path, fmt):
    path = export_mesh(world.building, tmp_path / f"b.{fmt}", texture_px=16, image_format="jpeg")
    c = Cache(tmp_path / "cache")
    card = import_scene(path, f"rt-{fmt}", ImportConfig(up="z" if fmt == "ply" else "y", texture_px=256),
                        cache=c)
    back = load_world(card["seed"], cache=c)
    a0, a1 = world.lattice.traversable.sum(), back.lattice.traversable.sum()
    assert abs(a1 / a0 - 1) <= 0.03
    s0 = {tuple(s) for s in world.lattice.valid_states()}
    s1 = {tuple(s) for s in back.lattice.valid_states()}
    assert len(s0 ^ s1) <= 0.02 * len(s0)
    assert card["colour"] == ("vertex" if fmt == "ply" else "texture")
    if fmt == "glb":  # the same view, rendered from the import: the same picture, give or take filtering
        pose = world.lattice.pose(world.lattice.valid_states()[len(s0) // 2])[None]
        a = world.renderer.render(pose, 64, depth=True)
        b = back.renderer.render(pose, 64, depth=True)
        assert np.nanmedian(np.abs(a.depth - b.depth)) < 1e-3
        assert np.median(np.abs(a.rgb.astype(int) - b.rgb.astype(int))) <= 12


@pytest.mark.slow
def test_export_writes_valid_pointnav_that_imports_back_to_the_same_starts_and_goals(world, tmp_path, capsys):
    out = tmp_path / "ex"
    assert main(["export", "--split", SPLIT, "--out", str(out), "--buildings", "1", "--episodes", "4",
                 "--texture-px", "16", "--image-format", "jpeg"]) == 0
    capsys.readouterr()
    doc = json.loads((out / "export.json").read_text())
    assert doc["buildings"] == [{"seed": WORLD_SEED, "file": f"scenes/b{WORLD_SEED:06d}.glb"}]
    with gzip.open(out / "path-following.json.gz", "rt") as f:
        pn = json.load(f)["episodes"]
    from sim.episodes import EpisodeSet

    eps = EpisodeSet.from_bytes((out / "episodes-path-following.json.gz").read_bytes()).episodes
    assert len(pn) == len(eps) == 4
    lat = world.lattice
    for p, e in zip(pn, eps, strict=True):
        assert pointnav_problem(p) is None and p["episode_id"] == e.episode_id
        assert (out / p["scene_id"]).is_file()
        xyz = from_habitat(p["start_position"])
        assert lat.nearest_valid_state((xyz[0], xyz[1], habitat_yaw(p["start_rotation"]))) == e.start
        g = from_habitat(p["goals"][0]["position"])
        assert lat.nearest_valid_state((g[0], g[1], 0.0))[:2] == e.goal[:2]
        # metres over the lattice: at least the straight line, at most every forward of the plan
        straight = float(np.hypot(*(lat.pose(np.array(e.start))[:2] - lat.pose(np.array(e.goal))[:2])))
        forwards = sum(a == 3 for a in e.plan_actions) * lat.config.step_m
        assert straight - 1e-6 <= p["info"]["geodesic_distance"] <= forwards + 1e-6
    assert read_pointnav(out / "path-following.json.gz") == pn
    bad = dict(pn[0], start_rotation=[0, 0, 0, 2])
    assert "unit quaternion" in pointnav_problem(bad)
    # the exported scene imported with its episodes: the same starts and goals, snapped by 0
    c = Cache(tmp_path / "cache")
    assert main(["--cache-dir", str(c.root), "scenes", "import", str(out / pn[0]["scene_id"]),
                 "--name", "back",
                 "--up", "y", "--texture-px", "64", "--episodes", str(out / "path-following.json.gz")]) == 0
    assert "4 PointNav episodes snapped" in capsys.readouterr().out
    card = scene_card("back", c)
    assert card["pointnav"]["start_snap_m_max"] == 0.0 and card["pointnav"]["goal_snap_m_max"] == 0.0
    from sim.episodes import episode_set

    got = episode_set("scenes:back", "path-following", 4, cache=c, progress=False).episodes
    assert [(g.start, g.goal[:2]) for g in got] == [(e.start, e.goal[:2]) for e in eps]
    assert [g.plan_actions for g in got] == [e.plan_actions for e in eps]
    # and compare run runs on the scene
    run_out = tmp_path / "run"
    assert main(["--cache-dir", str(c.root), "run", "--split", "scenes:back", "--setting", "10-from-path",
                 "--methods", "oracle,open-loop", "--episodes", "2", "--workers", "1",
                 "--out", str(run_out)]) == 0
    s = json.loads((run_out / "summary.json").read_text())
    assert s["split"] == "scenes:back" and s["methods"]["oracle"]["success_rate"] == 1.0


@pytest.mark.slow
def test_bench_scenes_reports_each_imported_kind_against_its_building(world):
    from compare.bench import bench_scenes

    d = bench_scenes(world.building, repeats=1, batch=2, subdivide=0)
    for k in ("glb", "ply"):
        assert d[f"scene_{k}_fps_64_1proc"] > 0 and d[f"scene_{k}_cost_64"] > 0
    assert d["scene_glb_triangles"] == d["scene_ply_triangles"] == world.building.num_triangles
    assert "scene_glb_fine_cost_64" not in d

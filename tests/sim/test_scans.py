"""Meshes a user brings (`sim.scans`, `compare scenes import`): frame, floor, colours, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from compare.cli import main
from sim.cache import Cache
from sim.renderer import AMBIENT, LIGHT_DIR
from sim.scans import ImportConfig, SceneImportError, imported_scenes, scene_seed
from sim.scene_import import import_scene
from sim.splits import resolve_buildings
from sim.world import load_world
from tests.sim.scan_meshes import QUADRANTS, two_rooms, write_mesh


def _shade(normal) -> float:
    return AMBIENT + (1 - AMBIENT) * abs(float(np.dot(normal, LIGHT_DIR)))


def _scene_files(cache_root):
    return sorted(p.name for p in cache_root.glob("scene-*"))


def test_two_rooms_y_up_in_centimetres_import_with_floor_orientation_scale_and_texture(tmp_path):
    v, f, uv = two_rooms()
    path = write_mesh(tmp_path / "rooms.obj", v, f, uv, up="y", scale=100.0)
    c = Cache(tmp_path / "cache")
    card = import_scene(path, "rooms", ImportConfig(up="y", units="cm"), cache=c)
    assert card["floor_height_m"] == pytest.approx(0.0, abs=1e-6)
    got = (card["width_m"], card["depth_m"], card["storey_height_m"])
    assert got == pytest.approx((10.0, 5.0, 2.5), abs=1e-4)
    assert card["colour"] == "texture" and card["source"]["file"] == "rooms.obj"
    (ref,) = resolve_buildings("scenes:rooms", 5)
    assert ref.seed == scene_seed("rooms") == card["seed"]
    w = load_world(ref.seed, cache=c)
    xs = w.lattice.pose(w.lattice.valid_states())[:, 0]
    assert (xs < 5.0).any() and (xs > 5.0).any()  # both rooms, joined through the door (one component)
    # facing the east wall (red quadrant) from inside the east room; facing west at the
    # dividing wall (blue) beside the door
    east = w.renderer.render(np.array([[8.0, 2.5, 0.0]]), 64, depth=True)
    assert east.depth[0, 32, 32] == pytest.approx(2.0, abs=0.05)
    want = np.array(QUADRANTS["red"]) * _shade([-1.0, 0.0, 0.0])
    assert np.abs(east.rgb[0, 32, 32].astype(float) - want).max() <= 2
    assert w.renderer.magnify == "linear"  # a textured scan: bilinear where magnified
    west = w.renderer.render(np.array([[7.0, 1.0, np.pi]]), 64, depth=False).rgb[0, 32, 32]
    assert np.abs(west.astype(float) - np.array(QUADRANTS["blue"]) * _shade([1.0, 0.0, 0.0])).max() <= 2
    # up read as z (wrong): the walls' faces become floors; still a floor, but not this one
    card_z = import_scene(path, "rooms-z", ImportConfig(up="z", units="cm", max_side_m=2000.0), cache=c)
    assert card_z["depth_m"] != pytest.approx(5.0, abs=0.1)


def test_vertex_colours_are_interpolated(tmp_path):
    v, f, _ = two_rooms()
    # red at x = 0, blue at x = 10: the east wall blue, the floor a ramp
    t = (v[:, 0] / 10.0)[:, None]
    col = np.rint((1 - t) * [220, 30, 30] + t * [30, 30, 220]).astype(np.uint8)
    rgba = np.c_[col, np.full(len(col), 255, np.uint8)]
    path = write_mesh(tmp_path / "rooms.ply", v, f, vertex_colors=rgba)
    c = Cache(tmp_path / "cache")
    card = import_scene(path, "ramp", cache=c)
    assert card["colour"] == "vertex"
    w = load_world(card["seed"], cache=c)
    east = w.renderer.render(np.array([[8.0, 2.5, 0.0]]), 64, depth=False).rgb[0, 32, 32].astype(float)
    assert np.abs(east - np.array([30, 30, 220]) * _shade([-1.0, 0.0, 0.0])).max() <= 2
    # the south wall seen at x = 5 (half way): the mean of the two ends
    south = w.renderer.render(np.array([[5.2, 2.5, -np.pi / 2]]), 64, depth=False).rgb[0, 32, 32]
    south = south.astype(float)
    assert np.abs(south - np.array([125, 30, 125]) * _shade([0.0, 1.0, 0.0])).max() <= 4


def test_a_two_storey_mesh_is_cut_to_the_storey_asked_for(tmp_path):
    v, f, uv = two_rooms()
    v2 = v + [0.0, 0.0, 3.0]
    up_f = f + len(v)
    path = write_mesh(tmp_path / "two.obj", np.r_[v, v2], np.r_[f, up_f], np.r_[uv, uv])
    c = Cache(tmp_path / "cache")
    low = import_scene(path, "low", cache=c)
    assert low["floor_height_m"] == pytest.approx(0.0, abs=1e-6) and low["triangles_kept"] == len(f)
    high = import_scene(path, "high", ImportConfig(floor_height=3.0), cache=c)
    assert high["triangles_kept"] == len(f) and high["storey_height_m"] == pytest.approx(2.5, abs=1e-4)
    assert high["lattice_states"] == low["lattice_states"]


def _refused(argv, cache_root, capsys, needle):
    assert main(["--cache-dir", str(cache_root), "scenes", "import", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and needle in err, err
    assert _scene_files(cache_root) == []


def test_bad_meshes_are_refused_in_one_line_and_leave_nothing(tmp_path, capsys):
    root = tmp_path / "cache"
    junk = tmp_path / "junk.obj"
    junk.write_bytes(b"\x00\x01 this is not a mesh")
    _refused([str(junk), "--name", "junk"], root, capsys, "cannot read a triangle mesh")
    v, f, uv = two_rooms()
    walls = [k for k, tri in enumerate(f) if np.ptp(v[tri][:, 2]) > 0]  # no floor, no ceiling
    p = write_mesh(tmp_path / "walls.obj", v, f[walls], uv)
    _refused([str(p), "--name", "walls"], root, capsys, "no upward-facing surface")
    small = two_rooms(width=1.6, depth=1.6, door=(0.2, 1.4))
    p = write_mesh(tmp_path / "small.obj", *small)
    _refused([str(p), "--name", "small"], root, capsys, "too small for a path-following episode")
    p = write_mesh(tmp_path / "rooms.obj", v, f, uv)
    _refused([str(p), "--name", "rooms", "--units", "km"], root, capsys, "units = 'km'")
    _refused([str(p), "--name", "Rooms!"], root, capsys, "scene name 'Rooms!' is not allowed")
    _refused([str(p), "--name", "rooms", "--units", "mm"], root, capsys,
             "no traversable space; check --units (mm)")
    big = write_mesh(tmp_path / "big.obj", v, f, uv, scale=1000.0)  # millimetres read as metres
    _refused([str(big), "--name", "rooms"], root, capsys,
             "more than max_side_m = 300 m a side: check --units (m)")
    assert main(["--cache-dir", str(root), "scenes", "import", str(p), "--name", "rooms"]) == 0
    capsys.readouterr()
    assert main(["--cache-dir", str(root), "scenes", "import", str(p), "--name", "rooms"]) == 2
    assert "already imported" in capsys.readouterr().err
    assert [c["name"] for c in imported_scenes(Cache(root))] == ["rooms"]
    with pytest.raises(SceneImportError, match="no imported scene has seed"):
        load_world(scene_seed("other"), cache=Cache(root))


def test_a_noisy_dense_offset_scan_gives_the_clean_mesh_lattice(tmp_path):
    """A scan's floor is bumpy and its frame arbitrary: the two rooms split into 64x the
    triangles, every vertex moved by N(0, 5 mm) vertically, the whole shifted in space."""
    import trimesh

    v, f, uv = two_rooms()
    c = Cache(tmp_path / "cache")
    clean = import_scene(write_mesh(tmp_path / "a.obj", v, f, uv), "clean", cache=c)
    m = trimesh.Trimesh(v, f, process=False)
    for _ in range(3):
        m = m.subdivide()
    vv = m.vertices.copy()
    vv[:, 2] += np.random.default_rng(0).normal(0.0, 0.005, len(vv))
    vv += [3.0, -2.0, 1.3]
    grey = np.full((len(vv), 4), 180, np.uint8)
    noisy = import_scene(write_mesh(tmp_path / "b.ply", vv, m.faces, vertex_colors=grey), "noisy", cache=c)
    assert noisy["triangles_kept"] == 64 * len(f)
    assert noisy["floor_height_m"] == pytest.approx(1.3, abs=0.01)
    for k in ("lattice_states", "traversable_m2", "width_m", "depth_m"):
        assert noisy[k] == clean[k], k

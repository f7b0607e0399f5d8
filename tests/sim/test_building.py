"""Tests of the procedural office generator (sim.building) and its textures (sim.textures)."""

from __future__ import annotations

import dataclasses

import networkx as nx
import numpy as np
import pytest

from sim.building import (
    FRAME_W,
    GENERATOR_VERSION,
    BuildingConfig,
    door_clear_zone,
    generate_building,
    generate_building_and_layout,
)
from sim.config import ConfigError, to_dict
from sim.scene import CLASS_ID, FURNITURE_CLASSES, Building
from sim.textures import TILE_KINDS, TextureRequests, build_tiles, render_kind, sample_palette

#: Geometry does not depend on the tile size: tiny tiles keep plan-level tests fast.
FAST = BuildingConfig(texture_px=16)
SEEDS = range(6)


@pytest.fixture(scope="module")
def default_building():
    return generate_building_and_layout(0)


@pytest.fixture(scope="module")
def fast_buildings():
    return {s: generate_building_and_layout(s, FAST) for s in SEEDS}


def _overlap(a, b, eps=1e-6) -> bool:
    return a[0] < b[2] - eps and b[0] < a[2] - eps and a[1] < b[3] - eps and b[1] < a[3] - eps


def _normals(b: Building) -> np.ndarray:
    v = b.vertices.astype(np.float64)[b.triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _visible_wall_tris(b: Building, hidden_tile: int) -> np.ndarray:
    """Vertical wall triangles that are not hidden (wall tops / behind door jambs)."""
    wall = b.tri_class == CLASS_ID["wall"]
    vertical = np.abs(_normals(b)[:, 2]) < 1e-6
    return np.flatnonzero(wall & vertical & (b.tri_tile != hidden_tile))


# ----------------------------------------------------------------------------- determinism
def test_same_seed_same_bytes_and_different_seeds_differ():
    cfg = BuildingConfig(footprint_m=(12.0, 16.0), texture_px=32)
    a = generate_building(3, cfg)
    b = generate_building(3, cfg)
    c = generate_building(4, cfg)
    assert a.mesh_sha256() == b.mesh_sha256()
    assert a.mesh_sha256() != c.mesh_sha256()
    assert a.rooms == b.rooms and a.doors == b.doors


def test_metadata_and_roundtrip(default_building):
    b, _ = default_building
    assert b.building_id == "b000000"
    assert b.generator_version == GENERATOR_VERSION
    assert b.config == to_dict(BuildingConfig())
    assert generate_building(7, FAST, building_id="x").building_id == "x"
    back = Building.from_bytes(b.to_bytes())
    assert back.mesh_sha256() == b.mesh_sha256()
    assert back.meta() == b.meta()


def test_bad_seed_raises():
    with pytest.raises(ValueError, match="seed"):
        generate_building(-1, FAST)


# ----------------------------------------------------------------------------- plan ranges
def test_footprint_height_and_door_widths_in_range(fast_buildings):
    cfg = FAST
    for seed, (b, lay) in fast_buildings.items():
        lo, hi = cfg.footprint_m
        assert lo <= b.width <= hi and lo <= b.depth <= hi, seed
        assert cfg.wall_height_m[0] <= b.wall_height <= cfg.wall_height_m[1]
        assert cfg.wall_thickness_m[0] <= lay.wall_thickness <= cfg.wall_thickness_m[1]
        v = b.vertices
        assert v[:, 0].min() >= -1e-4 and v[:, 0].max() <= b.width + 1e-4
        assert v[:, 1].min() >= -1e-4 and v[:, 1].max() <= b.depth + 1e-4
        assert v[:, 2].min() >= 0.0 and abs(v[:, 2].max() - b.wall_height) < 1e-4
        kinds = [r.kind for r in b.rooms]
        assert set(kinds) <= {"office", "conference", "open_area", "storage", "lobby", "corridor"}
        assert kinds.count("lobby") == 1 and "corridor" in kinds
        real = [d for d in b.doors if not kinds[d.rooms[0]] == kinds[d.rooms[1]] == "corridor"]
        assert real
        for d in real:
            assert cfg.door_width_m[0] - 1e-9 <= d.width <= cfg.door_width_m[1] + 1e-9, (seed, d)
        for d in b.doors:  # junctions: corridor to corridor, corridor-wide
            if d not in real:
                assert cfg.corridor_width_m[0] - 1e-6 <= d.width <= cfg.corridor_width_m[1] + 1e-6
        for r in b.rooms:  # clear room rectangles do not overlap
            assert r.xmax > r.xmin and r.ymax > r.ymin
        rects = [(r.xmin, r.ymin, r.xmax, r.ymax) for r in b.rooms]
        assert not any(_overlap(a, c) for i, a in enumerate(rects) for c in rects[i + 1:])


@pytest.mark.slow
def test_footprint_spans_its_allowed_range():
    cfg = BuildingConfig(footprint_m=(9.0, 60.0), texture_px=16, clutter=0.0)
    sizes = [generate_building(s, cfg) for s in range(8)]
    sides = np.array([[b.width, b.depth] for b in sizes])
    assert sides.min() >= 9.0 and sides.max() <= 60.0
    assert sides.max() - sides.min() > 10.0  # sampled per building, not fixed


def test_door_graph_connects_all_rooms(fast_buildings):
    for seed, (b, _) in fast_buildings.items():
        g = nx.Graph()
        g.add_nodes_from(range(len(b.rooms)))
        g.add_edges_from(d.rooms for d in b.doors)
        assert nx.is_connected(g), seed
        # every room but corridors has a door; doors join rooms that touch the door point
        for d in b.doors:
            for k in d.rooms:
                r = b.rooms[k]
                assert r.xmin - 0.2 <= d.x <= r.xmax + 0.2 and r.ymin - 0.2 <= d.y <= r.ymax + 0.2


def test_door_openings_are_clear(fast_buildings):
    """No wall or frame geometry inside any door's clear opening (width x wall x height)."""
    for seed, (b, lay) in fast_buildings.items():
        tri = b.vertices.astype(np.float64)[b.triangles]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        solid = np.isin(b.tri_class, [CLASS_ID["wall"], CLASS_ID["door_frame"]])
        t = lay.wall_thickness
        for d in b.doors:
            h, e = d.width / 2, 1e-3
            if d.axis == "x":
                box_lo = (d.x - h + e, d.y - t / 2 - 0.05, e)
                box_hi = (d.x + h - e, d.y + t / 2 + 0.05, lay.door_height - e)
            else:
                box_lo = (d.x - t / 2 - 0.05, d.y - h + e, e)
                box_hi = (d.x + t / 2 + 0.05, d.y + h - e, lay.door_height - e)
            inside = solid & np.all(lo < box_hi, axis=1) & np.all(hi > box_lo, axis=1)
            assert not inside.any(), (seed, d)


def test_door_frames_surround_framed_doors(default_building):
    b, lay = default_building
    frame = b.tri_class == CLASS_ID["door_frame"]
    v = b.vertices[b.triangles[frame]].reshape(-1, 3)
    kinds = [r.kind for r in b.rooms]
    for d in b.doors:
        if kinds[d.rooms[0]] == kinds[d.rooms[1]] == "corridor":
            continue
        along = v[:, 0] - d.x if d.axis == "x" else v[:, 1] - d.y
        across = v[:, 1] - d.y if d.axis == "x" else v[:, 0] - d.x
        near = np.abs(across) < lay.wall_thickness
        # jambs on both sides, just outside the clear width
        assert np.any(near & np.isclose(along, -d.width / 2 - FRAME_W, atol=1e-3))
        assert np.any(near & np.isclose(along, d.width / 2 + FRAME_W, atol=1e-3))


# ----------------------------------------------------------------------------- furniture
def test_furniture_clear_of_doors_and_each_other(fast_buildings):
    for seed, (b, lay) in fast_buildings.items():
        zones = [door_clear_zone(d, lay.wall_thickness, lay.door_clearance) for d in b.doors]
        items = [(f.xmin, f.ymin, f.xmax, f.ymax) for f in lay.furniture]
        assert items, seed
        for i, a in enumerate(items):
            assert not any(_overlap(a, z) for z in zones), (seed, lay.furniture[i])
            assert not any(_overlap(a, c) for c in items[i + 1:]), (seed, lay.furniture[i])
            r = b.rooms[lay.furniture[i].room]
            assert r.xmin - 1e-6 <= a[0] and a[2] <= r.xmax + 1e-6
            assert r.ymin - 1e-6 <= a[1] and a[3] <= r.ymax + 1e-6
        # and from the mesh: no furniture vertex strictly inside a door zone
        fv = b.vertices[b.triangles[b.tri_class >= CLASS_ID["desk"]]].reshape(-1, 3)
        for z in zones:
            inside = (fv[:, 0] > z[0] + 1e-4) & (fv[:, 0] < z[2] - 1e-4) & \
                     (fv[:, 1] > z[1] + 1e-4) & (fv[:, 1] < z[3] - 1e-4)
            assert not inside.any(), (seed, z)


def test_clutter_zero_gives_empty_rooms():
    b, lay = generate_building_and_layout(2, BuildingConfig(clutter=0.0, texture_px=16))
    assert lay.furniture == ()
    assert not np.isin(b.tri_class, [CLASS_ID[c] for c in FURNITURE_CLASSES]).any()


@pytest.mark.slow
def test_more_clutter_more_furniture():
    def items(seed, clutter):
        cfg = BuildingConfig(clutter=clutter, texture_px=16)
        return len(generate_building_and_layout(seed, cfg)[1].furniture)

    n = [sum(items(s, c) for s in range(3)) for c in (0.5, 2.0)]
    assert n[1] > n[0]


def test_rooms_stay_traversable(fast_buildings):
    """Every room has valid 40 cm lattice nodes, and every node at least 0.25 m from walls and
    furniture footprints is valid (reachable from the rest of the building)."""
    from sim.lattice import Lattice

    for seed in (0, 1, 2):
        b, lay = fast_buildings[seed]
        lat = Lattice.from_building(b)
        iy, ix = np.mgrid[0:lat.shape[0], 0:lat.shape[1]]
        xy = lat.node_xy(ix, iy)
        x, y = xy[..., 0], xy[..., 1]
        m = 0.25
        far = np.ones(x.shape, bool)
        for f in lay.furniture:
            far &= ~((x > f.xmin - m) & (x < f.xmax + m) & (y > f.ymin - m) & (y < f.ymax + m))
        for k, r in enumerate(b.rooms):
            inside = (x > r.xmin) & (x < r.xmax) & (y > r.ymin) & (y < r.ymax)
            assert (inside & lat.node_valid).any(), (seed, k, r)
            clear = far & (x > r.xmin + m) & (x < r.xmax - m) & (y > r.ymin + m) & (y < r.ymax - m)
            assert lat.node_valid[clear].all(), (seed, k, r)


# ----------------------------------------------------------------------------- semantics
def test_default_building_has_all_structural_classes_and_furniture(default_building):
    b, lay = default_building
    present = set(np.unique(b.tri_class).tolist())
    for name in ("wall", "floor", "ceiling", "door_frame"):
        assert CLASS_ID[name] in present, name
    furniture = {c for c in FURNITURE_CLASSES if CLASS_ID[c] in present}
    assert len(furniture) >= 4, furniture
    assert {f.kind for f in lay.furniture} == furniture
    # floors at z = 0, ceilings at the wall height
    for name, z in (("floor", 0.0), ("ceiling", b.wall_height)):
        v = b.vertices[b.triangles[b.tri_class == CLASS_ID[name]]]
        assert np.allclose(v[..., 2], z, atol=1e-4)


def test_every_panel_gets_its_own_tile(default_building):
    """Defaults: each visible wall panel (one quad, two triangles) has a unique tile, panels
    are at most panel_m along the wall, and UVs span the tile."""
    b, lay = default_building
    idx = _visible_wall_tris(b, lay.hidden_tile)
    tiles, counts = np.unique(b.tri_tile[idx], return_counts=True)
    assert len(tiles) > 100
    assert (counts == 2).all()
    v = b.vertices[b.triangles[idx]]
    span = np.maximum(np.ptp(v[..., 0], axis=1), np.ptp(v[..., 1], axis=1))
    assert span.max() <= BuildingConfig().panel_m + 1e-4
    uv = b.tri_uv[idx].reshape(-1, 2)
    assert uv.min() == 0.0 and uv.max() == 1.0
    floors = b.tri_tile[b.tri_class == CLASS_ID["floor"]]
    assert len(np.unique(floors)) > len(floors) // 3  # one tile per panel (doors: thresholds)


# ----------------------------------------------------------------------------- textures
@pytest.mark.slow
def test_texture_richness_zero_is_flat_and_default_is_rich(default_building):
    b, lay = default_building
    rich_std = b.tiles[np.unique(b.tri_tile[_visible_wall_tris(b, lay.hidden_tile)])]
    rich_std = rich_std.reshape(len(rich_std), -1, 3).std(axis=1).mean(axis=1)
    assert np.median(rich_std) > 8.0

    cfg = BuildingConfig(texture_richness=0.0, texture_px=32, footprint_m=(12.0, 16.0))
    f, flay = generate_building_and_layout(0, cfg)
    walls = f.tiles[np.unique(f.tri_tile[_visible_wall_tris(f, flay.hidden_tile)])]
    assert len(walls) > 10
    assert walls.reshape(len(walls), -1, 3).std(axis=1).max() == 0.0
    # the geometry does not depend on the texture knobs
    g = generate_building(0, dataclasses.replace(cfg, texture_richness=1.0))
    assert np.array_equal(f.vertices, g.vertices) and np.array_equal(f.tri_class, g.tri_class)


def test_texture_repetition_shares_one_tile():
    cfg = BuildingConfig(texture_px=16, footprint_m=(12.0, 16.0))
    b0, l0 = generate_building_and_layout(1, cfg)
    b1, l1 = generate_building_and_layout(1, dataclasses.replace(cfg, texture_repetition=1.0))
    t0 = b0.tri_tile[_visible_wall_tris(b0, l0.hidden_tile)]
    t1 = b1.tri_tile[_visible_wall_tris(b1, l1.hidden_tile)]
    assert len(np.unique(t0)) == len(t0) // 2  # unique per panel (two triangles each)
    assert len(np.unique(t1)) == 1
    assert len(b1.tiles) < 5
    bh = generate_building(1, dataclasses.replace(cfg, texture_repetition=0.5))
    share = np.mean(bh.tri_tile == 0)
    assert 0.3 < share < 0.7


def test_render_kind_shapes_and_flat_base():
    rng = np.random.default_rng(0)
    pal = sample_palette(rng)
    base = np.array([[0.2, 0.5, 0.8], [0.9, 0.1, 0.3]], np.float32)
    for kind in TILE_KINDS:
        t = render_kind(kind, base, rng, size=24)
        assert t.shape == (2, 24, 24, 3) and t.dtype == np.uint8
        flat = render_kind(kind, base, rng, size=24, richness=0.0)
        assert (flat == np.rint(base * 255).astype(np.uint8)[:, None, None, :]).all(), kind
    req = TextureRequests()
    for kind in TILE_KINDS:
        req.add(kind, group="wall")
    tiles, p2t = build_tiles(req, rng, size=24, palette=pal)
    assert tiles.shape == (len(TILE_KINDS), 24, 24, 3) and sorted(p2t) == list(range(len(p2t)))
    with pytest.raises(ValueError, match="unknown tile kind"):
        req.add("marble", group="wall")


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("texture_richness", 1.5),
        ("texture_repetition", -0.1),
        ("clutter", 3.0),
        ("footprint_m", (5.0, 20.0)),
        ("footprint_m", (30.0, 20.0)),
        ("wall_height_m", (2.7, 9.0)),
        ("door_width_m", (0.8, 2.5)),
        ("corridor_width_m", (0.5, 2.0)),
        ("texture_px", 8),
        ("texture_px", 96.0),
        ("panel_m", 0.1),
        ("door_height_m", 2.6),  # above the lowest ceiling minus the lintel
    ],
)
def test_bad_config_raises_config_error(field, value):
    with pytest.raises(ConfigError, match=rf"BuildingConfig\.{field}"):
        BuildingConfig(**{field: value})


def test_config_error_names_the_range():
    msg = r"BuildingConfig\.texture_richness = 1\.5 is out of range \[0\.0, 1\.0\]"
    with pytest.raises(ConfigError, match=msg):
        BuildingConfig(texture_richness=1.5)

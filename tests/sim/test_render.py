"""Renderer tests against a box building whose geometry is known exactly."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import sim.renderer
from sim import render as R
from sim.config import ConfigError
from sim.render import CameraConfig, Renderer, cam_from_world, intrinsics, world_from_cam
from sim.scene import CLASS_ID
from sim.testing import box_building

W, D, H = 6.0, 4.0, 3.0


@pytest.fixture(scope="module")
def room():
    return box_building(W, D, H)


@pytest.fixture(scope="module")
def renderer(room):
    return Renderer(room)


def analytic_box(pose, res, cam: CameraConfig):
    """Expected z-depth and class per pixel for a camera inside the empty box room.

    The room is convex, so the first hit is the nearest of the six planes in
    front of the camera. Returns (depth, class, ambiguous) where ambiguous marks
    pixels whose two nearest planes are within 1 % (edges and corners)."""
    k = intrinsics(res, cam.hfov_deg)
    uu, vv = np.meshgrid(np.arange(res) + 0.5, np.arange(res) + 0.5)
    dcam = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones_like(uu)], -1)
    rwc = world_from_cam(pose, cam)[:3, :3]
    d = dcam @ rwc.T  # world directions with unit camera z: t is z-depth
    o = np.array([pose[0], pose[1], cam.height_m])
    planes = [  # (axis, coordinate, class)
        (0, 0.0, "wall"), (0, W, "wall"), (1, 0.0, "wall"), (1, D, "wall"),
        (2, 0.0, "floor"), (2, H, "ceiling"),
    ]
    ts = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, c, _ in planes:
            t = (c - o[axis]) / d[..., axis]
            ts.append(np.where(t > 0, t, np.inf))
    ts = np.stack(ts)
    order = np.sort(ts, axis=0)
    idx = np.argmin(ts, axis=0)
    cls = np.array([CLASS_ID[p[2]] for p in planes], np.uint8)[idx]
    ambiguous = order[1] < order[0] * 1.01
    return order[0], cls, ambiguous


# ------------------------------------------------------------------- camera and config


@pytest.mark.parametrize("field,value", [
    ("hfov_deg", 5.0), ("hfov_deg", 175.0), ("height_m", 0.0), ("height_m", 3.5),
    ("tilt_deg", 70.0), ("tilt_deg", -61.0), ("hfov_deg", "wide"),
])
def test_camera_config_rejects_bad_values(field, value):
    with pytest.raises(ConfigError, match=field):
        CameraConfig(**{field: value})


def test_camera_config_defaults_valid():
    c = CameraConfig()
    assert (c.hfov_deg, c.height_m, c.tilt_deg) == (60.0, 1.2, 0.0)


def test_intrinsics():
    k = intrinsics(64, 90.0)
    assert k.shape == (3, 3)
    np.testing.assert_allclose(k, [[32, 0, 32], [0, 32, 32], [0, 0, 1]], atol=1e-12)
    f = intrinsics(100, 60.0)[0, 0]
    assert f == pytest.approx(50 / math.tan(math.radians(30)))


def test_extrinsics_frames():
    cam = CameraConfig(tilt_deg=0.0, height_m=1.5)
    pose = (2.0, 1.0, math.pi / 2)  # looking north
    wc = world_from_cam(pose, cam)
    cw = cam_from_world(pose, cam)
    np.testing.assert_allclose(wc @ cw, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(wc[:3, 3], [2.0, 1.0, 1.5])
    np.testing.assert_allclose(wc[:3, 2], [0, 1, 0], atol=1e-12)  # z forward = north
    np.testing.assert_allclose(wc[:3, 1], [0, 0, -1], atol=1e-12)  # y down
    np.testing.assert_allclose(wc[:3, 0], [1, 0, 0], atol=1e-12)  # x right = east
    # A point 3 m north of the camera, at camera height, is on the optical axis.
    p = cw @ np.array([2.0, 4.0, 1.5, 1.0])
    np.testing.assert_allclose(p[:3], [0, 0, 3], atol=1e-12)
    # Tilt pitches the optical axis down.
    wc_t = world_from_cam(pose, CameraConfig(tilt_deg=30.0))
    np.testing.assert_allclose(wc_t[:3, 2], [0, math.cos(math.pi / 6), -0.5], atol=1e-12)
    # Batched variant agrees with single poses.
    poses = np.array([[0, 0, 0.1], [1, 2, -2.0]])
    np.testing.assert_allclose(cam_from_world(poses, cam)[1], cam_from_world(poses[1], cam))


def test_rays_equal_create_rays_pinhole(renderer):
    import open3d as o3d

    for pose, cam in [((1.0, 2.0, 0.3), CameraConfig()),
                      ((4.0, 1.0, -2.0), CameraConfig(hfov_deg=90.0, tilt_deg=25.0, height_m=0.8))]:
        res = 48
        ours = renderer.rays(pose, res, cam)[0]
        ref = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(intrinsics(res, cam.hfov_deg)),
            o3d.core.Tensor(cam_from_world(pose, cam)), res, res).numpy()
        assert ours.shape == ref.shape == (res, res, 6)
        np.testing.assert_allclose(ours, ref, atol=2e-5)


# ------------------------------------------------------------------- depth and semantics


def test_depth_facing_wall_constant(renderer):
    # Facing the x = 6 wall from x = 1: the wall's pixels all have z-depth 5.
    out = renderer.render((1.0, 2.0, 0.0), 64, semantic=True)
    depth, sem = out.depth[0], out.semantic[0]
    # Columns 12..51 see the far wall's full width (2 m either side at 5 m is 22 px).
    wall = sem[:, 12:52] == CLASS_ID["wall"]
    assert wall.sum() > 500
    np.testing.assert_allclose(depth[:, 12:52][wall], 5.0, rtol=1e-5)
    # The side walls (y = 0 and y = 4) are nearer than 5 m.
    side = sem[:, :8] == CLASS_ID["wall"]
    assert side.any() and (depth[:, :8][side] < 5.0).all()
    # Floor pixels below the horizon: depth = height / tan(angle below horizon).
    k = intrinsics(64)
    rows = np.arange(64) + 0.5
    tan_below = (rows - k[1, 2]) / k[1, 1]
    for v in range(40, 64):
        floor = sem[v] == CLASS_ID["floor"]
        if floor.any():
            np.testing.assert_allclose(depth[v, floor], 1.2 / tan_below[v], rtol=1e-5)
    assert (sem[63] == CLASS_ID["floor"]).all()


def test_semantic_floor_wall_ceiling(renderer):
    sem = renderer.render((1.0, 2.0, 0.0), 64, semantic=True, depth=False).semantic[0]
    assert (sem[-1, 20:44] == CLASS_ID["floor"]).all()
    assert (sem[0, 20:44] == CLASS_ID["ceiling"]).all()
    assert (sem[30:34, 20:44] == CLASS_ID["wall"]).all()


@pytest.mark.parametrize("pose,cam", [
    ((1.0, 2.0, 0.0), CameraConfig()),
    ((4.3, 0.7, 2.2), CameraConfig(tilt_deg=20.0)),
    ((3.0, 3.1, -1.0), CameraConfig(hfov_deg=100.0, height_m=2.0, tilt_deg=-15.0)),
])
def test_depth_and_class_match_analytic_box(renderer, pose, cam):
    res = 40
    out = renderer.render(pose, res, semantic=True, camera=cam)
    exp_d, exp_c, amb = analytic_box(pose, res, cam)
    np.testing.assert_allclose(out.depth[0], exp_d, rtol=1e-4)
    assert (out.semantic[0][~amb] == exp_c[~amb]).all()
    assert (~amb).sum() > 0.9 * res * res


def test_misses_are_void(renderer):
    # Outside the room looking away from it: nothing is hit.
    out = renderer.render((-5.0, 2.0, math.pi), 16, semantic=True)
    assert np.isinf(out.depth).all()
    assert (out.semantic == 0).all()
    assert (out.rgb == 0).all()
    # Looking at it from outside: the (zero-thickness) wall is hit from behind.
    out = renderer.render((-5.0, 2.0, 0.0), 16, semantic=True)
    assert (out.semantic == CLASS_ID["wall"]).any()


def test_obstacle_box_depth():
    b = box_building(W, D, H, boxes=((3.0, 1.0, 0.0, 4.0, 3.0, 2.0, "cabinet"),))
    out = Renderer(b).render((1.0, 2.0, 0.0), 33, semantic=True)
    # The centre pixel looks straight along +x at the box face at x = 3.
    assert out.semantic[0, 16, 16] == CLASS_ID["cabinet"]
    assert out.depth[0, 16, 16] == pytest.approx(2.0, rel=1e-5)


def test_texture_orientation():
    # Wall x = W (tile 5): u runs to image right, v (tile rows) runs down.
    b = box_building(W, D, H)
    tiles = b.tiles.copy()
    s = tiles.shape[1]
    tiles[5] = 0
    tiles[5, : s // 2, : s // 2] = (250, 0, 0)  # top-left red
    tiles[5, : s // 2, s // 2:] = (0, 250, 0)  # top-right green
    tiles[5, s // 2:, : s // 2] = (0, 0, 250)  # bottom-left blue
    tiles[5, s // 2:, s // 2:] = (250, 250, 250)  # bottom-right white
    b = dataclasses.replace(b, tiles=tiles)
    r = Renderer(b, camera=CameraConfig(height_m=1.5))
    out = r.render((1.0, 2.0, 0.0), 64, semantic=True)
    rgb = out.rgb[0].astype(int)
    k = intrinsics(64)

    def pix(y, z):  # pixel of the wall point (6, y, z) seen from (1, 2, 1.5)
        u = k[0, 2] + k[0, 0] * (2.0 - y) / 5.0
        v = k[1, 2] + k[1, 1] * (1.5 - z) / 5.0
        return rgb[int(v), int(u)]

    # Points off the quad's diagonal, in both of its triangles.
    for y, z, colour in [(3.2, 2.5, 0), (2.5, 1.9, 0), (0.6, 2.6, 1), (1.2, 2.0, 1),
                         (3.3, 0.4, 2), (2.8, 1.0, 2)]:
        c = pix(y, z)
        assert c[colour] > 100 and np.delete(c, colour).max() < 10, (y, z, c)
    for y, z in [(0.5, 0.3), (1.5, 1.0)]:
        assert pix(y, z).min() > 100


def test_texture_matches_analytic_lookup(room):
    # Every pixel of the far wall x = W shows the texel (row = (H - z) / H * S,
    # col = (D - y) / D * S) of its tile, times the wall's Lambert factor.
    r = Renderer(room)
    res = 96
    out = r.render((1.0, 2.0, 0.0), res, semantic=True)
    k = intrinsics(res)
    uu, vv = np.meshgrid(np.arange(res) + 0.5, np.arange(res) + 0.5)
    y = 2.0 - 5.0 * (uu - k[0, 2]) / k[0, 0]
    z = 1.2 - 5.0 * (vv - k[1, 2]) / k[1, 1]
    on = (y > 0.05) & (y < D - 0.05) & (z > 0.05) & (z < H - 0.05)
    s = room.tiles.shape[1]
    col = np.clip(((D - y) / D * s).astype(int), 0, s - 1)
    row = np.clip(((H - z) / H * s).astype(int), 0, s - 1)
    shade = R.AMBIENT + (1 - R.AMBIENT) * abs(R.LIGHT_DIR[0])
    expect = room.tiles[5][row, col].astype(float) * shade
    err = np.abs(out.rgb[0].astype(float) - expect).max(axis=-1)[on]
    assert on.sum() > 2000
    assert (err <= 2.5).mean() > 0.97  # texel boundaries may round either way


def test_mipmap_levels():
    # A one-texel checkerboard (0 / 100) plus a two-texel one (0 / 100) on the far wall.
    # Level 1 (2x2 means) is a two-texel checker of 50 / 150, level 2 a flat 100. At a
    # footprint of 2-4 texels per pixel (level 1) every wall pixel is 50 or 150; without
    # mipmaps the one-texel checker aliases through (0 ... 200).
    b = box_building(W, D, H, tile_px=32)
    tiles = b.tiles.copy()
    yy, xx = np.mgrid[:32, :32]
    pattern = ((yy + xx) % 2) * 100 + ((yy // 2 + xx // 2) % 2) * 100
    tiles[5] = pattern[..., None].astype(np.uint8)
    b = dataclasses.replace(b, tiles=tiles)
    shade = R.AMBIENT + (1 - R.AMBIENT) * abs(R.LIGHT_DIR[0])
    pose = (1.0, 2.0, 0.0)  # 5 m from the wall; ~9.2 texels per metre
    far_px = 5.0 / intrinsics(16)[0, 0] * 9.24
    assert 2.0 < far_px < 4.0
    mip = Renderer(b).render(pose, 16, semantic=True)
    flat = Renderer(b, mipmap=False).render(pose, 16)
    wall = (mip.semantic[0] == CLASS_ID["wall"]) & (mip.depth[0] > 4.99)
    assert wall.sum() > 30
    v = mip.rgb[0][wall].astype(float)
    lo, hi = np.abs(v - 50 * shade).max(axis=1) <= 1.5, np.abs(v - 150 * shade).max(axis=1) <= 1.5
    assert (lo | hi).all() and lo.any() and hi.any()
    fv = flat.rgb[0][wall].astype(float)
    assert (fv.max(axis=1) < 40 * shade).any() or (fv.min(axis=1) > 160 * shade).any()
    # Close up (footprint < 1 texel) the level-0 texels are used: identical images.
    near_a = Renderer(b).render(pose, 256, depth=False).rgb
    near_b = Renderer(b, mipmap=False).render(pose, 256, depth=False).rgb
    wall_hi = Renderer(b).render(pose, 256, semantic=True, rgb=False).semantic == CLASS_ID["wall"]
    assert (near_a[wall_hi] == near_b[wall_hi]).all()


# ------------------------------------------------------------------- images


def test_deterministic(room, renderer):
    pose = (2.0, 1.5, 0.7)
    a = renderer.render(pose, 64, semantic=True)
    b = renderer.render(pose, 64, semantic=True)
    c = Renderer(room, nthreads=1).render(pose, 64, semantic=True)
    for x in (b, c):
        assert a.rgb.tobytes() == x.rgb.tobytes()
        assert a.depth.tobytes() == x.depth.tobytes()
        assert a.semantic.tobytes() == x.semantic.tobytes()


def test_batched_equals_single_and_chunking(renderer, monkeypatch):
    poses = np.array([[1.0, 1.0, 0.0], [5.0, 3.0, 2.0], [3.0, 2.0, -1.2]])
    batch = renderer.render(poses, 32, semantic=True)
    assert batch.rgb.shape == (3, 32, 32, 3) and batch.rgb.dtype == np.uint8
    assert batch.depth.shape == (3, 32, 32) and batch.depth.dtype == np.float32
    assert batch.semantic.shape == (3, 32, 32) and batch.semantic.dtype == np.uint8
    for i in range(3):
        one = renderer.render(poses[i], 32, semantic=True)
        assert one.rgb.shape == (1, 32, 32, 3)
        assert one.rgb.tobytes() == batch.rgb[i].tobytes()
        assert one.depth.tobytes() == batch.depth[i].tobytes()
    monkeypatch.setattr(sim.renderer, "MAX_RAYS_PER_CAST", 1000)
    monkeypatch.setattr(sim.renderer, "SHADE_BLOCK", 333)
    chunked = renderer.render(poses, 32, semantic=True)
    assert chunked.rgb.tobytes() == batch.rgb.tobytes()
    assert chunked.depth.tobytes() == batch.depth.tobytes()
    assert chunked.semantic.tobytes() == batch.semantic.tobytes()


def test_not_degenerate(renderer):
    rgb = renderer.render((1.5, 1.0, 0.6), 64, depth=False).rgb[0]
    assert rgb.std() > 15
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 200


def test_resolutions_agree(renderer):
    import cv2

    pa, pb = (1.0, 2.0, 0.3), (4.5, 1.0, 2.5)
    a64 = renderer.render(pa, 64, depth=False).rgb[0].astype(float)
    a224 = renderer.render(pa, 224, depth=False).rgb[0]
    b64 = renderer.render(pb, 64, depth=False).rgb[0].astype(float)
    down = cv2.resize(a224, (64, 64), interpolation=cv2.INTER_AREA).astype(float)
    same = np.abs(down - a64).mean()
    diff = np.abs(b64 - a64).mean()
    assert same < 10
    assert diff > 3 * same


def test_tilt_moves_horizon(renderer):
    def first_floor_row(tilt):
        cam = CameraConfig(tilt_deg=tilt)
        sem = renderer.render((1.0, 2.0, 0.0), 64, semantic=True, camera=cam).semantic[0]
        return int(np.argmax(sem[:, 32] == CLASS_ID["floor"]))

    r0, down, up = first_floor_row(0.0), first_floor_row(15.0), first_floor_row(-10.0)
    # Tilting down moves the floor/wall line (and the horizon) up the image.
    assert down < r0 < up
    k = intrinsics(64)
    expect = k[1, 2] + k[1, 1] * math.tan(math.atan(1.2 / 5.0) - math.radians(15.0))
    assert abs(down - expect) <= 1
    a = renderer.render((1.0, 2.0, 0.0), 64, depth=False).rgb
    b = renderer.render((1.0, 2.0, 0.0), 64, depth=False, camera=CameraConfig(tilt_deg=15.0)).rgb
    assert np.abs(a.astype(int) - b).mean() > 5


@pytest.mark.parametrize("k", [2, 3])
def test_supersample(room, renderer, k):
    import cv2

    pose = np.array([[1.0, 2.0, 0.3], [4.0, 3.0, 3.0]])
    ss = Renderer(room, supersample=k).render(pose, 48, semantic=True)
    base = renderer.render(pose, 48, semantic=True)
    assert ss.rgb.shape == (2, 48, 48, 3) and ss.rgb.dtype == np.uint8
    assert ss.depth.shape == (2, 48, 48) and ss.semantic.shape == (2, 48, 48)
    # Depth and semantics at the native pixel centres.
    np.testing.assert_allclose(ss.depth, base.depth, rtol=1e-5)
    assert (ss.semantic == base.semantic).mean() > 0.999
    # RGB is the k x k box average of the k-times larger image.
    big = renderer.render(pose, 48 * k, depth=False).rgb
    for i in range(2):
        ref = cv2.resize(big[i], (48, 48), interpolation=cv2.INTER_AREA).astype(int)
        assert np.abs(ref - ss.rgb[i]).max() <= 1
    diff = np.abs(ss.rgb.astype(int) - base.rgb).mean()
    assert 0 < diff < 15  # anti-aliased, not identical, same picture


def test_bilinear(room, renderer):
    pose = (1.0, 2.0, 0.3)
    a = renderer.render(pose, 64).rgb.astype(int)
    b = Renderer(room, bilinear=True).render(pose, 64).rgb.astype(int)
    assert 0 < np.abs(a - b).mean() < 15


# ------------------------------------------------------------------- views from above


def test_topdown_semantic_shows_obstacle():
    b = box_building(W, D, H, boxes=((1.0, 0.5, 0.0, 2.0, 1.5, 0.7, "desk"),),
                     walls=((4.0, 2.0, 4.2, 4.0),))
    top = R.topdown_semantic(b, cell_m=0.05)
    assert top.shape == (80, 120) and top.dtype == np.uint8
    # Row index increases with y: desk y in [0.5, 1.5] -> rows 10..29, x in [1, 2] -> cols 20..39.
    assert (top[11:29, 21:39] == CLASS_ID["desk"]).all()
    assert (top[:, :19] == CLASS_ID["floor"]).all()
    assert (top[40:, 60:80] == CLASS_ID["floor"]).all()  # mirrored location: not the desk
    assert (top[41:79, 81:83] == CLASS_ID["wall"]).all()  # inner wall top faces
    assert (top[:39, 81:83] == CLASS_ID["floor"]).all()
    assert not (top == CLASS_ID["ceiling"]).any()


def test_topdown_rgb_and_overview(room):
    b = box_building(W, D, H, boxes=((1.0, 0.5, 0.0, 2.0, 1.5, 0.7, "desk"),))
    img = R.topdown_rgb(b, cell_m=0.1)
    assert img.shape == (40, 60, 3) and img.dtype == np.uint8
    assert img.std() > 10
    ov = R.overview_image(b, size=(96, 64), supersample=1)
    assert ov.shape == (64, 96, 3) and ov.dtype == np.uint8
    assert ov.std() > 10


@pytest.mark.slow
def test_bench_render_smoke(room):
    out = R.bench_render(room, resolutions=(16,), batch=4, repeats=2, processes=(1, 2),
                         window_s=0.1)
    for key in ("fps_16_1proc", "fps_16_2proc", "raycast_fps_16", "frame_over_raycast_16",
                "fps_16_2proc_realistic", "realistic_cost_16_2proc"):
        assert out[key] > 0


# ------------------------------------------------------------------- Filament


@pytest.mark.slow
def test_filament_render_subprocess():
    code = textwrap.dedent("""
        import numpy as np
        from sim.testing import box_building
        from sim.render import CameraConfig
        from sim.filament import render_filament
        b = box_building(6.0, 4.0, 3.0, boxes=((3.0, 1.0, 0.0, 4.0, 3.0, 1.0, "desk"),))
        img = render_filament(b, (1.0, 2.0, 0.0), 64, CameraConfig())
        img2 = render_filament(b, (1.0, 2.0, 0.0), 96, CameraConfig(tilt_deg=10.0))
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8, img.shape
        assert img2.shape == (96, 96, 3), img2.shape
        assert img.std() > 5, img.std()
        print("OK", img.mean())
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0 and "OK" in p.stdout, p.stdout[-2000:] + p.stderr[-4000:]


def test_linear_magnification_changes_only_magnified_pixels(room, renderer):
    pose = (1.0, 2.0, 0.3)
    a = renderer.render(pose, 224).rgb.astype(int)
    lin = Renderer(room, magnify="linear")
    b = lin.render(pose, 224).rgb.astype(int)
    assert 0 < np.abs(a - b).mean() < 15
    # at 16 px every pixel covers many texels: nothing is magnified, the same picture
    assert np.array_equal(renderer.render(pose, 16).rgb, lin.render(pose, 16).rgb)
    with pytest.raises(ValueError, match="magnify"):
        Renderer(room, magnify="cubic")
    assert renderer.magnify == "nearest"  # generated buildings: as they were

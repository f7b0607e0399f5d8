"""Fast first-person rendering of a :class:`~sim.scene.Building` by ray casting.

Open3D's :class:`open3d.t.geometry.RaycastingScene` (Embree) finds, for every
pixel ray, the triangle hit and the barycentric point in it; texture lookup
and shading are then a handful of numpy gathers over per-triangle tables
precomputed once per building.

Frames, poses and the pinhole model are those of :mod:`sim.camera` (metres,
OpenCV camera frame, pixel centres at half-integers). Outputs:

* **Depth** is z-depth (distance along the optical axis, not along the ray),
  float32 metres, ``np.inf`` where the ray hits nothing. Ray directions are
  ``R_wc @ K^-1 [u + 0.5, v + 0.5, 1]`` so Open3D's ``t_hit`` *is* z-depth.
* **Semantic** images hold indices into :data:`~sim.scene.SEMANTIC_CLASSES`;
  0 ("void") where the ray hits nothing, and misses are black in RGB.

Shading: each triangle gets a constant two-sided Lambert factor
``AMBIENT + (1 - AMBIENT) * |n . LIGHT_DIR|`` from its face normal. Textures
are pre-multiplied by that factor once per distinct (tile, shade) pair into an
atlas, so a pixel costs one texel gather. Texture lookup is nearest-neighbor
(``bilinear=True`` for bilinear filtering within the tile) from a mip pyramid
(box-filtered 2x2 levels of square power-of-two tiles): a pixel reads the
level ``floor(log2 f)`` where ``f`` is its footprint in full-resolution texels
(``z / fx`` metres times the triangle's texel density), which removes most of
the aliasing of distant noise textures and makes a 64 px view agree with a
downsampled 224 px one. ``mipmap=False`` always reads full resolution; ``magnify="linear"``
filters the magnified pixels (a footprint under one texel) bilinearly, in a compiled kernel
(:mod:`sim.texture_kernels`): the default for an imported scan's textures (:mod:`sim.scans`),
which are also shaded per pixel; generated buildings read the nearest texel. A
vertex-coloured
mesh (:attr:`~sim.scene.Building.vertex_rgb`, imported scans) interpolates its vertices'
colours with the hit's barycentrics instead, shaded by the same factor.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .camera import CameraConfig, _as_poses, _rot_wc, intrinsics
from .config import check_range
from .scene import CLASS_ID, Building

#: Direction *towards* the fixed directional light (world frame, unit length).
LIGHT_DIR: np.ndarray = (lambda v: v / np.linalg.norm(v))(np.array([0.45, 0.3, 0.84]))
#: Ambient share of the Lambert shading (a surface edge-on to the light gets this).
AMBIENT: float = 0.45
#: Colour of the inside of solids cut open by a cutaway view (``zmax``).
CAP_COLOUR: tuple[int, int, int] = (70, 72, 80)
#: Rays per ``cast_rays`` call at most (whole views are never split): about 2**16 keeps
#: rays, hits and shading temporaries in cache.
MAX_RAYS_PER_CAST: int = 1 << 16
#: Rays shaded per numpy pass (keeps the temporaries in cache).
SHADE_BLOCK: int = 1 << 15


# --------------------------------------------------------------------------- output


@dataclass(frozen=True)
class RenderOutput:
    """Images of a batch of N views (N = 1 for a single (3,) pose: index ``[0]``)."""

    rgb: np.ndarray | None  #: (N, H, W, 3) uint8; black where nothing is hit
    depth: np.ndarray | None  #: (N, H, W) float32 z-depth metres, ``np.inf`` on a miss
    semantic: np.ndarray | None  #: (N, H, W) uint8 class index, 0 on a miss


def _without_classes(building: Building, classes: tuple[str, ...]) -> Building:
    """The same building with every triangle of the given classes removed."""
    drop = np.isin(building.tri_class, [CLASS_ID[c] for c in classes])
    keep = ~drop
    if keep.all():
        return building
    if not keep.any():
        raise ValueError(f"building has only triangles of classes {classes}")
    return dataclasses.replace(
        building,
        triangles=np.ascontiguousarray(building.triangles[keep]),
        tri_class=np.ascontiguousarray(building.tri_class[keep]),
        tri_tile=np.ascontiguousarray(building.tri_tile[keep]),
        tri_uv=np.ascontiguousarray(building.tri_uv[keep]),
    )  # vertices (and their colours) stay: the kept triangles index them as before


# --------------------------------------------------------------------------- renderer


class Renderer:
    """Batched RGB / depth / semantic ray-cast renderer of one building.

    ``nthreads``: Embree threads per ``cast_rays`` (0 = all cores); numpy
    shading is single-threaded. ``supersample=k`` renders RGB at ``k *
    resolution`` and box-averages down (anti-aliasing); depth and semantic are
    always sampled exactly at the native pixel centres: for odd ``k`` they are
    the centre sub-sample of each pixel, for even ``k`` a separate native
    resolution cast. ``camera``: default :class:`CameraConfig` for
    :meth:`render` / :meth:`rays`. ``bilinear``: bilinear texture filtering
    (clamped at tile borders) instead of nearest-neighbor. ``mipmap``: pick the
    texture level from the pixel footprint (see the module docstring; ignored for
    tiles that are not square powers of two). ``magnify``: ``nearest`` or ``linear`` (bilinear
    where a pixel covers less than a texel, with ``mipmap``); None: ``linear`` for a textured
    scan, ``nearest`` otherwise.

    Memory: the pre-shaded pyramid holds about 4/3 x (distinct (tile, shade)
    pairs) x S^2 x 3 bytes, e.g. 210 MB for a generated building with 2,500
    128 px tiles; it is built on the first RGB render (0.5-1 s there), so
    depth- or semantic-only renderers never pay for it.

    Not thread-safe (scratch buffers are reused between calls); use one
    renderer per thread or process.
    """

    def __init__(
        self,
        building: Building,
        *,
        nthreads: int = 0,
        supersample: int = 1,
        camera: CameraConfig | None = None,
        bilinear: bool = False,
        mipmap: bool = True,
        magnify: str | None = None,
    ) -> None:
        import open3d as o3d

        check_range("Renderer", "supersample", supersample, 1, 8, integer=True)
        check_range("Renderer", "nthreads", nthreads, 0, 1024, integer=True)
        self.building = building
        self.nthreads = int(nthreads)
        self.supersample = int(supersample)
        self.camera = camera or CameraConfig()
        self.bilinear = bool(bilinear)
        self.mipmap = bool(mipmap)
        if magnify is None:  # bilinear magnification for textured scans; generated buildings as they were
            scan = building.generator_version.startswith("scan") and not building.vertex_coloured
            magnify = "linear" if scan else "nearest"
        if magnify not in ("nearest", "linear"):
            raise ValueError(f"Renderer magnify = {magnify!r}; choose nearest or linear")
        self.magnify = magnify
        self._o3c = o3d.core
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(building.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(building.triangles).astype(np.uint32)),
        )
        self._prepare_tables()
        self._dirs_cache: dict[tuple[int, float], np.ndarray] = {}
        self._scratch: dict[tuple[str, int], np.ndarray] = {}

    # ---------------------------------------------------------------- tables

    def _prepare_tables(self) -> None:
        """Per-triangle lookup tables with one extra trailing "miss" row.

        Open3D's INVALID_ID (2**32 - 1) viewed as int32 is -1, which numpy's
        ``take`` maps to the last row: misses need no masking.
        """
        b = self.building
        t = b.num_triangles
        n_tiles, th, tw = b.tiles.shape[:3]
        self._th, self._tw = int(th), int(tw)

        v = b.vertices.astype(np.float64)[b.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
        shade = AMBIENT + (1.0 - AMBIENT) * np.abs(n @ LIGHT_DIR)
        self.tri_shade = np.append(shade, 1.0).astype(np.float32)  #: (T+1,) Lambert factor

        # Mip pyramid (square power-of-two tiles only), levels stored one after the
        # other: level l is (S >> l)^2 texels at offset lvl_off[l] within a tile's block.
        sz = int(th)
        self.mipmap = self.mipmap and th == tw and sz >= 2 and (sz & (sz - 1)) == 0
        nlev = sz.bit_length() if self.mipmap else 1
        sizes = [(th >> lv, tw >> lv) for lv in range(nlev)] if self.mipmap else [(th, tw)]
        lvl_off = np.cumsum([0] + [a * b for a, b in sizes])
        block = int(lvl_off[-1])
        # Distinct (quantized shade, tile) pairs, sorted by shade -> pre-shaded atlas blocks
        # (+ a black block for misses). The atlas itself is built on first RGB use.
        levels = 256
        budget = 384 << 20
        # An imported scan (sim.scans: few large textures, a normal per triangle) is shaded per
        # pixel instead: its atlas holds each texture once, unshaded.
        self._shade_pixels = b.generator_version.startswith("scan") and not b.vertex_coloured
        # magnify="linear": magnified pixels bilinear (a GPU's LINEAR magnification with
        # NEAREST_MIPMAP_NEAREST minification)
        self._mag_linear = self.magnify == "linear" and self.mipmap
        key_shade = np.ones_like(shade) if self._shade_pixels else shade
        while True:
            q = np.rint(key_shade * (levels - 1)).astype(np.int64)
            key = q * n_tiles + b.tri_tile.astype(np.int64)
            uniq, inv = np.unique(key, return_inverse=True)
            if (len(uniq) + 1) * block * 3 <= budget or levels <= 8:
                break
            levels //= 2
        if b.tri_tile.size and (b.tri_tile.min() < 0 or b.tri_tile.max() >= n_tiles):
            raise ValueError("Building.tri_tile indexes past Building.tiles")
        if (len(uniq) + 1) * block >= 2**31:
            raise ValueError("building textures too large for int32 texel indices")
        self._pairs = (uniq // n_tiles, uniq % n_tiles, levels)  # (shade level, tile, levels)
        self._sizes = sizes
        self._block = block
        self._atlas_arr: np.ndarray | None = None
        self._nlev = nlev
        self._log2s = max(0, sz.bit_length() - 1)
        # Tables indexed by a float32's biased exponent byte e (= floor(log2 f) + 127):
        # the mip level for a footprint of f level-0 texels and that level's offset.
        e = np.arange(256)
        lv_of_e = np.clip(e - 127, 0, nlev - 1)
        self._lv_of_e = lv_of_e.astype(np.int32)
        self._off_of_e = lvl_off[lv_of_e].astype(np.int32)
        self._lvl_off = lvl_off.astype(np.int64)

        # Texture coordinates in texel units: col = u*tw, row = v*th; per triangle
        # the corner-0 value and the two edge vectors (barycentric b0 -> corner 1, b1 -> 2).
        uv = b.tri_uv.astype(np.float64)
        cols = uv[..., 0] * tw
        rows = uv[..., 1] * th
        tab = np.zeros((6, t + 1), np.float32)
        for i, a in enumerate((cols, rows)):
            tab[3 * i, :t] = a[:, 0]
            tab[3 * i + 1, :t] = a[:, 1] - a[:, 0]
            tab[3 * i + 2, :t] = a[:, 2] - a[:, 0]
        self._uvtab = [np.ascontiguousarray(r) for r in tab]
        base = np.empty(t + 1, np.int32)
        base[:t] = inv.reshape(-1).astype(np.int64) * block
        base[t] = len(uniq) * block
        self._base = base
        # Level-0 texels per metre of each triangle (for the mip level of a pixel).
        area_m = 0.5 * norm[:, 0]
        area_tx = 0.5 * np.abs(tab[1, :t] * tab[5, :t].astype(np.float64) - tab[2, :t] * tab[4, :t])
        dens = np.sqrt(np.divide(area_tx, area_m, out=np.zeros_like(area_m), where=area_m > 0))
        self._texel_density = np.append(dens, 1.0).astype(np.float32)
        cls = np.zeros(t + 1, np.uint8)
        cls[:t] = b.tri_class
        self._cls = cls
        # Vertex colours: per triangle the shaded corner-0 colour and the two edge differences
        # (colour = c0 + b0 (c1 - c0) + b1 (c2 - c0)); the trailing miss row is black.
        self._vcol = None
        if b.vertex_coloured:
            c = b.vertex_rgb.astype(np.float32)[b.triangles] * self.tri_shade[:t, None, None]
            vt = np.zeros((3, t + 1, 3), np.float32)
            vt[0, :t], vt[1, :t], vt[2, :t] = c[:, 0], c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
            self._vcol = vt

    @property
    def _atlas(self) -> np.ndarray:
        """(texels, 3) uint8 pre-shaded mip atlas; the last block is black (misses)."""
        if self._atlas_arr is None:
            self._atlas_arr = self._build_atlas()
        return self._atlas_arr

    def _build_atlas(self) -> np.ndarray:
        import cv2

        tiles = self.building.tiles
        n = tiles.shape[0]
        sizes, block = self._sizes, self._block
        n0 = sizes[0][0] * sizes[0][1] * 3
        # Raw pyramid levels >= 1 of every tile (rounded 2x2 box means in integers).
        raw = np.empty((n, 1, block * 3 - n0), np.uint8)
        off = 0
        prev = tiles
        for h, w in sizes[1:]:
            acc = prev[:, 0::2, 0::2].astype(np.uint16)
            acc += prev[:, 1::2, 0::2]
            acc += prev[:, 0::2, 1::2]
            acc += prev[:, 1::2, 1::2]
            acc += 2
            acc >>= 2
            prev = acc.astype(np.uint8)
            raw[:, 0, off:off + h * w * 3] = prev.reshape(n, -1)
            off += h * w * 3
        # Shade each (shade level, tile) pair with a 256-entry lookup table.
        q, tile, levels = self._pairs
        atlas = np.empty((len(q) + 1, block * 3), np.uint8)
        atlas[-1] = 0
        lev0 = tiles.reshape(n, 1, n0)
        ramp = np.arange(256, dtype=np.float64)
        luts = {}
        for i in range(len(q)):
            lut = luts.get(q[i])
            if lut is None:
                lut = np.minimum(np.rint(ramp * (q[i] / (levels - 1))), 255).astype(np.uint8)
                luts[q[i]] = lut
            cv2.LUT(lev0[tile[i]], lut, dst=atlas[i:i + 1, :n0])
            if block * 3 > n0:
                cv2.LUT(raw[tile[i]], lut, dst=atlas[i:i + 1, n0:])
        return atlas.reshape(-1, 3)

    def _buf(self, name: str, size: int, dtype: Any) -> np.ndarray:
        """A reusable scratch array of ``size`` elements (grown when needed)."""
        a = self._scratch.get((name, np.dtype(dtype).num))
        if a is None or a.size < size:
            a = np.empty(max(size, 1), dtype)
            self._scratch[(name, np.dtype(dtype).num)] = a
        return a[:size]

    # ---------------------------------------------------------------- rays

    def _cam_dirs(self, resolution: int, hfov_deg: float) -> np.ndarray:
        """(H*W, 3) float32 camera-frame ray directions ``K^-1 [u+0.5, v+0.5, 1]``."""
        key = (int(resolution), float(hfov_deg))
        d = self._dirs_cache.get(key)
        if d is None:
            k = intrinsics(resolution, hfov_deg)
            c = (np.arange(resolution) + 0.5 - k[0, 2]) / k[0, 0]
            r = (np.arange(resolution) + 0.5 - k[1, 2]) / k[1, 1]
            cc, rr = np.meshgrid(c, r)
            d = np.stack([cc, rr, np.ones_like(cc)], axis=-1).reshape(-1, 3).astype(np.float32)
            if len(self._dirs_cache) > 16:
                self._dirs_cache.clear()
            self._dirs_cache[key] = d
        return d

    def rays(self, poses: Any, resolution: int, camera: CameraConfig | None = None) -> np.ndarray:
        """(N, H, W, 6) float32 rays (origin, direction) of the views; direction
        ``R_wc @ K^-1 [u+0.5, v+0.5, 1]`` so that the hit distance is z-depth."""
        p, _ = _as_poses(poses)
        out = np.empty((len(p), resolution, resolution, 6), np.float32)
        self._fill_rays(out.reshape(len(p), -1, 6), p, resolution, camera or self.camera)
        return out

    def _fill_rays(self, out: np.ndarray, p: np.ndarray, resolution: int,
                   cam: CameraConfig, wc: np.ndarray | None = None) -> None:
        """Write the rays of poses ``p`` (N, 3) into ``out`` (N, H*W, 6); with ``wc``
        (N, 4, 4) ``world_from_cam``, the rays of those cameras instead."""
        d = self._cam_dirs(resolution, cam.hfov_deg)
        if wc is None:
            r = _rot_wc(p[:, 2], math.radians(cam.tilt_deg)).astype(np.float32)
            out[:, :, 0] = p[:, 0, None]
            out[:, :, 1] = p[:, 1, None]
            out[:, :, 2] = cam.height_m
        else:
            r = wc[:, :3, :3].astype(np.float32)
            out[:, :, 0:3] = wc[:, None, :3, 3]
        np.matmul(d, np.swapaxes(r, 1, 2), out=out[:, :, 3:])

    def cast(self, rays: Any) -> dict[str, Any]:
        """Raw ``RaycastingScene.cast_rays`` result (dict of open3d tensors) for (..., 6) rays."""
        if isinstance(rays, np.ndarray):
            rays = self._o3c.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32))
        return self.scene.cast_rays(rays, nthreads=self.nthreads)

    # ---------------------------------------------------------------- shading

    def shade_rays(
        self, rays: np.ndarray, *, rgb: bool = True, depth: bool = True, semantic: bool = False,
        shadows: bool = False, zmax: float | None = None,
        pixel_angle: float | None = None, pixel_m: float | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Cast arbitrary rays (..., 6) and return ``(rgb (..., 3) uint8, t_hit (...) float32,
        semantic (...) uint8)`` (None for what was not asked). ``t_hit`` is in units of the
        direction's length.

        For figures: ``shadows`` casts one shadow ray per hit towards :data:`LIGHT_DIR`
        and darkens shadowed pixels to the ambient level; ``zmax`` makes every surface
        above that height transparent (a cutaway), and back faces below it, i.e. the
        inside of a solid cut open, are drawn in :data:`CAP_COLOUR`. Mip level: a pixel
        spans ``pixel_angle * t`` metres (perspective rays whose ``t`` is z-depth) or
        ``pixel_m`` metres (orthographic); neither given: full-resolution textures."""
        footprint = (("persp", pixel_angle) if pixel_angle is not None
                     else ("ortho", pixel_m) if pixel_m is not None else None)
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        lead = rays.shape[:-1]
        flat = rays.reshape(-1, 6)
        m = flat.shape[0]
        out_rgb = np.empty((m, 3), np.uint8) if rgb else None
        out_d = np.empty(m, np.float32) if depth else None
        out_s = np.empty(m, np.uint8) if semantic else None
        for s in range(0, m, MAX_RAYS_PER_CAST):
            e = min(m, s + MAX_RAYS_PER_CAST)
            if zmax is None:
                res = self.cast(flat[s:e])
                ids = res["primitive_ids"].numpy().view(np.int32).reshape(-1)
                bary = res["primitive_uvs"].numpy().reshape(-1, 2)
                t = res["t_hit"].numpy().reshape(-1)
            else:
                ids, bary, t, nrm = self._cast_cutaway(flat[s:e], float(zmax))
            c_rgb = None if out_rgb is None else out_rgb[s:e]
            self._shade_np(ids, bary, t, c_rgb, None if out_d is None else out_d[s:e],
                           None if out_s is None else out_s[s:e], footprint)
            if c_rgb is not None and shadows:
                self._apply_shadows(flat[s:e], ids, t, c_rgb, zmax)
            if c_rgb is not None and zmax is not None:
                back = (ids >= 0) & (np.einsum("ij,ij->i", nrm, flat[s:e, 3:]) > 0)
                c_rgb[back] = CAP_COLOUR
        return (
            None if out_rgb is None else out_rgb.reshape(*lead, 3),
            None if out_d is None else out_d.reshape(lead),
            None if out_s is None else out_s.reshape(lead),
        )

    def _cast_cutaway(self, rays: np.ndarray, zmax: float):
        """First hits at or below ``zmax``: rays hitting above it are re-cast from just past
        the hit, up to 32 times. Returns (ids int32, bary (M, 2), t (M,), normals (M, 3))."""
        m = rays.shape[0]
        ids = np.full(m, -1, np.int32)
        bary = np.zeros((m, 2), np.float32)
        t_all = np.full(m, np.inf, np.float32)
        nrm = np.zeros((m, 3), np.float32)
        todo = np.arange(m)
        cur = rays.astype(np.float32, copy=True)
        travelled = np.zeros(m, np.float64)
        dn = np.linalg.norm(rays[:, 3:].astype(np.float64), axis=1)
        dn[dn == 0] = 1.0
        for _ in range(32):
            if todo.size == 0:
                break
            res = self.cast(np.ascontiguousarray(cur[todo]))
            t = res["t_hit"].numpy().astype(np.float64)
            z = cur[todo, 2] + t * cur[todo, 5]
            skip = np.isfinite(t) & (z > zmax + 1e-6)
            done = ~skip
            di = todo[done]
            ids[di] = res["primitive_ids"].numpy().view(np.int32)[done]
            bary[di] = res["primitive_uvs"].numpy()[done]
            nrm[di] = res["primitive_normals"].numpy()[done]
            t_all[di] = travelled[di] + t[done]
            si = todo[skip]
            step = t[skip] + 1e-4 / dn[si]
            cur[si, :3] += (cur[si, 3:] * step[:, None]).astype(np.float32)
            travelled[si] += step
            todo = si
        return ids, bary, t_all, nrm

    def _apply_shadows(self, rays: np.ndarray, ids: np.ndarray, t: np.ndarray,
                       rgb: np.ndarray, zmax: float | None = None) -> None:
        hit = np.isfinite(t)
        if not hit.any():
            return
        r = rays[hit].astype(np.float64)
        d = r[:, 3:]
        dn = np.linalg.norm(d, axis=1, keepdims=True)
        eps = 2e-3
        org = r[:, :3] + d * (t[hit, None] - eps / dn)  # just in front of the surface
        sray = np.concatenate([org, np.broadcast_to(LIGHT_DIR, org.shape)], axis=1)
        st = self.cast(sray.astype(np.float32))["t_hit"].numpy().astype(np.float64)
        shadowed = np.isfinite(st)
        if zmax is not None:  # occluders above the cut are gone (shadow rays go up)
            shadowed &= org[:, 2] + st * LIGHT_DIR[2] <= zmax + 1e-6
        idx = np.flatnonzero(hit)[shadowed]
        f = AMBIENT / self.tri_shade[ids[idx]]
        rgb[idx] = np.minimum(np.rint(rgb[idx] * f[:, None]), 255).astype(np.uint8)

    def _shade_result(
        self, res: dict, rgb: np.ndarray | None, depth: np.ndarray | None, sem: np.ndarray | None,
        footprint: tuple[str, float] | None = None,
    ) -> None:
        """Fill flat outputs (M, 3) / (M,) / (M,) from a ``cast_rays`` result of M rays."""
        self._shade_np(res["primitive_ids"].numpy().view(np.int32).reshape(-1),
                       res["primitive_uvs"].numpy().reshape(-1, 2),
                       res["t_hit"].numpy().reshape(-1), rgb, depth, sem, footprint)

    def _shade_np(self, ids: np.ndarray, bary: np.ndarray, t: np.ndarray,
                  rgb: np.ndarray | None, depth: np.ndarray | None,
                  sem: np.ndarray | None, footprint: tuple[str, float] | None = None) -> None:
        """Shade M hits given as triangle ids (int32, -1 = miss), barycentrics (M, 2) and
        hit distances (M,) float32, into flat outputs (M, 3) / (M,) / (M,).

        ``footprint`` selects the mip level: ``("persp", k)``: a pixel is ``k * t``
        metres wide at the hit; ``("ortho", m)``: ``m`` metres; None: level 0."""
        m = ids.shape[0]
        if depth is not None:
            depth[...] = t
        if sem is not None:
            np.take(self._cls, ids, out=sem)
        if rgb is None:
            return
        if self._vcol is not None:
            for s in range(0, m, SHADE_BLOCK):
                e = min(m, s + SHADE_BLOCK)
                self._vertex_colours(ids[s:e], bary[s:e, 0], bary[s:e, 1], rgb[s:e])
            return
        dens = None
        if self.mipmap and footprint is not None:
            dens = self._texel_density * np.float32(footprint[1])
            if footprint[0] == "ortho":
                t = None
        if self.bilinear:
            self._texels_bilinear(ids, bary[:, 0], bary[:, 1], rgb, dens, t)
        else:
            # Blocks small enough for the temporaries to stay in cache.
            blk = SHADE_BLOCK
            for s in range(0, m, blk):
                e = min(m, s + blk)
                self._texels_nearest(ids[s:e], bary[s:e, 0], bary[s:e, 1], rgb[s:e], dens,
                                     None if t is None else t[s:e])
                if self._mag_linear and dens is not None and t is not None:
                    # magnified pixels (under one level-0 texel each: level 0) read bilinearly
                    from .texture_kernels import magnify_bilinear

                    u0, du1, du2, v0, dv1, dv2 = self._uvtab
                    magnify_bilinear(ids[s:e], bary[s:e, 0], bary[s:e, 1], t[s:e], dens, u0, du1, du2,
                                     v0, dv1, dv2, self._base, self._atlas, self._th, self._tw, rgb[s:e])
        if self._shade_pixels:
            for s in range(0, m, SHADE_BLOCK):
                e = min(m, s + SHADE_BLOCK)
                sh = self._buf("pshade", e - s, np.float32)
                np.take(self.tri_shade, ids[s:e], out=sh)
                f = self._buf("pshaded", 3 * (e - s), np.float32).reshape(e - s, 3)
                np.multiply(rgb[s:e], sh[:, None], out=f)
                f += 0.5
                rgb[s:e] = f

    def _vertex_colours(self, ids: np.ndarray, b0: np.ndarray, b1: np.ndarray, rgb: np.ndarray) -> None:
        # c0 + b0 d1 + b1 d2 is a convex combination of shaded colours in [0, 255]: no clipping
        c0, d1, d2 = self._vcol
        m = ids.shape[0]
        acc = self._buf("vacc", 3 * m, np.float32).reshape(m, 3)
        tmp = self._buf("vtmp", 3 * m, np.float32).reshape(m, 3)
        np.take(d1, ids, axis=0, out=acc)
        acc *= b0[:, None]
        np.take(d2, ids, axis=0, out=tmp)
        tmp *= b1[:, None]
        acc += tmp
        np.take(c0, ids, axis=0, out=tmp)
        acc += tmp
        acc += 0.5
        rgb[...] = acc  # truncation of x + 0.5: rounded

    def _texels_nearest(self, ids: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                        rgb: np.ndarray, dens: np.ndarray | None = None,
                        t: np.ndarray | None = None) -> None:
        m = ids.shape[0]
        t0 = self._buf("t0", m, np.float32)
        t1 = self._buf("t1", m, np.float32)
        ci = self._buf("ci", m, np.int32)
        ri = self._buf("ri", m, np.int32)
        u0, du1, du2, v0, dv1, dv2 = self._uvtab
        # col = u0 + b0*du1 + b1*du2 (level-0 texel units), truncated and clamped to the tile.
        np.take(du1, ids, out=t0)
        t0 *= b0
        np.take(du2, ids, out=t1)
        t1 *= b1
        t0 += t1
        np.take(u0, ids, out=t1)
        t0 += t1
        ci[...] = t0
        np.clip(ci, 0, self._tw - 1, out=ci)
        np.take(dv1, ids, out=t0)
        t0 *= b0
        np.take(dv2, ids, out=t1)
        t1 *= b1
        t0 += t1
        np.take(v0, ids, out=t1)
        t0 += t1
        ri[...] = t0
        np.clip(ri, 0, self._th - 1, out=ri)
        if dens is None:
            ri *= self._tw
            ri += ci
        else:
            # Footprint f in level-0 texels; its float exponent is floor(log2 f) + 127.
            np.take(dens, ids, out=t0)
            if t is not None:
                t0 *= t
            ei = self._buf("ei", m, np.int32)
            lv = self._buf("lv", m, np.int32)
            np.right_shift(t0.view(np.int32), 23, out=ei)
            np.take(self._lv_of_e, ei, out=lv)
            # Level l: index (row >> l) * (S >> l) + (col >> l) after the level's offset.
            np.right_shift(ci, lv, out=ci)
            np.right_shift(ri, lv, out=ri)
            np.left_shift(ri, self._log2s, out=ri)
            np.right_shift(ri, lv, out=ri)
            ri += ci
            np.take(self._off_of_e, ei, out=ci)
            ri += ci
        np.take(self._base, ids, out=ci)
        ri += ci
        np.take(self._atlas, ri, axis=0, out=rgb)

    def _texels_bilinear(self, ids: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                         rgb: np.ndarray, dens: np.ndarray | None = None,
                         t: np.ndarray | None = None) -> None:
        # Blocks small enough for the temporaries to stay in cache.
        for s in range(0, ids.shape[0], SHADE_BLOCK):
            e = min(ids.shape[0], s + SHADE_BLOCK)
            self._bilinear_block(ids[s:e], b0[s:e], b1[s:e], rgb[s:e], dens, None if t is None else t[s:e])

    def _bilinear_block(self, ids: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                        rgb: np.ndarray, dens: np.ndarray | None, t: np.ndarray | None) -> None:
        u0, du1, du2, v0, dv1, dv2 = self._uvtab
        col = np.take(u0, ids) + b0 * np.take(du1, ids) + b1 * np.take(du2, ids)
        row = np.take(v0, ids) + b0 * np.take(dv1, ids) + b1 * np.take(dv2, ids)
        base = np.take(self._base, ids).astype(np.int64)
        th, tw = self._th, self._tw
        if dens is not None:
            f = np.take(dens, ids) if t is None else np.take(dens, ids) * t
            e = np.right_shift(np.ascontiguousarray(f, np.float32).view(np.int32), 23)
            lv = np.take(self._lv_of_e, e)
            base += np.take(self._lvl_off, lv)
            scale = np.ldexp(np.float32(1.0), -lv).astype(np.float32)
            col *= scale
            row *= scale
            th, tw = np.right_shift(th, lv), np.right_shift(tw, lv)
        col -= 0.5
        row -= 0.5
        c0 = np.floor(col)
        r0 = np.floor(row)
        col -= c0  # the fractions
        row -= r0
        fc = col[:, None]
        fr = row[:, None]
        c0 = c0.astype(np.int64)
        r0 = r0.astype(np.int64)
        c1 = np.minimum(c0 + 1, tw - 1)
        np.maximum(c1, 0, out=c1)
        r1 = np.minimum(r0 + 1, th - 1)
        np.maximum(r1, 0, out=r1)
        np.clip(c0, 0, tw - 1, out=c0)
        np.clip(r0, 0, th - 1, out=r0)
        a = self._atlas
        r0 *= tw
        r0 += base
        r1 *= tw
        r1 += base

        def tex(r, c):
            return np.take(a, r + c, axis=0).astype(np.float32)

        gc = 1 - fc
        top = tex(r0, c0)
        top *= gc
        x = tex(r0, c1)
        x *= fc
        top += x
        bot = tex(r1, c0)
        bot *= gc
        x = tex(r1, c1)
        x *= fc
        bot += x
        top *= 1 - fr
        bot *= fr
        top += bot
        np.rint(top, out=top)
        np.minimum(top, 255, out=top)
        rgb[...] = top

    # ---------------------------------------------------------------- render

    def render(
        self,
        poses: Any,
        resolution: int,
        *,
        depth: bool = True,
        semantic: bool = False,
        camera: CameraConfig | None = None,
        rgb: bool = True,
        world_from_cam: np.ndarray | None = None,
    ) -> RenderOutput:
        """Render N views of ``resolution x resolution`` pixels.

        ``poses``: (N, 3) ``(x, y, yaw)`` or one (3,) pose (then N = 1). ``world_from_cam``
        (N, 4, 4), when given, places the N cameras instead (any 6-DoF pose, e.g. a jittered
        one; see :func:`sim.sensing.camera_world_from_cam`); ``poses`` then only gives N. All
        views go to Embree in as few ``cast_rays`` calls as :data:`MAX_RAYS_PER_CAST` allows.
        """
        p, _ = _as_poses(poses)
        wc = None
        if world_from_cam is not None:
            wc = np.asarray(world_from_cam, np.float64).reshape(-1, 4, 4)
            if len(wc) != len(p):
                raise ValueError(f"world_from_cam has {len(wc)} cameras for {len(p)} poses")
        res = int(resolution)
        if res < 1:
            raise ValueError(f"resolution must be >= 1, got {resolution!r}")
        cam = camera or self.camera
        n = len(p)
        k = self.supersample
        out_rgb = np.empty((n, res, res, 3), np.uint8) if rgb else None
        out_d = np.empty((n, res, res), np.float32) if depth else None
        out_s = np.empty((n, res, res), np.uint8) if semantic else None
        if k == 1 or not rgb:
            self._render_into(p, res, cam, out_rgb, out_d, out_s, wc)
        else:
            hr = res * k
            centre = k % 2 == 1 and (depth or semantic)
            hi_rgb = np.empty((n, hr, hr, 3), np.uint8)
            hi_d = np.empty((n, hr, hr), np.float32) if centre and depth else None
            hi_s = np.empty((n, hr, hr), np.uint8) if centre and semantic else None
            self._render_into(p, hr, cam, hi_rgb, hi_d, hi_s, wc)
            s = hi_rgb.reshape(n, res, k, res, k, 3).sum(axis=(2, 4), dtype=np.uint32)
            out_rgb[...] = (s + (k * k) // 2) // (k * k)
            c = k // 2
            if centre:
                if depth:
                    out_d[...] = hi_d[:, c::k, c::k]
                if semantic:
                    out_s[...] = hi_s[:, c::k, c::k]
            elif depth or semantic:
                self._render_into(p, res, cam, None, out_d, out_s, wc)
        return RenderOutput(rgb=out_rgb, depth=out_d, semantic=out_s)

    def _render_into(self, p, res, cam, out_rgb, out_d, out_s, wc=None) -> None:
        n = len(p)
        hw = res * res
        # A pixel spans about z / fx metres at z-depth z (t_hit is z-depth).
        footprint = ("persp", 1.0 / intrinsics(res, cam.hfov_deg)[0, 0])
        per = max(1, MAX_RAYS_PER_CAST // hw)
        for s in range(0, n, per):
            e = min(n, s + per)
            m = (e - s) * hw
            rays = self._buf("rays", m * 6, np.float32).reshape(e - s, hw, 6)
            self._fill_rays(rays, p[s:e], res, cam, None if wc is None else wc[s:e])
            result = self.scene.cast_rays(self._o3c.Tensor.from_numpy(rays), nthreads=self.nthreads)
            self._shade_result(
                result,
                None if out_rgb is None else out_rgb[s:e].reshape(m, 3),
                None if out_d is None else out_d[s:e].reshape(m),
                None if out_s is None else out_s[s:e].reshape(m),
                footprint,
            )

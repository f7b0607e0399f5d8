"""``compare scenes``: per-building pictures and statistics, for a look at what was generated."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from sim.cache import Cache
from sim.config import json_safe, to_dict
from sim.provenance import provenance
from sim.scene import SEMANTIC_CLASSES
from sim.splits import BuildingRef
from sim.world import WorldConfig, load_world

#: Colours of semantic classes in top-down figures (RGB, 0-1).
CLASS_COLORS = {
    "void": (1.0, 1.0, 1.0), "wall": (0.20, 0.20, 0.22), "floor": (0.93, 0.93, 0.90),
    "ceiling": (0.8, 0.8, 0.8), "door_frame": (0.55, 0.35, 0.15), "desk": (0.85, 0.55, 0.25),
    "chair": (0.25, 0.45, 0.85), "table": (0.75, 0.40, 0.20), "shelf": (0.55, 0.30, 0.55),
    "cabinet": (0.45, 0.45, 0.60), "sofa": (0.80, 0.30, 0.35), "plant": (0.20, 0.65, 0.25),
}


def sift_keypoints(images: np.ndarray) -> np.ndarray:
    """(N,) OpenCV SIFT keypoint counts of (N, H, W, 3) uint8 RGB images."""
    sift = cv2.SIFT_create()
    return np.array([len(sift.detect(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), None)) for im in images])


def random_views(world, n: int, seed: int) -> np.ndarray:
    """(n, 3) random valid lattice states of a world (seeded)."""
    states = world.lattice.valid_states()
    rng = np.random.default_rng(seed)
    return states[rng.choice(len(states), size=n, replace=len(states) < n)]


def _views(world, states, resolution: int, sensing, seed: int) -> np.ndarray:
    """(N, R, R, 3) views of ``states`` as ``sensing`` senses them (None or ideal: the renders;
    realistic: jittered cameras and photometric noise drawn from ``seed``)."""
    if sensing is None or not sensing.realistic:
        return world.renderer.render(world.lattice.pose(states), resolution, depth=False).rgb
    from sim.world import registered_images

    return registered_images(world, states, (resolution,), sensing=sensing, noise_seed=seed).rgb[resolution]


def building_stats(world, ref: BuildingRef, *, sift_views: int = 20, seed: int = 0, sensing=None) -> dict:
    b, lat = world.building, world.lattice
    states = random_views(world, sift_views, seed)
    imgs = _views(world, states, 224, sensing, seed)
    kp = sift_keypoints(imgs)
    rooms = [r for r in b.rooms if r.kind != "corridor"]
    return {
        "building_id": b.building_id,
        "seed": b.seed,
        "split": ref.split,
        "index": ref.index,
        "area_m2": round(b.width * b.depth, 3),
        "width_m": b.width,
        "depth_m": b.depth,
        "wall_height_m": b.wall_height,
        "rooms": len(rooms),
        "room_kinds": {k: sum(r.kind == k for r in b.rooms) for k in sorted({r.kind for r in b.rooms})},
        "doors": len(b.doors),
        "triangles": b.num_triangles,
        "texture_tiles": int(b.tiles.shape[0]),
        "lattice_states": lat.num_valid_states,
        "free_fraction": round(float(lat.traversable.mean()), 4),  # traversable share of the footprint
        "mean_sift_keypoints_224": float(kp.mean()),
        "mesh_sha256": b.mesh_sha256(),
        "generator_version": b.generator_version,
        "timings_s": {k: round(v, 3) for k, v in world.timings.items()},
    }


def topdown_figure(world, path: Path) -> None:
    """Two panels: a shaded overview from above, and free space with walls, furniture
    and the lattice nodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from sim.render import topdown_rgb, topdown_semantic

    b, lat = world.building, world.lattice
    c = lat.config.cell_m
    ext = (0, b.width, 0, b.depth)
    sem = topdown_semantic(b, c)
    colors = np.array([CLASS_COLORS[n] for n in SEMANTIC_CLASSES])
    img = colors[sem]
    h = min(img.shape[0], lat.traversable.shape[0])
    w = min(img.shape[1], lat.traversable.shape[1])
    free = lat.traversable[:h, :w]
    img[:h, :w][free] = img[:h, :w][free] * 0.55 + np.array([0.55, 0.85, 0.55]) * 0.45
    fig, axes = plt.subplots(1, 2, figsize=(16, 8 * b.depth / max(b.width, 1e-6) + 1.2),
                             constrained_layout=True)
    axes[0].imshow(topdown_rgb(b, c), origin="lower", extent=ext)
    axes[0].set_title(f"{b.building_id}: overview (ceiling removed)")
    axes[1].imshow(img, origin="lower", extent=ext, interpolation="nearest")
    iy, ix = np.nonzero(lat.node_valid)
    xy = lat.node_xy(ix, iy)
    axes[1].scatter(xy[:, 0], xy[:, 1], s=1.5, c="k", marker=".", linewidths=0)
    axes[1].set_title(f"free space (green), obstacles by class, {len(xy)} lattice nodes")
    present = sorted(set(np.unique(sem).tolist()) - {0, 2, 3})
    handles = [Patch(color=CLASS_COLORS[SEMANTIC_CLASSES[i]], label=SEMANTIC_CLASSES[i])
               for i in present] + [Patch(color=(0.55, 0.85, 0.55), label="traversable")]
    axes[1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    for ax in axes:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def overview_picture(world, path: Path) -> None:
    """An oblique view of the whole building from above, ceiling and upper walls cut away."""
    from sim.render import overview_image

    img = overview_image(world.building)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def views_sheet(world, path: Path, resolution: int, *, n: int = 16, seed: int = 0, sensing=None) -> None:
    """A contact sheet of ``n`` first-person views from random valid states (sensed as
    ``sensing`` says)."""
    states = random_views(world, n, seed + 1)
    imgs = _views(world, states, resolution, sensing, seed + 1)
    cols = 4
    rows = int(np.ceil(n / cols))
    pad = 4
    sheet = np.full((rows * (resolution + pad) + pad, cols * (resolution + pad) + pad, 3), 255,
                    np.uint8)
    for k, im in enumerate(imgs):
        r, cc = divmod(k, cols)
        y0, x0 = pad + r * (resolution + pad), pad + cc * (resolution + pad)
        sheet[y0 : y0 + resolution, x0 : x0 + resolution] = im
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))


def _umask() -> int:
    import os

    m = os.umask(0)
    os.umask(m)
    return m


def write_scenes(
    refs: list[BuildingRef],
    out: Path,
    *,
    resolution: int = 224,
    config: WorldConfig | None = None,
    cache: Cache | None = None,
    progress: bool = True,
    sensing=None,
) -> list[dict[str, Any]]:
    """Write ``out/<building_id>/{topdown.png, views.png, overview.png, stats.json}`` per building;
    ``sensing`` (a :class:`sim.sensing.SensingConfig`): how the views and the SIFT statistics'
    images are sensed (None: ideal).

    Each building's folder is written to a temporary folder and moved into
    place at the end, so an interrupted run leaves no half-written folder.
    """
    cfg = config or WorldConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance()
    all_stats = []
    for ref in tqdm(refs, desc="scenes", unit="building", disable=not progress):
        world = load_world(ref.seed, cfg, cache=cache)
        stats = building_stats(world, ref, sensing=sensing)
        sensed = {} if sensing is None or not sensing.realistic else {"sensing": to_dict(sensing)}
        stats["config"] = {"building": to_dict(cfg.building), "lattice": to_dict(cfg.lattice),
                           "camera": to_dict(cfg.camera), "views_resolution": resolution, **sensed}
        stats.update(prov)
        tmp = Path(tempfile.mkdtemp(prefix=f".{world.building.building_id}.", dir=out))
        try:
            topdown_figure(world, tmp / "topdown.png")
            views_sheet(world, tmp / "views.png", resolution, sensing=sensing)
            overview_picture(world, tmp / "overview.png")
            (tmp / "stats.json").write_text(json.dumps(json_safe(stats), indent=2) + "\n")
            final = out / world.building.building_id
            if final.exists():
                shutil.rmtree(final)
            tmp.rename(final)
            final.chmod(0o777 & ~_umask())  # mkdtemp made it 0700
        finally:
            if tmp.exists():
                shutil.rmtree(tmp)
        all_stats.append(stats)
    return all_stats

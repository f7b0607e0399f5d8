"""``compare bench sim``: rendering, building and BFS speed on this machine.

Numbers are medians over repeats; ratios are measured within one run.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from typing import Any

import numpy as np

from sim.building import generate_building
from sim.cache import Cache
from sim.config import to_dict
from sim.episodes import episode_set
from sim.lattice import Lattice
from sim.render import bench_render
from sim.splits import resolve_buildings
from sim.world import WorldConfig

from .provenance import provenance


def bench_building(seeds: list[int], cfg: WorldConfig) -> dict[str, Any]:
    """Seconds for one building from scratch: geometry + textures + traversability +
    lattice + BFS from one goal (no cache), and BFS alone (median of 20 goals)."""
    totals, stages = [], []
    bfs: list[float] = []
    for seed in seeds:
        t0 = time.perf_counter()
        b = generate_building(seed, cfg.building)
        t1 = time.perf_counter()
        lat = Lattice.from_building(b, cfg.lattice)
        t2 = time.perf_counter()
        nodes = np.argwhere(lat.node_valid)
        lat.distances((int(nodes[0, 1]), int(nodes[0, 0])))
        t3 = time.perf_counter()
        totals.append(t3 - t0)
        stages.append({"seed": seed, "geometry_textures_s": t1 - t0, "lattice_s": t2 - t1,
                       "bfs_s": t3 - t2, "total_s": t3 - t0, "lattice_states": lat.num_valid_states,
                       "triangles": b.num_triangles})
        rng = np.random.default_rng(seed)
        for i in rng.choice(len(nodes), size=min(20, len(nodes)), replace=False):
            s = time.perf_counter()
            lat.distances((int(nodes[i, 1]), int(nodes[i, 0])))
            bfs.append(time.perf_counter() - s)
    return {"building_seconds": statistics.median(totals), "building_seconds_max": max(totals),
            "bfs_seconds": statistics.median(bfs), "per_building": stages, "_last": b}


def bench_episodes(count: int, cfg: WorldConfig) -> dict[str, float]:
    """Generate ``count`` test path-following episodes into a fresh cache, then read them back."""
    with tempfile.TemporaryDirectory(prefix="navbench-") as d:
        c = Cache(d)
        t0 = time.perf_counter()
        episode_set("test", "path-following", count, world_config=cfg, cache=c)
        t1 = time.perf_counter()
        episode_set("test", "path-following", count, world_config=cfg, cache=c, progress=False)
        t2 = time.perf_counter()
    return {"episodes": count, "episodes_generate_seconds": t1 - t0,
            "episodes_read_seconds": t2 - t1}


def bench_sim(*, buildings: int = 3, episodes: int = 0, repeats: int = 5,
              config: WorldConfig | None = None) -> dict[str, Any]:
    cfg = config or WorldConfig()
    seeds = [r.seed for r in resolve_buildings("test", buildings)]
    bb = bench_building(seeds, cfg)
    building = bb.pop("_last")
    out: dict[str, Any] = {}
    out.update(bench_render(building, resolutions=(64, 128), repeats=repeats))
    out.update(bb)
    if episodes:
        out.update(bench_episodes(episodes, cfg))
    out["config"] = {"building": to_dict(cfg.building), "lattice": to_dict(cfg.lattice),
                     "camera": to_dict(cfg.camera), "buildings": seeds, "repeats": repeats}
    out.update(provenance())
    return out

"""Loading a building and its lattice through the cache: the entry point other modules use."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from .building import GENERATOR_VERSION, BuildingConfig, generate_building
from .cache import Cache, config_key
from .camera import CameraConfig
from .config import to_dict
from .lattice import LATTICE_VERSION, Lattice, LatticeConfig
from .renderer import Renderer
from .scans import is_scene_seed, load_scene_building, scene_digest
from .scene import Building
from .sensing import (
    REGISTERED_STREAM,
    SensingConfig,
    apply_photometric,
    bank_jitter,
    camera_world_from_cam,
    cameras_world_from_cam,
    frame_noise,
    jittered_pose,
)
from .types import Plan, RegisteredImages

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldConfig:
    """Everything that determines a building's geometry, appearance, lattice and camera."""

    building: BuildingConfig = field(default_factory=BuildingConfig)
    """Procedural generator settings (texture knobs included)."""
    lattice: LatticeConfig = field(default_factory=LatticeConfig)
    """Traversability and lattice settings."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The robot's camera."""


@dataclass(eq=False)
class World:
    """A loaded building: mesh, lattice and a lazily created renderer."""

    building: Building
    lattice: Lattice
    config: WorldConfig
    timings: dict[str, float] = field(default_factory=dict)
    render_threads: int = 0
    """Embree threads of the renderer (0 = all cores; use 1 in multi-process workers)."""

    @cached_property
    def renderer(self) -> Renderer:
        return Renderer(self.building, camera=self.config.camera, nthreads=self.render_threads)


def building_key(seed: int, cfg: BuildingConfig) -> str:
    return f"building-{seed}-{config_key(GENERATOR_VERSION, to_dict(cfg))}.npz"


def content_parts(seed: int, cache: Cache | None = None) -> tuple:
    """Extra key parts of everything derived from building ``seed``: none for a generated
    building (its seed and config determine it), the mesh hash for an imported scene (a scene
    imported again under its name is another building)."""
    if not is_scene_seed(seed):
        return ()
    return ("scene", scene_digest(seed, cache if isinstance(cache, Cache) else Cache(cache)))


def lattice_key(seed: int, wcfg: WorldConfig, cache: Cache | None = None) -> str:
    key = config_key(GENERATOR_VERSION, LATTICE_VERSION, to_dict(wcfg.building), to_dict(wcfg.lattice),
                     *content_parts(seed, cache))
    return f"lattice-{seed}-{key}.npz"


def _building(seed: int, cfg: WorldConfig, c: Cache) -> Building:
    if is_scene_seed(seed):  # an imported scene (sim.scans): stored, never generated
        return load_scene_building(seed, c)
    return c.get_or_build(building_key(seed, cfg.building), lambda: generate_building(seed, cfg.building),
                          Building.to_bytes, Building.from_bytes)


def load_world(
    seed: int,
    config: WorldConfig | None = None,
    *,
    cache: Cache | str | Path | None = None,
    render_threads: int = 0,
) -> World:
    """Building ``seed`` and its lattice, from the cache when present (else built and stored).
    A scene seed (:func:`sim.scans.scene_seed`) loads the imported scene (its building is
    never generated; :class:`sim.scans.SceneImportError` if it is not imported).
    ``render_threads``: Embree threads of the world's renderer (0 = all cores)."""
    cfg = config or WorldConfig()
    c = cache if isinstance(cache, Cache) else Cache(cache)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    building = _building(int(seed), cfg, c)
    t1 = time.perf_counter()
    lattice = c.get_or_build(
        lattice_key(seed, cfg, c),
        lambda: Lattice.from_building(building, cfg.lattice),
        Lattice.to_bytes,
        Lattice.from_bytes,
    )
    t2 = time.perf_counter()
    timings.update(building_s=t1 - t0, lattice_s=t2 - t1)
    return World(building, lattice, cfg, timings, render_threads=render_threads)


def registered_images(
    world: World,
    states,
    resolutions=(64, 224),
    *,
    depth: bool = False,
    sensing: SensingConfig | None = None,
    noise_seed: int = 0,
    stream: int = REGISTERED_STREAM,
) -> RegisteredImages:
    """Render the registered images of lattice ``states`` at every resolution (same poses).

    ``sensing`` ``realistic`` (:mod:`sim.sensing`): image ``i`` is sensed with the noise of
    ``frame_noise(sensing, noise_seed, stream, 0, i)`` (jittered camera,
    photometric noise) and registered at the camera it was rendered from: ``poses`` is the
    jittered planar pose and ``world_from_cam`` the full one. ``ideal`` (the default) renders
    the states' poses exactly."""
    import numpy as np

    st = tuple(tuple(int(v) for v in s) for s in states)
    poses = world.lattice.pose(np.array(st, dtype=np.int64).reshape(-1, 3))
    sensing = sensing or SensingConfig()
    noises = [frame_noise(sensing, noise_seed, stream, 0, i) for i in range(len(st))]
    wc = None
    if sensing.realistic:
        wc = np.stack([camera_world_from_cam(p, world.config.camera, z) for p, z in zip(poses, noises,
                                                                                         strict=True)])
        wc = wc.reshape(len(st), 4, 4)
        poses = np.stack([jittered_pose(p, z) for p, z in zip(poses, noises, strict=True)]).reshape(-1, 3)
    rgb, dep = {}, {}
    for r in resolutions:
        out = world.renderer.render(poses, int(r), depth=depth, world_from_cam=wc)
        rgb[int(r)] = out.rgb
        if wc is not None:
            rgb[int(r)] = np.stack([apply_photometric(im, sensing, z) for im, z in zip(out.rgb, noises,
                                                                                       strict=True)])
            rgb[int(r)] = rgb[int(r)].reshape(out.rgb.shape)
        if depth:
            dep[int(r)] = out.depth
    return RegisteredImages(poses=poses, states=st, rgb=rgb, camera=to_dict(world.config.camera),
                            depth=dep, world_from_cam=wc)


def _mesh_parts(world: World) -> tuple:
    # renders of an imported scene are keyed by its mesh too (generated buildings: unchanged keys)
    b = world.building
    return ("scene", b.mesh_sha256()) if is_scene_seed(b.seed) else ()


def episode_plan(world: World, episode) -> Plan:
    """The optimal plan stored with ``episode`` as a :class:`~sim.types.Plan` with poses."""
    import numpy as np

    states = tuple(tuple(s) for s in episode.plan_states)
    poses = world.lattice.pose(np.array(states, dtype=np.int64).reshape(-1, 3))
    return Plan(actions=tuple(episode.plan_actions), states=states, poses=poses,
                info={"source": "optimal"})


def state_renders(
    world: World,
    resolution: int = 64,
    *,
    cache: Cache | str | Path | None = None,
    batch: int = 256,
    progress: bool = False,
):
    """(M, res, res, 3) uint8 renders of every valid lattice state, in
    ``world.lattice.valid_states()`` order, cached per building, config and resolution.

    Optional: training loops that visit many states read images from here instead
    of rendering each step (``Lattice.index`` -> row via ``np.searchsorted`` on the
    flat indices of ``valid_states()``).
    """

    import numpy as np
    from tqdm import tqdm

    c = cache if isinstance(cache, Cache) else Cache(cache)
    cfg = world.config
    key = config_key(GENERATOR_VERSION, LATTICE_VERSION, to_dict(cfg.building), to_dict(cfg.lattice),
                     to_dict(cfg.camera), int(resolution), *_mesh_parts(world))
    name = f"renders-{world.building.seed}-{resolution}-{key}.npy"

    def build():
        states = world.lattice.valid_states()
        out = np.empty((len(states), resolution, resolution, 3), np.uint8)
        for s in tqdm(range(0, len(states), batch), desc=f"renders {world.building.building_id}",
                      disable=not progress):
            poses = world.lattice.pose(states[s : s + batch])
            out[s : s + batch] = world.renderer.render(poses, resolution, depth=False).rgb
        return out

    def check(a):
        if a.shape != (len(world.lattice.valid_states()), resolution, resolution, 3) or a.dtype != np.uint8:
            raise ValueError(f"cached renders have shape {a.shape} and dtype {a.dtype}")

    return c.get_or_build_array(name, build, check)


def sensed_state_renders(
    world: World,
    resolution: int,
    sensing: SensingConfig,
    variant: int,
    *,
    cache: Cache | str | Path | None = None,
    batch: int = 256,
    progress: bool = False,
):
    """``(renders, poses)``: (M, res, res, 3) uint8 renders of every valid lattice state (in
    ``world.lattice.valid_states()`` order) from the jittered cameras of training bank
    ``variant`` (:func:`sim.sensing.bank_jitter`; no photometric noise: training adds it live),
    cached per building, config, sensing config, resolution and variant; and (M, 3) float64 the
    planar poses of those cameras (where the renders are registered)."""

    import numpy as np
    from tqdm import tqdm

    c = cache if isinstance(cache, Cache) else Cache(cache)
    cfg = world.config
    states = world.lattice.valid_states()
    jit = bank_jitter(sensing, world.building.seed, variant, len(states))
    poses = world.lattice.pose(states)
    key = config_key(GENERATOR_VERSION, LATTICE_VERSION, to_dict(cfg.building), to_dict(cfg.lattice),
                     to_dict(cfg.camera), to_dict(sensing), int(resolution), int(variant),
                     *_mesh_parts(world))
    name = f"renders-{world.building.seed}-{resolution}-sensed{int(variant)}-{key}.npy"

    def build():
        out = np.empty((len(states), resolution, resolution, 3), np.uint8)
        for s in tqdm(range(0, len(states), batch), desc=f"renders {world.building.building_id} v{variant}",
                      disable=not progress):
            wc = cameras_world_from_cam(poses[s : s + batch], cfg.camera, jit[s : s + batch])
            out[s : s + batch] = world.renderer.render(poses[s : s + batch], resolution, depth=False,
                                                       world_from_cam=wc).rgb
        return out

    def check(a):
        if a.shape != (len(states), resolution, resolution, 3) or a.dtype != np.uint8:
            raise ValueError(f"cached sensed renders have shape {a.shape} and dtype {a.dtype}")

    return c.get_or_build_array(name, build, check), poses + jit[:, [0, 1, 3]]

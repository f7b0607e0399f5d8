"""Generated buildings as the cameras see them: determinism, texture, SIFT keypoints."""

from __future__ import annotations

import numpy as np
import pytest

from compare.scenes import random_views, sift_keypoints
from sim.building import BuildingConfig, generate_building
from sim.lattice import Lattice
from sim.render import Renderer


def _views(building, lattice, n=20, res=224, seed=0):
    states = lattice.valid_states()
    rng = np.random.default_rng(seed)
    poses = lattice.pose(states[rng.choice(len(states), n, replace=False)])
    return Renderer(building).render(poses, res, depth=False, semantic=True)


def test_same_seed_same_image_bytes(world):
    seed = world.building.seed
    b2 = generate_building(seed)  # generated afresh, not read from the cache
    assert b2.mesh_sha256() == world.building.mesh_sha256()
    a = _views(world.building, world.lattice, n=6)
    b = _views(b2, world.lattice, n=6)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.semantic, b.semantic)


@pytest.mark.slow
def test_views_not_degenerate(world):
    out = _views(world.building, world.lattice)
    assert (out.semantic > 0).all()  # inside a closed building every ray hits something
    for im in out.rgb:
        assert im.std() > 8  # not one flat colour
        assert len(np.unique(im.reshape(-1, 3), axis=0)) > 200


@pytest.mark.slow
def test_sift_rich_defaults_and_textureless_knob(world):
    """Defaults: >= 100 SIFT keypoints per 224x224 view on average; richness 0: far fewer."""
    states = random_views(world, 20, seed=0)
    poses = world.lattice.pose(states)
    rich = sift_keypoints(world.renderer.render(poses, 224, depth=False).rgb)
    flat_b = generate_building(world.building.seed, BuildingConfig(texture_richness=0.0))
    flat = sift_keypoints(Renderer(flat_b).render(poses, 224, depth=False).rgb)
    assert rich.mean() >= 100, rich.mean()
    assert flat.mean() < 0.25 * rich.mean(), (flat.mean(), rich.mean())


@pytest.mark.slow
def test_texture_knobs_keep_geometry(world):
    """The appearance knobs change textures only: same lattice, same mesh geometry."""
    seed = world.building.seed
    b = generate_building(seed, BuildingConfig(texture_repetition=1.0, texture_richness=0.5))
    assert np.array_equal(b.vertices, world.building.vertices)
    lat = Lattice.from_building(b)
    assert np.array_equal(lat.forward_ok, world.lattice.forward_ok)
    assert b.mesh_sha256() != world.building.mesh_sha256()

"""The val path-following episodes the classical timing scripts replay (``blas_threads.py``,
``orb_tracking.py``): the first episodes of the first val buildings, 40-from-env, ideal
sensing, each with its environment and registered images."""

from __future__ import annotations

from compare.bench import resolve_buildings
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.world import load_world, registered_images


def val_jobs(buildings: int, episodes: int) -> list[tuple]:
    """``(world, env, index, episode, registered images)`` for ``episodes`` episodes of each of
    the first ``buildings`` val buildings."""
    jobs = []
    for ref in resolve_buildings("val", buildings, for_eval=True):
        world = load_world(ref.seed)
        eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig())
               for i in range(episodes)]
        env = NavEnv(eps, resolutions=(224,), world_loader=lambda s, w=world: w)
        for i, e in enumerate(eps):
            images = registered_images(world, e.references["40-from-env"], (224,), noise_seed=e.noise_seed)
            jobs.append((world, env, i, e, images))
    return jobs

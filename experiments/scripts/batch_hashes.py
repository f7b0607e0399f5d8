"""SHA-256 (first 16 hex digits) of training batches, to check that a change keeps them byte for byte.

    python experiments/scripts/batch_hashes.py

Builds, on train buildings 0 and 1 (64 px, ideal sensing), a policy batch for all-from-path and
for 40-from-env references (with path images), a free-space batch and a map-plan batch, each from
a fixed generator, and prints one hash per batch. Run it before and after a change to the data
code: equal lines, equal batches.
"""

from __future__ import annotations

import hashlib

import numpy as np

from learned.data import PathFollowBatcher, WorldPool
from learned.mapper_data import FreeSpaceBatcher, MapPlanBatcher
from sim.episodes import episode_set


def digest(batch: dict) -> str:
    m = hashlib.sha256()
    for k in sorted(batch):
        v = batch[k]
        if isinstance(v, np.ndarray):
            m.update(k.encode())
            m.update(np.ascontiguousarray(v).tobytes())
    return m.hexdigest()[:16]


def main() -> None:
    pool = WorldPool([0, 1], image_res=64, max_worlds=2)
    eps = episode_set("seeds:0-1", "path-following", 16, num_buildings=2, progress=False).episodes
    for setting in ("all-from-path", "40-from-env"):
        b = PathFollowBatcher(eps, pool, batch_size=4, reference_setting=setting, path_images=True)
        print("policy", setting, digest(b(np.random.default_rng(3), 0)))
    print("free-space", digest(FreeSpaceBatcher(pool, batch_size=3)(np.random.default_rng(4), 0)))
    print("map-plan", digest(MapPlanBatcher(pool, batch_size=2)(np.random.default_rng(5), 0)))


if __name__ == "__main__":
    main()

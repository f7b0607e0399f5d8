"""The localization loop (``synthesizer-localization``) and its near/far pair data.

``train_synthesizer_localization(config, out_dir, *, resume=True, buildings=None,
cache=None, episodes=None)`` trains a :class:`~learned.models.LocalizationModel` from its
:class:`~learned.configs.LocalizationTrainConfig`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch.nn.functional as F

from sim.episodes import episode_set

from .configs import LOCALIZATION_PRESETS, SELECT, LocalizationTrainConfig
from .data import WorldPool, sensing_kw, sensing_seeds
from .encoder import EncoderConfig
from .evaluation import localization_val_ap, localization_val_counts
from .loops_common import device_of, seed_model_init, train_seeds, val_seeds
from .models import LocalizationModel, LocalizationModelConfig
from .synthesizer import SynthesizerConfig, contrastive_aux_loss
from .tensors import float_images, to_device
from .trainer import Trainer


class LocalizationBatcher:
    """Localization pairs from ``localization`` episodes: per item, ``n_images`` of the
    episode's reference images (poses in the area frame), and ``pairs`` (theta, phi, near)
    queries: theta as a pose, phi as its image. Arrays: ``ref_images (B, N, R, R, 3)``
    uint8, ``ref_poses (B, N, 3)``, ``theta_poses (B, P, 3)``, ``phi_images (B, P, R, R, 3)``,
    ``near (B, P)`` float32."""

    def __init__(self, episodes, pool, *, n_images: tuple[int, int], pairs: int, batch_size: int) -> None:
        if not episodes:
            raise ValueError("LocalizationBatcher needs at least one localization episode")
        self.episodes, self.pool = list(episodes), pool
        self.n_images, self.pairs, self.batch_size = n_images, int(pairs), int(batch_size)

    def __call__(self, rng: np.random.Generator, it: int, n: int | None = None) -> dict[str, np.ndarray]:
        """One batch; ``n``: this many reference images per item instead of a draw from
        ``n_images``."""
        if n is None:
            n = int(rng.integers(self.n_images[0], self.n_images[1] + 1))
        keys = ("ref_images", "ref_poses", "theta_poses", "phi_images", "near")
        out: dict[str, list] = {k: [] for k in keys}
        for _ in range(self.batch_size):
            e = self.episodes[int(rng.integers(len(self.episodes)))]
            wd = self.pool[e.building_seed]
            refs = np.array(e.references["area"])
            refs = refs[rng.choice(len(refs), size=min(n, len(refs)), replace=len(refs) < n)]
            if len(refs) < n:
                refs = np.concatenate([refs, refs[rng.integers(len(refs), size=n - len(refs))]])
            pick = rng.choice(len(e.pairs), size=self.pairs, replace=len(e.pairs) < self.pairs)
            th = np.array([e.pairs[i][0] for i in pick])
            ph = np.array([e.pairs[i][1] for i in pick])
            x0, y0, x1, y1 = e.area
            shift = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
            if wd.sensing.realistic:  # jittered renders with photometric noise, registered where taken
                ref_im, ref_pose = wd.sense(refs, rng)
                phi_im = wd.sense(ph, rng)[0]
            else:
                ref_im, ref_pose, phi_im = wd.images(refs), wd.lattice.pose(refs), wd.images(ph)
            out["ref_images"].append(ref_im)
            out["ref_poses"].append((ref_pose - shift).astype(np.float32))
            out["theta_poses"].append((wd.lattice.pose(th) - shift).astype(np.float32))
            out["phi_images"].append(phi_im)
            out["near"].append(np.array([e.pairs[i][2] for i in pick], np.float32))
        return {k: np.stack(v) for k, v in out.items()}


def localization_val_batcher(preset: str | LocalizationTrainConfig, val_seeds, *, cache=None,
                             episodes=None) -> LocalizationBatcher:
    """The validation batches of ``synthesizer-localization`` on ``preset`` (a name of
    :data:`~learned.configs.LOCALIZATION_PRESETS` or a config): 16 ``val``
    localization episodes on ``val_seeds`` (or the given ``episodes``), 4 per batch."""
    p = LOCALIZATION_PRESETS[preset] if isinstance(preset, str) else preset
    if episodes is None:
        episodes = episode_set("val", "localization", 16, num_buildings=len(val_seeds), cache=cache,
                               progress=False).episodes
    return LocalizationBatcher(list(episodes), WorldPool(val_seeds, image_res=p.image_res, cache=cache,
                                                         **sensing_kw(p)),
                               n_images=p.n_images, pairs=int(p.pairs), batch_size=4)


def train_synthesizer_localization(config: LocalizationTrainConfig, out_dir: str | Path, *,
                                   resume: bool = True, buildings=None, cache=None,
                                   episodes=None) -> tuple[list[float], Trainer]:
    """The paper's feature-synthesis experiment, trained discriminatively: an MLP on
    ``[f_hat_theta; f_phi]`` predicts whether theta and phi are near (same orientation,
    within ``EpisodeConfig.near_m``), with 5-80 reference images of a 32 m area; the
    interaction head and the contrastive loss keep the head from collapsing to chance
    (:class:`~learned.synthesizer.LocalizationHead`). Validation: the AP at every image
    count of :func:`~learned.evaluation.localization_val_counts`."""
    p = config
    tc = p.run_trainer
    seeds = train_seeds(p.buildings, buildings)
    enc = EncoderConfig(resolution=p.image_res, norm="group")
    cfg = LocalizationModelConfig(encoder=enc, synthesizer=SynthesizerConfig(
                                      feature_dim=enc.feature_dim, **p.synthesizer),
                                  head_inputs=p.head_inputs, aux_loss_weight=p.aux_loss_weight)
    seed_model_init(tc)
    model = LocalizationModel(cfg)
    dev = device_of(tc)
    if episodes is None:
        split = "train" if buildings is None else f"seeds:{min(seeds)}-{max(seeds)}"
        episodes = episode_set(split, "localization", int(p.episodes), num_buildings=len(seeds),
                               cache=cache, progress=tc.progress).episodes
    pool = WorldPool(seeds, image_res=p.image_res, cache=cache, max_worlds=len(seeds), **sensing_kw(p))
    batcher = LocalizationBatcher(episodes, pool, n_images=p.n_images, pairs=int(p.pairs),
                                  batch_size=tc.batch_size)

    def img(x):
        return float_images(x, dev)

    def loss_fn(batch):
        f_hat, _, f_phi = model.features(img(batch["ref_images"]), to_device(batch["ref_poses"], dev),
                                         to_device(batch["theta_poses"], dev), img(batch["phi_images"]))
        logits = model.head(f_hat, f_phi)
        target = to_device(batch["near"], dev)
        bce = F.binary_cross_entropy_with_logits(logits, target)
        parts = {"accuracy": float(((logits > 0).float() == target).float().mean()), "bce": bce}
        if cfg.aux_loss_weight > 0:
            aux = contrastive_aux_loss(f_hat, f_phi, target > 0.5)
            parts["aux"] = aux
            return bce + cfg.aux_loss_weight * aux, parts
        return bce, parts

    vseeds = val_seeds(buildings)
    val = localization_val_batcher(p, vseeds, cache=cache,
                                   episodes=None if buildings is None else episodes)
    counts = localization_val_counts(p.n_images)

    def eval_fn(m):
        return {"val_localization_ap": localization_val_ap(m, val, counts, dev)}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name="synthesizer-localization",
                      model_config=cfg, seeds={"train_buildings": seeds, "val_buildings": vseeds,
                                               **sensing_seeds(p)},
                      move_batch=False, select=SELECT["synthesizer-localization"], training_config=config)
    return trainer.fit(resume=resume), trainer

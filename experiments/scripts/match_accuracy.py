"""Does the matched pointer's match hold under perturbed observations?

    python experiments/scripts/match_accuracy.py STEM [STEM ...] [--episodes N] [--center] [--calibrate]

For the first N (default 200) path-following episodes of the val split with all path images,
the views at the plan's own states (what a robot on the plan sees, without noise) are encoded
clean and perturbed (one draw of the ``ours-perturbed`` family per episode, generator seed 0),
and compared (cosine) with the signature's synthesized features from the clean path images.
Prints, per checkpoint STEM: ``stay``, the share of entries ``j`` whose own view is closer to
``f_hat_j`` than to ``f_hat_{j+1}`` (the matched pointer at ``j`` keeps it); ``move``, the share
closer to ``f_hat_j`` than to ``f_hat_{j-1}`` (the pointer at ``j - 1`` moves on to ``j``); and
``top1``, the share whose best entry over the whole signature is its own. ``--center``
subtracts each episode's mean feature on both sides first. ``--calibrate`` adds a third row,
the perturbed views behind the start-view calibration (:mod:`sim.calibration`, fitted on each
episode's first view against its clean image, as ``ours`` does). One torch thread, about a
minute."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _shares(obs: torch.Tensor, feats: torch.Tensor, mask: torch.Tensor) -> tuple[float, float, float]:
    s = torch.einsum("btd,bjd->btj", obs, feats)  # view t (entry t) against entry j
    b = s.shape[0]
    own = torch.diagonal(s, dim1=1, dim2=2)
    nxt = torch.cat([torch.diagonal(s, 1, 1, 2), torch.full((b, 1), -9.0)], 1)
    prv = torch.cat([torch.full((b, 1), -9.0), torch.diagonal(s, -1, 1, 2)], 1)
    none = torch.zeros_like(mask[:, :1])
    m_next = mask & torch.cat([mask[:, 1:], none], 1)
    m_prev = mask & torch.cat([none, mask[:, :-1]], 1)
    top = s.masked_fill(~mask[:, None], -9.0).argmax(-1) == torch.arange(s.shape[1])[None]
    return (float((own > nxt)[m_next].float().mean()), float((own > prv)[m_prev].float().mean()),
            float(top[mask].float().mean()))


def main(argv: list[str]) -> int:
    args = list(argv)
    center = "--center" in args
    if center:
        args.remove("--center")
    calibrate = "--calibrate" in args
    if calibrate:
        args.remove("--calibrate")
    n = 200
    if "--episodes" in args:
        i = args.index("--episodes")
        try:
            n = int(args[i + 1])
        except (IndexError, ValueError):
            n = 0
        if not 1 <= n <= 1000:
            print("--episodes needs an integer in [1, 1000]", file=sys.stderr)
            return 2
        del args[i:i + 2]
    if not args:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    from learned.checkpoint import CheckpointError
    from learned.data import PathFollowBatcher, WorldPool, perturb_observations
    from learned.policy import signature_from_batch
    from learned.pretrained import load_model
    from learned.synthesizer import encode_images
    from sim.episodes import episode_set

    torch.set_num_threads(1)
    eps = list(episode_set("val", "path-following", n, progress=False).episodes)
    pool = WorldPool(sorted({e.building_seed for e in eps}), image_res=64, max_worlds=64)
    refs = PathFollowBatcher(eps, pool, reference_setting="all-from-path", image_res=64,
                             fresh_noise=False).references(eps)
    views = {"clean": refs["ref_images"], "perturbed": perturb_observations(refs["ref_images"],
                                                                             np.random.default_rng(0))}
    if calibrate:
        from sim.calibration import StartViewCalibration

        ref, seen = refs["ref_images"], views["perturbed"]
        fixed = seen.copy()
        for b in range(len(seen)):
            cal = StartViewCalibration(ref[b, 0], seen[b, 0])
            fixed[b] = np.stack([cal.apply(v) for v in seen[b]])
        views["calibrated"] = fixed
    mask = torch.as_tensor(refs["ref_mask"]).bool()
    mf = mask[..., None].float()

    def centred(x: torch.Tensor) -> torch.Tensor:
        return x - (x * mf).sum(1, keepdim=True) / mf.sum(1, keepdim=True) if center else x

    for stem in args:
        try:
            model, _ = load_model(stem, name="policy-ours")
        except CheckpointError as e:
            print(e, file=sys.stderr)
            return 2
        out = []
        with torch.no_grad():
            sig, _ = signature_from_batch(refs, uses_features=True, encoder=model.encoder,
                                          synthesizer=model.synthesizer)
            feats = torch.nn.functional.normalize(centred(sig.features), dim=-1)
            for what, im in views.items():
                x = torch.as_tensor(im).movedim(-1, -3).float().div_(255.0)
                obs = torch.nn.functional.normalize(centred(encode_images(model.encoder, x)), dim=-1)
                stay, move, top1 = _shares(obs, feats, mask)
                out.append(f"{what}: stay {stay:.3f} move {move:.3f} top1 {top1:.3f}")
        print(f"{stem} | " + " | ".join(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

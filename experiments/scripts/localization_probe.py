"""Short synthesizer-localization runs that vary one thing, to see when the loop leaves chance.

    python experiments/scripts/localization_probe.py OUT [--seed S] [--threads T]
        [--iterations N] [--weight-prior G] [--residual] [--aux-weight W] [--temperature TAU]

Trains ``compare train synthesizer-localization --preset cpu`` for ``--iterations`` (the cpu
preset otherwise: data, batch, learning rate and its drop at 2,500), with the trainer seed,
torch threads, the synthesizer's weight prior and residual (``SynthesizerConfig``), the
contrastive loss weight and its temperature set from the command line, and prints the
near/far loss (ln 2 = 0.693 is chance), the contrastive loss and the validation AP along
the way. The run resumes if OUT holds one. Without ``--weight-prior`` and ``--residual`` it
trains the synthesizer without its weight prior and residual (the loop's default is
``--weight-prior 3 --residual``; docs/notes/2026-12-16-localization-head.md).
"""

from __future__ import annotations

import argparse
import functools
from dataclasses import replace

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--weight-prior", type=float, default=0.0)
    ap.add_argument("--residual", action="store_true", help="SynthesizerConfig.residual")
    ap.add_argument("--aux-weight", type=float, default=None, help="default: the loop's AUX_LOSS_WEIGHT")
    ap.add_argument("--temperature", type=float, default=None, help="default: contrastive_aux_loss's")
    args = ap.parse_args(argv)

    import learned.loops_localization as loop
    from learned.configs import LOCALIZATION_PRESETS
    from learned.pretrained import read_curves

    torch.set_num_threads(args.threads)
    p = LOCALIZATION_PRESETS["cpu"]
    tc = replace(p.trainer, seed=args.seed, iterations=args.iterations, eval_every=args.eval_every)
    cfg = replace(p, trainer=tc, weight_prior=args.weight_prior, residual=args.residual,
                  **({} if args.aux_weight is None else {"aux_loss_weight": args.aux_weight}))
    if args.temperature is not None:  # the loop calls the function it imported at each iteration
        loop.contrastive_aux_loss = functools.partial(loop.contrastive_aux_loss, temperature=args.temperature)
    loop.train_synthesizer_localization(cfg, args.out)

    c = read_curves(args.out)
    bce, aux = dict(c["train/bce"]), dict(c.get("train/aux", []))
    marks = [it for it in sorted(bce) if it % 100 == 10 or it == max(bce)]
    print("iteration  bce    aux")
    for it in marks:
        print(f"{it:9d}  {bce[it]:.3f}  {aux.get(it, float('nan')):.3f}")
    below = [it for it in sorted(bce) if np.mean([bce[j] for j in sorted(bce) if it - 90 <= j <= it]) < 0.66]
    print("first iteration with the mean bce of the last 100 below 0.66:", below[0] if below else "never")
    print("validation AP:", [(int(i), round(float(v), 3)) for i, v in c["val/val_localization_ap"]])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

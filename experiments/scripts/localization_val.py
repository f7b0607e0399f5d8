"""The synthesizer-localization validation metric of a checkpoint, per image count.

    python experiments/scripts/localization_val.py [CHECKPOINT ...] [--preset cpu]

CHECKPOINT: a stem, ``.pt`` or ``.json`` (default: the shipped
``checkpoints/synthesizer-localization``). Prints the validation AP the loop now selects on
(``learned.loops.localization_val_ap``: the same 2 batches of 4 val episodes per image count
5, 10, 20, 40, 80) per count and their mean, next to the value on the card (measured by the
validation of the code that trained it).
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="*", default=["checkpoints/synthesizer-localization"])
    ap.add_argument("--preset", default="cpu")
    args = ap.parse_args(argv)

    import numpy as np

    from learned.loops import (
        LOCALIZATION_PRESETS,
        _val_seeds,
        localization_val_aps,
        localization_val_batcher,
        localization_val_counts,
    )
    from learned.pretrained import load_model

    counts = localization_val_counts(LOCALIZATION_PRESETS[args.preset].n_images)
    val = localization_val_batcher(args.preset, _val_seeds(None))
    print("| checkpoint | " + " | ".join(f"AP @{n}" for n in counts) + " | mean | card |")
    print("|---" * (len(counts) + 3) + "|")
    for path in args.checkpoints:
        model, card = load_model(path, name="synthesizer-localization")
        aps = localization_val_aps(model, val, counts)
        on_card = (card.get("metrics") or {}).get("val_localization_ap", float("nan"))
        print(f"| {path} | " + " | ".join(f"{aps[n]:.3f}" for n in counts)
              + f" | {np.mean(list(aps.values())):.3f} | {on_card:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

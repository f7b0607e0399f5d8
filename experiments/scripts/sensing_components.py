"""Which part of realistic sensing costs a policy its success: each noise component alone.

    python experiments/scripts/sensing_components.py --checkpoints DIR --out runs/components \\
        [--setting all-from-path] [--episodes 100] [--split val] [--methods ours-no-calibration,open-loop]

Runs ``compare run`` (path following, lattice actuation) under ideal sensing, full realistic
sensing, and realistic sensing with all but one group of its noise set to zero: the camera
pose jitter (position, height, yaw, pitch, roll), the yaw jitter alone, and the photometric
noise (exposure, white balance, sensor noise). Every variant meets the same episodes and the
same draws of the components it keeps. Prints one success table; each variant's run is in
OUT/VARIANT. Val only: a diagnosis, not a decision.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from compare.run import RunConfig, run  # noqa: E402
from sim.sensing import SensingConfig  # noqa: E402

_FULL = SensingConfig(mode="realistic")
_POSE = dict(xy_sigma_m=0.0, height_sigma_m=0.0, yaw_sigma_deg=0.0, pitch_sigma_deg=0.0, roll_sigma_deg=0.0)
_PHOTO = dict(gain_log_sigma=0.0, white_balance_sigma=0.0, read_noise=0.0, shot_noise=0.0)
VARIANTS: dict[str, SensingConfig] = {
    "ideal": SensingConfig(),
    "realistic": _FULL,
    "pose-jitter-only": dataclasses.replace(_FULL, **_PHOTO),
    "yaw-jitter-only": dataclasses.replace(_FULL, **_PHOTO,
                                           **{k: 0.0 for k in _POSE if k != "yaw_sigma_deg"}),
    "photometric-only": dataclasses.replace(_FULL, **_POSE),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoints", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--setting", default="all-from-path")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--split", default="val")
    ap.add_argument("--methods", default="ours-no-calibration,open-loop")
    ap.add_argument("--selection", default="fine-tune")
    a = ap.parse_args(argv)
    methods = tuple(m for m in a.methods.split(",") if m)
    table = {}
    for name, sensing in VARIANTS.items():
        cfg = RunConfig(setting=a.setting, task="path-following", methods=methods, episodes=a.episodes,
                        split=a.split, checkpoints=a.checkpoints, sensing=sensing, selection=a.selection)
        s = run(cfg, a.out / name, resume=(a.out / name).exists(), progress=False)
        table[name] = {m: s["methods"][m]["success_rate"] for m in methods}
    (a.out / "components.json").write_text(json.dumps(table, indent=1) + "\n")
    print("| sensing | " + " | ".join(methods) + " |\n|---|" + "---|" * len(methods))
    for name, row in table.items():
        print(f"| {name} | " + " | ".join(f"{100 * row[m]:.1f}%" for m in methods) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

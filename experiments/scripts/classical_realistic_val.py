"""The classical tracker under realistic sensing on val: which of its models of the camera hold.

    python experiments/scripts/classical_realistic_val.py [--buildings 4] [--episodes 3]
        [--sensing realistic] [--variant NAME=FIELD:VALUE,FIELD:VALUE ...]

Runs ``classical`` (the code's defaults, then each ``--variant``'s ``ClassicalConfig`` overrides,
dotted paths as ``compare tune`` writes them, values parsed as JSON) through
:func:`compare.tune.evaluate` on the first ``--episodes`` path-following episodes (40-from-env,
p_fail 0.2) of the first ``--buildings`` val buildings, sensed as ``--sensing`` says, and prints
one line per configuration: success, mean final distance, fix rate, wrong fixes, replans. Same
arguments, same numbers (the times aside).
"""

from __future__ import annotations

import argparse
import json

from compare.tune import TuneConfig, _episodes, evaluate, with_values
from sim.sensing import SENSING_PRESETS

DEFAULT_VARIANTS = (
    "attitude=tracker.attitude_sigma_deg:1.0",
    "parallax=tracker.still_test:\"parallax\"",
    "both=tracker.attitude_sigma_deg:1.0,tracker.still_test:\"parallax\"",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--buildings", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--sensing", default="realistic", choices=sorted(SENSING_PRESETS))
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=PATH:VALUE,...")
    args = ap.parse_args()
    eps = _episodes(TuneConfig(split="val", buildings=args.buildings, episodes=args.episodes))
    variants = [("defaults", {})]
    for spec in args.variant or DEFAULT_VARIANTS:
        name, _, body = spec.partition("=")
        values = {}
        for kv in body.split(","):
            k, _, v = kv.partition(":")
            values[k] = json.loads(v)
        variants.append((name, values))
    sensing = SENSING_PRESETS[args.sensing]
    for name, values in variants:
        m = evaluate(with_values(values), eps, p_fail=0.2, sensing=sensing)
        wrong = "n/a" if m["wrong_fix_rate"] is None else f"{m['wrong_fix_rate']:.1%}"
        rep = "n/a" if m["replan_success_rate"] is None else f"{m['replan_success_rate']:.0%}"
        print(f"{name:10s} {args.sensing}: success {m['success_rate']:.1%}  mean distance "
              f"{m['mean_distance']:.2f}  fix rate {m['fix_rate']:.1%}  wrong fixes {wrong}  "
              f"replans ok {rep} of {m['replan_attempts']}  ({m['episodes']} episodes; "
              f"{json.dumps(values)})", flush=True)


if __name__ == "__main__":
    main()

"""Which part of the perturbation family breaks `ours`? `ours-perturbed` on all-from-path with
only some of :class:`sim.env.PerturbObservation`'s changes switched on.

    python experiments/scripts/perturb_parts.py {colour,warp,rotate,zoom,shift,all} OUT [EPISODES]

runs `compare run --setting all-from-path --task path-following --methods ours-perturbed
--episodes EPISODES (200) --split val --workers 1 --out OUT` with the other amounts set to 0.
"""

import functools
import sys

import compare.run as R
from compare.cli import main
from sim.env import PerturbObservation

NO_WARP = dict(rotate_deg=0.0, scale=0.0, translate=0.0)
NO_COLOUR = dict(color=0.0, brightness=0.0)
PARTS = {"colour": NO_WARP, "warp": NO_COLOUR, "all": {},
         "rotate": {**NO_COLOUR, "scale": 0.0, "translate": 0.0},
         "zoom": {**NO_COLOUR, "rotate_deg": 0.0, "translate": 0.0},
         "shift": {**NO_COLOUR, "rotate_deg": 0.0, "scale": 0.0}}

if __name__ == "__main__":
    if len(sys.argv) not in (3, 4) or sys.argv[1] not in PARTS:
        sys.exit(f"usage: perturb_parts.py {{{','.join(PARTS)}}} OUT [EPISODES]")
    R.PerturbObservation = functools.partial(PerturbObservation, **PARTS[sys.argv[1]])
    sys.exit(main(["run", "--setting", "all-from-path", "--task", "path-following", "--methods",
                   "ours-perturbed", "--episodes", sys.argv[3] if len(sys.argv) > 3 else "200",
                   "--split", "val", "--workers", "1", "--out", sys.argv[2]]))

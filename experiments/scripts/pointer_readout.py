"""How well does a path-signature policy read its signature? Oracle pointer and kernel sharpness.

    python experiments/scripts/pointer_readout.py STEM [EPISODES] [--sharpness S] [--own-pointer]
                                                  [--match [--behind B] [--ahead A]]

Rolls the policy STEM out on EPISODES (default 200) path-following episodes of the val split
with all path images, without and with the actuation noise (the episodes' own failures), as
``compare probe`` does. With the oracle pointer (default; the paper's pointer order only) the
pointer is set to the signature entry of the robot's true state before every step on the
plan (:class:`learned.probe.OraclePointerPolicy`); ``--own-pointer`` lets the policy move it.
``--sharpness S`` evaluates the same weights with the attention kernel ``exp(-S |eta - j|)``
(``PolicyConfig.attention_sharpness``; no retraining; default: the card's). ``--match``
evaluates them with the content-matched pointer (``PolicyConfig.pointer_match="window"``,
:func:`learned.policy.match_pointer`; implies ``--own-pointer``) over the entries
``floor(eta) - B .. floor(eta) + A`` (default: the config's, 0 and 1).

Prints, per noise level, the success, and for the steps on the plan the share of optimal
actions by the plan's action at the robot's entry (and what the policy did instead), the
optimal actions that are not the plan's (they take the robot off the plan, where the signature
has no entry for its state), the failures that had come within 3 actions of the goal (and
the actions taken at the goal), and how the episodes that left the plan (or the goal) ended.
Two torch threads, about 15 s per 200 episodes."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

ACTION_NAMES = ("stay", "left", "right", "forward")


def main(argv: list[str]) -> int:
    args = list(argv)
    match = "--match" in args
    if match:
        args.remove("--match")
    own = "--own-pointer" in args or match
    if "--own-pointer" in args:
        args.remove("--own-pointer")
    opts: dict[str, float] = {}
    for flag, kind in (("--sharpness", float), ("--behind", int), ("--ahead", int)):
        if flag in args:
            i = args.index(flag)
            try:
                opts[flag] = kind(args[i + 1])
            except (IndexError, ValueError):
                need = "a number in [0.05, 100]" if kind is float else "an integer in [0, 64]"
                print(f"{flag} needs {need}", file=sys.stderr)
                return 2
            del args[i:i + 2]
    sharp = opts.get("--sharpness")
    if not match and ("--behind" in opts or "--ahead" in opts):
        print("--behind and --ahead need --match", file=sys.stderr)
        return 2
    if not 1 <= len(args) <= 2 or (len(args) == 2 and not args[1].isdigit()):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    from learned.data import PathFollowBatcher, WorldPool, dagger_rollout
    from learned.policy import BatchedPolicy, pointer_targets
    from learned.pretrained import load_model
    from learned.probe import OraclePointerPolicy
    from sim.config import ConfigError
    from sim.episodes import episode_set
    from sim.metrics import success

    torch.set_num_threads(2)
    stem, n = args[0], int(args[1]) if len(args) == 2 else 200
    model, _ = load_model(stem)
    if opts or match:
        over = {"attention_sharpness": sharp} if sharp is not None else {}
        over.update({"pointer_match": "window"} if match else {})
        over.update({f"pointer_match_{k[2:]}": v for k, v in opts.items() if k != "--sharpness"})
        try:
            model.policy.cfg = dataclasses.replace(model.policy.cfg, **over)
        except ConfigError as e:
            print(str(e), file=sys.stderr)
            return 2
    res = int(model.encoder.cfg.resolution)
    eps = list(episode_set("val", "path-following", n, progress=False).episodes)
    pool = WorldPool(sorted({e.building_seed for e in eps}), image_res=res, max_worlds=64)
    refs = PathFollowBatcher(eps, pool, reference_setting="all-from-path", image_res=res,
                             fresh_noise=False).references(eps)
    print(f"{stem}: {n} val episodes, all path images, kernel sharpness "
          f"{model.policy.cfg.attention_sharpness:g}, "
          f"{'matched' if match else 'own' if own else 'oracle'} pointer"
          + (f" (entries -{model.policy.cfg.pointer_match_behind} .. +{model.policy.cfg.pointer_match_ahead})"
             if match else ""))
    for p_fail in (0.0, 0.2):
        pol = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
        if not own:
            try:
                pol = OraclePointerPolicy(pol, refs["plan_states"])
            except ValueError as e:
                print(str(e), file=sys.stderr)
                return 2
        pol.reset(refs)
        r = dagger_rollout(eps, pol, np.random.default_rng(0), pool, beta=0.0, fresh_noise=False,
                           p_fail=p_fail)
        t = r["actions"].shape[1]
        entry, on = pointer_targets(r["states"][:, :t], refs["plan_states"])
        active = r["distance"][:, :-1] > 0
        ok = np.take_along_axis(r["optimal"], r["actions"][..., None], -1)[..., 0]
        pa = refs["plan_actions"]
        a_j = np.take_along_axis(pa, np.clip(entry.astype(int) - 1, 0, pa.shape[1] - 1), 1)
        sel = active & on
        print(f"p_fail {p_fail}: success {success(r['distance'][:, -1]).mean():.3f}")
        for a in range(1, 4):
            m = sel & (a_j == a)
            if m.any():
                did = np.bincount(r["actions"][m & ~ok], minlength=4)
                instead = ", ".join(f"{ACTION_NAMES[k]} {int(c)}" for k, c in enumerate(did) if c)
                print(f"  plan says {ACTION_NAMES[a]:7s}: {int(m.sum()):5d} steps, optimal {ok[m].mean():.3f}"
                      f"{'; wrong: ' + instead if instead else ''}")
        dev = sel & ok & (r["actions"] != a_j)  # optimal, but not the plan's action: off the plan
        print(f"  optimal actions other than the plan's: {int(dev.sum())} steps in {int(dev.any(1).sum())} "
              f"episodes")
        d = r["distance"]
        near, fail = (d.min(1) <= 3), d[:, -1] > 3
        at_goal = d[:, :-1] == 0
        did = np.bincount(r["actions"][at_goal], minlength=4)
        print(f"  failed: {int(fail.sum())}; of them came within 3 actions of the goal first: "
              f"{int((near & fail).sum())}; actions at the goal: "
              + ", ".join(f"{ACTION_NAMES[k]} {int(c)}" for k, c in enumerate(did)))
        left = (active & ~on).any(1)
        fin = success(r["distance"][:, -1])
        print(f"  left the plan: {int(left.sum())} episodes, {fin[left].mean() if left.any() else 0:.3f} "
              f"succeed; stayed on it: {int((~left).sum())}, {fin[~left].mean() if (~left).any() else 0:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Distil a perturbation-invariant encoder into the shipped `policy-ours`: a copy of its encoder
(the student) is fitted so that its feature of a perturbed view and of the clean view both match the
frozen encoder's feature of the clean view (relative squared error); the policy and synthesizer stay
as they are. Views: random valid-state renders of the 8 train buildings, 64 per step, each with its
own draw of :data:`sim.env.PERTURBATION_AMOUNTS`.

    python experiments/scripts/encoder_distillation.py ITERATIONS LR OUT

writes OUT/policy-ours.{pt,json} beside links to the other shipped checkpoints, for
`compare run --setting all-from-path --task path-following --methods ours,ours-perturbed
--episodes 200 --split val --checkpoints OUT`.
"""

import copy
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from learned.checkpoint import save_checkpoint
from learned.data import WorldPool, perturb_observations
from learned.encoder import to_tensor
from learned.pretrained import load_model

BATCH = 64

if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: encoder_distillation.py ITERATIONS LR OUT")
    iters, lr, out = int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3])
    torch.manual_seed(0)
    model, card = load_model("checkpoints/policy-ours", name="policy-ours")
    teacher = copy.deepcopy(model.encoder).eval().requires_grad_(False)
    student = model.encoder.train()
    opt = torch.optim.Adam(student.parameters(), lr=lr)
    pool = WorldPool(list(range(8)), image_res=int(student.cfg.resolution), max_worlds=8)
    rng = np.random.default_rng(0)
    t0 = time.time()
    for it in range(iters):
        views = np.concatenate([r[rng.integers(len(r), size=BATCH // 4)]
                                for r in (pool.sample(rng).renders for _ in range(4))])
        pert = perturb_observations(views[:, None], rng)[:, 0]
        with torch.no_grad():
            target = teacher(to_tensor(views))
        scale = target.pow(2).mean()
        lc = torch.nn.functional.mse_loss(student(to_tensor(views)), target) / scale
        lp = torch.nn.functional.mse_loss(student(to_tensor(pert)), target) / scale
        opt.zero_grad()
        (lc + lp).backward()
        opt.step()
        if it % 50 == 0 or it == iters - 1:
            print(f"it {it}: clean {lc.item():.4f} perturbed {lp.item():.4f} ({time.time() - t0:.0f} s)",
                  flush=True)
    out.mkdir(parents=True, exist_ok=True)
    for f in Path("checkpoints").iterdir():
        if not f.name.startswith("policy-ours.") and not (out / f.name).exists():
            os.symlink(f.resolve(), out / f.name)
    save_checkpoint(out / "policy-ours", model.eval(), name="policy-ours", config=model.cfg,
                    iterations=card["iterations"], seeds=card.get("seeds"), metrics={},
                    wall_time_s=time.time() - t0, device="cpu",
                    extra={"distilled": {"iterations": iters, "lr": lr, "batch": BATCH}})
    print(f"wrote {out}/policy-ours.pt, .json")

"""``compare checkpoints``: train (resuming) and ship every model the comparison loads, what
``make checkpoints`` runs (``--jobs``: in processes, :mod:`compare.schedule`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.cache import Cache

from ..schedule import train_in_processes as _train_in_processes
from .common import UsageError
from .common import positive as _positive

HELP = "train (resuming) and ship every model the comparison loads: what `make checkpoints` runs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    ck = parser
    ck.add_argument("--preset", default="cpu", help="smoke, cpu or gpu")
    ck.add_argument("--models", default=None, help="comma-separated subset (default: all shipped models)")
    ck.add_argument("--out", type=Path, default=None,
                    help="where NAME.pt/.json go (default: checkpoints, or checkpoints/realistic with "
                         "--sensing realistic)")
    ck.add_argument("--workdir", type=Path, default=None,
                    help="training runs (resumable) go to WORKDIR/MODEL (default: runs/train, or "
                         "runs/train-realistic with --sensing realistic)")
    ck.add_argument("--sensing", choices=["ideal", "realistic"], default="ideal",
                    help="every model's training views: ideal renders (the paper's, default) or realistic "
                         "(jittered render banks and photometric noise; sim.sensing)")
    ck.add_argument("--actuation", choices=["lattice", "drift"], default="lattice",
                    help="the policies' rollouts: lattice moves (default) or drift (continuous poses, views "
                         "rendered live); the realistic set is `--sensing realistic --actuation drift`")
    ck.add_argument("--curves", type=Path, default=None, help="also plot the training curves here (PNG)")
    ck.add_argument("--jobs", type=_positive("--jobs", 1, 64), default=1,
                    help="train this many models at once, each in its own process with one torch "
                         "thread and its log in WORKDIR/MODEL.log (default 1: in this process)")
    ck.add_argument("--unfinished", action="store_true",
                    help="only the models whose checkpoint in --out is missing or unfinished (the "
                         "finished ones stay as shipped, and so do those the directory's selection.json left "
                         "out unless --models names them); unfinished ones continue from their state")
    ck.add_argument("--select", default="final",
                    help="what a finished run ships: final (its last iteration, the default) or best "
                         "(its best validation checkpoint, `best` in the run)")
    ck.add_argument("--weights-dtype", default="float32",
                    help="how the finished models in --out store their weights: float32 (as trained, the "
                         "default) or float16 (half the bytes; they load into float32 parameters). "
                         "Applied after training and shipping: fine-tunes start from their base as "
                         "trained")
    ck.add_argument("--ship-only", action="store_true",
                    help="train nothing: ship what WORKDIR holds now (finished runs, and unfinished "
                         "ones with their training state, so that a later `compare checkpoints` on "
                         "any machine continues them exactly)")
    ck.add_argument("--continue-from", type=Path, default=None, metavar="DIR",
                    help="first seed WORKDIR from a set shipped half-way to DIR with --ship-only --out DIR "
                         "(its unfinished runs continue from their training state, its finished ones are "
                         "taken as they are); then train and ship into --out as usual")


def _store(args, models: tuple[str, ...]) -> None:
    """``--weights-dtype``: the finished models of ``models`` in ``--out`` stored so."""
    from learned.pretrained import store_weights

    for m, (a, b) in store_weights(args.out, models, args.weights_dtype).items():
        print(f"{m}: weights stored as {args.weights_dtype} ({a / 1e6:.2f} -> {b / 1e6:.2f} MB)")


def unfinished(models: tuple[str, ...], out: Path, preset: str, sensing: str, actuation: str, *,
               named: bool = False, log=print) -> tuple[str, ...]:
    """The models of ``models`` that ``--unfinished`` trains: not finished in ``out`` with
    ``preset`` under ``sensing`` / ``actuation``, and, unless ``named`` (``--models`` gave them),
    not left out of ``out`` by its selection file (:func:`learned.catalog.left_out`)."""
    from learned.catalog import left_out
    from learned.pretrained import checkpoint_path, is_finished

    done = [m for m in models if is_finished(checkpoint_path(m, out), preset, sensing,
                                             actuation if m.startswith("policy-") else "lattice")]
    for m in done:
        log(f"{m}: finished in {out}; left as it is")
    if not named:
        gone = left_out(out)
        for m in models:
            if m in gone:
                log(f"{m}: left out of {out} by its selection (served at no setting); pass --models {m} "
                    f"to train it back")
                done.append(m)
    return tuple(m for m in models if m not in done)


def run(args) -> int:
    from learned.checkpoint import CheckpointError
    from learned.loops import LOCALIZATION_PRESETS, POLICY_PRESETS
    from learned.pretrained import SHIPPED, plot_curves, seed_run, ship_current, train_shipped

    realistic = args.sensing == "realistic"
    if args.out is None:
        args.out = Path("checkpoints") / "realistic" if realistic else Path("checkpoints")
    if args.workdir is None:
        args.workdir = Path("runs/train-realistic") if realistic else Path("runs/train")
    models = tuple(m.strip() for m in args.models.split(",")) if args.models else SHIPPED
    bad = [m for m in models if m not in SHIPPED]
    if bad:
        raise UsageError(f"unknown model {bad[0]!r}; choose from {', '.join(SHIPPED)}")
    if args.preset not in POLICY_PRESETS or args.preset not in LOCALIZATION_PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose one of {', '.join(POLICY_PRESETS)}")
    from learned.pretrained import SELECTIONS

    if args.select not in SELECTIONS:
        raise UsageError(f"unknown --select {args.select!r}; choose one of {', '.join(SELECTIONS)}")
    from learned.pretrained import WEIGHT_DTYPES

    if args.weights_dtype not in WEIGHT_DTYPES:
        raise UsageError(f"unknown --weights-dtype {args.weights_dtype!r}; choose one of "
                         f"{', '.join(WEIGHT_DTYPES)}")
    if args.unfinished:
        requested, models = models, unfinished(models, args.out, args.preset, args.sensing, args.actuation,
                                               named=bool(args.models))
        if not models:
            _store(args, requested)
            return 0
    else:
        requested = models
    if args.continue_from is not None:
        if not args.continue_from.is_dir():
            raise UsageError(f"--continue-from {args.continue_from}: no such directory")
        for m in models:
            if seed_run(m, args.workdir / m, args.continue_from, preset=args.preset, finished=True):
                print(f"{m}: continued from {args.continue_from}")
    try:
        if args.ship_only:
            got = ship_current(args.workdir, models, args.out, select=args.select)
            for m in models:
                if m in got:
                    stem, done = got[m]
                    print(f"{m}: {stem}.pt ({'finished' if done else 'unfinished, with its training state'})")
                else:
                    print(f"{m}: no run in {args.workdir / m}; left as it is")
        else:
            if args.jobs > 1:
                for m in models:  # continue unfinished shipped runs (the processes then resume)
                    seed_run(m, args.workdir / m, args.out, preset=args.preset)
                _train_in_processes(models, args)
            # with --jobs the runs are finished: this resumes each (no training left) and ships it
            shipped = train_shipped(args.preset, args.out, workdir=args.workdir, models=models,
                                    cache=Cache(args.cache_dir), select=args.select, sensing=args.sensing,
                                    actuation=args.actuation)
            for m, p in shipped.items():
                print(f"{m}: {p}.pt")
        _store(args, requested)
        from learned.catalog import selection_path, stale_selection

        stale = stale_selection(args.out)
        if stale:
            print(f"{selection_path(args.out)} was decided on other weights of {', '.join(stale)}: "
                  f"`compare run` refuses it until `compare select` decides again on val (or pass "
                  f"--checkpoint-selection fine-tune)", file=sys.stderr)
    except CheckpointError as e:
        raise UsageError(str(e)) from None
    if args.curves:
        from learned.pretrained import checkpoint_path

        runs = {m: args.workdir / m if (args.workdir / m / "tb").is_dir() else checkpoint_path(m, args.out)
                for m in models}
        try:
            print(f"wrote {plot_curves(runs, args.curves)}")
        except ValueError as e:
            raise UsageError(f"--curves {args.curves}: {e}") from None
    return 0

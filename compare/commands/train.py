"""``compare train MODEL``: train one learned model (resuming an interrupted run in ``--out``).

The flags are MODEL's training config (:mod:`compare.train_args` derives them from the loop's
config class in :mod:`learned.configs`), so a flag that does not apply to MODEL is an unknown flag."""

from __future__ import annotations

import argparse

from sim.cache import Cache

from ..train_args import TrainArgsError, add_train_arguments, run_train
from .common import UsageError

HELP = "train a learned model (resumes an interrupted run in --out)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_train_arguments(parser)


def run(args) -> int:
    try:
        return run_train(args.model, list(args.options), Cache(args.cache_dir))
    except TrainArgsError as e:
        raise UsageError(str(e)) from None

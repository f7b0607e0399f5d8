"""What every ``compare`` subcommand shares: the one-line usage error, the parser that
raises it and the bounded-integer argument type."""

from __future__ import annotations

import argparse


class UsageError(Exception):
    """Bad command-line input (exit status 2)."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one-line :class:`UsageError` (no usage block, no exit)."""

    def error(self, message: str):  # one line, exit 2
        raise UsageError(message)


def _bounded(name: str, lo, hi, cast, kind: str):
    def parse(s: str):
        try:
            v = cast(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {s!r} is not {kind}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} {v} is out of range [{lo}, {hi}]")
        return v

    return parse


def positive(name: str, lo: int = 1, hi: int = 10**6):
    """An argparse ``type``: an integer in ``[lo, hi]``, else an error naming ``name``."""
    return _bounded(name, lo, hi, int, "an integer")


def number(name: str, lo: float, hi: float):
    """An argparse ``type``: a number in ``[lo, hi]``, else an error naming ``name``."""
    return _bounded(name, lo, hi, float, "a number")


def world_config(args):
    """The default :class:`sim.world.WorldConfig` with ``--texture-richness`` and
    ``--texture-repetition`` applied where given."""
    from dataclasses import replace

    from sim.world import WorldConfig

    cfg = WorldConfig()
    changes = {}
    if getattr(args, "texture_richness", None) is not None:
        changes["texture_richness"] = args.texture_richness
    if getattr(args, "texture_repetition", None) is not None:
        changes["texture_repetition"] = args.texture_repetition
    if changes:
        cfg = replace(cfg, building=replace(cfg.building, **changes))
    return cfg


def add_sensing_arguments(parser: argparse.ArgumentParser, *, actuation: bool = True) -> None:
    """``--sensing`` (and ``--actuation``): the presets of :mod:`sim.sensing`."""
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    parser.add_argument("--sensing", choices=sorted(SENSING_PRESETS), default="ideal",
                        help="ideal: the paper's deterministic renders (default); realistic: each frame's "
                             "camera jittered and photometric noise (docs/design/sim.md)")
    if actuation:
        parser.add_argument("--actuation", choices=sorted(ACTUATION_PRESETS), default="lattice",
                            help="lattice: exact lattice moves (default); drift: a continuous true pose "
                                 "with noisy forwards and turns")


def sensing_configs(args):
    """``(SensingConfig, ActuationConfig)`` of ``--sensing`` / ``--actuation``."""
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    return (SENSING_PRESETS[getattr(args, "sensing", None) or "ideal"],
            ACTUATION_PRESETS[getattr(args, "actuation", None) or "lattice"])


def sensed_checkpoints(given, sensing: str, warn=None):
    """The checkpoint directory a command reads for ``--sensing``: ``given`` when set; under
    ``realistic`` the set trained on realistic views (``checkpoints/realistic``, from
    ``compare checkpoints --sensing realistic``) when it holds models, else the default (ideal)
    set, said in one ``warn`` line with the classical card that applies (a realistic card alone
    does not switch the learned set: :func:`compare.methods.classical_card_path`); None (the
    default directory) under ``ideal``."""
    from pathlib import Path

    if given is not None or sensing != "realistic":
        return given
    from learned.catalog import checkpoint_dir

    d = checkpoint_dir() / "realistic"
    card = "the classical card tuned on realistic views" if (d / "classical.json").exists() else (
        "the ideal classical card (no `compare tune classical --sensing realistic` yet)")
    if d.is_dir() and any(d.glob("*.pt")):
        if warn is not None:
            warn(f"--sensing realistic: the models trained on realistic views ({d}); {card}")
        return Path(d)
    if warn is not None:
        warn(f"--sensing realistic: no models trained on realistic views in {d} (`compare checkpoints "
             f"--sensing realistic`); the ideal-trained set runs, with {card}")
    return None

"""``compare train MODEL``'s flags, derived from the chosen loop's training config.

Two stages: the ``train`` subparser takes MODEL and leaves the rest of the command line;
that is then parsed by a parser built for MODEL: the run's flags (``--preset``, ``--out``,
``--resume``) and, from MODEL's config class (:data:`learned.loops.LOOPS`), one
``--kebab-case`` flag per scalar field, its type from the annotation, choices from
``Literal[...]``, help from the field's docstring. A flag that does not apply to MODEL is
an unknown flag (exit 2); a flag overrides the preset's value and an unset flag keeps it; a
bad value is the config's
one-line error. A few flags keep the names they always had (:data:`FLAG_NAMES`).
"""

from __future__ import annotations

import argparse
import ast
import inspect
import typing
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

FLAG_NAMES: dict[str, str] = {"aux_loss": "--no-aux-loss", "augment": "--augment", "encoder": "--encoder"}
"""Field -> flag where the flag is not ``--field-name`` (a True-by-default bool is ``--no-X``)."""

NOT_FLAGS = ("kind", "trainer", "finetune", "base", "model_name")
"""Fields set by the model name or the preset, not by a flag (``--iterations`` sets
``trainer.iterations`` where a config has no ``iterations`` field)."""

PRESET_ONLY: dict[str, tuple[str, ...]] = {"PolicyTrainConfig": ("image_res",),
                                           "LocalizationTrainConfig": ("image_res",)}
"""Per config class, fields only a preset sets (``--image-res`` is the mappers' flag)."""


class TrainArgsError(ValueError):
    """Bad ``compare train`` input (one line; the CLI exits 2)."""


def field_docs(cls: type) -> dict[str, str]:
    """The first line of each field's docstring (the string literal after its annotation)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    out = {}
    for a, b in zip(body, body[1:], strict=False):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            out[a.target.id] = b.value.value.strip().splitlines()[0]
    return out


def _scalar(tp: Any) -> tuple[type | None, tuple]:
    """``(python type, choices)`` of a flag-able annotation (Optional unwrapped); ``(None, ())``
    for a nested config or a tuple."""
    from learned.configs import literal_choices

    choices = literal_choices(tp)
    if choices:
        return type(choices[0]), choices
    args = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
    base = args[0]
    if base in (int, float, str, bool):
        return base, ()
    return None, ()


def _int_pair(tp: Any) -> bool:
    """Whether an annotation is ``tuple[int, int]`` (a flag taking two integers)."""
    if typing.get_origin(tp) is not tuple:  # Optional[tuple[int, int]] unwrapped
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        tp = args[0] if len(args) == 1 else tp
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (int, int)


def flag_of(name: str, tp: Any, default: Any) -> str:
    if name in FLAG_NAMES:
        return FLAG_NAMES[name]
    return f"--{name.replace('_', '-')}"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (the CLI maps it)
        raise TrainArgsError(message)


def options_parser(model: str) -> tuple[argparse.ArgumentParser, dict[str, str]]:
    """The parser of MODEL's options and ``{field: flag}``."""
    from learned.loops import LOOPS

    cls = LOOPS[model][0]
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    p = _Parser(prog=f"compare train {model}", description=(cls.__doc__ or "").splitlines()[0])
    p.add_argument("--preset", default="cpu", help="smoke, cpu or gpu")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    flags: dict[str, str] = {}
    names = {f.name for f in fields(cls)}
    for f in fields(cls):
        if f.name in NOT_FLAGS or f.name in PRESET_ONLY.get(cls.__name__, ()):
            continue
        flag = flag_of(f.name, hints[f.name], f.default)
        doc = docs.get(f.name, "")
        pair = _int_pair(hints[f.name])
        if pair:
            flags[f.name] = flag
            p.add_argument(flag, dest=f.name, type=_typed(flag, int), nargs=2, metavar=("A", "B"),
                           default=argparse.SUPPRESS, help=doc)
            continue
        tp, choices = _scalar(hints[f.name])
        if tp is None or is_dataclass(tp):
            continue
        flags[f.name] = flag
        if tp is bool:
            # --no-X for a True-by-default field named in FLAG_NAMES; else --X / --no-X
            store = "store_false" if flag.startswith("--no-") else argparse.BooleanOptionalAction
            p.add_argument(flag, dest=f.name, action=store, default=argparse.SUPPRESS, help=doc)
        else:
            conv = Path if f.name == "init" else tp
            p.add_argument(flag, dest=f.name, type=_typed(flag, conv), choices=choices or None,
                           default=argparse.SUPPRESS, help=doc, metavar=None if choices else f.name.upper())
    if "iterations" not in names:
        flags["iterations"] = "--iterations"
        p.add_argument("--iterations", dest="iterations", type=_typed("--iterations", int),
                       default=argparse.SUPPRESS, help="Iterations, over the preset trainer's.")
    return p, flags


def _typed(flag: str, tp: type):
    def parse(s: str):
        try:
            return tp(s)
        except ValueError:
            what = "an integer" if tp is int else "a number"
            raise argparse.ArgumentTypeError(f"{flag} {s!r} is not {what}") from None

    parse.__name__ = tp.__name__
    return parse


def add_train_arguments(t: argparse.ArgumentParser) -> None:
    """The ``train`` subparser: MODEL, and the rest of the command line for
    :func:`parse_train` (``compare train MODEL --help`` lists MODEL's flags)."""
    from learned.loops import LOOPS

    t.add_argument("model", help=", ".join(LOOPS))
    t.add_argument("options", nargs=argparse.REMAINDER,
                   help="--preset, --out, --resume and the model's options (`compare train MODEL --help`)")


def parse_train(model: str, argv: list[str]) -> tuple[argparse.Namespace, Any]:
    """``(run flags: preset, out, resume; MODEL's training config)`` from ``argv``;
    TrainArgsError (one line) for an unknown model, preset or flag, or a value out of range."""
    from learned.configs import TrainingConfigError
    from learned.loops import LOOPS, configure

    if model not in LOOPS:
        raise TrainArgsError(f"unknown model {model!r}; choose one of {', '.join(LOOPS)}")
    parser, flags = options_parser(model)
    given = vars(parser.parse_args(argv))
    run = argparse.Namespace(**{k: given.pop(k) for k in ("preset", "out", "resume")})
    presets = LOOPS[model][1]
    if run.preset not in presets:
        raise TrainArgsError(f"unknown preset {run.preset!r}; choose one of {', '.join(presets)}")
    if "init" in given:
        given["init"] = str(given["init"])
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}
    try:
        return run, configure(model, run.preset, **given)
    except TrainingConfigError as e:
        msg = str(e)
        for name, v in given.items():  # name the flag that set the value
            if f".{name} = " in msg:
                shown = "" if isinstance(v, bool) else f" {v:g}" if isinstance(v, float) else f" {v}"
                raise TrainArgsError(f"{flags[name]}{shown}: {msg}") from None
        raise TrainArgsError(msg) from None


def options_help(model: str) -> str:
    """MODEL's options, as ``--help`` would list them."""
    parser, _ = options_parser(model)
    return parser.format_help()


def run_train(model: str, argv: list[str], cache) -> int:
    """``compare train MODEL ARGV``: build the config, check the output directory and any
    ``--init``, train, and print the losses and the best checkpoint."""
    from learned.checkpoint import CheckpointError, checkpoint_exists, checkpoint_paths, read_card
    from learned.configs import TrainingConfigError
    from learned.loops import LOOPS

    args, cfg = parse_train(model, argv)
    args.model = model
    if args.out.exists() and any(args.out.iterdir()) and not args.resume:
        raise TrainArgsError(f"--out {args.out} is not empty; pass --resume to continue that run")
    init = getattr(cfg, "init", None)
    if init is not None:
        w, c, _ = checkpoint_paths(init)
        if not (w.is_file() and c.is_file()):
            raise TrainArgsError(f"--init {init}: no checkpoint there ({w.name} and {c.name} are both "
                                 f"needed)")
    if hasattr(cfg, "references"):
        from learned.configs import check_per_setting

        try:
            check_per_setting(cfg)
        except TrainingConfigError as e:
            raise TrainArgsError(str(e)) from None
    try:
        history, trainer = LOOPS[args.model][2](cfg, args.out, resume=args.resume, cache=cache)
    except CheckpointError as e:
        raise TrainArgsError(str(e)) from None
    if not trainer.is_main:  # under torchrun only rank 0 reports
        return 0
    k = min(10, len(history))
    print(f"{args.model} ({args.preset}): {len(history)} iterations, loss {sum(history[:k]) / k:.4f} "
          f"(first {k}) -> {sum(history[-k:]) / k:.4f} (last {k}); checkpoint in {args.out}")
    if trainer.select is not None and checkpoint_exists(trainer.best_path):
        best = read_card(trainer.best_path)
        print(f"best on validation {best['selected']['metric']} = {best['selected']['value']:.4g} at "
              f"iteration {best['iterations']}: {trainer.best_path} (`compare checkpoints --select best` "
              f"ships it)")
    return 0

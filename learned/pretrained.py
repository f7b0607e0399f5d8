"""Making the shipped checkpoints: train (resuming), ship, and read training curves.

What ``compare checkpoints`` (``make checkpoints``) runs: :func:`train_shipped` trains every
model of :data:`SHIPPED` on a preset (resuming an interrupted run, or continuing an
unfinished shipped one: :func:`seed_run`) and :func:`ship` copies each finished run into the
checkpoint directory. Where checkpoints live and how a model is rebuilt from its card is
:mod:`learned.catalog` (its names are importable from here too).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .catalog import (  # noqa: F401 (the catalog's names, importable from here)
    REPO_ROOT,
    SHIPPED,
    available,
    checkpoint_dir,
    checkpoint_path,
    config_from_card,
    load_model,
    policy_checkpoint,
)
from .checkpoint import (  # noqa: F401
    CheckpointError,
    checkpoint_exists,
    checkpoint_paths,
    copy_training_state,
    read_card,
    read_training_state,
    remove_training_state,
    write_training_state,
)
from .configs import PER_SETTING
from .loops import LOOPS, train, trainer_config


# ----------------------------------------------------------------------------- make checkpoints
def preset_trainer(model: str, preset: str, iterations: int | None = None) -> dict[str, Any]:
    """The trainer config (plain data, as on a card) that ``compare train MODEL --preset
    PRESET`` trains with; ``iterations`` overrides the preset's."""
    from sim.config import to_dict

    if model not in LOOPS:
        raise ValueError(f"unknown model {model!r}; choose one of {', '.join(LOOPS)}")
    return to_dict(trainer_config(model, preset, iterations))


#: trainer fields that do not change what a run computes (a resumed run may differ in them)
_RUN_INDEPENDENT = ("device", "progress")


def summarize_curves(curves: dict[str, list[tuple[int, float]]], points: int = 200) -> dict[str, list]:
    """Curves small enough for a card: ``train/*`` tags averaged over windows to at most
    ``points`` points (the last step of each window), everything else (``val/*``) kept."""
    import numpy as np

    out: dict[str, list] = {}
    for tag, pts in curves.items():
        if tag.startswith("train/") and len(pts) > points:
            steps = np.array([s for s, _ in pts])
            vals = np.array([v for _, v in pts], dtype=float)
            chunks = np.array_split(np.arange(len(pts)), points)
            pts = [(int(steps[c[-1]]), float(vals[c].mean())) for c in chunks if len(c)]
        out[tag] = [[int(s), float(v)] for s, v in pts]
    return out


def ship(run_dir: str | Path, name: str, directory: str | Path | None = None, *, stem: str = "final") -> Path:
    """Copy a finished run's ``final`` checkpoint to ``DIR/NAME.{pt,json}``, rewriting the
    card's file entries, with the run's curves (:func:`summarize_curves`) on the card.

    ``stem="best"``: the weights of a finished run that were best on validation (the
    trainer's selection, :data:`learned.configs.SELECT`); the card keeps their iteration and
    metrics, and takes the whole run's wall time and iterations (``selected.run_iterations``).
    ``stem="last"``: the latest checkpoint of an unfinished run, shipped *with* its training
    state (``DIR/NAME.state.pt``, card ``finished: false``) so that :func:`seed_run` lets
    ``compare checkpoints`` on another machine continue it exactly where it stopped. A
    finished model ships without training state (a stale one is removed). The card is
    written last."""
    import json

    from sim.cache import atomic_write_bytes

    src_w, src_c, src_s = checkpoint_paths(Path(run_dir) / stem)
    if not (src_w.is_file() and src_c.is_file()):
        raise CheckpointError(f"{run_dir} has no {stem} checkpoint ({stem}.pt and {stem}.json)")
    finished = stem in ("final", "best")
    run_card = None
    if stem == "best":
        if not checkpoint_exists(Path(run_dir) / "final"):
            raise CheckpointError(f"{run_dir} has not finished (no final checkpoint): its best on "
                                  f"validation is not chosen yet; ship stem 'last' to continue it")
        run_card = read_card(Path(run_dir) / "final")
    dst = checkpoint_path(name, directory)
    dst.parent.mkdir(parents=True, exist_ok=True)
    w, c, _ = checkpoint_paths(dst)
    data = src_w.read_bytes()
    card = json.loads(src_c.read_text())
    card["weights"] = {**card["weights"], "file": w.name}
    state = None
    if not finished and card.get("training_state"):
        state = read_training_state(src_s, card["training_state"])
    card["training_state"] = None
    card["shipped_from"] = f"{run_dir}/{stem}"
    card["finished"] = finished
    if run_card is not None:  # the selection cost the whole run
        card["wall_time_s"] = run_card.get("wall_time_s", card.get("wall_time_s"))
        card["selected"] = {**card.get("selected", {}), "run_iterations": run_card.get("iterations"),
                            "run_final_metrics": run_card.get("metrics")}
    if (Path(run_dir) / "tb").is_dir():
        card["curves"] = summarize_curves(read_curves(run_dir))
    atomic_write_bytes(w, data)
    if state is not None:  # in parts of at most STATE_PART_BYTES (the repository's file limit)
        card["training_state"] = write_training_state(dst, state)
    else:
        remove_training_state(dst)
    atomic_write_bytes(c, (json.dumps(card, indent=2) + "\n").encode())
    load_model(dst)  # verify what was written
    return dst


WEIGHT_DTYPES = ("float32", "float16")
"""How a finished shipped model's weights are stored: as trained, or in half precision (half the
bytes; the model loads them into its float32 parameters)."""


def _half_state_dict(sd: dict) -> dict:
    """``sd`` with every floating tensor in float16; tensors that were one view of one storage
    (a module reachable under two names) stay one tensor, so the file keeps them once."""
    import torch

    done: dict[tuple, Any] = {}
    out = {}
    for k, v in sd.items():
        if not (isinstance(v, torch.Tensor) and v.is_floating_point()):
            out[k] = v
            continue
        key = (v.untyped_storage().data_ptr(), v.storage_offset(), tuple(v.shape), tuple(v.stride()), v.dtype)
        if key not in done:
            done[key] = v.detach().to(torch.float16)
        out[k] = done[key]
    return out


def store_weights(directory: str | Path | None, models: tuple[str, ...], dtype: str = "float16"
                  ) -> dict[str, tuple[int, int]]:
    """Rewrite each *finished* shipped model of ``models`` in ``directory`` with its weights
    stored as ``dtype`` (:data:`WEIGHT_DTYPES`), the card's ``weights`` entry (bytes, SHA-256,
    ``dtype``) updated and the result loaded back as a check. ``{name: (bytes before, after)}``
    of the models rewritten; unfinished models keep float32 (their training resumes from them),
    models already stored so, or missing, are left out. ``float32`` rewrites nothing: a half
    file gains no precision back."""
    import io
    import json

    import torch

    from sim.cache import atomic_write_bytes

    from .checkpoint import _file_entry

    if dtype not in WEIGHT_DTYPES:
        raise ValueError(f"unknown weights dtype {dtype!r}; choose one of {', '.join(WEIGHT_DTYPES)}")
    out: dict[str, tuple[int, int]] = {}
    if dtype == "float32":
        return out
    for m in models:
        stem = checkpoint_path(m, directory)
        if not checkpoint_exists(stem):
            continue
        card = read_card(stem)
        if not card.get("finished", True) or card.get("weights", {}).get("dtype") == dtype:
            continue
        w, c, _ = checkpoint_paths(stem)
        before = w.read_bytes()
        sd = torch.load(io.BytesIO(before), map_location="cpu", weights_only=True)
        buf = io.BytesIO()
        torch.save(_half_state_dict(sd), buf)
        data = buf.getvalue()
        card["weights"] = {**card["weights"], **_file_entry(w, data), "dtype": dtype}
        atomic_write_bytes(w, data)
        atomic_write_bytes(c, (json.dumps(card, indent=2) + "\n").encode())
        load_model(stem)  # verify what was written
        out[m] = (len(before), len(data))
    return out


def _curves_to_tb(run_dir: Path, curves: dict) -> None:
    """Write a card's curves as TensorBoard scalars in ``run_dir/tb`` (so that a continued
    run's curves start at step 0)."""
    if not curves:
        return
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run_dir / "tb"))
    for tag, pts in curves.items():
        for s, v in pts:
            writer.add_scalar(tag, float(v), int(s))
    writer.close()


def seed_run(name: str, run_dir: str | Path, directory: str | Path | None = None, *, preset: str,
             iterations: int | None = None, finished: bool = False) -> bool:
    """Start ``run_dir`` from the shipped unfinished checkpoint ``DIR/NAME`` (weights, training
    state and curves), so that training resumes where the shipping machine stopped: the
    same bytes as one uninterrupted run. ``finished=True`` also takes a *finished* shipped
    checkpoint, as the run's ``final`` (so that a set shipped half-way with ``--ship-only``
    is picked up whole: its finished models are not trained again and ship as they are).
    Nothing happens (False) when ``run_dir`` already holds a checkpoint, when nothing
    unfinished (or, ``finished``, nothing) is shipped, or when the shipped run used another
    trainer config than ``preset`` (a one-line reason is logged)."""
    import json
    import logging
    import shutil

    from sim.cache import atomic_write_bytes

    log = logging.getLogger(__name__)
    run_dir = Path(run_dir)
    if any(checkpoint_exists(run_dir / s) for s in ("final", "last")):
        return False
    src = checkpoint_path(name, directory)
    if not checkpoint_exists(src):
        return False
    card = read_card(src)
    done = bool(card.get("finished", True))
    if (done and not finished) or (not done and not card.get("training_state")):
        return False
    want = preset_trainer(name, preset, iterations)
    got = dict(card.get("trainer") or {})
    diff = sorted(k for k in set(want) | set(got) if k not in _RUN_INDEPENDENT and want.get(k) != got.get(k))
    if diff:
        log.warning("not resuming %s from %s: it was trained with another %s (%s)", name, src,
                    "trainer config" if len(diff) > 1 else "setting", ", ".join(diff))
        return False
    stem = run_dir / ("final" if done else "last")
    sw, _, _ = checkpoint_paths(src)
    dw, dc, _ = checkpoint_paths(stem)
    run_dir.mkdir(parents=True, exist_ok=True)
    card["weights"] = {**card["weights"], "file": dw.name}
    curves = card.pop("curves", None) or {}
    card.pop("shipped_from", None)
    if not done:
        card.pop("finished", None)
    shutil.copyfile(sw, dw)
    if not done:
        card["training_state"] = copy_training_state(src, card["training_state"], stem)
    atomic_write_bytes(dc, (json.dumps(card, indent=2) + "\n").encode())
    _curves_to_tb(run_dir, curves)
    log.info("%s: %s the shipped checkpoint %s (iteration %d)", name,
             "finished: taken from" if done else "resuming from", src, card["iterations"])
    return True


def is_finished(stem: str | Path, preset: str, sensing: str = "ideal", actuation: str = "lattice") -> bool:
    """Whether the checkpoint at ``stem`` exists, finished training and was trained with
    ``preset``'s trainer config on ``sensing``'s views (a policy: with ``actuation``'s moves;
    cards shipped before ``finished`` existed count as finished when their iteration count is
    the preset's)."""
    if not checkpoint_exists(stem):
        return False
    card = read_card(stem)
    seeds = card.get("seeds") or {}
    if seeds.get("sensing", "ideal") != sensing:
        return False
    if str(card.get("name", "")).startswith("policy-") and seeds.get("actuation", "lattice") != actuation:
        return False
    name = str(card.get("name"))
    try:
        want = preset_trainer(name, preset)
    except (KeyError, ValueError):
        return False
    got = dict(card.get("trainer") or {})
    same = all(want.get(k) == got.get(k) for k in set(want) | set(got) if k not in _RUN_INDEPENDENT)
    return same and bool(card.get("finished", int(card.get("iterations", -1)) == want["iterations"]))


SELECTIONS = ("final", "best")
"""What a finished run ships: its last iteration, or its best on validation."""


def _finished_stem(run_dir: Path, select: str) -> str:
    """``select`` checked; ``best`` falls back to ``final`` when no evaluation was finite."""
    import logging

    if select not in SELECTIONS:
        raise ValueError(f"unknown selection {select!r}; choose one of {', '.join(SELECTIONS)}")
    if select == "best" and not checkpoint_exists(run_dir / "best"):
        logging.getLogger(__name__).warning("%s has no best checkpoint (no finite validation metric); "
                                            "shipping final", run_dir)
        return "final"
    return select


def ship_current(workdir: str | Path, models: tuple[str, ...], directory: str | Path | None = None,
                 *, select: str = "final") -> dict[str, tuple[Path, bool]]:
    """Ship what ``workdir`` holds now, without training: each finished model's ``final``
    (or, ``select="best"``, its best on validation) checkpoint, else its ``last`` one with
    its training state (to be continued). ``{name: (stem, finished)}``; models without a
    run are left out (whatever is shipped for them stays)."""
    out: dict[str, tuple[Path, bool]] = {}
    for m in models:
        run_dir = Path(workdir) / m
        if checkpoint_exists(run_dir / "final"):
            out[m] = (ship(run_dir, m, directory, stem=_finished_stem(run_dir, select)), True)
        elif checkpoint_exists(run_dir / "last"):
            out[m] = (ship(run_dir, m, directory, stem="last"), False)
    return out


def train_shipped(preset: str, directory: str | Path | None = None, *, workdir: str | Path = "runs/train",
                  models: tuple[str, ...] = SHIPPED, buildings=None, episodes: int | None = None,
                  cache=None, iterations: int | None = None, select: str = "final",
                  sensing: str = "ideal", actuation: str = "lattice") -> dict[str, Path]:
    """Train (resuming any interrupted run in ``workdir/MODEL``, or an unfinished shipped one:
    :func:`seed_run`) and ship every model in
    ``models``: what ``make checkpoints`` runs. ``buildings``/``episodes``: a reduced data set
    (smoke tests: one building, a few episodes per task); ``select``: ship each run's
    ``final`` or ``best`` (on validation) weights (a per-setting policy starts from the
    policy shipped just before it); ``sensing``: every model's training views, ``ideal`` (the
    paper's renders) or ``realistic`` (:mod:`sim.sensing`; ship those into their own directory);
    ``actuation``: the policies' rollouts, ``lattice`` or ``drift``."""
    if select not in SELECTIONS:
        raise ValueError(f"unknown selection {select!r}; choose one of {', '.join(SELECTIONS)}")
    from sim.episodes import EpisodeConfig, make_episode
    from sim.splits import BuildingRef

    unknown = [m for m in models if m not in LOOPS]
    if unknown:
        raise ValueError(f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(LOOPS)}")
    models = tuple(sorted(models, key=lambda m: SHIPPED.index(m) if m in SHIPPED else len(SHIPPED)))
    out: dict[str, Path] = {}
    for m in models:
        kw: dict[str, Any] = {"cache": cache, "iterations": iterations}
        if sensing != "ideal":
            kw["sensing"] = sensing
        policy = m.startswith("policy-")
        if actuation != "lattice" and policy:
            kw["actuation"] = actuation
        if buildings is not None:
            kw["buildings"] = list(buildings)
            if episodes is not None and (m.startswith("policy-") or m == "synthesizer-localization"):
                from sim.world import load_world

                task = "localization" if m == "synthesizer-localization" else "path-following"
                eps = []
                for s in buildings:
                    lat = load_world(int(s), cache=cache).lattice
                    ref = BuildingRef("seeds", 0, int(s))
                    eps += [make_episode(lat, ref, task, i, EpisodeConfig()) for i in range(int(episodes))]
                kw["episodes"] = eps
        run_dir = Path(workdir) / m
        if m in PER_SETTING:  # fine-tuned from the model shipped (just now) in `directory`
            kw["init"] = str(checkpoint_path(PER_SETTING[m].base_model, directory))
        seed_run(m, run_dir, directory, preset=preset, iterations=iterations)
        act = actuation if policy else "lattice"
        if iterations is not None or not is_finished(run_dir / "final", preset, sensing, act):  # else none
            train(m, preset, run_dir, resume=True, **kw)
        out[m] = ship(run_dir, m, directory, stem=_finished_stem(run_dir, select))
    return out


# ----------------------------------------------------------------------------- training curves
def read_curves(run_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` of a training run's TensorBoard scalars (train/loss,
    val/...), the last value per step (a resumed run rewrites the steps after its checkpoint).
    ``run_dir`` may also be a shipped checkpoint's stem: the curves on its card."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = Path(run_dir) / "tb"
    if not tb.is_dir() and checkpoint_exists(run_dir):
        return {t: [(int(s), float(v)) for s, v in pts]
                for t, pts in (read_card(run_dir).get("curves") or {}).items()}
    out: dict[str, dict[int, float]] = {}
    for f in sorted(tb.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags().get("scalars", []):
            d = out.setdefault(tag, {})
            for ev in acc.Scalars(tag):
                d[int(ev.step)] = float(ev.value)
    return {t: sorted(d.items()) for t, d in out.items()}


def plot_curves(run_dirs: dict[str, str | Path], out_png: str | Path) -> Path:
    """One figure of every run's training loss (smoothed) and validation metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    runs = {n: read_curves(d) for n, d in run_dirs.items()}
    runs = {n: c for n, c in runs.items() if c}
    if not runs:
        raise ValueError("no TensorBoard scalars in any of the run directories")
    fig, axes = plt.subplots(2, len(runs), figsize=(3.6 * len(runs), 5.6), squeeze=False)
    for k, (name, c) in enumerate(runs.items()):
        ax = axes[0, k]
        if "train/loss" in c:
            s, v = map(np.asarray, zip(*c["train/loss"], strict=True))
            w = max(1, len(v) // 50)
            sm = np.convolve(v, np.ones(w) / w, mode="valid")
            ax.plot(s, v, color="0.8", lw=0.5)
            ax.plot(s[w - 1:], sm, color="C0")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("iteration")
        ax.set_ylabel("train loss")
        ax = axes[1, k]
        # rates (success, greedy-optimal share) on the left axis, distances on a right one
        tags = [t for t in c if t.startswith("val/")]
        right = ax.twinx() if any("distance" in t for t in tags) else None
        lines = []
        for j, tag in enumerate(tags):
            s, v = zip(*c[tag], strict=True)
            on = right if right is not None and "distance" in tag else ax
            lines += on.plot(s, v, "o-", ms=3, color=f"C{j + 1}", label=tag[4:])
        ax.set_xlabel("iteration")
        ax.set_ylabel("validation rate")
        if right is not None:
            right.set_ylabel("validation mean distance (actions)")
        if lines:
            ax.legend(lines, [ln.get_label() for ln in lines], fontsize=7)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return out

"""A small generic training loop used by every learned model.

``Trainer(model, loss_fn, batch_fn, cfg, out_dir, eval_fn=None)``:

* ``batch_fn(rng, it) -> batch``: draws iteration ``it``'s batch from ``rng``, the
  trainer's ``np.random.Generator`` (``default_rng(SeedSequence(cfg.seed))``); numpy
  arrays in the batch (any nesting of dicts, lists, tuples) become tensors on the device
  (dtypes kept) before ``loss_fn`` sees them.
* ``loss_fn(batch) -> (loss, scalars)``: a scalar tensor to minimize and a dict of
  floats/tensors logged to TensorBoard (``loss_fn`` closes over the model).
* ``eval_fn(model) -> metrics`` (optional): run every ``cfg.eval_every`` iterations and
  at the end, in ``eval()`` mode, under ``no_grad`` and with forked RNG state (so it
  never changes the training run); metrics go to TensorBoard and the final card.
* ``select=(metric, "max" | "min")`` (optional): selection on validation. Whenever an
  evaluation improves ``metric`` strictly, the weights are written to ``out_dir/best``
  (weights and card; the card's ``selected`` names the metric, the mode and the value);
  ``final`` stays the last iteration's. Selection never
  changes the training run, and a resumed run selects what an uninterrupted one would.

Adam with StepLR (``lr_step`` iterations, ``lr_gamma``); TensorBoard scalars under
``out_dir/tb`` (with ``time/iteration_s``, the mean seconds of an iteration from batch to
optimizer step over each log interval, and ``time/eval_s``, each evaluation's seconds);
a tqdm bar with ETA; a training checkpoint ``out_dir/last`` every ``cfg.checkpoint_every``
iterations (model, optimizer, scheduler, iteration, loss
history and the torch, python and batch-generator RNG states), from which
``fit(resume=True)`` continues exactly: the next loss and the final weights equal an
uninterrupted run's (same device and thread count). The final checkpoint + card
(``out_dir/final``) carries the validation metrics.

Under ``torchrun`` (``WORLD_SIZE`` > 1) the trainer is data-parallel
(:mod:`learned.distributed`): gloo on CPU, NCCL on GPU; each rank draws its own batches
(``SeedSequence(seed, spawn_key=(rank,))``, ``batch_size`` per rank), gradients are
averaged over the ranks after each backward pass, the logged loss is the ranks' mean,
and only rank 0 evaluates and writes TensorBoard and checkpoints (which hold every
rank's batch-generator state; resume with the same number of ranks). One process, the
default, is unchanged.
"""

from __future__ import annotations

import json
import logging
import math
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sim.config import check_choice, check_range, json_safe, to_dict

from .checkpoint import (
    CheckpointError,
    capture_rng_state,
    checkpoint_exists,
    checkpoint_paths,
    load_training_state,
    read_card,
    save_checkpoint,
)
from .distributed import (
    GradientAllReduce,
    barrier,
    broadcast_object,
    gather_objects,
    generator_key,
    init_from_env,
    rank_generator,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainerConfig:
    """Optimization and bookkeeping settings (the paper: Adam, 60K iterations, LR / 10 every 20K)."""

    iterations: int = 60_000
    """Total optimizer steps."""
    lr: float = 1e-3
    """Adam learning rate."""
    lr_step: int = 20_000
    """Multiply the learning rate by ``lr_gamma`` every this many iterations (0: never)."""
    lr_gamma: float = 0.1
    """Learning-rate drop factor."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    grad_clip: float = 0.0
    """Clip the global gradient norm to this (0: no clipping)."""
    batch_size: int = 4
    """Items per batch (read by the batch function's builder; recorded on the card)."""
    eval_every: int = 0
    """Run ``eval_fn`` every this many iterations (0: only at the end)."""
    checkpoint_every: int = 1000
    """Write the resumable ``last`` checkpoint every this many iterations (0: never)."""
    log_every: int = 10
    """Write TensorBoard scalars every this many iterations."""
    seed: int = 0
    """Seeds torch, python ``random`` and the batch generator ``SeedSequence(seed)``."""
    device: str = "auto"
    """"auto" (CUDA when present, else CPU), "cpu" or "cuda"."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        o = "TrainerConfig"
        check_range(o, "iterations", self.iterations, 1, 10**8, integer=True)
        check_range(o, "lr", self.lr, 1e-12, 10.0)
        check_range(o, "lr_step", self.lr_step, 0, 10**8, integer=True)
        check_range(o, "lr_gamma", self.lr_gamma, 1e-6, 1.0)
        check_range(o, "weight_decay", self.weight_decay, 0.0, 1.0)
        check_range(o, "grad_clip", self.grad_clip, 0.0, 1e6)
        check_range(o, "batch_size", self.batch_size, 1, 1_000_000, integer=True)
        check_range(o, "eval_every", self.eval_every, 0, 10**8, integer=True)
        check_range(o, "checkpoint_every", self.checkpoint_every, 0, 10**8, integer=True)
        check_range(o, "log_every", self.log_every, 1, 10**8, integer=True)
        check_range(o, "seed", self.seed, 0, 2**63 - 1, integer=True)
        check_choice(o, "device", self.device, ("auto", "cpu", "cuda"))


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; ``"cuda"`` without a GPU is refused."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("TrainerConfig.device = 'cuda' but no CUDA device is available")
    return torch.device(name)


def batch_generator(seed: int) -> np.random.Generator:
    """The trainer's batch generator: ``default_rng(SeedSequence(seed))``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


def to_device(batch: Any, device: torch.device) -> Any:
    """numpy arrays and tensors (nested in dicts/lists/tuples) -> tensors on ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, np.ndarray):
        if batch.dtype.kind in "OUS":
            return batch
        return torch.from_numpy(np.ascontiguousarray(batch)).to(device, non_blocking=True)
    if isinstance(batch, Mapping):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, list | tuple) and not hasattr(batch, "_fields"):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def _scalar(v: Any) -> float | None:
    if isinstance(v, torch.Tensor):
        return float(v.detach().float().mean()) if v.numel() else None
    if isinstance(v, int | float | np.number | bool):
        return float(v)
    return None


class Trainer:
    """Train ``model`` by ``loss_fn(batch_fn(rng, it))``; see the module docstring."""

    def __init__(
        self,
        model: nn.Module,
        loss_fn: Callable[[Any], tuple[torch.Tensor, Mapping[str, Any]]],
        batch_fn: Callable[[np.random.Generator, int], Any],
        cfg: TrainerConfig,
        out_dir: str | Path,
        eval_fn: Callable[[nn.Module], Mapping[str, float]] | None = None,
        *,
        name: str | None = None,
        model_config: Any = None,
        seeds: Mapping[str, Any] | None = None,
        move_batch: bool = True,
        parameters: Any = None,
        select: tuple[str, str] | None = None,
        training_config: Any = None,
        channels_last: bool = False,
    ) -> None:
        """``name``: the model name on the card (default: the class name);
        ``model_config``: the model's config recorded on (and checked against) the card;
        ``seeds``: train/val data seeds for the card; ``parameters``: what Adam optimizes
        (default all of ``model.parameters()``); ``select``: ``(metric, "max" | "min")``,
        keep the best weights on validation as ``out_dir/best``; ``training_config``: the
        run's training config (a dataclass), recorded on the card as ``training_config``;
        ``channels_last``: on CPU, keep the model's 4-D weights channels-last (NHWC), so that
        oneDNN runs its faster NHWC convolutions (values agree to float rounding; checkpoints
        load into either layout; not for the ResNet encoder, whose skip convolution hangs
        oneDNN in NHWC on AVX2-only CPUs: see ``learned.encoder``)."""
        if select is not None:
            metric, mode = select
            check_choice("Trainer", "select mode", mode, ("max", "min"))
            if not isinstance(metric, str) or not metric:
                raise ValueError(f"Trainer: select metric must be a non-empty name, got {metric!r}")
        self.cfg = cfg
        self.dist = init_from_env(cfg.device)  # None: one process (the default)
        self.device = resolve_device(cfg.device)
        self.model = model.to(self.device)
        if channels_last and self.device.type == "cpu":
            self.model = self.model.to(memory_format=torch.channels_last)
        self.loss_fn, self.batch_fn, self.eval_fn = loss_fn, batch_fn, eval_fn
        self.out_dir = Path(out_dir)
        self.name = name or type(model).__name__
        self.model_config = model_config
        self.training_config = training_config
        self.seeds = {**dict(seeds or {}), "trainer": cfg.seed}
        self.move_batch = move_batch
        params = list(parameters) if parameters is not None else list(self.model.parameters())
        self._sync = GradientAllReduce(self.model, params, self.dist) if self.dist is not None else None
        self.optimizer = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        step = cfg.lr_step if cfg.lr_step > 0 else 10**9
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, step_size=step,
                                                         gamma=cfg.lr_gamma)
        self.rng = self._new_generator()
        self.iteration = 0
        self.history: list[float] = []
        self.metrics: dict[str, float] = {}
        self.select = None if select is None else (str(select[0]), str(select[1]))
        self._best: float | None = None  # the selection metric's value at ``best``
        self._wall = 0.0
        self._seeded = False

    # ------------------------------------------------------------------ paths
    @property
    def last_path(self) -> Path:
        return self.out_dir / "last"

    @property
    def final_path(self) -> Path:
        return self.out_dir / "final"

    @property
    def best_path(self) -> Path:
        return self.out_dir / "best"

    # ------------------------------------------------------------------ state
    @property
    def is_main(self) -> bool:
        """True for one process and for rank 0 (the rank that writes)."""
        return self.dist is None or self.dist.is_main

    @property
    def world_size(self) -> int:
        return 1 if self.dist is None else self.dist.world_size

    def _new_generator(self) -> np.random.Generator:
        if self.dist is None:
            return batch_generator(self.cfg.seed)
        return rank_generator(self.cfg.seed, self.dist.rank, self.dist.world_size)

    def _seed_everything(self) -> None:
        torch.manual_seed(self.cfg.seed)  # also seeds every CUDA device
        random.seed(self.cfg.seed)
        self.rng = self._new_generator()

    def _card_extra(self) -> dict[str, Any]:
        # the thread count sets the order of floating-point sums, and so the bytes of a run
        extra = {"trainer": to_dict(self.cfg), "loss_final": self.history[-1] if self.history else None,
                 "torch_threads": torch.get_num_threads()}
        if self.training_config is not None:
            extra["training_config"] = to_dict(self.training_config)
        if self.dist is not None:
            extra["distributed"] = {"world_size": self.dist.world_size, "backend": self.dist.backend,
                                    "global_batch_size": self.cfg.batch_size * self.dist.world_size}
        return extra

    def save(self, stem: Path, metrics: Mapping[str, float] | None = None) -> tuple[Path, Path]:
        """Write a resumable checkpoint (model, optimizer, scheduler, RNG states) at ``stem``.
        Under torchrun every rank calls it (it gathers the ranks' generator states) and
        rank 0 writes."""
        gens = {"batch": self.rng}
        if self.dist is not None:
            states = gather_objects(self.dist, self.rng.bit_generator.state)
            gens = {}
            for r, st in enumerate(states):
                g = np.random.default_rng()
                g.bit_generator.state = st
                gens["batch" if r == 0 else f"batch.rank{r}"] = g
            if not self.is_main:
                w, c, _ = checkpoint_paths(stem)
                return w, c
        return save_checkpoint(
            stem, self.model, name=self.name, config=self.model_config, iterations=self.iteration,
            seeds=self.seeds, metrics=metrics if metrics is not None else self.metrics,
            wall_time_s=self._wall, device=self.device, optimizer=self.optimizer,
            scheduler=self.scheduler, rng_state=capture_rng_state(gens),
            history=self.history, extra=self._card_extra())

    def restore(self, stem: Path) -> None:
        """Continue from the training checkpoint at ``stem`` (exactly where it stopped)."""
        ranks = int((read_card(stem).get("distributed") or {}).get("world_size", 1))
        if ranks != self.world_size:
            raise CheckpointError(f"training state {stem} was written by {ranks} rank(s); resume it with "
                                  f"{ranks} (this run has {self.world_size})")
        it, hist, card = load_training_state(
            stem, self.model, self.optimizer, self.scheduler, self.model_config, name=self.name,
            generators={generator_key(self.dist): self.rng})
        was = card.get("seeds") or {}
        now = json.loads(json.dumps(json_safe(self.seeds)))
        if was != now:
            diff = sorted(k for k in set(was) | set(now) if was.get(k) != now.get(k))
            raise CheckpointError(f"training state {stem} was trained with other data ({', '.join(diff)}: "
                                  f"{', '.join(f'{k}={was.get(k)}' for k in diff)}); this run has "
                                  f"{', '.join(f'{k}={now.get(k)}' for k in diff)}: use another --out")
        if len(hist) != it:
            raise ValueError(f"training state {stem}: history has {len(hist)} losses for {it} iterations")
        self.iteration, self.history = it, hist
        self.metrics = dict(card.get("metrics") or {})
        self._wall = float(card.get("wall_time_s", 0.0))
        self._seeded = True
        log.info("resumed %s from %s at iteration %d", self.name, stem, it)

    # ------------------------------------------------------------------ eval
    def evaluate(self) -> dict[str, float]:
        """``eval_fn(model)`` in eval mode, without gradients, with the RNG state forked."""
        if self.eval_fn is None:
            return {}
        devices = [self.device.index or 0] if self.device.type == "cuda" else []
        was = self.model.training
        py, npst = random.getstate(), self.rng.bit_generator.state
        try:
            with torch.random.fork_rng(devices=devices), torch.no_grad():
                self.model.eval()
                out = self.eval_fn(self.model)
        finally:
            self.model.train(was)
            random.setstate(py)
            self.rng.bit_generator.state = npst
        return {str(k): float(v) for k, v in dict(out or {}).items()}

    def _read_best(self) -> float | None:
        """The value of the ``best`` already on disk, when it belongs to this run up to this
        iteration (a ``best`` from past the resume point is stale: the resumed run
        recomputes it)."""
        if not checkpoint_exists(self.best_path):
            return None
        card = read_card(self.best_path)
        sel = card.get("selected") or {}
        if sel.get("metric") != self.select[0] or sel.get("mode") != self.select[1] \
                or int(card.get("iterations", -1)) > self.iteration:
            return None
        return float(sel["value"])

    def _keep_best(self) -> None:
        """After an evaluation: write ``best`` when it improved the selection metric."""
        if self.select is None or not self.metrics:
            return
        metric, mode = self.select
        if metric not in self.metrics:
            raise ValueError(f"{self.name}: select metric {metric!r} is not among the validation "
                             f"metrics ({', '.join(sorted(self.metrics))})")
        v = float(self.metrics[metric])
        if not math.isfinite(v) or (self._best is not None and
                                    not (v > self._best if mode == "max" else v < self._best)):
            return
        extra = {**self._card_extra(), "selected": {"metric": metric, "mode": mode, "value": v}}
        save_checkpoint(self.best_path, self.model, name=self.name, config=self.model_config,
                        iterations=self.iteration, seeds=self.seeds, metrics=self.metrics,
                        wall_time_s=self._wall, device=self.device, extra=extra)
        self._best = v

    # ------------------------------------------------------------------ fit
    def _resume_point(self) -> Path | None:
        """The furthest resumable checkpoint that does not overshoot ``cfg.iterations``
        (rank 0 reads the files, every rank gets its choice)."""
        best = None
        if self.is_main:
            best_it = -1
            for stem in (self.final_path, self.last_path):
                if checkpoint_exists(stem):
                    card = read_card(stem)
                    it = int(card["iterations"])
                    if card.get("training_state") and best_it < it <= self.cfg.iterations:
                        best, best_it = stem, it
        return broadcast_object(self.dist, best)

    def _have_final(self) -> bool:
        """Whether ``final`` already holds this iteration (rank 0 reads, every rank agrees)."""
        have = None
        if self.is_main:
            have = checkpoint_exists(self.final_path) and read_card(self.final_path)["iterations"] == \
                self.iteration
        return bool(broadcast_object(self.dist, have))

    def fit(self, resume: bool = True, *, until: int | None = None) -> list[float]:
        """Train to ``cfg.iterations`` (or stop after iteration ``until``: a time-budget
        cut that a later ``fit(resume=True)`` continues); returns the loss of every
        iteration from 0 on (resumed ones included)."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if resume and not self._seeded:
            best = self._resume_point()
            if best is not None:
                self.restore(best)
        if not self._seeded:
            self._seed_everything()
            self._seeded = True
        if self.select is not None and self.is_main:
            self._best = self._read_best()
        stop = cfg.iterations if until is None else min(int(until), cfg.iterations)
        # a resumed run hides (purges) the old log's steps after its checkpoint, which it logs
        # again; the checkpoint's own step (its validation) was flushed before it was saved
        purge = self.iteration + 1 if self.iteration else None
        writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=purge) if self.is_main else _NoWriter()
        bar = tqdm(total=cfg.iterations, initial=self.iteration, desc=f"train {self.name}",
                   unit="it", disable=not (cfg.progress and self.is_main), dynamic_ncols=True)
        self.model.train()
        t0 = time.perf_counter()
        busy, n_busy = 0.0, 0  # seconds of the iterations (batch to step) since the last log
        try:
            while self.iteration < stop:
                it = self.iteration
                t_it = time.perf_counter()
                if self._sync is not None:
                    self._sync.sync_buffers()
                batch = self.batch_fn(self.rng, it)
                if self.move_batch:
                    batch = to_device(batch, self.device)
                loss, scalars = self.loss_fn(batch)
                if not torch.is_tensor(loss) or loss.numel() != 1:
                    raise ValueError(f"loss_fn must return a scalar tensor, got {type(loss).__name__}")
                lv = float(loss.detach())
                if self._sync is None and not math.isfinite(lv):
                    raise FloatingPointError(f"{self.name}: loss is {lv} at iteration {it}")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self._sync is not None:  # average gradients and loss over the ranks
                    lv = self._sync.all_reduce(lv)
                    if not math.isfinite(lv):
                        raise FloatingPointError(f"{self.name}: mean loss over the ranks is {lv} at "
                                                 f"iteration {it}")
                if cfg.grad_clip > 0:
                    gn = torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
                    scalars = {**dict(scalars), "grad_norm": gn}
                self.optimizer.step()
                self.scheduler.step()
                self.history.append(lv)
                self.iteration = done = it + 1
                busy, n_busy = busy + time.perf_counter() - t_it, n_busy + 1
                if done % cfg.log_every == 0 or done == stop:
                    writer.add_scalar("train/loss", lv, done)
                    writer.add_scalar("time/iteration_s", busy / n_busy, done)
                    busy, n_busy = 0.0, 0
                    writer.add_scalar("train/lr", self.optimizer.param_groups[0]["lr"], done)
                    for k, v in dict(scalars).items():
                        s = _scalar(v)
                        if s is not None:
                            writer.add_scalar(f"train/{k}", s, done)
                bar.update(1)
                bar.set_postfix(loss=f"{lv:.4g}", refresh=False)
                final = done == cfg.iterations
                if cfg.eval_every and done % cfg.eval_every == 0 and not final and self.is_main:
                    t_ev = time.perf_counter()
                    self.metrics = self.evaluate()
                    writer.add_scalar("time/eval_s", time.perf_counter() - t_ev, done)
                    self._keep_best()
                    for k, v in self.metrics.items():
                        writer.add_scalar(f"val/{k}", v, done)
                if cfg.checkpoint_every and done % cfg.checkpoint_every == 0 and not final:
                    self._wall += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    writer.flush()  # the log up to here goes to disk with the checkpoint
                    self.save(self.last_path)
            self._wall += time.perf_counter() - t0
            t0 = time.perf_counter()
            if self.iteration >= cfg.iterations and not self._have_final():
                if self.is_main:
                    t_ev = time.perf_counter()
                    self.metrics = self.evaluate()
                    writer.add_scalar("time/eval_s", time.perf_counter() - t_ev, self.iteration)
                    self._keep_best()
                for k, v in self.metrics.items():
                    writer.add_scalar(f"val/{k}", v, self.iteration)
                self.save(self.final_path, self.metrics)
            elif self.iteration < cfg.iterations and cfg.checkpoint_every:
                self.save(self.last_path)  # stopped early (``until``): keep the place
        finally:
            bar.close()
            writer.close()
        barrier(self.dist)  # rank 0's files are complete when any rank returns
        return list(self.history)


class _NoWriter:
    """TensorBoard stand-in on the ranks that do not write."""

    def add_scalar(self, *a, **k) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


__all__ = ["Trainer", "TrainerConfig", "batch_generator", "resolve_device", "to_device"]

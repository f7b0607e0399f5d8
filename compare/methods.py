"""The named methods of ``compare run``: an explicit table, no import-time registry.

Path following (the plan is given): a method is an executor factory
``factory(ctx) -> sim.types.Executor``. Full system: ``PLANNER+EXECUTOR``, where a
planner turns the registered images, the start and the goal into a
:class:`sim.types.Plan` (its failure is data) and an executor follows it.

Learned methods load the shipped checkpoints (:mod:`learned.pretrained`); a missing
checkpoint is reported by :func:`missing_checkpoints` before anything runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.executors import FrameIdentityExecutor, OpenLoopExecutor
from sim.types import FORWARD, STAY, Plan


@dataclass
class Context:
    """What a factory gets: the episode's world, the cache, the memory setting, the
    checkpoint directory, the learned planner's value-iteration steps (None: as trained),
    whether the views are sensed realistically (which classical card applies) and how a
    policy's base or per-setting fine-tune is picked (:func:`policy_stem`)."""

    world: Any
    cache: Any
    setting: str
    checkpoints: Path | None = None
    vi_iterations: int | None = None
    realistic: bool = False
    selection: str = "val"


class ExpertExecutor:
    """The oracle row: the expert's optimal action from the TRUE state (needs
    ``observation["state"]``; the environment exposes it for this method only)."""

    needs_state = True

    def __init__(self, lattice) -> None:
        self.lattice = lattice

    def reset(self, plan, images, *, seed=None) -> None:
        goal = plan.states[-1] if plan.states else None
        self.dist = None if goal is None else self.lattice.distances(goal[:2])
        self.opt = None if self.dist is None else self.lattice.optimal_actions(self.dist)

    def act(self, observation) -> int:
        if self.opt is None:
            return STAY
        i = int(self.lattice.index(tuple(int(v) for v in observation["state"])))
        if self.dist[i] == 0:
            return STAY
        return next(a for a in (FORWARD, 1, 2, STAY) if self.opt[i, a])


# ----------------------------------------------------------------------------- learned models
_MODELS: dict[tuple[str, float], tuple[Any, dict]] = {}


def load_cached(stem: Path, name: str | None = None):
    """``learned.pretrained.load_model`` once per process and file version."""
    from learned.checkpoint import checkpoint_paths
    from learned.pretrained import load_model

    w, c, _ = checkpoint_paths(stem)
    key = (str(stem), c.stat().st_mtime if c.exists() else -1.0)
    if key not in _MODELS:
        _MODELS[key] = load_model(stem, name=name)
    return _MODELS[key]


POLICY_OF = {"ours": "ours", "ours-paper": "ours-paper", "learned-action": "learned-action", "gru": "gru",
             "nearest-neighbor": "nearest-neighbor"}
"""Method name -> policy checkpoint family (``policy-KIND``, ``policy-KIND@SETTING``)."""


def policy_stem(kind: str, setting: str, checkpoints: Path | None, selection: str = "val") -> Path:
    """The base ``policy-KIND`` or its fine-tune ``policy-KIND@SETTING`` in ``checkpoints``, as
    ``selection`` picks (:func:`learned.catalog.policy_checkpoint`; ``val``: the directory's
    ``selection.json``, decided on val by ``compare select``)."""
    from learned.pretrained import policy_checkpoint

    return policy_checkpoint(kind, setting, checkpoints, selection)


class PolicyParts:
    """A loaded policy checkpoint's modules as a method evaluates them: ``policy`` (with the
    method's evaluation-time options over its config), ``synthesizer`` and ``encoder``."""

    def __init__(self, policy, synthesizer, encoder) -> None:
        self.policy, self.synthesizer, self.encoder = policy, synthesizer, encoder


def served_options(factory, setting: str, checkpoints: Path | None, selection: str = "val",
                   realistic: bool = False) -> dict:
    """The evaluation-time options a learned path factory's policy runs with in ``setting``:
    ``factory.policy_options``, and for a factory with ``decided_window`` the matched pointer's
    window as the selection file decided on val under the run's sensing mode
    (:func:`learned.catalog.pointer_window`; the card's where it is silent)."""
    from learned.catalog import pointer_window

    options = dict(getattr(factory, "policy_options", {}))
    if getattr(factory, "decided_window", False):
        ahead = pointer_window(factory.kind, setting, checkpoints, selection,
                               "realistic" if realistic else "ideal")
        if ahead is not None:
            options["pointer_match_ahead"] = ahead
    return options


def policy_parts(factory, setting: str, checkpoints: Path | None, selection: str = "val",
                 realistic: bool = False) -> PolicyParts:
    """The modules a learned path factory (``factory.kind``, its options: :func:`served_options`)
    runs in ``setting``: the cached checkpoint's, its policy with the options over its config
    (the weights shared, the cached model unchanged). The one-episode executor and the batched
    rows of :mod:`compare.worker` both take them from here."""
    from learned.policy import with_options

    kind = factory.kind
    model, _ = load_cached(policy_stem(kind, setting, checkpoints, selection), f"policy-{kind}")
    policy = with_options(model.policy, **served_options(factory, setting, checkpoints, selection, realistic))
    return PolicyParts(policy, model.synthesizer, model.encoder)


def learned_executor(kind: str, *, decided_window: bool = False, **policy_options):
    """The factory of a learned policy row: checkpoint ``policy-KIND[@SETTING]``;
    ``policy_options``: :class:`learned.policy.PolicyConfig` fields that act at evaluation
    time set over the card's (``pointer_match="none"``: without the matched pointer).
    ``decided_window``: the matched pointer's window as ``compare select`` decided it on val
    (:func:`served_options`)."""
    def make(ctx: Context):
        from learned.policy import LearnedExecutor

        parts = policy_parts(make, ctx.setting, ctx.checkpoints, ctx.selection,
                             getattr(ctx, "realistic", False))
        return LearnedExecutor(parts.policy, parts.synthesizer, parts.encoder)

    make.kind = kind
    make.policy_options = dict(policy_options)
    make.decided_window = bool(decided_window)
    return make


def calibrated(factory, decided: bool = False):
    """``factory`` behind a start-view calibration (:class:`sim.calibration.CalibratedExecutor`);
    keeps its ``kind`` and ``policy_options`` (the checkpoint it loads and how). ``decided``: only
    where the checkpoint directory's selection keeps it for the setting and the run's sensing
    mode (:func:`learned.catalog.start_view_calibration`, decided on val by ``compare select``;
    on where the file is silent or was decided under the other mode); otherwise always."""
    def make(ctx: Context):
        from learned.catalog import start_view_calibration
        from sim.calibration import CalibratedExecutor

        mode = "realistic" if getattr(ctx, "realistic", False) else "ideal"
        if decided and not start_view_calibration(factory.kind, ctx.setting, ctx.checkpoints, ctx.selection,
                                                  mode):
            return factory(ctx)
        return CalibratedExecutor(factory(ctx))

    make.kind = factory.kind
    make.policy_options = dict(getattr(factory, "policy_options", {}))
    make.decided_window = bool(getattr(factory, "decided_window", False))
    make.calibrated = True
    make.decided = decided
    return make


def runs_calibrated(factory, setting: str, checkpoints: Path | None, selection: str, realistic: bool) -> bool:
    """Whether a path factory's row puts a start-view calibration in front of its policy in
    ``setting`` (:func:`calibrated`; a decided one as the selection file says)."""
    from learned.catalog import start_view_calibration

    if not getattr(factory, "calibrated", False):
        return False
    return not getattr(factory, "decided", False) or start_view_calibration(
        factory.kind, setting, checkpoints, selection, "realistic" if realistic else "ideal")


def classical_card_path(checkpoints: Path | str | None = None, realistic: bool = False) -> Path:
    """Where the classical rows' tuned card is: ``CHECKPOINTS/classical.json``; under realistic
    sensing with the default directory, the card tuned on realistic views
    (``checkpoints/realistic/classical.json``, ``compare tune classical --sensing realistic``)
    when there is one: the classical side's realistic set does not wait for the learned one."""
    from learned.catalog import checkpoint_dir

    from .tune import CARD

    d = checkpoint_dir(checkpoints)
    if realistic and checkpoints is None and (d / "realistic" / CARD).exists():
        return d / "realistic" / CARD
    return d / CARD


def classical_config(checkpoints: Path | str | None = None, realistic: bool = False):
    """The classical pipeline's settings: the tuned card (:func:`classical_card_path`; ``compare
    tune classical``, chosen on val) when there is one, else the code's defaults."""
    from classical.pipeline import ClassicalConfig

    from .tune import load_card

    return load_card(classical_card_path(checkpoints, realistic)) or ClassicalConfig()


def _classical(variant: str, ablation: str | None = None):
    """A classical path follower; ``ablation`` switches one part of ``track-replan`` off:
    ``no-replan`` (no way back, no new plan), ``vo`` (odometry and frame-to-frame motion only,
    no fixes against the map), ``pnp-only`` (every view relocalized from scratch and taken
    ungated, flat odometry: no prior from the motion at all), or swaps one: ``astar`` (replans by
    A* over the lattice on the same planning grid instead of OMPL), ``klt`` (map points followed
    by optical flow) or ``orb`` (upright ORB instead of SIFT in the tracked views): both
    ``TrackerConfig.track``."""

    def make(ctx: Context):
        import dataclasses

        from classical.pipeline import ClassicalPathFollower

        cfg = classical_config(ctx.checkpoints, ctx.realistic)
        if variant == "track-rgbd":  # the RGB-D robot: its occupancy from depth too
            cfg = dataclasses.replace(cfg, source="rgbd")
        if ablation == "vo":
            cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, fixes=False))
        elif ablation == "pnp-only":
            flat = dataclasses.replace(cfg.localizer, sigma_forward_m=10.0, sigma_lateral_m=10.0,
                                       sigma_stay_m=10.0, sigma_turn_rad=math.pi)
            cfg = dataclasses.replace(cfg, localizer=flat,
                                      tracker=dataclasses.replace(cfg.tracker, guided=False, motion=False))
        elif ablation in ("klt", "orb"):
            cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, track=ablation))
        elif ablation == "astar":
            cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, planner="lattice-astar"))
        return ClassicalPathFollower(cfg, variant=variant, cache=ctx.cache,
                                     replanning=ablation != "no-replan")

    return make


#: Path-following rows: name -> factory(ctx) -> Executor (None: "initial", no action at all).
PATH_METHODS: dict[str, Callable[[Context], Any] | None] = {
    "initial": None,
    "oracle": lambda ctx: ExpertExecutor(ctx.world.lattice),
    "open-loop": lambda ctx: OpenLoopExecutor(),
    "learned-action": learned_executor("learned-action"),
    "gru": learned_executor("gru"),
    "nearest-neighbor": learned_executor("nearest-neighbor"),
    "ours": calibrated(learned_executor("ours", decided_window=True), decided=True),
    # the paper's policy (policy-ours-paper[@SETTING]): no matched pointer, no match loss, no
    # stay-at-goal, no start-view calibration
    "ours-paper": learned_executor("ours-paper"),
    "classical": _classical("track-replan"),
    "classical-oracle-loc": _classical("oracle-loc"),
}
NEEDS_STATE = {"oracle", "classical-oracle-loc"}
READS_NO_FRAMES = frozenset({"oracle", "open-loop"})
"""Executors (path rows, and full-system executors) that never look at an image: the expert
acts from the true state, open loop replays the plan. Their environment renders no frames, and
a path-following episode whose rows are all of them renders no registered images (the same
rows, without the renders: every draw is keyed by seed and step, none is consumed by a render)."""


def reads_frames(name: str) -> bool:
    """Whether the row ``name`` (a path row, ``NAME-perturbed`` or ``PLANNER+EXECUTOR``) reads
    images; False for :data:`READS_NO_FRAMES`' executors."""
    ex = split_full(name)[1] if is_full(name) else base_method(name)
    return ex not in READS_NO_FRAMES
#: Opt-in path-following rows (not run by default): ``ours`` with one addition that acts at
#: evaluation time switched off, for the ablation from ``ours-paper`` to ``ours``:
#: ``ours-no-calibration`` (its network without the start-view calibration; ``ours-uncalibrated``
#: is the same row under its older name) and ``ours-no-match`` (calibrated, the pointer not
#: matched to the observation: the paper's sequential pointer on the same weights).
EXTRA_PATH_METHODS: dict[str, Callable[[Context], Any]] = {
    # the network alone: ours as served (its window as decided on val) without the calibration
    "ours-no-calibration": learned_executor("ours", decided_window=True),
    "ours-no-match": calibrated(learned_executor("ours", pointer_match="none")),
    "ours-no-match-no-calibration": learned_executor("ours", pointer_match="none"),
    "ours-uncalibrated": learned_executor("ours", decided_window=True),
    # the matched pointer's window two entries ahead instead of one (evaluation time only, no
    # weight changes): a pointer that fell behind catches up (docs/notes/2026-12-25-pointer-window.md)
    "ours-ahead-2": calibrated(learned_executor("ours", pointer_match_ahead=2)),
    "ours-ahead-2-no-calibration": learned_executor("ours", pointer_match_ahead=2),
    # the first classical draft: PnP of the whole view against the whole map at every step
    # (kidnapped-robot relocalization), OMPL replanning only (no way back onto the plan)
    "classical-unguided": _classical("relocalize-replan"),
    "classical-no-replan": _classical("track-replan", "no-replan"),
    "classical-vo": _classical("track-replan", "vo"),
    "classical-pnp-only": _classical("track-replan", "pnp-only"),
    # the same executor replanning by lattice A* on the same grid (OMPL is the mission's planner)
    "classical-astar": _classical("track-replan", "astar"),
    # map points followed from view to view by Lucas-Kanade flow, SIFT only to refresh them
    "classical-klt": _classical("track-replan", "klt"),
    # upright ORB in the tracked views against ORB descriptors of the SIFT map's points
    "classical-orb": _classical("track-replan", "orb"),
    # the sensing upper bound: an RGB-D camera, each view's depth registered to the map's by ICP
    "classical-rgbd": _classical("track-rgbd"),
    # an audit of the simulator, not a method: dead reckoning corrected by byte-identical frames
    # (sim.executors.FrameIdentityExecutor); under realistic sensing it must be open loop
    "frame-identity": lambda ctx: FrameIdentityExecutor(),
}
AUDIT_METHODS = ("frame-identity",)
"""Rows that audit the simulator for leaks; reports print them apart from the methods."""
NEEDS_DEPTH = {"classical-rgbd"}
"""Path rows (and full-system executors) whose robot has a depth camera: the environment renders
depth observations and the registered images carry depth."""
PERTURBED = "-perturbed"
"""``NAME-perturbed`` runs path method ``NAME`` on perturbed observations (colour changes, small
affine warps drawn once per episode, :class:`sim.env.PerturbObservation`; the registered
images stay clean)."""


def base_method(name: str) -> str:
    """``NAME-perturbed`` -> ``NAME`` for a path method ``NAME``; any other name unchanged."""
    if name.endswith(PERTURBED):
        base = name[: -len(PERTURBED)]
        if PATH_METHODS.get(base) is not None or base in EXTRA_PATH_METHODS:
            return base
    return name


def perturbed_methods() -> tuple[str, ...]:
    """Every ``NAME-perturbed`` row (NAME a path method that acts)."""
    names = [m for m, f in PATH_METHODS.items() if f is not None] + list(EXTRA_PATH_METHODS)
    return tuple(f"{m}{PERTURBED}" for m in names)


def path_factory(name: str) -> tuple[Callable[[Context], Any] | None, bool]:
    """A path-following row -> ``(factory, perturbed)``; KeyError for an unknown name."""
    base = base_method(name)
    perturbed = base != name
    if base in PATH_METHODS:
        return PATH_METHODS[base], perturbed
    if base in EXTRA_PATH_METHODS:
        return EXTRA_PATH_METHODS[base], perturbed
    raise KeyError(name)


# ----------------------------------------------------------------------------- planners (full system)
def plan_gt_map(ctx: Context, episode, images) -> Plan:
    """Ground-truth map + BFS: the lattice's optimal plan (the episode's own)."""
    from sim.world import episode_plan

    p = episode_plan(ctx.world, episode)
    return Plan(p.actions, p.states, p.poses, info={"source": "gt-map"})


FULL_SYSTEM_PLANNER_MODE = "optimistic"
"""The classical planning stage plans through unknown space (then executes, relocalizes and
replans pessimistically): measured on 12 test full-system episodes with 40 env images,
optimistic found 12 plans (7 reach the goal without noise), pessimistic 5 (4), the rest
"approximate solution only" / "goal blocked" because sparse SfM leaves most floor unknown.
The executor's replanning stays pessimistic: optimistic replanning lowered the classical
path follower's success with dense views (``tests/classical/test_pipeline.py``)."""


def _classical_planner(source: str, algorithm: str | None = None):
    """The classical planning stage on the ``source`` map ("sfm" or "rgbd"): OMPL by the tuned
    card's planner, or ``algorithm`` (a :data:`classical.planning.PLANNERS` name, e.g.
    "lattice-astar") on the same map and planning grid."""

    def plan(ctx: Context, episode, images) -> Plan:
        from dataclasses import replace

        from classical.pipeline import ClassicalMapper
        from classical.planning import OmplGridPlanner

        cfg = replace(classical_config(ctx.checkpoints, ctx.realistic), source=source)
        m = ClassicalMapper(cfg, cache=ctx.cache).build_map(images)
        if not m.ok:
            return Plan.failure(f"map: {m.reason}", points=m.info.get("points"))
        lat = ctx.world.lattice
        start, goal = lat.pose(np.array(episode.start)), lat.pose(np.array(episode.goal))
        pcfg = replace(cfg.planner, mode=FULL_SYSTEM_PLANNER_MODE)
        if algorithm is not None:
            pcfg = replace(pcfg, planner=algorithm)
        planner = OmplGridPlanner(pcfg, cfg.lattice)
        p = planner.plan(m, start, goal)
        info = {**p.info, "points": m.info.get("points"), "coverage": m.info.get("coverage")}
        return Plan(p.actions, p.states, p.poses, ok=p.ok, reason=p.reason, info=info)

    return plan


PLANNER_CHECKPOINTS: dict[str, str] = {"learned": "mapper-planner", "learned-paper": "mapper-planner-paper"}
"""The learned planners' checkpoints: the shipped mapper-planner and the paper's (no free-space
loss, no floor projection, no residual blocks: :data:`learned.configs.PAPER_MAP_PLAN`)."""


def plan_learned(ctx: Context, episode, images, *, checkpoint: str = "mapper-planner") -> Plan:
    """Learned mapper + value-iteration planner (``checkpoint``): the map window is aligned with
    the lattice (one planner cell per node, as in training) and centred between start and goal."""
    from learned.pretrained import checkpoint_path

    model, _ = load_cached(checkpoint_path(checkpoint, ctx.checkpoints), checkpoint)
    from learned.planner import lattice_plan_window

    planner = model.planner.with_iterations(ctx.vi_iterations)  # the cached model's weights
    lat = ctx.world.lattice
    cell = model.planner.cfg.cell_m
    step = lat.config.step_m
    if abs(cell - step) > 1e-6:
        return Plan.failure(f"planner cell {cell} m is not the lattice step {step} m")
    _, origin = lattice_plan_window(lat, episode.start, episode.goal, model.planner.cfg.map_size)
    wmap = model.mapper.build_map(images, origin=origin)
    start, goal = lat.pose(np.array(episode.start)), lat.pose(np.array(episode.goal))
    p = planner.plan(wmap, start, goal, lattice=lat.config, max_steps=4 * episode.steps)
    if p.ok and not p.info.get("reached_goal", False):
        info = {**p.info, "ended": p.info.get("stopped")}
        return Plan(p.actions, p.states, p.poses, ok=True, reason=None, info=info)
    return p


def plan_learned_paper(ctx: Context, episode, images) -> Plan:
    """:func:`plan_learned` with the paper's mapper + planner (``mapper-planner-paper``)."""
    return plan_learned(ctx, episode, images, checkpoint=PLANNER_CHECKPOINTS["learned-paper"])


PLANNERS: dict[str, Callable[[Context, Any, Any], Plan]] = {
    "learned": plan_learned,
    "learned-paper": plan_learned_paper,
    "classical": _classical_planner("sfm"),
    "classical-rgbd": _classical_planner("rgbd"),
    "gt-map": plan_gt_map,
}
EXECUTORS: dict[str, Callable[[Context], Any]] = {
    "open-loop": lambda ctx: OpenLoopExecutor(),
    "ours": calibrated(learned_executor("ours", decided_window=True), decided=True),
    "classical": _classical("track-replan"),
    "ours-paper": learned_executor("ours-paper"),
    # oracle stages (opt-in rows, for the stage attribution): the expert from the TRUE state to
    # the plan's end, and the classical executor with the true pose
    "oracle": PATH_METHODS["oracle"],
    "classical-oracle-loc": PATH_METHODS["classical-oracle-loc"],
}
EXTRA_PLANNERS: dict[str, Callable[[Context, Any, Any], Plan]] = {
    "classical-astar": _classical_planner("sfm", "lattice-astar"),
}
"""Opt-in planning stages (not in the default grid): ``classical-astar`` plans by A* over the
lattice on the classical map's planning grid instead of OMPL (the ablation of issue 41; OMPL
stays the classical planning stage)."""
GRID_EXECUTORS: tuple[str, ...] = ("open-loop", "ours", "classical")
"""The executors every planner is paired with; ``ours-paper`` runs behind the paper's planner
only (``learned-paper+ours-paper``: the paper's full system)."""
NO_NOISE = "learned+open-loop-no-noise"
PAPER_FULL = "learned-paper+ours-paper"
FULL_METHODS: tuple[str, ...] = (*(f"{p}+{e}" for p in PLANNERS for e in GRID_EXECUTORS), NO_NOISE,
                                 PAPER_FULL)
ORACLE_EXECUTORS: tuple[str, ...] = ("oracle", "classical-oracle-loc")
"""Executors that read the true state (the environment exposes it to their rows only)."""
EXTRA_FULL_METHODS: tuple[str, ...] = (
    *(f"{p}+{e}" for p in EXTRA_PLANNERS for e in ("open-loop", "classical")),
    *(f"{p}+{e}" for p in PLANNERS for e in ORACLE_EXECUTORS))
"""Full-system rows run only when named (``--methods classical-astar+classical``): the A*
planner's, and every planner with an oracle executor (``gt-map+oracle``: true map and true pose,
the upper bound of :mod:`compare.attribution`)."""


def is_full(name: str) -> bool:
    """Whether ``name`` is a full-system row (the default grid's or an opt-in one)."""
    return name in FULL_METHODS or name in EXTRA_FULL_METHODS


def planner(name: str) -> Callable[[Context, Any, Any], Plan]:
    """The planning stage ``name`` (:data:`PLANNERS` or :data:`EXTRA_PLANNERS`)."""
    return PLANNERS[name] if name in PLANNERS else EXTRA_PLANNERS[name]


def split_full(name: str) -> tuple[str, str, bool]:
    """``PLANNER+EXECUTOR`` -> ``(planner, executor, noisy)``."""
    if name == NO_NOISE:
        return "learned", "open-loop", False
    p, _, e = name.partition("+")
    return p, e, True


def methods_for(task: str) -> tuple[str, ...]:
    return tuple(PATH_METHODS) if task in ("path-following", "long") else FULL_METHODS


# ----------------------------------------------------------------------------- checkpoints needed
def checkpoints_needed(method: str, task: str, setting: str, checkpoints: Path | None,
                       selection: str = "val") -> list[Path]:
    """The checkpoint stems a named method loads (``selection``: see :func:`policy_stem`)."""
    from learned.pretrained import checkpoint_path

    out = []
    if task in ("path-following", "long"):
        try:
            f, _ = path_factory(method)
        except KeyError:
            f = None
        if f is not None and hasattr(f, "kind"):
            out.append(policy_stem(f.kind, setting, checkpoints, selection))
    elif is_full(method):
        p, e, _ = split_full(method)
        if p in PLANNER_CHECKPOINTS:
            out.append(checkpoint_path(PLANNER_CHECKPOINTS[p], checkpoints))
        kind = getattr(EXECUTORS.get(e), "kind", None)
        if kind is not None:
            out.append(policy_stem(kind, setting, checkpoints, selection))
    return out


def missing_checkpoints(methods, task: str, setting: str, checkpoints: Path | None,
                        selection: str = "val") -> dict[str, Path]:
    """``{method: missing stem}`` for the named methods whose checkpoint is absent."""
    from learned.checkpoint import checkpoint_exists

    out = {}
    for m in methods:
        for stem in checkpoints_needed(m, task, setting, checkpoints, selection):
            if not checkpoint_exists(stem):
                out[m] = stem
                break
    return out


def model_resolutions(methods, task: str, setting: str, checkpoints: Path | None,
                      selection: str = "val") -> set[int]:
    """Image resolutions the learned methods' encoders take (loads their checkpoints)."""
    res = set()
    for m in methods:
        for stem in checkpoints_needed(m, task, setting, checkpoints, selection):
            model, _ = load_cached(stem)
            enc = getattr(model, "encoder", None)
            if enc is None and hasattr(model, "mapper"):
                enc = model.mapper.psi
            if enc is not None:
                res.add(int(enc.cfg.resolution))
    return res


def _finite(x) -> bool:
    return x is not None and math.isfinite(float(x))

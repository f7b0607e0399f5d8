"""Disjoint building splits, addressed by ``(split, index)`` or explicit seeds.

Seed ranges (half-open): train ``[0, 100000)``, val ``[100000, 110000)``,
test ``[200010, 210000)``. Seeds 200000-200009 were the test split while the suite was
built and decisions were read off them, so they are no longer test buildings; they stay
addressable as ``seeds:200000-200009``. ``seeds:A-B`` (inclusive) addresses any seeds
directly. Seeds that overlap the train range are refused for evaluation.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .scans import SCENE_SEED_BASE, SCENE_SEED_SPAN, SceneImportError, scene_seed

SPLITS: dict[str, range] = {
    "train": range(0, 100_000),
    "val": range(100_000, 110_000),
    "test": range(200_010, 210_000),
}
_SEEDS_RE = re.compile(r"^seeds:(\d+)-(\d+)$")
_SCENES_PREFIX = "scenes:"


class SplitError(ValueError):
    """An unknown split, an index outside it, or seeds refused for evaluation."""


@dataclass(frozen=True)
class BuildingRef:
    """One building: its seed and where it came from (``split`` is ``"seeds"`` for explicit)."""

    split: str
    index: int
    seed: int

    @property
    def building_id(self) -> str:
        return f"b{self.seed:06d}"


def building_seed(split: str, index: int) -> int:
    """The seed of building ``index`` of ``split``."""
    if split not in SPLITS:
        raise SplitError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)} or seeds:A-B")
    r = SPLITS[split]
    if not (0 <= index < len(r)):
        raise SplitError(f"building index {index} is out of range [0, {len(r) - 1}] for split {split!r}")
    return r.start + index


def resolve_buildings(spec: str, count: int, *, for_eval: bool = False) -> list[BuildingRef]:
    """The first ``count`` buildings of ``spec`` (a split name or ``seeds:A-B``).

    With ``for_eval=True`` a seed range overlapping the train split raises
    :class:`SplitError`, as does asking for ``train`` itself.
    """
    if count < 1:
        raise SplitError(f"count = {count} must be at least 1")
    if spec.startswith(_SCENES_PREFIX):
        names = [n for n in spec[len(_SCENES_PREFIX):].split(",") if n]
        if not names:
            raise SplitError(f"split {spec!r} names no scene; use scenes:NAME[,NAME...]")
        if len(set(names)) != len(names):
            raise SplitError(f"split {spec!r} names a scene twice")
        try:
            return [BuildingRef("scenes", i, scene_seed(n)) for i, n in enumerate(names[:count])]
        except SceneImportError as e:
            raise SplitError(str(e)) from e
    m = _SEEDS_RE.match(spec)
    if m:
        a, b = int(m.group(1)), int(m.group(2))
        if b < a:
            raise SplitError(f"seed range {spec!r} is empty: need A <= B in seeds:A-B")
        train = SPLITS["train"]
        if for_eval and a < train.stop and b >= train.start:
            raise SplitError(
                f"seed range {spec!r} overlaps the train split seeds "
                f"[{train.start}, {train.stop - 1}]; evaluation needs unseen buildings"
            )
        seeds = list(range(a, b + 1))[:count]
        return [BuildingRef("seeds", i, s) for i, s in enumerate(seeds)]
    if spec not in SPLITS:
        raise SplitError(f"unknown split {spec!r}; choose one of {', '.join(SPLITS)}, seeds:A-B "
                         "or scenes:NAME,...")
    if for_eval and spec == "train":
        raise SplitError("split 'train' is refused for evaluation; use val, test or seeds:A-B")
    return [BuildingRef(spec, i, building_seed(spec, i)) for i in range(min(count, len(SPLITS[spec])))]


def split_of_seed(seed: int) -> str:
    """The split a seed belongs to, ``"scenes"`` for an imported scene's, or ``"seeds"``."""
    if SCENE_SEED_BASE <= seed < SCENE_SEED_BASE + SCENE_SEED_SPAN:
        return "scenes"
    for name, r in SPLITS.items():
        if seed in r:
            return name
    return "seeds"

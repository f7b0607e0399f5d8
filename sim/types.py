"""Plain data types and the three protocols that learned and classical modules implement.

Conventions (see :mod:`sim.scene` for frames):

* A **lattice state** is ``(ix, iy, theta)`` (ints): lattice column, row and
  orientation in {0: +x, 1: +y, 2: -x, 3: -y}. Lattice points are 40 cm apart;
  :class:`sim.lattice.Lattice` converts them to world poses.
* A **pose** is ``(x, y, yaw)`` in world metres and radians (yaw CCW from +x).
* **Actions**: 0 stay, 1 rotate left 90 deg, 2 rotate right 90 deg, 3 forward 40 cm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

STAY, LEFT, RIGHT, FORWARD = 0, 1, 2, 3
ACTION_NAMES: tuple[str, ...] = ("stay", "left", "right", "forward")
NUM_ACTIONS = 4

State = tuple[int, int, int]


@dataclass(frozen=True)
class Plan:
    """A plan: ``actions[k]`` takes ``states[k]`` to ``states[k + 1]``.

    ``poses`` (len(actions) + 1, 3) are the world poses of ``states``. A failed
    plan has ``ok = False``, no actions, and a ``reason`` (recorded as data).
    """

    actions: tuple[int, ...]
    states: tuple[State, ...]
    poses: np.ndarray  #: (K + 1, 3) float64 world (x, y, yaw)
    ok: bool = True
    reason: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def failure(cls, reason: str, **info: Any) -> Plan:
        return cls((), (), np.zeros((0, 3)), ok=False, reason=reason, info=dict(info))

    def __len__(self) -> int:
        return len(self.actions)


@dataclass(frozen=True)
class RegisteredImages:
    """N registered RGB images of a building: the only view of it a method gets.

    ``rgb[res]`` is (N, res, res, 3) uint8 for every resolution rendered (the
    learned side's 64 and the classical side's 224 come from the same poses);
    ``depth[res]`` (N, res, res) float32 z-depth in metres, only when asked for
    (the RGB-D upper bound). ``poses`` (N, 3) world (x, y, yaw) of the cameras;
    ``states`` the lattice states they were taken at; ``camera`` the camera config as
    data. ``world_from_cam`` (N, 4, 4), when set, is each camera's full pose (height,
    pitch and roll included: realistic sensing jitters them); when None the cameras
    sit at ``poses`` as ``camera`` mounts them.
    """

    poses: np.ndarray
    states: tuple[State, ...]
    rgb: dict[int, np.ndarray]
    camera: dict[str, float]
    depth: dict[int, np.ndarray] = field(default_factory=dict)
    world_from_cam: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.poses.shape[0]
        if self.poses.shape != (n, 3):
            raise ValueError(f"RegisteredImages.poses must be (N, 3), got {self.poses.shape}")
        if self.world_from_cam is not None and np.shape(self.world_from_cam) != (n, 4, 4):
            raise ValueError(f"RegisteredImages.world_from_cam must be (N, 4, 4), "
                             f"got {np.shape(self.world_from_cam)}")
        for res, im in self.rgb.items():
            if im.shape != (n, res, res, 3) or im.dtype != np.uint8:
                raise ValueError(f"RegisteredImages.rgb[{res}] must be uint8 {(n, res, res, 3)}, "
                                 f"got {im.dtype} {im.shape}")

    def __len__(self) -> int:
        return int(self.poses.shape[0])


@dataclass(frozen=True)
class MapOutput:
    """What a mapper builds: ``data`` is method-specific (features, occupancy, points).

    ``free_space`` is an optional (H, W) float32 free-space probability grid over
    the area in ``free_space_extent`` = (xmin, ymin, xmax, ymax) metres, rows
    along +y, for the mapping-AP experiment. ``ok``/``reason`` record a failed
    stage (e.g. no points triangulated) as data.
    """

    data: Any
    free_space: np.ndarray | None = None
    free_space_extent: tuple[float, float, float, float] | None = None
    ok: bool = True
    reason: str | None = None
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Mapper(Protocol):
    """Registered images -> a map."""

    def build_map(self, images: RegisteredImages) -> MapOutput: ...


@runtime_checkable
class Planner(Protocol):
    """A map, a start pose and a goal pose (world (x, y, yaw)) -> a plan (or a recorded failure)."""

    def plan(self, world_map: MapOutput, start: np.ndarray, goal: np.ndarray) -> Plan: ...


@runtime_checkable
class Executor(Protocol):
    """Follows a plan from first-person observations; never sees the true state.

    ``reset`` is called once per episode; ``act`` once per step with the
    environment's observation dict, returning an action in {0, 1, 2, 3}.
    """

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None: ...

    def act(self, observation: dict[str, np.ndarray]) -> int: ...


@dataclass(frozen=True)
class Agent:
    """An agent for one episode: a planning stack plus an executor, or an executor alone
    (path following, where the plan is given)."""

    executor: Executor
    mapper: Mapper | None = None
    planner: Planner | None = None
    name: str = "agent"

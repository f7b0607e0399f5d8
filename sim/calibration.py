"""Start-view calibration: undo a camera change from the one view whose clean image is known.

A path-following robot starts where the plan starts, and the registered images usually
include one taken there. If the robot's camera differs from the one that took the
registered images (colour response, a small mounting rotation, zoom or offset: what
:class:`sim.env.PerturbObservation` draws once per episode), the first observation and
that image differ by that change only. :class:`StartViewCalibration` estimates it on that
pair (an affine warp with OpenCV's ECC, then a per-channel gain and offset fitted by least
squares on the aligned pair) and undoes it on every later observation.
:class:`CalibratedExecutor` puts it in front of any :class:`~sim.types.Executor`.

Not in the paper. It helps only where the change is the same for the whole episode; a
change drawn anew per frame defeats it. An observation equal to the start view byte for
byte is left as it is (``status == "identity"``), so clean runs keep their bytes.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .types import Plan, RegisteredImages

STATUSES = ("identity", "ecc", "colour-only", "no-start-view")
"""``identity``: the first observation equals the start view; ``ecc``: warp and colour fitted;
``colour-only``: ECC did not converge, the colour fit on the unwarped pair; ``no-start-view``:
no registered image at the plan's start state (observations pass unchanged)."""


def _gray(im: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


class StartViewCalibration:
    """The camera change between ``reference`` (H, W, 3) uint8, the clean view, and
    ``observed``, the same view through the robot's camera; :meth:`apply` undoes it.

    ``iterations``/``eps``: ECC's stopping rule; ``margin``: share of each side left out of the
    colour fit (warped borders are reflections, not the scene)."""

    def __init__(self, reference: np.ndarray, observed: np.ndarray, *, iterations: int = 100,
                 eps: float = 1e-6, margin: float = 0.125) -> None:
        reference, observed = np.asarray(reference), np.asarray(observed)
        if reference.ndim != 3 or reference.shape[-1] != 3 or reference.dtype != np.uint8:
            raise ValueError(f"reference must be (H, W, 3) uint8, got {reference.dtype} {reference.shape}")
        if observed.shape != reference.shape or observed.dtype != np.uint8:
            raise ValueError(f"observed must be uint8 {reference.shape} like the reference, got "
                             f"{observed.dtype} {observed.shape}")
        if not 0.0 <= margin < 0.5:
            raise ValueError(f"margin {margin} is out of range [0, 0.5)")
        self.warp = np.eye(2, 3, dtype=np.float32)
        self.gain = np.ones(3, np.float32)
        self.offset = np.zeros(3, np.float32)
        if np.array_equal(reference, observed):
            self.status = "identity"
            return
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, int(iterations), float(eps))
        try:
            _, warp = cv2.findTransformECC(_gray(reference), _gray(observed), self.warp.copy(),
                                           cv2.MOTION_AFFINE, crit, None, 3)
            self.warp, self.status = warp.astype(np.float32), "ecc"
        except cv2.error:  # no convergence (a textureless view): colour only
            self.status = "colour-only"
        h, w = reference.shape[:2]
        my, mx = int(round(margin * h)), int(round(margin * w))
        un = self._unwarp(observed)[my:h - my, mx:w - mx].reshape(-1, 3).astype(np.float64)
        ref = reference[my:h - my, mx:w - mx].reshape(-1, 3).astype(np.float64)
        for c in range(3):
            a = np.stack([un[:, c], np.ones(len(un))], 1)
            (g, o), *_ = np.linalg.lstsq(a, ref[:, c], rcond=None)
            self.gain[c], self.offset[c] = g, o

    def _unwarp(self, im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        return cv2.warpAffine(im, self.warp, (w, h), flags=cv2.INTER_LINEAR + cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)

    def apply(self, im: np.ndarray) -> np.ndarray:
        """``im`` (H, W, 3) uint8 through the robot's camera -> as the registered camera
        would have seen it (``im`` itself when the status is ``identity``)."""
        if self.status == "identity":
            return im
        fixed = self._unwarp(np.asarray(im)).astype(np.float32) * self.gain + self.offset
        return np.clip(np.rint(fixed), 0, 255).astype(np.uint8)

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "warp": self.warp.round(5).tolist(),
                "gain": self.gain.round(5).tolist(), "offset": self.offset.round(3).tolist()}


def start_view(plan: Plan, images: RegisteredImages) -> int | None:
    """Index of the registered image taken at the plan's start state (None: none is)."""
    if not plan.ok or not len(plan.states):
        return None
    start = tuple(int(v) for v in plan.states[0])
    return next((i for i, s in enumerate(images.states) if tuple(int(v) for v in s) == start), None)


class CalibratedExecutor:
    """``inner`` (any :class:`~sim.types.Executor`) behind a :class:`StartViewCalibration`
    of every ``rgb_<res>`` observation whose resolution the registered images have, fitted
    on the first observation of the episode (the robot is at the plan's start) against
    the registered image taken there. Without such an image the observations pass unchanged.

    ``calibrations`` holds the fits of the current episode; ``diagnostics`` adds their
    status and parameters to the inner executor's; ``trace`` is the inner executor's."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.needs_state = bool(getattr(inner, "needs_state", False))
        self.calibrations: dict[str, StartViewCalibration] = {}
        self._refs: dict[str, np.ndarray] = {}
        self._fitted = False

    @property
    def trace(self):
        return getattr(self.inner, "trace", None)

    @property
    def diagnostics(self) -> dict:
        inner = getattr(self.inner, "diagnostics", None)
        out = dict(inner) if isinstance(inner, dict) else {}
        if not self._refs:
            out["calibration"] = {"status": "no-start-view"}
        else:
            out["calibration"] = {k: c.as_dict() for k, c in self.calibrations.items()}
        return out

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self.inner.reset(plan, images, seed=seed)
        self.calibrations, self._fitted = {}, False
        i = start_view(plan, images)
        self._refs = {} if i is None else {f"rgb_{res}": im[i] for res, im in images.rgb.items()}

    def act(self, observation: dict[str, np.ndarray]) -> int:
        if self._refs:
            if not self._fitted:
                self.calibrations = {k: StartViewCalibration(ref, observation[k])
                                     for k, ref in self._refs.items() if k in observation}
                self._fitted = True
            observation = {k: self.calibrations[k].apply(v) if k in self.calibrations else v
                           for k, v in observation.items()}
        return self.inner.act(observation)


__all__ = ["STATUSES", "CalibratedExecutor", "StartViewCalibration", "start_view"]

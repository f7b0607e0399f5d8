"""`ours` with a start-view calibration of its camera: at the first step the observation is
aligned to the path's first image (the robot starts there) with OpenCV's ECC (an affine
warp), a per-channel gain and offset are fitted on the aligned pair, and every later
observation is warped back and colour-corrected before the policy sees it.

    python experiments/scripts/start_view_calibration.py OUT [EPISODES]

runs `compare run --setting all-from-path --task path-following --methods ours,ours-perturbed
--episodes EPISODES (200) --split val --workers 1 --out OUT` with both rows calibrated
(episode by episode, not batched).
"""

import sys

import cv2
import numpy as np

import compare.methods as M
from compare.cli import main

MARGIN = 8  # pixels left out of the colour fit (reflected borders)


def _gray(im: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


class StartViewCalibrated:
    """Executor wrapper: calibrates on the first observation against the registered image
    taken at the plan's start state (none: the observations pass unchanged)."""

    def __init__(self, inner, resolution: int = 64) -> None:
        self.inner, self.res = inner, resolution
        self.trace = inner.trace

    def reset(self, plan, images, *, seed=None) -> None:
        self.inner.reset(plan, images, seed=seed)
        self.trace = self.inner.trace
        self.ref, self.warp, self.gain, self.offset = None, None, None, None
        if plan.ok and len(plan.states):
            start = tuple(int(v) for v in plan.states[0])
            for i, s in enumerate(images.states):
                if tuple(int(v) for v in s) == start:
                    self.ref = images.rgb[self.res][i]
                    break

    def _unwarp(self, im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        return cv2.warpAffine(im, self.warp, (w, h), flags=cv2.INTER_LINEAR + cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)

    def _calibrate(self, im: np.ndarray) -> None:
        warp = np.eye(2, 3, dtype=np.float32)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
        try:
            _, warp = cv2.findTransformECC(_gray(self.ref), _gray(im), warp, cv2.MOTION_AFFINE, crit, None, 3)
        except cv2.error:  # no convergence: keep the identity
            warp = np.eye(2, 3, dtype=np.float32)
        self.warp = warp
        un = self._unwarp(im)[MARGIN:-MARGIN, MARGIN:-MARGIN].reshape(-1, 3).astype(np.float64)
        ref = self.ref[MARGIN:-MARGIN, MARGIN:-MARGIN].reshape(-1, 3).astype(np.float64)
        fit = [np.linalg.lstsq(np.stack([un[:, c], np.ones(len(un))], 1), ref[:, c], rcond=None)[0]
               for c in range(3)]
        self.gain = np.array([f[0] for f in fit], np.float32)
        self.offset = np.array([f[1] for f in fit], np.float32)

    def act(self, observation: dict) -> int:
        key = f"rgb_{self.res}"
        if self.ref is not None:
            if self.warp is None:
                self._calibrate(observation[key])
            fixed = self._unwarp(observation[key]).astype(np.float32) * self.gain + self.offset
            observation = {**observation, key: np.clip(fixed, 0, 255).astype(np.uint8)}
        return self.inner.act(observation)


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit("usage: start_view_calibration.py OUT [EPISODES]")
    inner = M.PATH_METHODS["ours"]
    M.PATH_METHODS["ours"] = lambda ctx: StartViewCalibrated(inner(ctx))  # ours-perturbed uses it too
    sys.exit(main(["run", "--setting", "all-from-path", "--task", "path-following", "--methods",
                   "ours,ours-perturbed", "--episodes", sys.argv[2] if len(sys.argv) > 2 else "200",
                   "--split", "val", "--workers", "1", "--out", sys.argv[1]]))

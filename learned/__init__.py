"""The learned system of Gupta et al. 2017 (CMPL): mapper, value-iteration planner,
feature synthesizer and path-signature policy, with the paper's baselines.

Tensor conventions (shared by every module here; shapes are checked at boundaries):

* images: ``(B, N, 3, H, W)`` float32 in [0, 1] (:func:`learned.encoder.to_tensor`
  converts ``(…, H, W, 3)`` uint8); a single observation ``(B, 3, H, W)``.
* poses: ``(B, N, 3)`` float32 ``(x, y, yaw)`` metres / radians in an episode-local
  frame (x east, y north, yaw CCW from +x, as in :mod:`sim.scene`).
* allocentric maps: ``(B, C, M, M)``; cell ``(row, col)`` has its centre at local
  ``x = (col + 0.5) * cell_m - M * cell_m / 2``, ``y = (row + 0.5) * cell_m - M * cell_m / 2``
  (rows along +y, the map centred on the local origin).
* lattice orientation ``theta`` in {0: +x, 1: +y, 2: -x, 3: -y}; actions 0 stay,
  1 left, 2 right, 3 forward (:mod:`sim.types`).

It never imports :mod:`classical`.
"""

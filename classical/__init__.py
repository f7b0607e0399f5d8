"""The classical geometric pipeline: SIFT/COLMAP mapping with known poses, an occupancy
grid, OMPL planning, GTSAM localization and relocalize-and-replan execution.

It implements the :mod:`sim.types` protocols and never imports :mod:`learned`.
"""

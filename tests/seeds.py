"""Building seeds the tests share."""

WORLD_SEED = 200_000
"""The building of the ``world`` fixture, ``seeds:200000-200000`` (the tests' ``TEST0``): test
building 0 before the test split moved to 200010 (``sim.splits``); the tests only need a
building that is not a train building, the same one everywhere, so that it is built once."""

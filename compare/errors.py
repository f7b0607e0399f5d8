"""The errors compare's library modules raise on bad input or a failed step.

Each is one line naming the value and what is allowed (or what failed). The library
modules raise them and re-export their own (``compare.run.RunError``,
``compare.sweep.SweepError``, ...); only the command line (:mod:`compare.cli`) turns them
into ``compare: error: ...`` and exit status 2. This module imports nothing, so every
module of ``compare`` can use it without an import cycle.
"""

from __future__ import annotations


class RunError(ValueError):
    """Bad input to ``compare run`` (one line, names the value and what is allowed)."""


class TargetsError(ValueError):
    """Bad input to ``compare targets``; the message names the value and what is allowed."""


class SweepError(Exception):
    """Bad input to ``compare sweep`` (one line), raised before anything is written."""


class ReportError(Exception):
    """Bad input to ``compare report``: one line naming the path and what was expected,
    raised before anything is written."""


class TrainingError(RuntimeError):
    """A training run that ``compare checkpoints --jobs`` started failed (its log says why)."""


class TuneError(ValueError):
    """Bad input to ``compare tune`` or a classical card that does not match the code (one line)."""


class MetricsError(ValueError):
    """Inputs to :mod:`compare.metrics` that do not match (e.g. a building per episode missing)."""

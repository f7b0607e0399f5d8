"""`compare report` number and text formatting shared by its tables, figures and prose."""

from __future__ import annotations

import math
from typing import Any

# --------------------------------------------------------------------------- formatting


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return _is_num(v) and math.isfinite(v)


def _num(v: Any, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if _finite(v) else "–"


def _pct(v: Any) -> str:
    return f"{100 * v:.1f}" if _finite(v) else "–"


def _ci(ci: Any) -> str:
    if isinstance(ci, list | tuple) and len(ci) == 2 and all(_finite(v) for v in ci):
        return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
    return ""


def _g(v: Any) -> str:
    """A compact number: integers as such, else 3 significant digits."""
    if not _finite(v):
        return "–"
    return str(int(v)) if float(v).is_integer() else f"{v:.3g}"


def interval_unit(doc: dict) -> str:
    """How a sweep's (or run's) intervals were resampled, from its ``bootstrap`` record
    (absent: files from before the clustered bootstrap, over episodes)."""
    b = doc.get("bootstrap")
    if isinstance(b, dict) and b.get("unit") == "building":
        n = b.get("buildings")
        return (f"two-stage bootstrap: {_g(n)} building{'' if n == 1 else 's'} resampled, then episodes "
                f"within them, {_g(b.get('resamples'))} resamples")
    return "bootstrap over episodes"


def _setting_label(s: str) -> str:
    return s.replace("-", " ")


def _latex_escape(s: str) -> str:
    table = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
             "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
    return "".join(table.get(c, c) for c in s)

"""Run summaries as strict JSON: no NaN or Infinity, an undefined metric is ``null`` with a note saying why.

``json.dumps`` writes ``NaN`` and ``Infinity`` by default, which no strict
JSON reader accepts; a metric that a run cannot define (the box's slip in a
run that ended before the grasp) is ``null`` instead, and the summary's
``undefined`` object says why, key by key.  Pure Python.
"""

from __future__ import annotations

import json
import math
import numbers

#: the summary key that explains each ``null`` metric
UNDEFINED_KEY = "undefined"


def mark_undefined(summary: dict, key: str, reason: str) -> None:
    """Set ``summary[key]`` to None, and record why (for :func:`strict_summary` and the reader)."""
    summary[key] = None
    summary.setdefault(UNDEFINED_KEY, {})[key] = reason


def _clean(value, path: str, found: dict):
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, numbers.Real):
        x = float(value)
        if math.isfinite(x):
            return x
        found[path] = f"not a finite number ({x!r}): the run does not define it"
        return None
    if isinstance(value, dict):
        return {k: _clean(v, f"{path}.{k}" if path else str(k), found) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v, f"{path}[{i}]", found) for i, v in enumerate(value)]
    if hasattr(value, "tolist"):  # a numpy array or scalar
        return _clean(value.tolist(), path, found)
    return value


def strict_summary(summary: dict) -> dict:
    """A copy of ``summary`` with every non-finite number replaced by None and named under ``undefined``.

    Reasons already given with :func:`mark_undefined` are kept; a non-finite
    value nobody explained gets a generic reason (so it is still visible).
    """
    found: dict = {}
    out = _clean({k: v for k, v in summary.items() if k != UNDEFINED_KEY}, "", found)
    reasons = dict(summary.get(UNDEFINED_KEY) or {})
    for key, why in found.items():
        reasons.setdefault(key, why)
    if reasons:
        out[UNDEFINED_KEY] = reasons
    return out


def dumps_strict(summary: dict) -> str:
    """The summary as strict JSON text (``allow_nan=False``), after :func:`strict_summary`."""
    return json.dumps(strict_summary(summary), indent=2, allow_nan=False)

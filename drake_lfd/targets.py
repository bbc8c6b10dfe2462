"""The pick-and-place's targets, and which of them a run's summary misses.

One table for the diagram (its exit status and messages) and the benchmarks
(their tables), so a target is stated once:

* the box ends within 2 cm of the final goal, is not dropped (it never left
  the palms while held), is placed (released at the final slot), and nothing
  but the palms touches it while held;
* physical: slip in the palms <= 10 mm and tilt <= 3 deg while held, the
  executed closed chain (forward kinematics of the measured joints, during
  transport) <= 5 mm / 2 deg;
* kinematic: the executed closed chain <= 1 mm / 0.5 deg;
* no joint-limit violation (positions, or velocities between ticks).

Pure Python: no pydrake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drake_lfd.errors import DrakeLfdError


@dataclass(frozen=True)
class Target:
    """``summary[key] <= bound``; ``scale`` and ``unit`` for messages; ``when``: the summary key of its time."""

    key: str
    bound: float
    scale: float
    unit: str
    label: str
    when: str = ""


_DEG = 180.0 / math.pi
_COMMON = (Target("box_final_position_error_m", 0.02, 1e3, "mm", "box from the final goal"),)
#: per mode, the bounded metrics
TARGETS = {
    "physical": _COMMON + (
        Target("box_slip_max_m", 0.010, 1e3, "mm", "slip while held", "box_slip_max_at_s"),
        Target("box_tilt_max_rad", math.radians(3.0), _DEG, "deg", "tilt while held"),
        Target("closed_chain_position_error_max_m", 0.005, 1e3, "mm", "executed closed chain",
               "closed_chain_error_max_at_s"),
        Target("closed_chain_rotation_error_max_rad", math.radians(2.0), _DEG, "deg", "executed closed chain",
               "closed_chain_error_max_at_s"),
    ),
    "kinematic": _COMMON + (
        Target("closed_chain_position_error_max_m", 0.001, 1e3, "mm", "executed closed chain"),
        Target("closed_chain_rotation_error_max_rad", math.radians(0.5), _DEG, "deg", "executed closed chain"),
    ),
}


def missed_targets(summary: dict, mode: str | None = None) -> list[str]:
    """One line per target the run missed (empty: every target met): which metric, by how much, when.

    ``mode``: ``"physical"`` or ``"kinematic"`` (default: ``summary["mode"]``).
    A metric that is absent from the summary, or ``None`` (undefined for the
    run: the summary's ``undefined`` says why), is not judged; one that is not
    finite is a miss.  ``box_placed`` False (and not dropped) is a miss.
    """
    mode = summary.get("mode") if mode is None else mode
    if mode not in TARGETS:
        raise DrakeLfdError(f"mode: expected one of {sorted(TARGETS)}, got {mode!r}")
    out = []
    for t in TARGETS[mode]:
        v = summary.get(t.key)
        if v is None:
            continue
        v = float(v)
        if math.isfinite(v) and v <= t.bound:
            continue
        when = summary.get(t.when) if t.when else None
        at = f" at {float(when):.2f} s" if isinstance(when, (int, float)) and math.isfinite(when) else ""
        by = f"{(v - t.bound) * t.scale:.1f} {t.unit} over" if math.isfinite(v) else "not finite"
        out.append(f"{t.label} {v * t.scale:.2f} {t.unit} > {t.bound * t.scale:.3g} {t.unit} ({by}){at}")
    n = int(summary.get("joint_limit_violations", 0) or 0)
    if n:
        frac, when = summary.get("joint_velocity_max_fraction_of_limit"), summary.get("joint_velocity_max_at_s")
        fastest = (f", fastest joint {float(frac):.2f} of its limit at {float(when):.2f} s"
                   if frac is not None and when is not None else "")
        out.append(f"{n} joint-limit violations{fastest}")
    if summary.get("box_dropped"):
        out.append("box dropped")
    elif summary.get("box_placed") is False:
        out.append("box not placed")
    touched = summary.get("box_touched_while_held") or []
    if touched:
        out.append(f"box touched {', '.join(touched)} while held")
    return out

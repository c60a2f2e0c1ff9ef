"""Pass/fail criteria of the named scenarios, checked against a flight's recorded metrics.

``tiltquad.sim.scenarios`` has no machine-readable targets (yet), so this table restates the
targets its tests assert (``tests/test_scenarios.py``), in terms of the metrics ``summary.json``
records (:func:`tiltquad.sim.scenarios.metrics`). Where a test checks the trajectory itself (e.g.
"position within 1 cm after t = 5 s") the nearest recorded metric stands in and the row says so.
Keep the two in step when a target changes.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["Criterion", "CRITERIA", "TARGET_CONTROLLER", "check"]


@dataclass(frozen=True, kw_only=True)
class Criterion:
    metric: str
    op: str  # "<" or ">"
    limit: float
    unit: str
    why: str = ""


_LEVEL = (Criterion(metric="final_position_error_m", op="<", limit=0.02, unit="m"),
          Criterion(metric="max_abs_phi_deg", op="<", limit=1.0, unit="deg", why="level: the body stays flat"),
          Criterion(metric="max_abs_theta_deg", op="<", limit=1.0, unit="deg", why="level: the body stays flat"),
          Criterion(metric="max_abs_alpha_deg", op=">", limit=3.0, unit="deg", why="the tilts moved it"))

#: Scenario name -> the controller its targets were set for (the one its test flies).
TARGET_CONTROLLER = {"translate-level": "lqr", "translate-level-x": "lqr", "hover-recovery": "lqr",
                     "tilted-hover": "lqr", "gust": "lqi", "square": "allocation"}

#: Scenario name -> its criteria (from tests/test_scenarios.py).
CRITERIA: dict[str, tuple[Criterion, ...]] = {
    "translate-level": _LEVEL,
    "translate-level-x": _LEVEL,
    "hover-recovery": (
        Criterion(metric="saturated_fraction", op="<", limit=0.05, unit="-"),
        Criterion(metric="hold_position_error_m", op="<", limit=0.01, unit="m",
                  why="the test: |p| < 1 cm after t = 5 s; here over the hold window"),
        Criterion(metric="hold_attitude_error_deg", op="<", limit=0.5, unit="deg",
                  why="the test: |φ|, |θ|, |ψ| < 0.5° after t = 5 s; here over the hold window"),
    ),
    "tilted-hover": (Criterion(metric="hold_position_error_m", op="<", limit=0.02, unit="m"),
                     Criterion(metric="hold_attitude_error_deg", op="<", limit=0.2, unit="deg",
                               why="the test: attitude within 0.2° of the commanded tilt")),
    "gust": (Criterion(metric="final_position_error_m", op="<", limit=0.02, unit="m",
                       why="the test (LQI): < 2 cm after t = 8 s"),),
    "square": (Criterion(metric="final_position_error_m", op="<", limit=0.02, unit="m"),
               Criterion(metric="max_abs_phi_deg", op="<", limit=1.0, unit="deg", why="level")),
}

_OPS = {"<": operator.lt, ">": operator.gt}


def check(scenario: str, metrics: Mapping, status: str | None, controller: str | None = None) -> list[dict]:
    """Rows ``{metric, op, limit, unit, value, ok, judged, why}`` for ``scenario`` (empty when it has
    no criteria); the first row is "status completed". ``ok`` is ``None`` when the metric is missing
    or not a finite number, or when the flight's ``controller`` is not the one the targets were set
    for (:data:`TARGET_CONTROLLER`; ``judged`` False, the note says so: the LQR lags 11 cm on
    ``square``, whose 2 cm target is the allocation controller's)."""
    crit = CRITERIA.get(str(scenario))
    if not crit:
        return []
    target = TARGET_CONTROLLER.get(str(scenario))
    flown = (str(controller).split() or [None])[0] if controller else None
    judged = flown is None or target is None or flown == target
    note = "" if judged else f"target of the {target} controller (its test); this flight flew {flown}: not judged"
    rows = [{"metric": "status", "op": "=", "limit": "completed", "unit": "", "value": status,
             "ok": None if status is None else status == "completed", "judged": True, "why": ""}]
    for c in crit:
        v = metrics.get(c.metric)
        good = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        rows.append({"metric": c.metric, "op": c.op, "limit": c.limit, "unit": c.unit, "value": v if good else None,
                     "ok": bool(_OPS[c.op](v, c.limit)) if good and judged else None, "judged": judged,
                     "why": "; ".join(w for w in (c.why, note) if w)})
    return rows

"""What a simulation reports: its final :class:`SimStatus` and the :class:`Event` s along the way.

Nothing goes unreported: a run that stops early says why, when, and keeps the trajectory up to
that time; a run that completes still lists every kind of event that happened (e.g. the first
time each actuator saturated).
"""

from __future__ import annotations

from dataclasses import dataclass

from .._choice import Choice

__all__ = ["SimStatus", "EventKind", "Event", "COS_THETA_MIN", "DIVERGENCE_BOUND", "MAX_RHS_EVALUATIONS"]

#: The Euler-angle singularity counts as approached when ``|cos θ| < COS_THETA_MIN``
#: (|θ| within 2.87° of 90°): there ``φ̇`` and ``ψ̇`` of eq. 16 grow as ``1/cos θ``.
COS_THETA_MIN = 0.05


#: A state entry larger than this in magnitude (SI units: rad/s, rad, m/s, m) counts as diverged,
#: like a non-finite one: nothing the vehicle can do reaches it, and it stops an adaptive solver
#: from crawling towards overflow with ever smaller steps.
DIVERGENCE_BOUND = 1e9

#: The adaptive solvers give up (status ``solver-failed``) after this many right-hand-side
#: evaluations within one controller period.
MAX_RHS_EVALUATIONS = 20_000


class SimStatus(Choice):
    """How a simulation ended."""

    __label__ = "simulation status"

    #: Reached ``t_final``.
    COMPLETED = "completed"
    #: A state became non-finite or exceeded DIVERGENCE_BOUND, or a command was non-finite; stopped.
    DIVERGED = "diverged"
    #: ``|cos θ| < COS_THETA_MIN`` (Euler-angle singularity approached); stopped.
    SINGULAR = "singular"
    #: Ground contact (``zE < 0`` with ``ground=True``); stopped.
    GROUND = "ground"
    #: The adaptive solver failed (its message says why); stopped.
    SOLVER_FAILED = "solver-failed"


class EventKind(Choice):
    """Kinds of :class:`Event`."""

    __label__ = "event kind"

    DIVERGED = "diverged"
    SINGULAR = "singular"
    GROUND = "ground"
    SOLVER_FAILED = "solver-failed"
    #: The first time an actuator's command was clipped (one event per actuator).
    SATURATION = "saturation"


@dataclass(frozen=True, kw_only=True)
class Event:
    """Something that happened at ``time`` (s): its ``kind`` and a one-line ``message``."""

    time: float
    kind: EventKind
    message: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "kind", EventKind(self.kind))
        object.__setattr__(self, "message", str(self.message))

    def to_dict(self) -> dict:
        """``{"time": s, "kind": str, "message": str}``."""
        return {"time": self.time, "kind": self.kind.value, "message": self.message}

"""Closed-loop nonlinear simulation: actuators, wind, integrators, events and the trajectory.

``simulate(params, controller, x0=..., t_final=..., dt=...) -> Trajectory``; see
:mod:`tiltquad.sim.simulate` for the exact step logic.
"""

from .batch import BatchResult, BatchStatus, full_gain_matrix, simulate_batch
from ..actuators import DEFAULT_TAU_SERVO, ActuatorModel, Actuators
from .events import COS_THETA_MIN, DIVERGENCE_BOUND, MAX_RHS_EVALUATIONS, Event, EventKind, SimStatus
from .integrators import Integrator, rk4_step
from .progress import Progress
from .result import Trajectory
from .simulate import simulate
from .wind import ConstantWind, DrydenTurbulence, Gust1Cosine, Wind, WindSum

__all__ = [
    "simulate", "Trajectory", "simulate_batch", "BatchResult", "BatchStatus", "full_gain_matrix",
    "Actuators", "ActuatorModel", "DEFAULT_TAU_SERVO",
    "Integrator", "rk4_step",
    "SimStatus", "Event", "EventKind", "COS_THETA_MIN", "DIVERGENCE_BOUND", "MAX_RHS_EVALUATIONS",
    "Wind", "ConstantWind", "Gust1Cosine", "DrydenTurbulence", "WindSum",
    "Progress",
]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

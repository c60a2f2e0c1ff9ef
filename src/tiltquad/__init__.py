"""tiltquad: model, trim, exact linearization, control design and simulation of a quadcopter
whose four rotors tilt along their arms (8 inputs: 4 signed rotor speeds, 4 tilt angles).

Nothing runs at import beyond defining names; SymPy loads only when ``tiltquad.symbolic`` (or
``linearize``) is first used. Typical use::

    import tiltquad as tq
    P = tq.VehicleParams.default()
    op = tq.trim(P, attitude=(0.0, 0.17, 0.0))
    lin = tq.linearize(P, op, states="full")
    print(tq.analyze(lin).controllability["tilts"])
"""

from .analysis import Analysis, analyze
from .control import (AllocationController, LQRController, LQRDesign, Setpoint, allocate,
                      design_default, lqr)
from .envelope import (FailureCase, HoverEnvelope, RelaxedHover, WrenchSet, failed_hover, failure_table,
                       hover_envelope, wrench_set)
from .errors import (BuildError, InputError, LinearizationError, MonteCarloError, ParamsError, TiltquadError, TrimError,
                     TrimInputError, UncertaintyError)
from .montecarlo import MonteCarloResult, Uncertainty, load_uncertainty, montecarlo
from .control.allocation import AllocationStatus
from .control.allocators import Method as AllocationMethod, Priority as AllocationPriority
from .control.schedule import GainSchedule, TimeVaryingLQR, TrackingController
from .fidelity import Fidelity
from .linearize import Layout, LinearModel, linearize, to_nlsys
from .model import body_wrench, dynamics, rotation_matrix
from .params import VehicleParams, load_params
from .reference import PoseTrajectory
from .robustness import (GainFlights, LoopModel, Margins, Region, SampledRegion, WorstCase, WorstMetric,
                         certified_region, gain_flights, linear_gain_interval, loop_margins, loop_model, margins,
                         sampled_region, worst_case)
from .actuators import ServoModel
from .sim.faults import RotorFailure, ServoStuck, recovery_controller, run_failure_scenario
from .sim import (ActuatorModel, Actuators, BatchResult, ConstantWind, DrydenTurbulence, Gust1Cosine, Integrator,
                  SimStatus, Trajectory, simulate, simulate_batch)
from .sim.scenarios import ControllerKind, Scenario, run_pose_scenario, run_scenario
from .state import INPUT_NAMES, REDUCED_STATE_NAMES, STATE_NAMES
from .trim import Objective, OperatingPoint, TrimStatus, hover, trim

from ._version import __version__

__all__ = [
    "VehicleParams", "load_params",
    "STATE_NAMES", "REDUCED_STATE_NAMES", "INPUT_NAMES",
    "dynamics", "body_wrench", "rotation_matrix", "Fidelity",
    "trim", "hover", "OperatingPoint", "Objective", "TrimStatus",
    "linearize", "LinearModel", "Layout", "to_nlsys",
    "analyze", "Analysis",
    "lqr", "design_default", "LQRDesign", "LQRController", "allocate", "AllocationController", "AllocationStatus", "AllocationMethod", "AllocationPriority", "Setpoint",
    "simulate", "Trajectory", "simulate_batch", "BatchResult", "Actuators", "ActuatorModel", "ServoModel", "Integrator", "SimStatus",
    "ConstantWind", "Gust1Cosine", "DrydenTurbulence",
    "Scenario", "ControllerKind", "run_scenario", "run_pose_scenario",
    "RotorFailure", "ServoStuck", "run_failure_scenario", "recovery_controller",
    "PoseTrajectory", "GainSchedule", "TrackingController", "TimeVaryingLQR",
    "wrench_set", "WrenchSet", "hover_envelope", "HoverEnvelope", "failed_hover", "failure_table", "FailureCase",
    "RelaxedHover",
    "margins", "Margins", "loop_margins", "loop_model", "LoopModel", "certified_region", "Region",
    "worst_case", "WorstCase", "WorstMetric", "sampled_region", "SampledRegion", "gain_flights", "GainFlights",
    "linear_gain_interval",
    "montecarlo", "MonteCarloResult", "Uncertainty", "load_uncertainty",
    "TiltquadError", "InputError", "UncertaintyError", "MonteCarloError", "BuildError", "ParamsError", "TrimError", "TrimInputError", "LinearizationError",
]


def __getattr__(name: str):
    # `tq.symbolic` without importing SymPy at `import tiltquad`.
    if name == "SEED_STATE_NAMES":  # deprecated: the 10-state layout of eq. 19 is "reduced"
        from .state import REDUCED_STATE_NAMES, warn_deprecated

        warn_deprecated("tiltquad.SEED_STATE_NAMES is deprecated; use REDUCED_STATE_NAMES")
        return REDUCED_STATE_NAMES
    if name == "symbolic":
        import importlib

        return importlib.import_module(".symbolic", __name__)
    raise AttributeError(f"module 'tiltquad' has no attribute {name!r}")

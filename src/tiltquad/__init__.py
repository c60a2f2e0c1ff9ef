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

import importlib
import sys
import types

from ._version import __version__

# Names are imported on first use (PEP 562), each from the module that defines it: a command or a
# worker process loads what it uses (the plotting worker of ``tiltquad simulate`` needs neither
# SciPy nor the controllers, ~0.6 s of imports), and ``import tiltquad`` costs little.
# ``name: "module"`` or ``name: "module:attribute"`` (a name exported under another one).
_WHERE = {
    "VehicleParams": ".params", "load_params": ".params",
    "STATE_NAMES": ".state", "REDUCED_STATE_NAMES": ".state", "INPUT_NAMES": ".state",
    "dynamics": ".model", "body_wrench": ".model", "rotation_matrix": ".model", "Fidelity": ".fidelity",
    "trim": ".trim", "hover": ".trim", "OperatingPoint": ".trim", "Objective": ".trim", "TrimStatus": ".trim",
    "linearize": ".linearize", "LinearModel": ".linearize", "Layout": ".linearize", "to_nlsys": ".linearize",
    "analyze": ".analysis", "Analysis": ".analysis",
    "lqr": ".control", "design_default": ".control", "LQRDesign": ".control", "LQRController": ".control",
    "allocate": ".control", "AllocationController": ".control", "AllocationStatus": ".control.allocation",
    "AllocationMethod": ".control.allocators:Method", "AllocationPriority": ".control.allocators:Priority",
    "Setpoint": ".control",
    "simulate": ".sim", "Trajectory": ".sim", "simulate_batch": ".sim", "BatchResult": ".sim", "Actuators": ".sim",
    "ActuatorModel": ".sim", "ServoModel": ".actuators", "Integrator": ".sim", "SimStatus": ".sim",
    "ConstantWind": ".sim", "Gust1Cosine": ".sim", "DrydenTurbulence": ".sim",
    "Scenario": ".sim.scenarios", "ControllerKind": ".sim.scenarios", "run_scenario": ".sim.scenarios",
    "run_pose_scenario": ".sim.scenarios",
    "RotorFailure": ".sim.faults", "ServoStuck": ".sim.faults", "run_failure_scenario": ".sim.faults",
    "recovery_controller": ".sim.faults",
    "PoseTrajectory": ".reference", "GainSchedule": ".control.schedule", "TrackingController": ".control.schedule",
    "TimeVaryingLQR": ".control.schedule",
    "wrench_set": ".envelope", "WrenchSet": ".envelope", "hover_envelope": ".envelope", "HoverEnvelope": ".envelope",
    "failed_hover": ".envelope", "failure_table": ".envelope", "FailureCase": ".envelope", "RelaxedHover": ".envelope",
    "margins": ".robustness", "Margins": ".robustness", "loop_margins": ".robustness", "loop_model": ".robustness",
    "LoopModel": ".robustness", "certified_region": ".robustness", "Region": ".robustness",
    "worst_case": ".robustness", "WorstCase": ".robustness", "WorstMetric": ".robustness",
    "sampled_region": ".robustness", "SampledRegion": ".robustness", "gain_flights": ".robustness",
    "GainFlights": ".robustness", "linear_gain_interval": ".robustness",
    "montecarlo": ".montecarlo", "MonteCarloResult": ".montecarlo", "Uncertainty": ".montecarlo",
    "load_uncertainty": ".montecarlo",
    "TiltquadError": ".errors", "InputError": ".errors", "UncertaintyError": ".errors", "MonteCarloError": ".errors",
    "BuildError": ".errors", "ParamsError": ".errors", "TrimError": ".errors", "TrimInputError": ".errors",
    "LinearizationError": ".errors",
}

__all__ = list(_WHERE)


class _Package(types.ModuleType):
    """Importing a submodule binds it in its package under its own name: ``tiltquad.trim``, the
    module, would then hide ``tiltquad.trim``, the function (likewise ``linearize``,
    ``montecarlo``). The exported name wins, as it did when it was imported eagerly."""

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and name in _WHERE:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str):
    where = _WHERE.get(name)
    if where is not None:
        module, _, attr = where.partition(":")
        value = getattr(importlib.import_module(module, __name__), attr or name)
        globals()[name] = value
        return value
    if name == "SEED_STATE_NAMES":  # deprecated: the 10-state layout of eq. 19 is "reduced"
        from .state import REDUCED_STATE_NAMES, warn_deprecated

        warn_deprecated("tiltquad.SEED_STATE_NAMES is deprecated; use REDUCED_STATE_NAMES")
        return REDUCED_STATE_NAMES
    from ._lazy import submodule  # tq.symbolic, tq.sim, ...: imported on first use, as the names are

    return submodule(__name__, name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE, *_SUBMODULES})


_SUBMODULES = ("actuators", "analysis", "compiled", "control", "envelope", "errors", "fidelity", "linearize",
               "model", "montecarlo", "params", "reference", "report", "robustness", "sim", "state", "symbolic",
               "symbolic_render", "trim", "cli")

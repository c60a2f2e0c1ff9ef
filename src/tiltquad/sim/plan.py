"""The validated run plan of :func:`tiltquad.sim.simulate.simulate`: :func:`make_plan` checks
every option (the first bad one is named, in one line) and fixes the time grid in a :class:`Plan`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.base import Controller, Setpoint
from .._check import flag, instance, integer, positive, real_array, time_grid
from ..errors import InputError, shown
from ..fidelity import Fidelity
from ..params import VehicleParams
from ..state import N_INPUTS, N_STATES, THETA, ZE
from ..trim import hover
from ..actuators import ActuatorModel, Actuators, ServoModel
from .events import COS_THETA_MIN
from .integrators import Integrator
from .wind import ConstantWind

__all__ = ["MAX_SAMPLES", "Plan", "make_plan", "check_samples"]

#: Most samples one run may record (``steps / record_every``; 10^6 samples hold about 330 MB).
MAX_SAMPLES = 10**6


def check_samples(n_steps: int, record_every: int, dt: float, t_final: float) -> None:
    """At most ``MAX_SAMPLES`` recorded samples (each holds 41 floats and the controller state)."""
    n = n_steps // record_every + 1 + (n_steps % record_every != 0)  # k = 0, r, 2r, ... and the last
    if n > MAX_SAMPLES:
        raise InputError(f"dt = {dt!r} s, t_final = {t_final!r} s and record_every = {record_every} record "
                         f"{n} samples; the limit is {MAX_SAMPLES:.0e} (raise record_every or dt)")


def _reference(reference: Any, params: VehicleParams) -> tuple[Callable[[float], Setpoint], Setpoint | None]:
    """(callable, constant setpoint or None)."""
    if reference is None:
        op = hover(params)
        sp = Setpoint(x=op.x, u=op.u)
        return (lambda t: sp), sp
    if isinstance(reference, Setpoint):
        return (lambda t: reference), reference
    if callable(reference):
        def ref(t: float) -> Setpoint:
            sp = reference(t)
            if not isinstance(sp, Setpoint):
                raise InputError(f"reference({t!r}) returned {type(sp).__name__}, expected a Setpoint")
            return sp
        return ref, None
    raise InputError(f"reference must be a Setpoint or a callable t -> Setpoint, got {type(reference).__name__}")


def _wind(wind: Any) -> Callable[[float], np.ndarray] | None:
    if wind is None:
        return None
    if callable(wind):
        w = real_array(wind(0.0), "wind(0)", finite=False)
        if w.shape != (3,):
            raise InputError(f"wind(0) must return shape (3,), got {w.shape}")
        return wind
    try:
        return ConstantWind(wind)
    except InputError:
        raise InputError(f"wind must be a callable t -> (3,) m/s or 3 numbers, got {shown(wind)}") from None


@dataclass(frozen=True, eq=False)
class Plan:
    """A validated run of :func:`simulate`: every option checked, the time grid fixed."""

    params: VehicleParams
    controller: Controller
    x0: np.ndarray
    t_final: float
    dt: float
    n_steps: int
    cdt: float                 # controller period, s
    M: int                     # steps per controller period
    act: Actuators
    method: Integrator
    ground: bool
    progress: bool
    rtol: float
    atol: float
    record_every: int
    u0: np.ndarray | None
    reference: Callable[[float], Setpoint]
    ref_const: Setpoint | None  # the reference when it is constant
    wind: Callable[[float], np.ndarray] | None
    z_names: tuple[str, ...]
    z0: np.ndarray
    fidelity: Fidelity = Fidelity.QUASI_STATIC
    faults: tuple = ()         # ((fault, step), ...) from sim.faults.check_faults

    @property
    def realistic(self) -> bool:
        return self.act.kind is ActuatorModel.REALISTIC


def make_plan(params, controller, *, x0, t_final, dt, reference, wind, actuators, integrator, controller_dt,
          ground, rtol, atol, u0, record_every, progress, fidelity=Fidelity.QUASI_STATIC, faults=None) -> Plan:
    """Check every argument of :func:`simulate` (in this order: the first bad one is named)."""
    instance(params, VehicleParams, "params")
    if not isinstance(controller, Controller):
        raise InputError(f"controller {type(controller).__name__} does not implement tiltquad.control.Controller "
                         "(state_names, initial_state(), __call__)")
    x0 = real_array(x0, "x0", N_STATES)
    t_final, dt, n_steps, cdt, M = time_grid(t_final, dt, controller_dt)
    fidelity = Fidelity(fidelity)
    full = fidelity is Fidelity.FULL
    act = Actuators.resolve(actuators, params, servo=ServoModel.SECOND_ORDER if full else ServoModel.FIRST_ORDER)
    if full and (act.kind is not ActuatorModel.REALISTIC or act.servo is not ServoModel.SECOND_ORDER):
        raise InputError(f"fidelity 'full' needs the tilt accelerations: realistic actuators with the second-order "
                         f"servo (got {act.kind.value} actuators, {act.servo.value} servo)")
    if not isinstance(integrator, str):
        raise InputError(f"integrator must be one of 'rk4', 'rk45', 'dop853', 'adaptive', got {shown(integrator)}")
    method = Integrator(integrator)
    ground, progress = flag(ground, "ground"), flag(progress, "progress")
    rtol, atol = positive(rtol, "rtol"), positive(atol, "atol")
    record_every = integer(record_every, "record_every", minimum=1)
    check_samples(n_steps, record_every, dt, t_final)
    if u0 is not None:
        if act.kind is not ActuatorModel.REALISTIC:
            raise InputError("u0 (initial actuator values) applies to realistic actuators only")
        u0 = real_array(u0, "u0", N_INPUTS)
    if abs(math.cos(x0[THETA])) < COS_THETA_MIN:
        raise InputError(f"x0 theta = {float(x0[THETA])!r} rad: |cos theta| < {COS_THETA_MIN} (Euler-angle singularity)")
    if ground and x0[ZE] < 0.0:
        raise InputError(f"x0 zE = {float(x0[ZE])!r} m is below the ground (ground=True)")
    ref_fn, ref_const = _reference(reference, params)
    wind_fn = _wind(wind)
    z_names = tuple(str(s) for s in controller.state_names)
    n_z = len(z_names)
    z0 = real_array(controller.initial_state(), "controller.initial_state()", n_z) if n_z else np.zeros(0)
    return Plan(params=params, controller=controller, x0=x0, t_final=t_final, dt=dt, n_steps=n_steps, cdt=cdt,
                 M=M, act=act, method=method, ground=ground, progress=progress, rtol=rtol, atol=atol,
                 record_every=record_every, u0=u0, reference=ref_fn, ref_const=ref_const, wind=wind_fn,
                 z_names=z_names, z0=z0, fidelity=fidelity, faults=_faults(faults, dt, M, n_steps, act, fidelity))


def _faults(faults, dt: float, M: int, n_steps: int, act: Actuators, fidelity: Fidelity) -> tuple:
    """Validated faults (:func:`tiltquad.sim.faults.check_faults`); first-order servos only."""
    from .faults import check_faults

    out = check_faults(faults, dt, M, n_steps)
    if out and act.servo is ServoModel.SECOND_ORDER:
        raise InputError("faults need the first-order tilt servo (a stuck second-order servo would keep its rate)")
    return out

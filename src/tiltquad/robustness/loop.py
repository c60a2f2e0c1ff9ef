"""The broken linear loop of an LQR/LQI design (see :mod:`tiltquad.robustness.margins`)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from .._choice import Choice
from ..control.lqr import LQRController, LQRDesign
from ..control.riccati import zoh
from ..errors import InputError
from ..params import VehicleParams
from ..actuators import ActuatorModel, Actuators
from ..state import INPUT_NAMES, STATE_NAMES, reduced_to_full

__all__ = ["LoopAt", "LoopModel", "loop_model"]



class LoopAt(Choice):
    """Where the loop is broken."""

    __label__ = "loop point"

    INPUT = "input"    #: at the 8 actuator commands
    OUTPUT = "output"  #: at the 12 measured states


# ------------------------------------------------------------------------------ the loop
@dataclass(frozen=True, kw_only=True, eq=False)
class LoopModel:
    """The broken loop ``L`` as a state-space model (``D = 0``), negative-feedback convention.

    Attributes
    ----------
    A : (n, n) array, B : (n, p) array, C : (p, n) array
        Continuous (``dt is None``) or discrete (per sample) matrices; states: the 12 body states,
        the 8 actuator states (realistic actuators), the integrators.
    dt : float or None
        Sample time of a discrete loop, s.
    channel_names : tuple of str
        The ``p`` broken channels (:data:`tiltquad.INPUT_NAMES` or :data:`tiltquad.STATE_NAMES`).
    state_names : tuple of str
    actuators : str
        How the actuators were modelled (one line).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float | None
    channel_names: tuple[str, ...]
    state_names: tuple[str, ...]
    actuators: str = ""
    at: LoopAt = LoopAt.INPUT

    def __post_init__(self) -> None:
        for name in ("A", "B", "C"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        n, p = len(self.state_names), len(self.channel_names)
        for name, shape in (("A", (n, n)), ("B", (n, p)), ("C", (p, n))):
            if getattr(self, name).shape != shape or not np.all(np.isfinite(getattr(self, name))):
                raise InputError(f"LoopModel.{name} must be finite with shape {shape}, got {getattr(self, name).shape}")
        if self.dt is not None and not (isinstance(self.dt, numbers.Real) and math.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"LoopModel.dt={self.dt!r}: must be None or a finite number of seconds > 0")
        object.__setattr__(self, "at", LoopAt(self.at))

    def __repr__(self) -> str:
        kind = "continuous" if self.dt is None else f"discrete, dt={self.dt!r} s"
        return f"LoopModel({len(self.channel_names)} channels, {len(self.state_names)} states, {kind})"

    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of ``A - B C`` (the nominal closed loop), rad/s or per sample."""
        return np.linalg.eigvals(self.A - self.B @ self.C)

    def stable(self) -> bool:
        p = self.closed_loop_poles()
        return bool(np.all(p.real < 0.0)) if self.dt is None else bool(np.all(np.abs(p) < 1.0))

    def frequency_response(self, omega) -> np.ndarray:
        """``L`` at ``s = jω`` (or ``z = e^{jω dt}``), shape ``(len(omega), p, p)``, complex."""
        w = np.asarray(omega, dtype=np.float64).reshape(-1)
        s = 1j * w if self.dt is None else np.exp(1j * w * self.dt)
        n = self.A.shape[0]
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - self.A, np.broadcast_to(self.B, (w.size,) + self.B.shape))
        return self.C @ X

    def sensitivity(self, omega) -> np.ndarray:
        """``S = (I + L)^{-1} = I - C (sI - (A - B C))^{-1} B`` at ``jω`` (``e^{jω dt}``), ``(len(omega), p, p)``.

        Evaluated on the closed loop (stable, well conditioned), not by inverting ``I + L``, which
        loses ~1e-6 at 1e-3 rad/s next to the plant's free integrators.
        """
        w = np.asarray(omega, dtype=np.float64).reshape(-1)
        s = 1j * w if self.dt is None else np.exp(1j * w * self.dt)
        n, p = self.A.shape[0], self.C.shape[0]
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - (self.A - self.B @ self.C),
                            np.broadcast_to(self.B, (w.size,) + self.B.shape))
        return np.eye(p) - self.C @ X

    def to_statespace(self):
        """A python-control ``StateSpace`` (``dt`` set for a discrete loop), named signals."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((self.C.shape[0], self.B.shape[1])),
                          0 if self.dt is None else self.dt, states=list(self.state_names),
                          inputs=list(self.channel_names), outputs=list(self.channel_names))


def as_lqr_controller(obj, params: VehicleParams) -> LQRController:
    if not isinstance(params, VehicleParams):
        raise InputError(f"params must be VehicleParams, got {type(params).__name__}")
    if isinstance(obj, LQRController):
        return obj
    if isinstance(obj, LQRDesign):
        return LQRController(obj, params)
    raise InputError(f"expected an LQRDesign or LQRController, got {type(obj).__name__}")


def full_plant(ctrl: LQRController, params: VehicleParams, operating_point=None):
    """Full Jacobians at the design's (or the given) operating point, the full gain, the integrator selector."""
    from .._generated import model_jacobian
    d = ctrl.design
    if operating_point is None:
        x0 = reduced_to_full(d.x0) if len(d.x0) == 10 else np.asarray(d.x0, dtype=np.float64)
        u0 = d.u0
    else:
        x0, u0 = np.asarray(operating_point.x, dtype=np.float64), np.asarray(operating_point.u, dtype=np.float64)
    A, B = model_jacobian()(x0, u0, params)
    K, int_idx = ctrl.gain_matrix()
    C_I = np.zeros((len(int_idx), 12))
    C_I[np.arange(len(int_idx)), int_idx] = 1.0
    return x0, np.asarray(A), np.asarray(B), K, C_I


def _actuator_model(actuators, params: VehicleParams) -> tuple[np.ndarray | None, str]:
    """Per-input time constants (None: ideal) and a one-line description."""
    act = Actuators.resolve(actuators, params)
    if act.kind is ActuatorModel.IDEAL:
        return None, "ideal (no lag)"
    tau_m = 0.5 * (act.tau_up + act.tau_down)
    tau = np.array([tau_m] * 4 + [act.tau_servo] * 4)
    return tau, (f"realistic: rotor lag tau = {tau_m:.4g} s (mean of tau_up {act.tau_up:.4g}, tau_down "
                 f"{act.tau_down:.4g}), servo lag {act.tau_servo:.4g} s (rate limit inactive at small signal)")


def loop_model(design_or_controller, params: VehicleParams, *, at: LoopAt | str = LoopAt.INPUT,
               actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC,
               operating_point=None) -> LoopModel:
    """The linear loop of an LQR/LQI design broken at the actuator inputs or the measured states.

    Parameters
    ----------
    design_or_controller : LQRDesign or LQRController
        A design is wrapped in ``LQRController(design, params)`` (default yaw loop).
    params : VehicleParams
        The vehicle whose Jacobians at the design's operating point form the plant.
    at : {"input", "output"}
    actuators : "realistic" (default), "ideal" or Actuators
        See the module docstring (mean rotor time constant, first-order servo).
    operating_point : OperatingPoint, optional
        Linearise the plant here instead of at the design's ``(x0, u0)`` (e.g. the hover of a
        perturbed vehicle, :func:`tiltquad.robustness.worst_case`); the gains stay the controller's.

    Returns
    -------
    LoopModel
        Input loop ``L_i = K_ctrl P`` (8 x 8), output loop ``L_o = P K_ctrl`` (12 x 12).
    """
    ctrl = as_lqr_controller(design_or_controller, params)
    at = LoopAt(at)
    _, A, B, K, C_I = full_plant(ctrl, params, operating_point)
    tau, desc = _actuator_model(actuators, params)
    n_i = C_I.shape[0]
    if tau is None:  # plant states x, input c
        Ap, Bp, Cx = A, B, np.eye(12)
        names = list(STATE_NAMES)
    else:            # plant states [x, a]
        Ap = np.block([[A, B], [np.zeros((8, 12)), -np.diag(1.0 / tau)]])
        Bp = np.vstack([np.zeros((12, 8)), np.diag(1.0 / tau)])
        Cx = np.hstack([np.eye(12), np.zeros((12, 8))])
        names = list(STATE_NAMES) + [f"{s} (actual)" for s in INPUT_NAMES]
    names += list(ctrl.state_names)
    Kx, Kz = K[:, :12], K[:, 12:]
    dt = ctrl.design.dt
    n_p = Ap.shape[0]
    if dt is not None:
        Ap, Bp = zoh(Ap, Bp, dt)
        Zi, Ci = np.eye(n_i), dt * C_I   # z_{k+1} = z_k + dt e_I
    else:
        Zi, Ci = np.zeros((n_i, n_i)), C_I
    Z = np.zeros
    if at is LoopAt.INPUT:  # input c, output K [x; z]
        AL = np.block([[Ap, Z((n_p, n_i))], [Ci @ Cx, Zi]])
        BL = np.vstack([Bp, Z((n_i, 8))])
        CL = np.hstack([Kx @ Cx, Kz])
        channels = INPUT_NAMES
    else:                   # input: the measurement fed to the controller, output x
        AL = np.block([[Ap, Bp @ Kz], [Z((n_i, n_p)), Zi]])
        BL = np.vstack([Bp @ Kx, Ci])
        CL = np.hstack([Cx, Z((12, n_i))])
        channels = STATE_NAMES
    return LoopModel(A=AL, B=BL, C=CL, dt=dt, channel_names=tuple(channels), state_names=tuple(names),
                     actuators=desc, at=at)

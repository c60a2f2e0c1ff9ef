"""The ``"full"`` fidelity of the model: rotor and tilt reaction torques, tilt-dependent inertia.

:func:`tiltquad.model.dynamics` with ``fidelity="quasi-static"`` (the default) is the source document's
model: rotor speeds and tilts are treated as constant (``Ω̇ = α̇ = 0``), so the ``H`` of eqs. 9–11
vanishes. ``fidelity="full"`` (this module, :func:`dynamics_full`) keeps everything the angular
momentum of body + tilting assemblies + rotors about the centre of mass gives (docs/model.md,
"Full fidelity: rotor and tilt reaction torques"; derived independently in
:func:`tiltquad.symbolic.full_terms`):

* the vehicle inertia depends on the tilts, ``J(α) = J + (JM - JM_t) Σ (n_i n_iᵀ - e_z e_zᵀ)``
  (``J`` is the whole vehicle's inertia at ``α = 0``; each assembly has ``JM_t`` about its
  diameters and ``JM`` about its spin axis, centre of mass on the tilt hinge at the hub);
* the tilting assemblies' own momentum ``JM_t α̇_i t_i`` about the tilt axes
  ``t_i = [-sin γi, cos γi, 0]`` and its rate ``JM_t α̈_i t_i``;
* the motor reaction torques ``JM Ω̇_i n_i``;
* the gyroscopic torque of tilting a spinning rotor, ``JM Ω_i α̇_i ∂n_i/∂α_i``;
* the rate of change of the inertia, ``J̇(α) ω``.

The body-rate equation is ``J(α) ω̇ = M_T + M_F - ω × H - J̇ ω - Σ (JM_t α̈_i t_i + JM Ω̇_i n_i
+ JM Ω_i α̇_i ∂n_i/∂α_i)`` with ``H = J(α) ω + Σ JM_t α̇_i t_i + Σ JM Ω_i n_i``; translation and
kinematics are unchanged (the hubs, hence the CG, do not move with the tilts). With constant
inputs and ``JM_t = JM`` (each assembly's inertia isotropic, so turning it changes nothing) it
equals the quasi-static model to rounding.
"""

from __future__ import annotations

import numpy as np

from ._check import real_array
from ._choice import Choice
from .errors import InputError
from .model import COS_GAMMA, SIN_GAMMA, body_wrench, euler_rates, rotation_matrix, rotor_axes
from .params import VehicleParams
from .state import ALPHA, EULER, OMEGA, POSITION, RATES, VELOCITY

__all__ = ["Fidelity", "tilt_axes", "inertia", "angular_momentum", "inertial_angular_momentum",
           "dynamics_full", "scalar_rhs", "compare_scenario"]


class Fidelity(Choice):
    """Which moment balance :func:`tiltquad.model.dynamics` uses (see the module docstring)."""

    __label__ = "fidelity"

    #: The source document's model: ``Ω̇ = α̇ = 0`` in the moment balance (today's model, the default).
    QUASI_STATIC = "quasi-static"
    #: Rotor and tilt reaction torques and the tilt-dependent inertia; needs the input rates.
    FULL = "full"


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def tilt_axes() -> np.ndarray:
    """Unit tilt axes ``t_i = e_z × [cos γi, sin γi, 0] = [-sin γi, cos γi, 0]``, body frame, (4, 3).

    A positive tilt ``αi`` turns rotor i's axis about ``t_i`` (from z_B outwards along its arm).
    """
    return np.array([[-s, c, 0.0] for c, s in zip(COS_GAMMA, SIN_GAMMA)])


def _axis_derivative(alpha) -> np.ndarray:
    """``∂n_i/∂α_i = [cos γi cos αi, sin γi cos αi, -sin αi]``, (..., 4, 3)."""
    alpha = _f64(alpha)
    sa, ca = np.sin(alpha), np.cos(alpha)
    return np.stack([np.asarray(COS_GAMMA) * ca, np.asarray(SIN_GAMMA) * ca, -sa], axis=-1)


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _outer(a, b):
    return a[..., :, None] * b[..., None, :]


def inertia(alpha, params: VehicleParams) -> np.ndarray:
    """Whole-vehicle inertia about the CG at tilts ``alpha`` (..., 4), body frame, kg m², (..., 3, 3).

    ``J(α) = J + Σ_i (R_i J_a R_iᵀ - J_a) = J + (JM - JM_t) Σ_i (n_i n_iᵀ - e_z e_zᵀ)``, with
    ``J = diag(Jxx, Jyy, Jzz)`` the inertia at ``α = 0`` and ``J_a = diag(JM_t, JM_t, JM)`` one
    assembly's inertia in its own frame. Equal to ``J`` for every ``α`` when ``JM_t = JM``.
    """
    n = rotor_axes(alpha)
    ez = np.array([0.0, 0.0, 1.0])
    d = params.JM - params.JM_t
    J = np.broadcast_to(np.diag([params.Jxx, params.Jyy, params.Jzz]), n.shape[:-2] + (3, 3)).copy()
    for i in range(4):
        J = J + d * (_outer(n[..., i, :], n[..., i, :]) - np.outer(ez, ez))
    return J


def angular_momentum(omega, Omega, alpha, alpha_dot, params: VehicleParams) -> np.ndarray:
    """Total angular momentum of body + tilting assemblies + rotors about the CG, body frame,
    kg m²/s, (..., 3): ``H = J(α) ω + Σ JM_t α̇_i t_i + Σ JM Ω_i n_i``.

    Parameters
    ----------
    omega : (..., 3) body rates, rad/s
    Omega, alpha, alpha_dot : (..., 4) rotor speeds (rad/s), tilts (rad), tilt rates (rad/s)
    """
    omega, Omega, alpha_dot = _f64(omega), _f64(Omega), _f64(alpha_dot)
    n, t = rotor_axes(alpha), tilt_axes()
    H = np.einsum("...ij,...j->...i", inertia(alpha, params), omega)
    for i in range(4):
        H = H + params.JM_t * alpha_dot[..., i, None] * t[i] + params.JM * Omega[..., i, None] * n[..., i, :]
    return H


def inertial_angular_momentum(x, u, alpha_dot, params: VehicleParams) -> np.ndarray:
    """:func:`angular_momentum` in the inertial frame, ``R(η) H`` (..., 3), kg m²/s, for the full
    state ``x`` (..., 12), input ``u`` (..., 8) and tilt rates ``alpha_dot`` (..., 4). Constant
    when no external moment acts (free space, thrust and drag torque off)."""
    x, u = _f64(x), _f64(u)
    H = angular_momentum(x[..., RATES], u[..., OMEGA], u[..., ALPHA], alpha_dot, params)
    return np.einsum("...ij,...j->...i", rotation_matrix(x[..., EULER]), H)


def _solve3(A, b):
    """``A⁻¹ b`` for (..., 3, 3) and (..., 3) by the adjugate (rows of the inverse are cross
    products of the columns), elementwise, so a batch equals a loop of single points."""
    c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    r0, r1, r2 = _cross(c1, c2), _cross(c2, c0), _cross(c0, c1)
    det = _dot(c0, r0)
    return np.stack([_dot(r0, b), _dot(r1, b), _dot(r2, b)], axis=-1) / det[..., None]


def dynamics_full(x, u, params: VehicleParams, *, u_rate, alpha_accel, wind=None) -> np.ndarray:
    """Right-hand side of the ``"full"`` fidelity, ``ẋ`` (..., 12), float64.

    Parameters
    ----------
    x : array (..., 12)
        Full state (:data:`tiltquad.state.STATE_NAMES`).
    u : array (..., 8)
        ``Ω1..Ω4`` (rad/s, signed), ``α1..α4`` (rad).
    params : VehicleParams
        Uses ``JM_t`` besides the quasi-static model's parameters.
    u_rate : array (..., 8)
        ``Ω̇1..Ω̇4`` (rad/s²) and ``α̇1..α̇4`` (rad/s).
    alpha_accel : array (..., 4)
        ``α̈1..α̈4``, rad/s².
    wind : array (..., 3), optional
        Inertial air velocity, m/s.

    Raises
    ------
    InputError
        As :func:`tiltquad.model.body_wrench`, and if ``u_rate`` or ``alpha_accel`` is missing,
        not real and finite, has the wrong trailing size or does not broadcast.
    """
    if u_rate is None or alpha_accel is None:
        raise InputError("fidelity 'full' needs u_rate (Omega_dot1..4, alpha_dot1..4) and alpha_accel (alpha_ddot1..4)")
    ur, aa = real_array(u_rate, "u_rate"), real_array(alpha_accel, "alpha_accel")
    if ur.shape[-1:] != (8,):
        raise InputError(f"u_rate must have shape (..., 8), got {ur.shape}")
    if aa.shape[-1:] != (4,):
        raise InputError(f"alpha_accel must have shape (..., 4), got {aa.shape}")
    F, M = body_wrench(x, u, params, wind=wind)  # validates x, u, wind; M = M_T - ω × h + M_F
    x, u = _f64(x), _f64(u)
    try:
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], ur.shape[:-1], aa.shape[:-1], F.shape[:-1])
    except ValueError:
        raise InputError(f"the batch axes of x {x.shape}, u {u.shape}, u_rate {ur.shape}, "
                         f"alpha_accel {aa.shape} do not broadcast") from None
    x, u = np.broadcast_to(x, shape + (12,)), np.broadcast_to(u, shape + (8,))
    ur, aa = np.broadcast_to(ur, shape + (8,)), np.broadcast_to(aa, shape + (4,))
    omega, vel = x[..., RATES], x[..., VELOCITY]
    Omega, alpha, Omega_dot, alpha_dot = u[..., OMEGA], u[..., ALPHA], ur[..., OMEGA], ur[..., ALPHA]
    n, dn, t = rotor_axes(alpha), _axis_derivative(alpha), tilt_axes()
    JM, JMt, d = params.JM, params.JM_t, params.JM - params.JM_t
    J = inertia(alpha, params)
    k = np.zeros(shape + (3,))
    tau = M - np.zeros(shape + (3,))
    for i in range(4):
        ni, dni, ad = n[..., i, :], dn[..., i, :], alpha_dot[..., i, None]
        k = k + JMt * ad * t[i]                                           # tilt momentum
        Jdot_omega = d * ad * (dni * _dot(ni, omega)[..., None] + ni * _dot(dni, omega)[..., None])
        tau = tau - (Jdot_omega + JMt * aa[..., i, None] * t[i] + JM * Omega_dot[..., i, None] * ni
                     + JM * Omega[..., i, None] * ad * dni)
    Jw = np.einsum("...ij,...j->...i", J, omega)
    tau = tau - _cross(omega, Jw + k)                                    # -ω × h is already in M
    omega_dot = _solve3(J, tau)
    vdot = F / params.m - _cross(omega, vel)
    eta_dot = euler_rates(x[..., EULER], omega)
    pos_dot = np.einsum("...ij,...j->...i", rotation_matrix(x[..., EULER]), vel)
    return np.concatenate([omega_dot, eta_dot, vdot, pos_dot], axis=-1)


def scalar_rhs(params: VehicleParams):
    """:func:`dynamics_full` of one point on Python floats, for the simulator's inner loop.

    Returns ``f(x, u, u_rate, alpha_accel, wx, wy, wz) -> xdot`` (12 floats), sequences of 12, 8,
    8 and 4 floats and the inertial air velocity (m/s). It starts from the quasi-static scalar
    twin :func:`tiltquad._scalar.body_rhs` (``J ω̇_qs = M - ω × J ω``) and solves
    ``J(α) ω̇ = J ω̇_qs - ω × (ΔJ ω + k) - J̇ ω - Σ (...)`` with ``ΔJ = J(α) - J``; equal to
    :func:`dynamics_full` to rounding (``tests/test_fidelity.py``).
    """
    from math import cos, sin

    from ._scalar import body_rhs

    body = body_rhs(params)
    Jx, Jy, Jz, JM, JMt = params.Jxx, params.Jyy, params.Jzz, params.JM, params.JM_t
    d = JM - JMt
    cg, sg = COS_GAMMA, SIN_GAMMA

    def f(x, u, u_rate, alpha_accel, wx, wy, wz) -> list[float]:
        xd = body(x, u, wx, wy, wz)
        p, q, r = x[0], x[1], x[2]
        tx, ty, tz = Jx * xd[0], Jy * xd[1], Jz * xd[2]   # J ω̇_qs
        # ΔJ = d Σ (n nᵀ - e_z e_zᵀ): xx, yy, zz, xz, yz (xy = 0)
        axx = ayy = azz = axz = ayz = 0.0
        kx = ky = 0.0
        for i in range(4):
            a, ad, add = u[4 + i], u_rate[4 + i], alpha_accel[i]
            Om, Omd = u[i], u_rate[i]
            s, c = sin(a), cos(a)
            n0, n1, n2 = cg[i] * s, sg[i] * s, c
            m0, m1, m2 = cg[i] * c, sg[i] * c, -s             # ∂n/∂α
            t0, t1 = -sg[i], cg[i]                            # tilt axis (z = 0)
            axx += n0 * n0
            ayy += n1 * n1
            azz += n2 * n2 - 1.0
            axz += n0 * n2
            ayz += n1 * n2
            kx += JMt * ad * t0
            ky += JMt * ad * t1
            nw, mw = n0 * p + n1 * q + n2 * r, m0 * p + m1 * q + m2 * r
            g = d * ad
            tx -= g * (m0 * nw + n0 * mw) + JMt * add * t0 + JM * Omd * n0 + JM * Om * ad * m0
            ty -= g * (m1 * nw + n1 * mw) + JMt * add * t1 + JM * Omd * n1 + JM * Om * ad * m1
            tz -= g * (m2 * nw + n2 * mw) + JM * Omd * n2 + JM * Om * ad * m2
        axx, ayy, azz, axz, ayz = d * axx, d * ayy, d * azz, d * axz, d * ayz
        # - ω × (ΔJ ω + k)
        hx = axx * p + axz * r + kx
        hy = ayy * q + ayz * r + ky
        hz = axz * p + ayz * q + azz * r
        tx -= q * hz - r * hy
        ty -= r * hx - p * hz
        tz -= p * hy - q * hx
        # solve [[A, 0, E], [0, B, F], [E, F, C]] ω̇ = τ
        A, B, C, E, F = Jx + axx, Jy + ayy, Jz + azz, axz, ayz
        i00, i11, i22 = B * C - F * F, A * C - E * E, A * B
        i01, i02, i12 = E * F, -B * E, -A * F
        det = A * i00 + E * i02
        xd[0] = (i00 * tx + i01 * ty + i02 * tz) / det
        xd[1] = (i01 * tx + i11 * ty + i12 * tz) / det
        xd[2] = (i02 * tx + i12 * ty + i22 * tz) / det
        return xd

    return f


def compare_scenario(name, params: VehicleParams, *, controller: str = "lqr", **options) -> dict:
    """Fly scenario ``name`` twice with the same realistic actuators (second-order tilt servos),
    quasi-static and full, and measure how far apart the two flights are.

    Returns
    -------
    dict
        ``"peak_position_difference_m"``: ``max_t |p_full(t) - p_qs(t)|``;
        ``"peak_attitude_difference_deg"``: ``max_t max |η_full(t) - η_qs(t)|`` (wrapped);
        ``"quasi-static"`` and ``"full"``: each flight's :class:`~tiltquad.sim.scenarios.ScenarioResult`.
        ``options`` go to :func:`~tiltquad.sim.scenarios.run_scenario` (e.g. ``tilt_deg``). The
        allocation controller flies both models without its tilt-gyroscopic compensation (the
        same controller twice) unless ``reaction_compensation=True`` is given.
    """
    from .actuators import Actuators, ServoModel
    from .sim.scenarios import run_scenario

    from .sim.scenarios import ControllerKind

    act = Actuators.realistic(params, servo=ServoModel.SECOND_ORDER)
    comp = options.pop("reaction_compensation", False)
    alloc = ControllerKind(controller) is ControllerKind.ALLOCATION  # the only one with the option
    runs = {f.value: run_scenario(name, params, controller=controller, actuators=act, fidelity=f.value,
                                  reaction_compensation=comp if f is Fidelity.FULL and alloc else None, **options)
            for f in Fidelity}
    a, b = runs["quasi-static"].trajectory, runs["full"].trajectory
    n = min(len(a.t), len(b.t))
    dp = np.linalg.norm(b.x[:n, POSITION] - a.x[:n, POSITION], axis=1)
    de = b.x[:n, EULER] - a.x[:n, EULER]
    de = np.abs(de - 2.0 * np.pi * np.round(de / (2.0 * np.pi)))
    return {"peak_position_difference_m": float(dp.max()), "peak_attitude_difference_deg": float(np.degrees(de.max())),
            **runs}

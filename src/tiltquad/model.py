"""The nonlinear model: the numeric source of truth (pure numpy, float64).

One pure function per term of the source document (its equation numbers are cited), then
:func:`dynamics` for the full 12-state right-hand side. Conventions (DESIGN.md §1): body frame
x_B along arm 1, y_B along arm 2, z_B up; inertial z up, gravity ``-g e_z``; Z-Y-X Euler angles,
``R = Rz(ψ) Ry(θ) Rx(φ)`` maps body to inertial; rotor i sits at ``l [cos γi, sin γi, 0]`` with
``γi = (i-1) π/2`` and tilts along its arm, so its thrust axis is
``n_i = [cos γi sin αi, sin γi sin αi, cos αi]``; rotor speeds are signed (positive = counter-
clockwise about ``n_i``).

Where the source document's printed equations are not physically consistent (eqs. 6, 12–14, 16, 18, and
the typesetting of 5), these functions implement the derivation from vectors; ``docs/model.md``
records each difference and the test that shows it.

Every function broadcasts over leading batch axes. Rotor sums are written out term by term and
vector algebra component by component, so a batched call is bitwise equal to a loop of scalar
calls (no reduction whose order depends on the batch size). A single point of :func:`dynamics`
(float64 arrays of shapes (12,), (8,) and (3,)) is handed to the scalar twin
:mod:`tiltquad._scalar` (~4 µs instead of ~120 µs); it writes the same operations in the same
order on Python floats, so the two paths agree bitwise (``tests/test_model.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ._check import instance, real_array
from .errors import InputError
from .params import VehicleParams
from .state import ALPHA, EULER, OMEGA, RATES, VELOCITY

__all__ = [
    "rotor_positions", "rotor_axes", "thrust_force", "drag_force", "gravity_force",
    "thrust_moment", "rotor_angular_momentum", "gyroscopic_moment", "rotor_drag_moment",
    "euler_rate_matrix", "euler_rates", "rotation_matrix", "rotation_rows", "body_wrench", "dynamics",
]

# cos γi and sin γi for γi = 0, π/2, π, 3π/2, exactly (cos(π/2) in floating point is 6e-17).
COS_GAMMA = (1.0, 0.0, -1.0, 0.0)
SIN_GAMMA = (0.0, 1.0, 0.0, -1.0)


_F64 = np.dtype(np.float64)


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def _sum4(a: np.ndarray) -> np.ndarray:
    """Sum over the last axis of length 4, in a fixed order (rotor 1 + 2 + 3 + 4)."""
    return ((a[..., 0] + a[..., 1]) + a[..., 2]) + a[..., 3]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for (..., 3) arrays, written out component by component."""
    return np.stack(
        [a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
         a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]],
        axis=-1,
    )


def rotor_positions(params: VehicleParams) -> np.ndarray:
    """Rotor hub positions in the body frame, m, shape (4, 3): ``l [cos γi, sin γi, 0]``."""
    return params.l * np.array([[c, s, 0.0] for c, s in zip(COS_GAMMA, SIN_GAMMA)])


def rotor_axes(alpha) -> np.ndarray:
    """Unit thrust axes ``n_i`` in the body frame, shape (..., 4, 3), from tilts ``alpha`` (..., 4), rad.

    Tilting rotor i by ``αi`` turns its axis from z_B towards its own arm (outwards for αi > 0).
    """
    alpha = _f64(alpha)
    sa, ca = np.sin(alpha), np.cos(alpha)
    return np.stack([np.asarray(COS_GAMMA) * sa, np.asarray(SIN_GAMMA) * sa, ca], axis=-1)


def thrust_force(Omega, alpha, params: VehicleParams) -> np.ndarray:
    """Total rotor thrust in the body frame, N, shape (..., 3) — eq. 3.

    ``F_T = Σ kp Ωi² n_i``; thrust does not depend on the spin sign.

    Parameters
    ----------
    Omega : array (..., 4)
        Signed rotor speeds, rad/s.
    alpha : array (..., 4)
        Tilt angles, rad.
    """
    Omega, alpha = _f64(Omega), _f64(alpha)
    T = params.kp * Omega * Omega
    sa, ca = np.sin(alpha), np.cos(alpha)
    return np.stack(
        [T[..., 0] * sa[..., 0] - T[..., 2] * sa[..., 2],
         T[..., 1] * sa[..., 1] - T[..., 3] * sa[..., 3],
         _sum4(T * ca)],
        axis=-1,
    )


def drag_force(v_rel, params: VehicleParams) -> np.ndarray:
    """Linear aerodynamic drag in the body frame, N, shape (..., 3) — eq. 4.

    ``F_D = -[kdx u_r, kdy v_r, kdz w_r]`` for the body-frame air-relative velocity ``v_rel``
    (..., 3), m/s (equal to ``[u, v, w]`` in still air, as printed).
    """
    v_rel = _f64(v_rel)
    return np.stack(
        [-params.kdx * v_rel[..., 0], -params.kdy * v_rel[..., 1], -params.kdz * v_rel[..., 2]],
        axis=-1,
    )


def gravity_force(phi, theta, params: VehicleParams) -> np.ndarray:
    """Weight in the body frame, N, shape (..., 3) — eq. 5.

    ``F_G = Rᵀ [0, 0, -m g] = m g [sin θ, -sin φ cos θ, -cos φ cos θ]`` (the source document's eq. 5 with its
    bracket closed; it follows from the Z-Y-X rotation, not from its printed eq. 18).
    """
    phi, theta = _f64(phi), _f64(theta)
    mg = params.m * params.g
    ct = np.cos(theta)
    return np.stack([mg * np.sin(theta), -mg * np.sin(phi) * ct, -mg * np.cos(phi) * ct], axis=-1)


def thrust_moment(Omega, alpha, params: VehicleParams) -> np.ndarray:
    """Moment of the thrusts about the CG in the body frame, N m, shape (..., 3) — eq. 7.

    ``M_T = Σ r_i × kp Ωi² n_i = l kp Σ Ωi² [sin γi cos αi, -cos γi cos αi, 0]``: the tilt is
    along the arm, so the tilted component passes through the CG and adds no moment.
    """
    Omega, alpha = _f64(Omega), _f64(alpha)
    Tc = params.kp * Omega * Omega * np.cos(alpha)
    lk = params.l
    return np.stack(
        [lk * (Tc[..., 1] - Tc[..., 3]), lk * (Tc[..., 2] - Tc[..., 0]), np.zeros_like(Tc[..., 0])],
        axis=-1,
    )


def rotor_angular_momentum(Omega, alpha, params: VehicleParams) -> np.ndarray:
    """Sum of the rotors' spin angular momenta relative to the body, kg m²/s, shape (..., 3).

    ``h = Σ JM Ωi n_i`` (body frame).
    """
    Omega, alpha = _f64(Omega), _f64(alpha)
    Om = params.JM * Omega
    sa, ca = np.sin(alpha), np.cos(alpha)
    return np.stack(
        [Om[..., 0] * sa[..., 0] - Om[..., 2] * sa[..., 2],
         Om[..., 1] * sa[..., 1] - Om[..., 3] * sa[..., 3],
         _sum4(Om * ca)],
        axis=-1,
    )


def gyroscopic_moment(omega, Omega, alpha, params: VehicleParams) -> np.ndarray:
    """Gyroscopic moment of the spinning rotors on the body, N m, shape (..., 3) — eqs. 8–14.

    With constant Ωi and αi (the source document's assumption, so eqs. 9–11 vanish) the rotors' momentum
    ``h`` is fixed in the body, and the angular-momentum balance of body plus rotors,
    ``d/dt (J ω + h) + ω × (J ω + h) = M_ext``, leaves on the body the moment ``-ω × h``:

    ``M_G = Σ JM Ωi [-q cos αi + r sin γi sin αi,  p cos αi - r cos γi sin αi,
    -p sin γi sin αi + q cos γi sin αi]``.

    ``omega`` is the body rate ``[p, q, r]`` (..., 3), rad/s.
    """
    omega = _f64(omega)
    return -_cross(omega, rotor_angular_momentum(Omega, alpha, params))


def rotor_drag_moment(Omega, alpha, params: VehicleParams) -> np.ndarray:
    """Reaction of the rotors' aerodynamic drag torque on the body, N m, shape (..., 3) — eq. 15.

    ``M_F = -Σ b Ωi |Ωi| n_i``, valid for either spin sign; with the source document's spins (Ω1, Ω3 ≥ 0,
    Ω2, Ω4 ≤ 0) it is eq. 15 as printed.
    """
    Omega, alpha = _f64(Omega), _f64(alpha)
    Q = params.b * Omega * np.abs(Omega)
    sa, ca = np.sin(alpha), np.cos(alpha)
    return np.stack(
        [Q[..., 2] * sa[..., 2] - Q[..., 0] * sa[..., 0],
         Q[..., 3] * sa[..., 3] - Q[..., 1] * sa[..., 1],
         -_sum4(Q * ca)],
        axis=-1,
    )


def euler_rate_matrix(phi, theta) -> np.ndarray:
    """Matrix ``W`` with ``[p, q, r] = W [φ̇, θ̇, ψ̇]``, shape (..., 3, 3) — eq. 16.

    ``W = [[1, 0, -sin θ], [0, cos φ, sin φ cos θ], [0, -sin φ, cos φ cos θ]]``; ``det W = cos θ``.
    """
    phi, theta = _f64(phi), _f64(theta)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    one, zero = np.ones_like(sp * st), np.zeros_like(sp * st)
    return np.stack(
        [np.stack([one, zero, -st + zero], -1),
         np.stack([zero, cp + zero, sp * ct], -1),
         np.stack([zero, -sp + zero, cp * ct], -1)],
        axis=-2,
    )


def euler_rates(euler, omega) -> np.ndarray:
    """Euler-angle rates ``[φ̇, θ̇, ψ̇]`` (..., 3), rad/s, from ``euler = [φ, θ, ψ]`` (..., 3) and
    body rates ``omega = [p, q, r]`` (..., 3) — eq. 16 solved for the rates (singular at cos θ = 0):

    ``φ̇ = p + (q sin φ + r cos φ) tan θ``, ``θ̇ = q cos φ - r sin φ``,
    ``ψ̇ = (q sin φ + r cos φ) / cos θ``.
    """
    euler, omega = _f64(euler), _f64(omega)
    phi, theta = euler[..., 0], euler[..., 1]
    p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
    sp, cp = np.sin(phi), np.cos(phi)
    a = q * sp + r * cp
    ct = np.cos(theta)
    return np.stack([p + a * np.sin(theta) / ct, q * cp - r * sp, a / ct], axis=-1)


def rotation_matrix(euler) -> np.ndarray:
    """Body-to-inertial rotation ``R = Rz(ψ) Ry(θ) Rx(φ)``, shape (..., 3, 3) — eq. 18.

    ``euler = [φ, θ, ψ]`` (..., 3), rad. A body vector ``v_B`` is ``R v_B`` in the inertial frame.
    (The source document prints the factors in the order Rx Ry Rz; see docs/model.md.) Anything but real
    finite numbers with a trailing axis of 3 raises :class:`~tiltquad.errors.InputError`.
    """
    euler = real_array(euler, "euler")
    if euler.shape[-1:] != (3,):
        raise InputError(f"euler must have shape (..., 3), got {euler.shape}")
    return _rotation(euler)


def rotation_rows(phi: float, theta: float, psi: float) -> tuple[tuple[float, float, float], ...]:
    """:func:`rotation_matrix` of one attitude on Python floats (:mod:`math`), as 3 row tuples.

    For the scalar code of trim and allocation, where a numpy call per matrix would dominate.
    The entries are the same expressions as :func:`rotation_matrix`'s.
    """
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    ss, cs = math.sin(psi), math.cos(psi)
    return ((cs * ct, cs * st * sp - ss * cp, cs * st * cp + ss * sp),
            (ss * ct, ss * st * sp + cs * cp, ss * st * cp - cs * sp),
            (-st, ct * sp, ct * cp))


def _rotation(euler: np.ndarray) -> np.ndarray:
    """:func:`rotation_matrix` of a validated float64 array."""
    sp, cp = np.sin(euler[..., 0]), np.cos(euler[..., 0])
    st, ct = np.sin(euler[..., 1]), np.cos(euler[..., 1])
    ss, cs = np.sin(euler[..., 2]), np.cos(euler[..., 2])
    return np.stack(
        [np.stack([cs * ct, cs * st * sp - ss * cp, cs * st * cp + ss * sp], -1),
         np.stack([ss * ct, ss * st * sp + cs * cp, ss * st * cp - cs * sp], -1),
         np.stack([-st, ct * sp, ct * cp], -1)],
        axis=-2,
    )


def _matvec(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([R[..., i, 0] * v[..., 0] + R[..., i, 1] * v[..., 1] + R[..., i, 2] * v[..., 2]
                     for i in range(3)], axis=-1)


def _matTvec(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([R[..., 0, i] * v[..., 0] + R[..., 1, i] * v[..., 1] + R[..., 2, i] * v[..., 2]
                     for i in range(3)], axis=-1)


def _broadcast(x, u, wind, params):
    """Validate the arguments (a VehicleParams; real finite arrays with the trailing sizes) and
    broadcast the leading (batch) axes of x, u and wind; one-line InputError otherwise."""
    instance(params, VehicleParams, "params")
    x, u = real_array(x, "x"), real_array(u, "u")
    if x.shape[-1:] != (12,):
        raise InputError(f"x must have shape (..., 12), got {x.shape}")
    if u.shape[-1:] != (8,):
        raise InputError(f"u must have shape (..., 8), got {u.shape}")
    shapes = [x.shape[:-1], u.shape[:-1]]
    if wind is not None:
        wind = real_array(wind, "wind")
        if wind.shape[-1:] != (3,):
            raise InputError(f"wind must have shape (..., 3), got {wind.shape}")
        shapes.append(wind.shape[:-1])
    if shapes[0] == shapes[1] and len(shapes) == 2:
        return x, u, wind  # the common single-point and equal-batch case
    try:
        shape = np.broadcast_shapes(*shapes)
    except ValueError:
        raise InputError("the batch axes of x " + str(x.shape) + ", u " + str(u.shape)
                         + ("" if wind is None else ", wind " + str(wind.shape)) + " do not broadcast") from None
    x = np.broadcast_to(x, shape + (12,))
    u = np.broadcast_to(u, shape + (8,))
    if wind is not None:
        wind = np.broadcast_to(wind, shape + (3,))
    return x, u, wind


def body_wrench(x, u, params: VehicleParams, *, wind=None) -> tuple[np.ndarray, np.ndarray]:
    """Total force (N) and moment about the CG (N m) on the body, body frame, each (..., 3).

    ``F = F_T + F_D + F_G`` (eqs. 2–5) and ``M = M_T + M_G + M_F`` (eqs. 6–15), for the full
    state ``x`` (..., 12) and input ``u`` (..., 8); ``wind`` is the inertial air velocity (..., 3),
    m/s (default still air), on which the drag of eq. 4 acts.

    Raises
    ------
    InputError
        If ``params`` is not a :class:`VehicleParams`, or an array is not real and finite
        (complex values are refused, not cast), has the wrong trailing size, or the batch axes
        do not broadcast.
    """
    return _wrench(*_broadcast(x, u, wind, params), params)


def _wrench(x, u, wind, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """:func:`body_wrench` for validated, broadcast arguments."""
    omega, euler, vel = x[..., RATES], x[..., EULER], x[..., VELOCITY]
    Omega, alpha = u[..., OMEGA], u[..., ALPHA]
    if wind is None:
        v_rel = vel
    else:
        v_rel = vel - _matTvec(_rotation(euler), wind)
    F = thrust_force(Omega, alpha, params) + drag_force(v_rel, params) + gravity_force(euler[..., 0], euler[..., 1], params)
    M = (thrust_moment(Omega, alpha, params) + gyroscopic_moment(omega, Omega, alpha, params)
         + rotor_drag_moment(Omega, alpha, params))
    return F, M


_twins: dict[tuple[int, bool], tuple[VehicleParams, Callable]] = {}


def _twin(params: VehicleParams, still_air: bool) -> Callable:
    """The scalar twin (:func:`tiltquad._scalar.body_rhs`) of ``params``, cached by identity
    (VehicleParams is frozen; the cache keeps a reference, so an id is never reused while cached)."""
    hit = _twins.get((id(params), still_air))
    if hit is not None and hit[0] is params:
        return hit[1]
    from ._scalar import body_rhs
    if len(_twins) >= 16:
        _twins.clear()
    f = body_rhs(params, still_air=still_air)
    _twins[(id(params), still_air)] = (params, f)
    return f


def _single(x, u, wind, params) -> list[float] | None:
    """``dynamics`` of one point on Python floats, or None if the arguments are not exactly float64
    arrays of shapes (12,), (8,), (3,) (or None), finite, with ``params`` a VehicleParams: the
    general path then validates (and raises) as usual."""
    if (type(x) is not np.ndarray or type(u) is not np.ndarray or x.shape != (12,) or u.shape != (8,)
            or x.dtype is not _F64 or u.dtype is not _F64 or type(params) is not VehicleParams):
        return None
    xl, ul = x.tolist(), u.tolist()
    # a NaN or an infinity makes the sum non-finite (and so may an overflow: the general path decides)
    if not math.isfinite(sum(xl) + sum(ul)):
        return None
    if wind is None:
        return _twin(params, True)(xl, ul, 0.0, 0.0, 0.0)
    if type(wind) is not np.ndarray or wind.shape != (3,) or wind.dtype is not _F64:
        return None
    wx, wy, wz = wind.tolist()
    if not math.isfinite(wx + wy + wz):
        return None
    return _twin(params, False)(xl, ul, wx, wy, wz)


def dynamics(x, u, params: VehicleParams, *, wind=None, fidelity="quasi-static", u_rate=None,
             alpha_accel=None) -> np.ndarray:
    """Right-hand side ``ẋ = f(x, u)`` of the full 12-state model, shape (..., 12), float64.

    Parameters
    ----------
    x : array (..., 12)
        ``p q r φ θ ψ u v w xE yE zE`` (rad/s, rad, m/s, m).
    u : array (..., 8)
        ``Ω1..Ω4`` signed rotor speeds (rad/s), ``α1..α4`` tilts (rad). Not clipped here.
    params : VehicleParams
    wind : array (..., 3), optional
        Inertial air velocity, m/s; the drag acts on the air-relative velocity.
    fidelity : {"quasi-static", "full"}
        ``"quasi-static"`` (default): the source document's model below, ``Ω̇ = α̇ = 0`` in the moment
        balance (``u_rate`` and ``alpha_accel`` are not used). ``"full"``: adds the motor reaction
        and tilt gyroscopic torques, the tilting assemblies' own inertia and ``J(α)``
        (:func:`tiltquad.fidelity.dynamics_full`, docs/model.md "Full fidelity").
    u_rate : array (..., 8), optional
        ``Ω̇1..Ω̇4`` (rad/s²) and ``α̇1..α̇4`` (rad/s); required by ``"full"``.
    alpha_accel : array (..., 4), optional
        ``α̈1..α̈4`` (rad/s²); required by ``"full"``.

    Notes
    -----
    Translation (eqs. 1–2): ``m (v̇ + ω × v) = F``. Rotation (eq. 6, Euler's equations):
    ``J ω̇ + ω × (J ω) = M``. Kinematics: eq. 16 for the Euler rates, eq. 17 ``ṗ_E = R v``.
    Leading axes of ``x``, ``u`` and ``wind`` broadcast against each other; all must be real
    and finite. One point given as float64 arrays (12,), (8,) and (3,) is evaluated by the scalar
    twin :mod:`tiltquad._scalar` (~4 µs), bitwise equal to this numpy path (~120 µs).

    Raises
    ------
    InputError
        As :func:`body_wrench`; an unknown ``fidelity``; ``"full"`` without the rates.
    """
    if fidelity != "quasi-static":
        from .fidelity import Fidelity, dynamics_full
        if Fidelity(fidelity) is Fidelity.FULL:
            return dynamics_full(x, u, params, u_rate=u_rate, alpha_accel=alpha_accel, wind=wind)
    one = _single(x, u, wind, params)
    if one is not None:
        return np.array(one)
    x, u, wind = _broadcast(x, u, wind, params)
    F, M = _wrench(x, u, wind, params)
    omega, euler, vel = x[..., RATES], x[..., EULER], x[..., VELOCITY]
    p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
    Jx, Jy, Jz = params.Jxx, params.Jyy, params.Jzz
    # Euler's equations, J diagonal: J ω̇ = M - ω × (J ω).
    pdot = (M[..., 0] - q * r * (Jz - Jy)) / Jx
    qdot = (M[..., 1] - p * r * (Jx - Jz)) / Jy
    rdot = (M[..., 2] - p * q * (Jy - Jx)) / Jz
    vdot = F / params.m - _cross(omega, vel)
    eta_dot = euler_rates(euler, omega)
    pos_dot = _matvec(_rotation(euler), vel)
    return np.concatenate([np.stack([pdot, qdot, rdot], -1), eta_dot, vdot, pos_dot], axis=-1)

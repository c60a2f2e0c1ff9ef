"""SymPy twin of :mod:`tiltquad.model`: derivation from vectors, exact Jacobians, LaTeX.

The model is derived here independently of ``model.py``'s code, from the conventions of
DESIGN.md §1: body frame x_B along arm 1, y_B along arm 2, z_B up; inertial z up, gravity
``-g e_z``; ``R = Rz(ψ) Ry(θ) Rx(φ)`` maps body to inertial; rotor i sits at
``r_i = l [cos γi, sin γi, 0]`` (``γi = (i-1) π/2``, exact cosines and sines) with thrust axis
``n_i = [cos γi sin αi, sin γi sin αi, cos αi]`` and signed speed ``Ωi``.

* :func:`symbols`, :func:`terms` and :func:`rhs` give the implemented equations, keyed by the
  source document's equation numbers; :func:`source_printed` transcribes its equations exactly as
  printed, so tests can show where the two agree and where they differ (docs/model.md).
* :func:`dynamics_function` and :func:`jacobian_function` compile the symbolic right-hand side
  and its exact Jacobians to numeric functions (proven equal to :func:`tiltquad.model.dynamics`
  and to its finite differences by ``tests/test_symbolic.py``).
* :func:`hover_linear_model` is the level-hover linearization in closed form.
* :func:`equations` and :func:`hover_linear_model_text` render them as LaTeX or text (defined in
  :mod:`tiltquad.symbolic_render`, reached from here on first use).

Importing this module imports SymPy (about 0.5 s); every derivation runs on first use and is
cached, so nothing heavy happens at import.
"""

from __future__ import annotations

import enum
import functools
import operator
from dataclasses import dataclass

import numpy as np
import sympy as sp

from .compiled.pycode import load_jacobian_code, model_jacobian_from
from .params import VehicleParams
from .state import MODEL_PARAM_NAMES, REDUCED_INDEX, SPIN_SIGNS, warn_deprecated

__all__ = [
    "MODEL_PARAM_NAMES", "Format", "Symbols", "HoverLinearModel",
    "symbols", "terms", "source_printed", "rhs", "jacobians", "dynamics_function",
    "jacobian_function", "full_terms", "rhs_full", "full_dynamics_function", "full_jacobian_code",
    "hover_linear_model",
    "equations", "hover_linear_model_text",  # noqa: F822 (module __getattr__, from symbolic_render)
]

# cos γi and sin γi for γi = 0, π/2, π, 3π/2, exactly.
_COS_GAMMA = (1, 0, -1, 0)
_SIN_GAMMA = (0, 1, 0, -1)

_get_params = operator.attrgetter(*MODEL_PARAM_NAMES)


class Format(str, enum.Enum):
    """Rendering of equations: ``"latex"`` (:func:`sympy.latex`) or ``"text"`` (Unicode pretty print)."""

    LATEX = "latex"
    TEXT = "text"


@dataclass(frozen=True)
class Symbols:
    """The SymPy symbols of the model (all real; parameters positive or nonnegative as in
    :class:`~tiltquad.params.VehicleParams`).

    Attributes
    ----------
    state : tuple of 12 Symbol
        ``p q r φ θ ψ u v w x_E y_E z_E`` (order of :data:`tiltquad.state.STATE_NAMES`).
    state_dot : tuple of 12 Symbol
        Their time derivatives ``ṗ … ż_E`` (left sides of eqs. 1, 6, 16, 17).
    inputs : tuple of 8 Symbol
        ``Ω1..Ω4 α1..α4`` (order of :data:`tiltquad.state.INPUT_NAMES`).
    params : tuple of 12 Symbol
        ``m g l k_p b J_xx J_yy J_zz J_M k_dx k_dy k_dz`` (order of :data:`MODEL_PARAM_NAMES`).
    wind : tuple of 3 Symbol
        Inertial air velocity ``v_wx v_wy v_wz``, m/s.
    rotation : ImmutableMatrix (3, 3)
        Generic entries ``R_11 … R_33`` standing for ``R_B^I`` where eq. 17 is printed with it.
    u_rate : tuple of 8 Symbol
        ``Ω̇1..Ω̇4 α̇1..α̇4``, the input rates of the ``"full"`` fidelity (rad/s², rad/s).
    alpha_accel : tuple of 4 Symbol
        ``α̈1..α̈4``, rad/s² (``"full"`` fidelity).
    JM_t : Symbol
        The tilting assembly's inertia about a diameter through the hub, kg m² (``"full"``).
    """

    state: tuple[sp.Symbol, ...]
    state_dot: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    params: tuple[sp.Symbol, ...]
    wind: tuple[sp.Symbol, ...]
    rotation: sp.ImmutableMatrix
    u_rate: tuple[sp.Symbol, ...] = ()
    alpha_accel: tuple[sp.Symbol, ...] = ()
    JM_t: sp.Symbol | None = None

    @property
    def full_params(self) -> tuple[sp.Symbol, ...]:
        """:attr:`params` then ``JM_t``: the parameters of the ``"full"`` fidelity."""
        return self.params + (self.JM_t,)

    def full_param_values(self, params: VehicleParams) -> dict[sp.Symbol, float]:
        """:meth:`param_values` plus ``JM_t``."""
        return self.param_values(params) | {self.JM_t: params.JM_t}

    def param_values(self, params: VehicleParams) -> dict[sp.Symbol, float]:
        """``{parameter symbol: value}`` for substituting a vehicle into an expression."""
        return dict(zip(self.params, _get_params(params)))


@functools.lru_cache(maxsize=None)
def symbols() -> Symbols:
    """The model's symbols (one shared instance); see :class:`Symbols`."""
    state = sp.symbols("p q r phi theta psi u v w x_E y_E z_E", real=True)
    state_dot = sp.symbols("pdot qdot rdot phidot thetadot psidot udot vdot wdot xdot_E ydot_E zdot_E", real=True)
    inputs = sp.symbols("Omega_1:5", real=True) + sp.symbols("alpha_1:5", real=True)
    m, l, kp, Jxx, Jyy, Jzz = sp.symbols("m l k_p J_xx J_yy J_zz", positive=True)
    g, b, JM, kdx, kdy, kdz = sp.symbols("g b J_M k_dx k_dy k_dz", nonnegative=True)
    wind = sp.symbols("v_wx v_wy v_wz", real=True)
    rotation = sp.ImmutableMatrix(3, 3, sp.symbols("R_11:14 R_21:24 R_31:34", real=True))
    u_rate = sp.symbols("Omegadot_1:5", real=True) + sp.symbols("alphadot_1:5", real=True)
    alpha_accel = sp.symbols("alphaddot_1:5", real=True)
    return Symbols(state=state, state_dot=state_dot, inputs=inputs,
                   params=(m, g, l, kp, b, Jxx, Jyy, Jzz, JM, kdx, kdy, kdz), wind=wind, rotation=rotation,
                   u_rate=u_rate, alpha_accel=alpha_accel, JM_t=sp.Symbol("J_Mt", nonnegative=True))


# ---------------------------------------------------------------------------- building blocks
def rot_x(a):
    """Rotation by angle ``a`` about x (3, 3), SymPy."""
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), -sp.sin(a)], [0, sp.sin(a), sp.cos(a)]])


def rot_y(a):
    """Rotation by angle ``a`` about y (3, 3), SymPy."""
    return sp.Matrix([[sp.cos(a), 0, sp.sin(a)], [0, 1, 0], [-sp.sin(a), 0, sp.cos(a)]])


def rot_z(a):
    """Rotation by angle ``a`` about z (3, 3), SymPy."""
    return sp.Matrix([[sp.cos(a), -sp.sin(a), 0], [sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


@functools.lru_cache(maxsize=None)
def terms() -> dict[str, sp.Expr | sp.ImmutableMatrix]:
    """Every equation of the source document as implemented, derived from vectors, keyed by equation number.

    Returns
    -------
    dict
        * ``"1"``: ``m (v̇ + ω × v)`` (3, 1), N — the right side of eq. 1 (``v̇ = [u̇ v̇ ẇ]``).
        * ``"2"``: the resultant body force ``F_T + F_D + F_G`` (3, 1), N.
        * ``"3"``: thrust ``F_T = Σ kp Ωi² n_i`` (3, 1), N.
        * ``"4"``: drag ``F_D = -diag(kdx, kdy, kdz) (v - Rᵀ v_w)`` (3, 1), N, for the inertial
          wind ``v_w`` (eq. 4 as printed in still air).
        * ``"5"``: gravity ``F_G = Rᵀ [0, 0, -m g]`` (3, 1), N.
        * ``"6"``: left side of Euler's equations ``J ω̇ + ω × (J ω)`` (3, 1), N m.
        * ``"7"``: thrust moment ``M_T = Σ r_i × kp Ωi² n_i`` (3, 1), N m.
        * ``"8"``: gyroscopic moment ``M_G = H + τ = -ω × h``, ``h = Σ JM Ωi n_i`` (3, 1), N m.
        * ``"9-11"``: ``H = [Hx, Hy, Hz] = 0`` (3, 1) for constant ``Ωi`` and ``αi``.
        * ``"12"``, ``"13"``, ``"14"``: the components ``τx``, ``τy``, ``τz`` of ``-ω × h``, N m.
        * ``"15"``: rotor drag moment ``M_F = -b Σ Ωi |Ωi| n_i`` (3, 1), N m.
        * ``"16"``: ``W`` with ``[p, q, r] = W [φ̇, θ̇, ψ̇]`` (3, 3).
        * ``"17"``: inertial velocity ``R v`` (3, 1), m/s.
        * ``"18"``: ``R = Rz(ψ) Ry(θ) Rx(φ)`` (3, 3).

    Left-hand sides of eqs. 1 and 6 use :attr:`Symbols.state_dot`.
    """
    S = symbols()
    p, q, r, phi, theta, psi, u, v, w = S.state[:9]
    Omega, alpha = S.inputs[:4], S.inputs[4:]
    m, g, l, kp, b, Jxx, Jyy, Jzz, JM, kdx, kdy, kdz = S.params
    omega, vel = sp.Matrix([p, q, r]), sp.Matrix([u, v, w])
    vel_dot, omega_dot = sp.Matrix(S.state_dot[6:9]), sp.Matrix(S.state_dot[0:3])
    J = sp.diag(Jxx, Jyy, Jzz)

    R = rot_z(psi) * rot_y(theta) * rot_x(phi)
    axes = [sp.Matrix([c * sp.sin(a), s * sp.sin(a), sp.cos(a)]) for c, s, a in zip(_COS_GAMMA, _SIN_GAMMA, alpha)]
    arms = [l * sp.Matrix([c, s, 0]) for c, s in zip(_COS_GAMMA, _SIN_GAMMA)]

    F_T = sum((kp * Om**2 * ni for Om, ni in zip(Omega, axes)), sp.zeros(3, 1))
    F_D = -sp.diag(kdx, kdy, kdz) * (vel - R.T * sp.Matrix(S.wind))
    F_G = R.T * sp.Matrix([0, 0, -m * g])
    M_T = sum((ri.cross(kp * Om**2 * ni) for ri, Om, ni in zip(arms, Omega, axes)), sp.zeros(3, 1))
    h = sum((JM * Om * ni for Om, ni in zip(Omega, axes)), sp.zeros(3, 1))
    tau = -omega.cross(h)
    H = sp.zeros(3, 1)
    M_F = sum((-b * Om * sp.Abs(Om) * ni for Om, ni in zip(Omega, axes)), sp.zeros(3, 1))
    W = sp.Matrix([[1, 0, -sp.sin(theta)],
                   [0, sp.cos(phi), sp.sin(phi) * sp.cos(theta)],
                   [0, -sp.sin(phi), sp.cos(phi) * sp.cos(theta)]])
    out = {
        "1": m * (vel_dot + omega.cross(vel)),
        "2": F_T + F_D + F_G,
        "3": F_T, "4": F_D, "5": F_G,
        "6": J * omega_dot + omega.cross(J * omega),
        "7": M_T, "8": H + tau, "9-11": H,
        "12": tau[0], "13": tau[1], "14": tau[2],
        "15": M_F, "16": W, "17": R * vel, "18": R,
    }
    return {k: sp.ImmutableMatrix(e) if isinstance(e, sp.MatrixBase) else e for k, e in out.items()}


@functools.lru_cache(maxsize=None)
def source_printed() -> dict[str, sp.Expr | sp.ImmutableMatrix]:
    """The source document's equations exactly as printed, in the same form as :func:`terms`.

    Transcriptions, typos included, so that tests can show each agreement and each
    difference: ``"1"`` (right side), ``"2"`` (= ``"3" + "4" + "5"``), ``"3"``, ``"4"`` (still
    air, as printed), ``"5"`` (its unbalanced ``cos(φ cos(θ)`` read as ``cos φ cos θ``), ``"6"``
    (left side, with the printed signs ``Jxx ṗ - q r (Jzz - Jyy)`` …), ``"7"``, ``"12"``–``"14"``
    (with the printed ``[r - sin αi]`` factors, ``J_Mi = J_M``), ``"15"`` (``Ωi²`` in the x and y
    rows, ``sign(Ωi) Ωi²`` in the z row), ``"16"`` (row 2 printed ``[0, cos φ, cos φ cos θ]``),
    ``"17"`` (``R_B^I v`` with the generic :attr:`Symbols.rotation`, since the printed ``R_B^I`` is
    eq. 18) and ``"18"`` (printed as ``Rx(φ) Ry(θ) Rz(ψ)``). Eqs. 8–11 carry no formula to compare.
    """
    S = symbols()
    p, q, r, phi, theta, psi, u, v, w = S.state[:9]
    pd, qd, rd = S.state_dot[0:3]
    ud, vd, wd = S.state_dot[6:9]
    O1, O2, O3, O4 = Omega = S.inputs[:4]
    a1, a2, a3, a4 = alpha = S.inputs[4:]
    m, g, l, kp, b, Jxx, Jyy, Jzz, JM, kdx, kdy, kdz = S.params
    sin, cos = sp.sin, sp.cos
    gamma = [i * sp.pi / 2 for i in range(4)]

    F_T = sp.Matrix([kp * (sin(a1) * O1**2 - sin(a3) * O3**2),
                     kp * (sin(a2) * O2**2 - sin(a4) * O4**2),
                     kp * sum(cos(ai) * Oi**2 for ai, Oi in zip(alpha, Omega))])
    F_D = sp.Matrix([-kdx * u, -kdy * v, -kdz * w])
    F_G = m * g * sp.Matrix([sin(theta), -sin(phi) * cos(theta), -cos(phi) * cos(theta)])
    tau_x = sum((q * cos(ai) - (r - sin(ai)) * sin(gi) * sin(ai)) * JM * Oi for ai, gi, Oi in zip(alpha, gamma, Omega))
    tau_y = sum((p * cos(ai) + (r - sin(ai)) * cos(gi) * sin(ai)) * JM * Oi for ai, gi, Oi in zip(alpha, gamma, Omega))
    tau_z = sum((p * sin(gi) * sin(ai) - q * cos(gi) * sin(ai)) * JM * Oi for ai, gi, Oi in zip(alpha, gamma, Omega))
    out = {
        "1": m * sp.Matrix([ud - r * v + q * w, vd - p * w + r * u, wd - q * u + p * v]),
        "2": F_T + F_D + F_G,
        "3": F_T, "4": F_D, "5": F_G,
        "6": sp.Matrix([Jxx * pd - q * r * (Jzz - Jyy),
                        Jyy * qd - p * r * (Jxx - Jzz),
                        Jzz * rd - p * q * (Jyy - Jxx)]),
        "7": sp.Matrix([l * kp * (cos(a2) * O2**2 - cos(a4) * O4**2),
                        l * kp * (-cos(a1) * O1**2 + cos(a3) * O3**2),
                        0]),
        "12": tau_x, "13": tau_y, "14": tau_z,
        "15": sp.Matrix([b * (-O1**2 * sin(a1) + O3**2 * sin(a3)),
                         b * (O2**2 * sin(a2) - O4**2 * sin(a4)),
                         b * sum(-sp.sign(Oi) * cos(ai) * Oi**2 for ai, Oi in zip(alpha, Omega))]),
        "16": sp.Matrix([[1, 0, -sin(theta)],
                         [0, cos(phi), cos(phi) * cos(theta)],
                         [0, -sin(phi), cos(theta) * cos(phi)]]),
        "17": S.rotation * sp.Matrix([u, v, w]),
        "18": rot_x(phi) * rot_y(theta) * rot_z(psi),
    }
    return {k: sp.ImmutableMatrix(e) if isinstance(e, sp.MatrixBase) else e for k, e in out.items()}


def _solve_linear(residual, unknowns) -> sp.Matrix:
    """Solve ``residual = 0``, linear in ``unknowns``, for them."""
    A, rhs_ = sp.linear_eq_to_matrix(list(residual), list(unknowns))
    return A.LUsolve(rhs_)


@functools.lru_cache(maxsize=None)
def rhs() -> sp.ImmutableMatrix:
    """The right-hand side ``ẋ = f(x, u, params, wind)`` of the full model, shape (12, 1).

    Eqs. 1–2, ``m (v̇ + ω × v) = F_T + F_D + F_G``, solved for ``v̇``; eq. 6 with
    ``M_B = M_T + M_G + M_F`` (eqs. 7, 8, 15) solved for ``ω̇``; eq. 16 solved for the Euler rates (``W`` inverted, singular at cos θ = 0); eq. 17.
    Rows in the order of :data:`tiltquad.state.STATE_NAMES`.
    """
    S = symbols()
    T = terms()
    omega_dot = _solve_linear(T["6"] - (T["7"] + T["8"] + T["15"]), S.state_dot[0:3])
    euler_dot = T["16"].inv().applyfunc(sp.simplify) * sp.Matrix(S.state[0:3])
    vel_dot = _solve_linear(T["1"] - T["2"], S.state_dot[6:9])
    return sp.ImmutableMatrix(sp.Matrix.vstack(omega_dot, euler_dot, vel_dot, T["17"]))


@functools.lru_cache(maxsize=None)
def jacobians() -> tuple[sp.ImmutableMatrix, sp.ImmutableMatrix]:
    """Exact Jacobians ``A = ∂f/∂x`` (12, 12) and ``B = ∂f/∂u`` (12, 8) of :func:`rhs`.

    ``∂(Ω |Ω|)/∂Ω`` is written ``2 |Ω|`` (SymPy's ``|Ω| + Ω sign Ω``, equal for real Ω), so the
    Jacobians hold no ``sign`` and are continuous through ``Ω = 0``.
    """
    S = symbols()
    f = rhs()
    no_sign = {sp.sign(Om): sp.Abs(Om) / Om for Om in S.inputs[:4]}  # Ω · |Ω|/Ω cancels to |Ω|
    return (sp.ImmutableMatrix(f.jacobian(S.state)),
            sp.ImmutableMatrix(f.jacobian(S.inputs).xreplace(no_sign)))


# ---------------------------------------------------------------------------- "full" fidelity
def _about_axis(t, a) -> sp.Matrix:
    """Rotation by angle ``a`` about the unit axis ``t`` (3, 1), Rodrigues' formula."""
    K = sp.Matrix([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return sp.eye(3) + sp.sin(a) * K + (1 - sp.cos(a)) * K * K


@functools.lru_cache(maxsize=None)
def full_terms() -> dict[str, sp.ImmutableMatrix]:
    """The ``"full"`` fidelity derived from the angular momentum about the CG (docs/model.md,
    "Full fidelity: rotor and tilt reaction torques").

    Bodies: the airframe; four tilting assemblies i (rotor and tilt link as one rigid body, its
    centre of mass on the tilt hinge at the hub ``r_i``, inertia ``J_a = diag(JM_t, JM_t, JM)``
    in its own frame, spin axis its z), turned from the body by ``R_i(αi)`` about the tilt axis
    ``t_i = e_z × [cos γi, sin γi, 0] = [-sin γi, cos γi, 0]`` (so ``n_i = R_i e_z``); and the
    four rotors spinning at ``Ωi`` about ``n_i`` relative to their assembly (axisymmetric). ``J``
    is the whole vehicle's inertia at ``α = 0``; the hubs, hence the CG, do not move with ``α``.

    Returns
    -------
    dict
        * ``"tilt_axes"``: the four ``t_i`` side by side (3, 4).
        * ``"axes"``: ``n_i = R_i(αi) e_z`` side by side (3, 4).
        * ``"J_alpha"``: ``J(α) = J + Σ (R_i J_a R_iᵀ - J_a)`` (3, 3), kg m².
        * ``"H"``: total angular momentum about the CG in body axes (3, 1), kg m²/s:
          ``J(α) ω + Σ R_i J_a R_iᵀ t_i α̇i + Σ JM Ωi n_i``.
        * ``"H_dot"``: its body-frame time derivative by the chain rule in ``ω, Ω, α, α̇``
          (3, 1), with ``ω̇`` as :attr:`Symbols.state_dot` ``[0:3]``.
        * ``"M_ext"``: the external moment about the CG, ``M_T + M_F`` (eqs. 7, 15) (3, 1), N m.
        * ``"balance"``: ``H_dot + ω × H - M_ext`` (3, 1), zero on the motion.
    """
    S = symbols()
    T = terms()
    p, q, r = S.state[:3]
    Omega, alpha = sp.Matrix(S.inputs[:4]), sp.Matrix(S.inputs[4:])
    Omega_dot, alpha_dot = sp.Matrix(S.u_rate[:4]), sp.Matrix(S.u_rate[4:])
    alpha_ddot = sp.Matrix(S.alpha_accel)
    Jxx, Jyy, Jzz, JM = S.params[5:9]
    omega, omega_dot = sp.Matrix([p, q, r]), sp.Matrix(S.state_dot[0:3])
    J, Ja = sp.diag(Jxx, Jyy, Jzz), sp.diag(S.JM_t, S.JM_t, JM)
    ez = sp.Matrix([0, 0, 1])
    tilt = [sp.Matrix([-s, c, 0]) for c, s in zip(_COS_GAMMA, _SIN_GAMMA)]
    rots = [_about_axis(t, a) for t, a in zip(tilt, alpha)]
    axes = [Ri * ez for Ri in rots]
    Ja_body = [(Ri * Ja * Ri.T).applyfunc(sp.trigsimp) for Ri in rots]
    J_alpha = J + sum((Jai - Ja for Jai in Ja_body), sp.zeros(3, 3))
    H = (J_alpha * omega + sum((Jai * t * ad for Jai, t, ad in zip(Ja_body, tilt, alpha_dot)), sp.zeros(3, 1))
         + sum((JM * Om * ni for Om, ni in zip(Omega, axes)), sp.zeros(3, 1)))
    H_dot = (H.jacobian(omega) * omega_dot + H.jacobian(Omega) * Omega_dot
             + H.jacobian(alpha) * alpha_dot + H.jacobian(alpha_dot) * alpha_ddot)
    M_ext = T["7"] + T["15"]
    out = {"tilt_axes": sp.Matrix.hstack(*tilt), "axes": sp.Matrix.hstack(*axes), "J_alpha": J_alpha,
           "H": H, "H_dot": H_dot, "M_ext": M_ext, "balance": H_dot + omega.cross(H) - M_ext}
    return {k: sp.ImmutableMatrix(e) for k, e in out.items()}


@functools.lru_cache(maxsize=None)
def rhs_full() -> sp.ImmutableMatrix:
    """The right-hand side of the ``"full"`` fidelity, shape (12, 1), in the symbols of
    :attr:`Symbols.state`, ``inputs``, ``u_rate``, ``alpha_accel``, ``full_params`` and ``wind``.

    As :func:`rhs` except the body rates: ``"balance"`` of :func:`full_terms` solved for ``ω̇``
    (linear in it, with the matrix ``J(α)``). The translation and the kinematics are unchanged
    (the CG does not move with the tilts).
    """
    S = symbols()
    omega_dot = _solve_linear(full_terms()["balance"], S.state_dot[0:3])
    return sp.ImmutableMatrix(sp.Matrix.vstack(omega_dot, rhs()[3:, :]))


@functools.lru_cache(maxsize=None)
def full_dynamics_function():
    """Compile :func:`rhs_full` to numpy (``sympy.lambdify``, ``cse=True``).

    Returns
    -------
    callable
        ``f(x, u, params, wind=None, *, u_rate, alpha_accel) -> xdot``: ``x`` (..., 12), ``u``
        (..., 8), ``u_rate`` (..., 8) = ``Ω̇1..4`` (rad/s²), ``α̇1..4`` (rad/s), ``alpha_accel``
        (..., 4) rad/s², ``wind`` (..., 3) m/s; returns (..., 12). Equal to
        ``tiltquad.model.dynamics(..., fidelity="full")`` to rounding.
    """
    S = symbols()
    f = sp.lambdify((S.state, S.inputs, S.u_rate, S.alpha_accel, S.full_params, S.wind), list(rhs_full()),
                    modules="numpy", cse=True)

    def dynamics(x, u, params: VehicleParams, wind=None, *, u_rate, alpha_accel) -> np.ndarray:
        x, u = _as_last(x, 12, "x"), _as_last(u, 8, "u")
        ur, aa = _as_last(u_rate, 8, "u_rate"), _as_last(alpha_accel, 4, "alpha_accel")
        wind = np.zeros(3) if wind is None else _as_last(wind, 3, "wind")
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], ur.shape[:-1], aa.shape[:-1], wind.shape[:-1])
        rows = f(*(np.moveaxis(a, -1, 0) for a in (x, u, ur, aa)), _get_params(params) + (params.JM_t,),
                 np.moveaxis(wind, -1, 0))
        out = np.empty(shape + (12,))
        for i, row in enumerate(rows):
            out[..., i] = row
        return out

    return dynamics


def _as_last(a, n: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.shape[-1:] != (n,):
        raise ValueError(f"{name} must have shape (..., {n}), got {a.shape}")
    return a


@functools.lru_cache(maxsize=None)
def dynamics_function():
    """Compile :func:`rhs` to numpy (``sympy.lambdify``, ``cse=True``).

    Returns
    -------
    callable
        ``f(x, u, params, wind=None) -> xdot``: ``x`` (..., 12), ``u`` (..., 8), ``params`` a
        :class:`~tiltquad.params.VehicleParams`, ``wind`` (..., 3) inertial air velocity in m/s
        (default still air); leading axes broadcast; returns (..., 12) float64. Equal to
        :func:`tiltquad.model.dynamics` to rounding.
    """
    S = symbols()
    f = sp.lambdify((S.state, S.inputs, S.params, S.wind), list(rhs()), modules="numpy", cse=True)

    def dynamics(x, u, params: VehicleParams, wind=None) -> np.ndarray:
        x, u = _as_last(x, 12, "x"), _as_last(u, 8, "u")
        wind = np.zeros(3) if wind is None else _as_last(wind, 3, "wind")
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], wind.shape[:-1])
        rows = f(np.moveaxis(x, -1, 0), np.moveaxis(u, -1, 0), _get_params(params), np.moveaxis(wind, -1, 0))
        out = np.empty(shape + (12,))
        for i, row in enumerate(rows):
            out[..., i] = row
        return out

    return dynamics


def jacobian_code(f, x, u, args=()) -> tuple[str, list[int]]:
    """Differentiate ``f(x, u, *args)`` exactly and print the Jacobians as Python source.

    The non-zero entries of ``∂f/∂x`` and ``∂f/∂u`` (row-major ``A``, then ``B``) are printed by
    ``sympy.lambdify(modules="math", cse=True)``: one function ``_lambdifygenerated(x, u, *args)``
    of plain floats returning them as a flat list. Returns ``(source, index)`` with ``index`` the
    flat positions of those entries.

    Parameters
    ----------
    f : sympy Matrix (n, 1), or a pair ``(A, B)`` of already differentiated matrices
    x, u : sequences of n and m symbols
    args : sequence of symbol groups passed after ``x`` and ``u``
    """
    import inspect

    if isinstance(f, tuple):
        A, B = f
    else:
        f = sp.Matrix(f)
        A, B = f.jacobian(list(x)), f.jacobian(list(u))
    entries = list(A) + list(B)
    index = [k for k, e in enumerate(entries) if e != 0]
    g = sp.lambdify((list(x), list(u), *args), [entries[k] for k in index], modules="math", cse=True)
    return inspect.getsource(g), index


def compile_jacobians(f, x, u, args=()):
    """:func:`jacobian_code` compiled: ``jac(x, u, *args) -> (A (n, n), B (n, m))``, float64, each
    argument a flat sequence. Any system goes this way (a test's hand-built linear one too)."""
    source, index = jacobian_code(f, x, u, args)
    return load_jacobian_code(source, index, len(x), len(u))


def model_jacobian_code() -> tuple[str, list[int]]:
    """:func:`jacobian_code` of the model (:func:`jacobians`), arguments ``(x, u, params, wind)``."""
    S = symbols()
    return jacobian_code(jacobians(), S.state, S.inputs, (S.params, S.wind))


def full_jacobian_code() -> tuple[str, list[int]]:
    """:func:`jacobian_code` of :func:`rhs_full`: ``∂f/∂x`` (12, 12) and ``∂f/∂w`` (12, 20) with
    ``w = [u, u_rate, alpha_accel]``; arguments ``(x, w, full_params, wind)`` (cached on disk as
    :func:`tiltquad._generated.full_model_jacobian`; ``2 |Ω|`` for ``∂(Ω |Ω|)/∂Ω`` as in
    :func:`jacobians`)."""
    S = symbols()
    f, w = rhs_full(), list(S.inputs) + list(S.u_rate) + list(S.alpha_accel)
    no_sign = {sp.sign(Om): sp.Abs(Om) / Om for Om in S.inputs[:4]}
    return jacobian_code((f.jacobian(S.state), f.jacobian(w).xreplace(no_sign)), S.state, w, (S.full_params, S.wind))


@functools.lru_cache(maxsize=None)
def jacobian_function():
    """The exact Jacobians of the model at one point, compiled in memory (the same function, cached
    on disk so a new process needs no SymPy, is :func:`tiltquad._generated.model_jacobian`).

    Returns
    -------
    callable
        ``jac(x, u, params, wind=None) -> (A, B)`` with ``x`` (12,), ``u`` (8,), ``wind`` (3,)
        or None; ``A`` (12, 12) and ``B`` (12, 8) float64, the exact ``∂f/∂x`` and ``∂f/∂u``
        of :func:`tiltquad.model.dynamics` at that point.
    """
    source, index = model_jacobian_code()
    return model_jacobian_from(source, index)


@dataclass(frozen=True)
class HoverLinearModel:
    """Closed-form linearization of the level hover, in terms of the parameter symbols.

    The operating point: at rest (``x0 = 0``), still air, no tilt, rotor speeds
    ``Ωi = ±Ω_h`` with the spins of :data:`tiltquad.state.SPIN_SIGNS` (+, −, +, −),
    ``Ω_h = sqrt(m g / (4 kp))``.

    Attributes
    ----------
    Omega_hover : Expr
        ``Ω_h``, rad/s.
    x0 : ImmutableMatrix (12, 1)
        Full state at the operating point.
    u0 : ImmutableMatrix (8, 1)
        Input at the operating point.
    A, B : ImmutableMatrix (12, 12), (12, 8)
        ``∂f/∂x`` and ``∂f/∂u`` there, full state order (:data:`tiltquad.state.STATE_NAMES`).
    A_reduced, B_reduced : ImmutableMatrix (10, 10), (10, 8)
        The same for the reduced state of eq. 19 (:data:`tiltquad.state.REDUCED_STATE_NAMES`): the
        rows and columns of ``r`` and ``ψ`` removed.
    """

    Omega_hover: sp.Expr
    x0: sp.ImmutableMatrix
    u0: sp.ImmutableMatrix
    A: sp.ImmutableMatrix
    B: sp.ImmutableMatrix
    A_reduced: sp.ImmutableMatrix
    B_reduced: sp.ImmutableMatrix

    @property
    def A_seed(self) -> sp.ImmutableMatrix:
        """Deprecated name of :attr:`A_reduced`."""
        warn_deprecated("HoverLinearModel.A_seed is deprecated; use A_reduced")
        return self.A_reduced

    @property
    def B_seed(self) -> sp.ImmutableMatrix:
        """Deprecated name of :attr:`B_reduced`."""
        warn_deprecated("HoverLinearModel.B_seed is deprecated; use B_reduced")
        return self.B_reduced


@functools.lru_cache(maxsize=None)
def hover_linear_model() -> HoverLinearModel:
    """The level-hover linearization, simplified (see :class:`HoverLinearModel`)."""
    S = symbols()
    m, g, kp = S.params[0], S.params[1], S.params[3]
    Om_h = sp.sqrt(m * g / (4 * kp))
    x0 = sp.zeros(12, 1)
    u0 = sp.Matrix([int(s) * Om_h for s in SPIN_SIGNS] + [0] * 4)
    point = dict(zip(S.state + S.inputs + S.wind, list(x0) + list(u0) + [0] * 3))
    A, B = (J.xreplace(point).applyfunc(sp.simplify) for J in jacobians())
    red = list(REDUCED_INDEX)
    return HoverLinearModel(Omega_hover=Om_h, x0=sp.ImmutableMatrix(x0), u0=sp.ImmutableMatrix(u0),
                            A=sp.ImmutableMatrix(A), B=sp.ImmutableMatrix(B),
                            A_reduced=sp.ImmutableMatrix(A[red, red]), B_reduced=sp.ImmutableMatrix(B[red, :]))


# ---------------------------------------------------------------------------- rendering
_RENDERING = ("equations", "hover_linear_model_text")


def __getattr__(name: str):
    """:func:`equations` and :func:`hover_linear_model_text` live in :mod:`tiltquad.symbolic_render`
    (which imports this module); they are loaded from there on first access."""
    if name in _RENDERING:
        from . import symbolic_render

        return getattr(symbolic_render, name)
    if name == "seed_printed":  # renamed: "the seed" is the source document (issue 11)
        warn_deprecated("tiltquad.symbolic.seed_printed is deprecated; use source_printed")
        return source_printed
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

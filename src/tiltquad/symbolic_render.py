"""Rendering of :mod:`tiltquad.symbolic`'s equations as LaTeX or Unicode text.

:func:`equations` gives the source document's equations 1–18 as implemented, :func:`hover_linear_model_text`
the level-hover linearization; both are also reachable as ``tiltquad.symbolic.equations`` and
``tiltquad.symbolic.hover_linear_model_text``. Importing this module imports SymPy.
"""

from __future__ import annotations

import functools

import sympy as sp

from .symbolic import Format, hover_linear_model, rhs, rot_x, rot_y, rot_z, symbols, terms

__all__ = ["equations", "hover_linear_model_text"]


@functools.lru_cache(maxsize=None)
def _display_symbols() -> dict[str, sp.Symbol]:
    """Names of the vectors and scalars that appear only on the left of displayed equations."""
    names = "F_B F_T_B F_D_B F_G_B M_T_B M_G_B M_F_B H_x H_y H_z tau_x tau_y tau_z u_r v_r w_r"
    return {s.name: s for s in sp.symbols(names)} | {"R": sp.MatrixSymbol("R", 3, 3)}


def _latex_names() -> dict[sp.Symbol, str]:
    """LaTeX spellings that SymPy's subscript rules would not produce."""
    S = symbols()
    D = _display_symbols()
    kd = dict(zip(S.params[9:], (r"k_{d_x}", r"k_{d_y}", r"k_{d_z}")))
    wind = dict(zip(S.wind, (r"v_{w,x}", r"v_{w,y}", r"v_{w,z}")))
    forces = {D[n]: n[0] + "_{" + n[2:] + "}" for n in ("F_T_B", "F_D_B", "F_G_B", "M_T_B", "M_G_B", "M_F_B")}
    return kd | wind | forces | {D["R"]: r"{R^{I}_{B}}"}


def _render(chains, fmt: Format) -> str:
    if fmt is Format.LATEX:
        names = _latex_names()
        return r",\qquad ".join(sp.latex(e, symbol_names=names) for e in chains)
    return "\n\n".join(sp.pretty(e, use_unicode=True, wrap_line=False) for e in chains)


@functools.lru_cache(maxsize=None)
def _equation_objects() -> tuple[tuple[str, str, tuple[sp.Basic, ...]], ...]:
    S = symbols()
    T = terms()
    D = _display_symbols()
    f = rhs()
    m, g = S.params[:2]
    kdx, kdy, kdz = S.params[9:]
    Eq, Mat = functools.partial(sp.Eq, evaluate=False), sp.ImmutableMatrix
    RBI = D["R"]
    p, q, r, phi, theta, psi = S.state[0:6]
    omega, vel, v_rel = Mat(S.state[0:3]), Mat(S.state[6:9]), Mat([D["u_r"], D["v_r"], D["w_r"]])
    F_sum = D["F_T_B"] + D["F_D_B"] + D["F_G_B"]
    M_sum = D["M_T_B"] + D["M_G_B"] + D["M_F_B"]
    tau = Mat([D["tau_x"], D["tau_y"], D["tau_z"]])
    H = Mat([D["H_x"], D["H_y"], D["H_z"]])
    return (
        ("1", "Newton's second law in the body frame", (Eq(D["F_B"], T["1"]),)),
        ("2", "Resultant force: thrust, drag and weight", (Eq(T["1"], F_sum),)),
        ("3", "Thrust, sum of kp Omega_i^2 n_i", (Eq(D["F_T_B"], T["3"]),)),
        ("4", "Linear drag on the air-relative velocity",
         (Eq(D["F_D_B"], Mat([-kdx * v_rel[0], -kdy * v_rel[1], -kdz * v_rel[2]])),
          Eq(v_rel, sp.MatAdd(vel, -sp.MatMul(RBI.T, Mat(S.wind))), evaluate=False))),
        ("5", "Weight in the body frame",
         (Eq(D["F_G_B"], sp.MatMul(RBI.T, Mat([0, 0, -m * g]))), Eq(D["F_G_B"], T["5"]))),
        ("6", "Euler's equations of rotation",
         (Eq(T["6"].applyfunc(lambda e: sp.collect(e, [q * r, p * r, p * q])), M_sum),)),
        ("7", "Moment of the thrusts, sum of r_i x kp Omega_i^2 n_i", (Eq(D["M_T_B"], T["7"]),)),
        ("8", "Gyroscopic moment", (Eq(D["M_G_B"], sp.MatAdd(H, tau, evaluate=False)),)),
        ("9-11", "Moment of changing rotor momentum (constant Omega_i, alpha_i)",
         tuple(Eq(Hi, 0) for Hi in H)),
        ("12", "Gyroscopic moment about x_B (-omega x h)", (Eq(D["tau_x"], sp.factor_terms(T["12"])),)),
        ("13", "Gyroscopic moment about y_B (-omega x h)", (Eq(D["tau_y"], sp.factor_terms(T["13"])),)),
        ("14", "Gyroscopic moment about z_B (-omega x h)", (Eq(D["tau_z"], sp.factor_terms(T["14"])),)),
        ("15", "Rotor drag moment, -b sum of Omega_i |Omega_i| n_i", (Eq(D["M_F_B"], T["15"]),)),
        ("16", "Euler-angle kinematics",
         (Eq(omega, sp.MatMul(T["16"], Mat(S.state_dot[3:6]), evaluate=False)), Eq(Mat(S.state_dot[3:6]), f[3:6, :]))),
        ("17", "Inertial position kinematics", (Eq(Mat(S.state_dot[9:12]), sp.MatMul(RBI, vel)),)),
        ("18", "Body-to-inertial rotation, Z-Y-X Euler angles",
         (Eq(RBI, sp.MatMul(rot_z(psi), rot_y(theta), rot_x(phi), evaluate=False)), Eq(RBI, T["18"]))),
    )


def equations(fmt: Format | str = Format.LATEX) -> list[tuple[str, str, str]]:
    """The source document's equations 1–18 as implemented, rendered for display.

    Parameters
    ----------
    fmt : {"latex", "text"}
        LaTeX (``sympy.latex``) or Unicode text (``sympy.pretty``).

    Returns
    -------
    list of (label, title, rendered)
        One entry per equation of the source document, labelled like it: ``"1"`` … ``"8"``, ``"9-11"``,
        ``"12"`` … ``"18"``. An entry with several relations (e.g. eq. 16 and its solution for the
        Euler rates) joins them with ``,\\qquad`` (LaTeX) or blank lines (text).
    """
    fmt = Format(fmt)
    return [(label, title, _render(chains, fmt)) for label, title, chains in _equation_objects()]


def hover_linear_model_text(fmt: Format | str = Format.LATEX) -> str:
    """:func:`hover_linear_model` rendered: ``Ω_h``, then ``A``, ``B`` (full state) and
    ``A_reduced``, ``B_reduced`` (reduced state of eq. 19), as LaTeX or Unicode text (see :func:`equations`)."""
    fmt = Format(fmt)
    H = hover_linear_model()
    names = sp.symbols("A B A_reduced B_reduced")
    chains = [sp.Eq(sp.Symbol("Omega_h"), H.Omega_hover)]
    chains += [sp.Eq(n, M, evaluate=False) for n, M in zip(names, (H.A, H.B, H.A_reduced, H.B_reduced))]
    return _render(chains, fmt)

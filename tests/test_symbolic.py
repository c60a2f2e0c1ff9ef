"""The SymPy twin (tiltquad.symbolic) against the numeric model and against the source document as printed."""

import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

import tiltquad as tq
from tiltquad import symbolic
from tiltquad.state import REDUCED_INDEX, SPIN_SIGNS

EXPECTED_LABELS = ["1", "2", "3", "4", "5", "6", "7", "8", "9-11",
                   "12", "13", "14", "15", "16", "17", "18"]


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def S():
    return symbolic.symbols()


@pytest.fixture(scope="module")
def T():
    return symbolic.terms()


@pytest.fixture(scope="module")
def printed():
    return symbolic.source_printed()


@pytest.fixture(scope="module")
def f_sym():
    return symbolic.dynamics_function()


@pytest.fixture(scope="module")
def jac():
    return symbolic.jacobian_function()


@pytest.fixture(scope="module")
def P_default():
    return tq.VehicleParams.default()


@pytest.fixture(scope="module")
def P_distinct():
    """Every model parameter different, so a swapped parameter cannot go unnoticed
    (the default has Jxx = Jyy and kdx = kdy = kdz)."""
    return tq.VehicleParams.default().replace(
        m=0.73, g=9.79, l=0.19, kp=7.9e-6, b=1.9e-7, Jxx=0.0071, Jyy=0.0083, Jzz=0.0121,
        JM=4.1e-5, kdx=0.21, kdy=0.27, kdz=0.33)


def random_points(rng, n):
    """States, inputs (random spin signs) and winds spread over the flight envelope."""
    x = np.empty((n, 12))
    x[:, 0:3] = rng.normal(scale=3.0, size=(n, 3))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4] = rng.uniform(-1.4, 1.4, n)  # away from the Euler singularity cos θ = 0
    x[:, 5] = rng.uniform(-np.pi, np.pi, n)
    x[:, 6:9] = rng.normal(scale=5.0, size=(n, 3))
    x[:, 9:12] = rng.normal(scale=10.0, size=(n, 3))
    Omega = rng.uniform(0.0, 838.0, (n, 4)) * rng.choice([-1.0, 1.0], (n, 4))
    u = np.concatenate([Omega, rng.uniform(-np.pi / 2, np.pi / 2, (n, 4))], axis=1)
    wind = rng.normal(scale=5.0, size=(n, 3))
    return x, u, wind


def hover_point(P):
    return np.zeros(12), np.concatenate([P.hover_speed * np.array(SPIN_SIGNS), np.zeros(4)])


def column_scale(a):
    """Largest magnitude of each column (last axis) of ``a`` over its rows, 1 where all are 0."""
    scale = np.max(np.abs(a), axis=0)
    return np.where(scale > 0, scale, 1.0)


def is_zero(M):
    return sp.Matrix(M).applyfunc(sp.simplify) == sp.zeros(*sp.Matrix(M).shape)


# ---------------------------------------------------------------------------- symbolic == numeric
@pytest.mark.parametrize("params", ["P_default", "P_distinct"])
def test_rhs_equals_model_dynamics(f_sym, params, request):
    P = request.getfixturevalue(params)
    rng = np.random.default_rng(20240611)
    x, u, wind = random_points(rng, 2000)
    for w in (wind, None):
        expected = tq.dynamics(x, u, P, wind=w)
        got = f_sym(x, u, P, w)
        assert got.shape == (2000, 12) and got.dtype == np.float64
        # A component that cancels to ~0 keeps an absolute rounding error of order eps times
        # its summands, which are of the size of that component over the sample: atol is
        # 1e-12 of that size (applied by scaling each component to it).
        scale = column_scale(expected)
        np.testing.assert_allclose(got / scale, expected / scale, rtol=1e-12, atol=1e-12)


def test_dynamics_function_broadcasts(f_sym, P_distinct):
    rng = np.random.default_rng(7)
    x, u, wind = random_points(rng, 6)
    got = f_sym(x.reshape(2, 3, 12), u[0], P_distinct, wind[:3])
    np.testing.assert_allclose(got, tq.dynamics(x.reshape(2, 3, 12), u[0], P_distinct, wind=wind[:3]),
                               rtol=1e-12, atol=1e-12)
    assert f_sym(x[0], u[0], P_distinct).shape == (12,)
    with pytest.raises(ValueError):
        f_sym(x[:, :10], u, P_distinct)


# ---------------------------------------------------------------------------- implemented vs printed
def still_air(e, S):
    return e.xreplace(dict.fromkeys(S.wind, 0))


@pytest.mark.parametrize("eq", ["1", "2", "3", "5", "7"])
def test_printed_equation_holds(eq, T, printed, S):
    assert is_zero(still_air(T[eq], S) - printed[eq])


def test_eq4_drag_is_printed_in_still_air(T, printed, S):
    assert is_zero(still_air(T["4"], S) - printed["4"])
    assert not is_zero(T["4"] - printed["4"])  # the wind extension


def test_eq15_rotor_drag_holds_for_the_source_spins(T, printed, S):
    """Eq. 15 as printed assumes Ω1, Ω3 ≥ 0 and Ω2, Ω4 ≤ 0 in its x and y rows."""
    w = sp.symbols("w_1:5", positive=True)
    spins = {Om: s * wi for Om, s, wi in zip(S.inputs[:4], (1, -1, 1, -1), w)}
    assert is_zero((T["15"] - printed["15"]).xreplace(spins))
    reversed_spins = {Om: -v for Om, v in spins.items()}
    assert not is_zero((T["15"] - printed["15"]).xreplace(reversed_spins))


def test_eq17_holds_with_the_rotation_of_eq18(T, printed, S):
    implemented_R = dict(zip(S.rotation, T["18"]))
    assert is_zero(T["17"] - printed["17"].xreplace(implemented_R))


def test_eq6_printed_signs_of_the_gyroscopic_coupling_are_wrong(T, printed, S):
    p, q, r = S.state[0:3]
    m, g, l, kp, b, Jxx, Jyy, Jzz = S.params[:8]
    diff = sp.Matrix(printed["6"] - T["6"]).applyfunc(sp.expand)
    expected = sp.Matrix([-2 * q * r * (Jzz - Jyy), -2 * p * r * (Jxx - Jzz), -2 * p * q * (Jyy - Jxx)])
    assert diff != sp.zeros(3, 1)
    assert is_zero(diff - expected)


def test_eqs12_to_14_printed_differ_from_minus_omega_cross_h(T, printed, S):
    p, q, r = S.state[0:3]
    Omega, alpha = S.inputs[:4], S.inputs[4:]
    JM = S.params[8]
    cg, sg = (1, 0, -1, 0), (0, 1, 0, -1)
    terms = list(zip(Omega, alpha, cg, sg))
    # The printed "[r - sin αi]" adds sin²αi terms (not even a moment) and flips the sign
    # of the remaining gyroscopic terms of τx and τy; τz is printed with the opposite sign.
    expected = {
        "12": sum(JM * Om * (2 * q * sp.cos(a) - 2 * r * s * sp.sin(a) + s * sp.sin(a)**2) for Om, a, c, s in terms),
        "13": sum(JM * Om * (2 * r * c * sp.sin(a) - c * sp.sin(a)**2) for Om, a, c, s in terms),
        "14": -2 * T["14"],
    }
    for eq, diff_expected in expected.items():
        diff = sp.simplify(printed[eq] - T[eq])
        assert diff != 0
        assert sp.simplify(diff - diff_expected) == 0, (eq, diff)


def test_eq16_printed_row_two_has_cos_phi_for_sin_phi(T, printed, S):
    phi, theta = S.state[3:5]
    diff = sp.Matrix(printed["16"] - T["16"])
    expected = sp.zeros(3, 3)
    expected[1, 2] = (sp.cos(phi) - sp.sin(phi)) * sp.cos(theta)
    assert diff != sp.zeros(3, 3)
    assert is_zero(diff - expected)


def test_eq18_printed_factor_order_is_reversed(T, printed, S):
    phi, theta, psi = S.state[3:6]
    assert not is_zero(printed["18"] - T["18"])
    # Rx(φ) Ry(θ) Rz(ψ) is the inverse of Rz(-ψ) Ry(-θ) Rx(-φ): the implemented R with the angles negated.
    negated = {phi: -phi, theta: -theta, psi: -psi}
    assert is_zero(printed["18"] - T["18"].xreplace(negated).T)
    # Eq. 5 follows from the Z-Y-X rotation, not from eq. 18 as printed.
    m, g = S.params[:2]
    assert not is_zero(printed["18"].T * sp.Matrix([0, 0, -m * g]) - printed["5"])


def test_eqs9_to_11_and_8(T):
    assert T["9-11"] == sp.zeros(3, 1)
    assert T["8"] == sp.ImmutableMatrix([T["12"], T["13"], T["14"]])


# ---------------------------------------------------------------------------- exact Jacobians
def central_difference_best(P, x, u, wind, A, B):
    """Central differences of tiltquad.model.dynamics over a step sweep, the best step per entry."""
    z = np.concatenate([x, u])
    exact = np.concatenate([A, B], axis=1)
    best = np.full_like(exact, np.inf)
    fd_best = np.zeros_like(exact)
    for h0 in (1e-3, 1e-4, 1e-5, 1e-6):
        h = h0 * (1.0 + np.abs(z))
        Z = np.concatenate([z + np.diag(h), z - np.diag(h)])
        F = tq.dynamics(Z[:, :12], Z[:, 12:], P, wind=wind)
        fd = ((F[:20] - F[20:]) / (2 * h[:, None])).T
        better = np.abs(fd - exact) < best
        best[better] = np.abs(fd - exact)[better]
        fd_best[better] = fd[better]
    return fd_best, exact


def test_jacobian_equals_finite_differences(jac, P_distinct, P_default):
    rng = np.random.default_rng(99)
    xs, us, winds = random_points(rng, 4)
    cases = [(P_distinct, xs[i], us[i], winds[i]) for i in range(4)]
    cases.append((P_distinct, xs[0], us[0], None))
    cases.append((P_default, *hover_point(P_default), None))
    for P, x, u, wind in cases:
        A, B = jac(x, u, P, wind)
        assert A.shape == (12, 12) and B.shape == (12, 8)
        fd, exact = central_difference_best(P, x, u, wind, A, B)
        # Entries that are zero or tiny next to their column are dominated by the rounding
        # of the differences: an absolute floor of 1e-8 of the column's size.
        scale = column_scale(exact)
        np.testing.assert_allclose(fd / scale, exact / scale, rtol=1e-6, atol=1e-8)


def test_jacobian_wind_none_is_still_air(jac, P_distinct):
    rng = np.random.default_rng(3)
    x, u, _ = random_points(rng, 1)
    for a, b in zip(jac(x[0], u[0], P_distinct), jac(x[0], u[0], P_distinct, np.zeros(3))):
        np.testing.assert_array_equal(a, b)


def test_rotor_drag_derivative_is_two_abs_omega(S, jac, P_distinct):
    _, B = symbolic.jacobians()
    assert not B.has(sp.sign) and not B.has(sp.DiracDelta)
    b, Jzz = S.params[4], S.params[7]
    Om1, a1 = S.inputs[0], S.inputs[4]
    drag_part = B[2, 0].xreplace({S.params[8]: 0})  # ∂ṙ/∂Ω1 without the gyroscopic part
    assert sp.simplify(drag_part - (-2 * b * sp.Abs(Om1) * sp.cos(a1) / Jzz)) == 0
    # At rest with a stopped rotor its column of B is exactly zero (thrust 2 kp Ω, drag 2 b |Ω|).
    u = np.array([0.0, -400.0, 410.0, -420.0, 0.1, -0.2, 0.3, 0.0])
    A_num, B_num = jac(np.zeros(12), u, P_distinct)
    assert np.all(np.isfinite(A_num)) and np.all(np.isfinite(B_num))
    np.testing.assert_array_equal(B_num[:, 0], 0.0)


# ---------------------------------------------------------------------------- hover in closed form
def test_hover_is_an_equilibrium(S):
    H = symbolic.hover_linear_model()
    point = dict(zip(S.state + S.inputs + S.wind, list(H.x0) + list(H.u0) + [0, 0, 0]))
    assert is_zero(symbolic.rhs().xreplace(point))


def test_hover_linear_model_equals_numeric_jacobian(S, jac, P_default):
    H = symbolic.hover_linear_model()
    values = S.param_values(P_default)
    A_num, B_num = jac(*hover_point(P_default), P_default)
    A_sym = np.array(H.A.xreplace(values).evalf(17), dtype=float)
    B_sym = np.array(H.B.xreplace(values).evalf(17), dtype=float)
    np.testing.assert_allclose(A_sym, A_num, rtol=1e-12, atol=0)
    np.testing.assert_allclose(B_sym, B_num, rtol=1e-12, atol=0)
    red = list(REDUCED_INDEX)
    assert H.A_reduced == H.A[red, red] and H.A_reduced.shape == (10, 10)
    assert H.B_reduced == H.B[red, :] and H.B_reduced.shape == (10, 8)
    assert float(H.Omega_hover.xreplace(values)) == pytest.approx(P_default.hover_speed, rel=1e-15)


def test_seed_names_are_deprecated_aliases():
    # "the seed" was the source document's old name (issue 11): the old names still answer, with a warning
    H = symbolic.hover_linear_model()
    with pytest.warns(DeprecationWarning, match="use A_reduced"):
        assert H.A_seed is H.A_reduced
    with pytest.warns(DeprecationWarning, match="use B_reduced"):
        assert H.B_seed is H.B_reduced
    with pytest.warns(DeprecationWarning, match="use source_printed"):
        assert symbolic.seed_printed is symbolic.source_printed


# ---------------------------------------------------------------------------- rendering
@pytest.mark.parametrize("fmt", ["latex", "text"])
def test_equations_cover_the_source_document(fmt):
    eqs = symbolic.equations(fmt)
    assert [label for label, _, _ in eqs] == EXPECTED_LABELS
    assert all(title and rendered.strip() for _, title, rendered in eqs)


def test_equations_latex_spelling():
    eqs = {label: text for label, _, text in symbolic.equations("latex")}
    assert r"\Omega_{1}" in eqs["3"] and r"\alpha_{1}" in eqs["3"] and "k_{p}" in eqs["3"]
    assert r"k_{d_x}" in eqs["4"] and r"\phi" in eqs["5"] and r"\theta" in eqs["5"]
    assert "J_{xx}" in eqs["6"] and "J_{M}" in eqs["12"] and r"\psi" in eqs["18"]
    assert r"\dot{x}_{E}" in eqs["17"]
    for text in eqs.values():
        assert text.count("{") == text.count("}")
        assert text.count(r"\left") == text.count(r"\right")


def test_hover_text_and_format_choice():
    assert r"\Omega_{h}" in symbolic.hover_linear_model_text("latex")
    assert "Ωₕ" in symbolic.hover_linear_model_text("text")
    with pytest.raises(ValueError):
        symbolic.equations("html")


def test_importing_tiltquad_does_not_import_sympy():
    code = "import sys, tiltquad; sys.exit('sympy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0

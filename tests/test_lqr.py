"""LQR family: closed forms, Riccati residuals, stability, validation, yaw loop, controller."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal

import tiltquad as tq
from tiltquad.control.base import Controller, Setpoint
from tiltquad.control.lqr import (
    DEFAULT_INTEGRAL_TIME, DEFAULT_MAX_DEVIATION, SPEED_HEADROOM_FRACTION, LQRController, LQRDesign,
    default_input_deviation, design_default, lqr, yaw_direction,
)
from tiltquad.errors import InputError
from tiltquad.state import REDUCED_INDEX, STATE_NAMES

P = tq.VehicleParams.default()
OP = tq.hover(P)
POS = ("xE", "yE", "zE")
DEG = math.pi / 180


@pytest.fixture(scope="module")
def lin_reduced():
    return tq.linearize(P, OP, states="reduced")


@pytest.fixture(scope="module")
def lin_full():
    return tq.linearize(P, OP, states="full")


def scalar_model(a=0.0, b=1.0) -> tq.LinearModel:
    return tq.LinearModel(A=[[a]], B=[[b]], C=[[1.0]], D=[[0.0]], state_names=("x",), input_names=("u",),
                          output_names=("x",), x0=[0.0], u0=[0.0], states="full")


def riccati_residual(d: LQRDesign) -> float:
    A, B, Q, R, S = d.A, d.B, d.Q, d.R, d.S
    if d.dt is None:
        res = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + Q
        scale = max(np.linalg.norm(Q), np.linalg.norm(A.T @ S), 1.0)
    else:
        res = A.T @ S @ A - S - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A) + Q
        scale = max(np.linalg.norm(Q), np.linalg.norm(S), 1.0)
    return float(np.linalg.norm(res) / scale)


def independent_design_model(lin, integral, dt):
    """Augmented (and discretized) design model, rebuilt here with scipy.signal."""
    n, m = lin.B.shape
    C = np.zeros((len(integral), n))
    for k, s in enumerate(integral):
        C[k, lin.state_names.index(s)] = 1.0
    if dt is None:
        A = np.block([[lin.A, np.zeros((n, len(integral)))], [C, np.zeros((len(integral),) * 2)]])
        return A, np.vstack([lin.B, np.zeros((len(integral), m))])
    Ad, Bd, *_ = scipy.signal.cont2discrete((lin.A, lin.B, np.eye(n), np.zeros((n, m))), dt, method="zoh")
    A = np.block([[Ad, np.zeros((n, len(integral)))], [dt * C, np.eye(len(integral))]])
    return A, np.vstack([Bd, np.zeros((len(integral), m))])


CASES = {
    "hover reduced": dict(states="reduced"),
    "hover full": dict(states="full"),
    "LQI reduced on position": dict(states="reduced", integral=POS),
    "LQI full on position": dict(states="full", integral=POS),
    "discrete reduced 100 Hz": dict(states="reduced", dt=0.01),
    "discrete LQI full 100 Hz": dict(states="full", integral=POS, dt=0.01),
}


@pytest.fixture(scope="module")
def designs(lin_reduced, lin_full):
    lins = {"reduced": lin_reduced, "full": lin_full}
    out = {}
    for name, kw in CASES.items():
        kw = dict(kw)
        lin = lins[kw.pop("states")]
        out[name] = (lin, kw, lqr(lin, params=P, **kw))
    return out


# ------------------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("q, r", [(1.0, 1.0), (4.0, 0.25), (1e3, 2e-2)])
def test_scalar_integrator_closed_form(q, r):
    d = lqr(scalar_model(), Q=[[q]], R=[[r]])
    assert d.K[0, 0] == pytest.approx(math.sqrt(q / r), rel=1e-12)
    assert d.S[0, 0] == pytest.approx(math.sqrt(q * r), rel=1e-12)
    assert d.poles[0] == pytest.approx(-math.sqrt(q / r), rel=1e-12)
    assert d.dt is None and d.state_names == ("x",) and d.integral == ()


@pytest.mark.parametrize("dt", [0.5, 0.01, 1e-3])
def test_scalar_integrator_discrete_closed_form(dt):
    # x_{k+1} = x_k + dt u_k: the DARE s = s - s² b² / (r + b² s) + q gives s² b² = q (r + b² s).
    q, r, b = 2.0, 0.5, dt
    s = q / 2 + math.sqrt(q**2 / 4 + q * r / b**2)
    k = b * s / (r + b**2 * s)
    d = lqr(scalar_model(), Q=[[q]], R=[[r]], dt=dt)
    assert d.S[0, 0] == pytest.approx(s, rel=1e-10)
    assert d.K[0, 0] == pytest.approx(k, rel=1e-10)
    assert d.S[0, 0] == pytest.approx(sla.solve_discrete_are([[1.0]], [[dt]], [[q]], [[r]])[0, 0], rel=1e-10)
    assert d.poles[0] == pytest.approx(1 - dt * k, rel=1e-10)
    assert d.A[0, 0] == 1.0 and d.B[0, 0] == pytest.approx(dt, rel=1e-14)


def test_scalar_lqi_is_the_double_integrator_closed_form():
    # ẋ = u, ż = x: a double integrator (position z, velocity x); K = [sqrt(qv/r + 2 sqrt(qp/r)), sqrt(qp/r)].
    qv, qp, r = 3.0, 5.0, 0.7
    d = lqr(scalar_model(), Q=np.diag([qv, qp]), R=[[r]], integral=("x",))
    assert d.state_names == ("x", "int_x")
    np.testing.assert_allclose(d.K[0], [math.sqrt(qv / r + 2 * math.sqrt(qp / r)), math.sqrt(qp / r)], rtol=1e-12)


def test_discrete_gain_tends_to_continuous_gain(lin_reduced):
    """Same Q, R per sample: the discrete gain converges to the continuous one at first order in dt."""
    Kc = lqr(lin_reduced, params=P).K
    err = [np.abs(lqr(lin_reduced, params=P, dt=dt).K - Kc).max() / np.abs(Kc).max() for dt in (1e-3, 1e-4)]
    assert err[1] < 5e-3
    assert 0.07 < err[1] / err[0] < 0.14


# ------------------------------------------------------------------------------ Riccati, poles
@pytest.mark.parametrize("case", list(CASES))
def test_riccati_residual(designs, case):
    _, _, d = designs[case]
    assert riccati_residual(d) < 1e-9
    np.testing.assert_array_equal(d.S, d.S.T)
    assert np.linalg.eigvalsh(d.S).min() > 0.0


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_poles_stable_and_independent(designs, case):
    lin, kw, d = designs[case]
    A, B = independent_design_model(lin, kw.get("integral", ()), kw.get("dt"))
    np.testing.assert_allclose(d.A, A, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(d.B, B, rtol=1e-10, atol=1e-14)
    poles = np.linalg.eigvals(A - B @ d.K)
    if d.dt is None:
        assert poles.real.max() < 0.0
    else:
        assert np.abs(poles).max() < 1.0
    # Same multiset of eigenvalues (each of ours has a partner in the independent set).
    for p in d.poles:
        assert np.abs(poles - p).min() < 1e-6 * max(1.0, abs(p))
    assert len(d.poles) == len(d.state_names)


def test_default_hover_reduced_design_is_well_damped(designs):
    _, _, d = designs["hover reduced"]
    cp = d.continuous_poles()
    zeta = -cp.real / np.abs(cp)
    assert zeta.min() > 0.8                         # well damped
    assert -1.5 < d.slowest_pole.real < -0.8          # settles a 1 m error in ~4 s
    assert np.abs(cp).max() < 1 / P.tau_down          # below the motor bandwidth
    assert 19.0 < np.abs(cp).max() < 19.6             # the module docstring's "~19 rad/s" (it said 22)
    assert d.slowest_pole == d.poles[0] and d.poles[0].real == d.poles.real.max()


def test_discrete_poles_match_continuous_at_fast_sampling(designs):
    pc = designs["hover reduced"][2].poles
    pd = designs["discrete reduced 100 Hz"][2].continuous_poles()
    for p in pc:
        assert np.abs(pd - p).min() < 0.02 * abs(p)


def test_linear_closed_loop_decays(designs):
    for case in ("hover reduced", "hover full", "LQI reduced on position"):
        _, _, d = designs[case]
        Phi = sla.expm((d.A - d.B @ d.K) * 8.0)
        assert np.linalg.norm(Phi, 2) < 0.05, case
    _, _, d = designs["discrete reduced 100 Hz"]
    Phi = np.linalg.matrix_power(d.A - d.B @ d.K, 800)
    assert np.linalg.norm(Phi, 2) < 0.05


# ------------------------------------------------------------------------------ Bryson defaults
def test_bryson_defaults(lin_reduced):
    d = lqr(lin_reduced, params=P, integral=("zE",))
    q = np.diag(d.Q)
    for i, s in enumerate(lin_reduced.state_names):
        assert q[i] == pytest.approx(1 / DEFAULT_MAX_DEVIATION[s] ** 2, rel=1e-15)
    assert q[-1] == pytest.approx(1 / (DEFAULT_MAX_DEVIATION["zE"] * DEFAULT_INTEGRAL_TIME) ** 2, rel=1e-15)
    np.testing.assert_array_equal(d.Q, np.diag(q))
    head = min(P.omega_max - P.hover_speed, P.hover_speed)
    u_dev = default_input_deviation(OP.u, omega_max=P.omega_max, alpha_max=P.alpha_max)
    np.testing.assert_allclose(u_dev[:4], SPEED_HEADROOM_FRACTION * head, rtol=1e-12)
    np.testing.assert_allclose(u_dev[4:], 20 * DEG, rtol=1e-15)
    np.testing.assert_allclose(np.diag(d.R), 1 / u_dev**2, rtol=1e-12)
    assert d.max_deviation["int_zE"] == pytest.approx(DEFAULT_MAX_DEVIATION["zE"] * DEFAULT_INTEGRAL_TIME)


def test_max_deviation_overrides(lin_reduced):
    d = lqr(lin_reduced, params=P, integral=("xE",), max_deviation={"xE": 2.0, "alpha1": 0.1, "psi": 0.5})
    i = lin_reduced.state_names.index("xE")
    assert d.Q[i, i] == pytest.approx(1 / 4.0)
    assert d.Q[-1, -1] == pytest.approx(1 / (2.0 * DEFAULT_INTEGRAL_TIME) ** 2)   # follows xE
    assert d.R[4, 4] == pytest.approx(100.0)
    assert d.max_deviation["psi"] == 0.5                                        # for the yaw loop
    d2 = lqr(lin_reduced, params=P, integral=("xE",), max_deviation={"int_xE": 0.3})
    assert d2.Q[-1, -1] == pytest.approx(1 / 0.09)


def test_explicit_R_sets_the_recorded_input_deviations(lin_reduced):
    R = np.diag([1e-3] * 4 + [4.0] * 4)
    d = lqr(lin_reduced, R=R)
    np.testing.assert_allclose([d.max_deviation[n] for n in tq.INPUT_NAMES], 1 / np.sqrt(np.diag(R)))


def test_design_is_frozen_and_read_only(designs):
    _, _, d = designs["hover reduced"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.K = None
    for name in ("K", "S", "poles", "A", "B", "Q", "R", "x0", "u0"):
        with pytest.raises(ValueError):
            getattr(d, name)[0] = 1.0
    with pytest.raises(TypeError):
        d.max_deviation["xE"] = 1.0
    js = d.to_dict()
    assert js["state_names"] == list(d.state_names) and len(js["poles"]) == 10


def test_design_default_matches_lqr(lin_full):
    a = design_default(P, OP, states="full", integral=POS, dt=0.01)
    b = lqr(lin_full, integral=POS, dt=0.01, params=P)
    np.testing.assert_array_equal(a.K, b.K)
    assert a.states is tq.Layout.FULL and a.state_names[-3:] == ("int_xE", "int_yE", "int_zE")


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("kw, match", [
    (dict(Q=np.eye(9)), r"Q has shape \(9, 9\), expected \(10, 10\)"),
    (dict(Q=np.eye(10), integral=("xE",)), r"Q has shape \(10, 10\), expected \(11, 11\)"),
    (dict(R=np.eye(7)), r"R has shape \(7, 7\), expected \(8, 8\)"),
    (dict(Q=np.eye(10) + np.triu(np.ones((10, 10)), 1)), "Q is not symmetric"),
    (dict(Q=np.diag([1.0] * 9 + [-1.0])), "Q is not positive semidefinite"),
    (dict(Q=np.full((10, 10), np.nan)), "Q has non-finite entries"),
    (dict(Q="eye"), "Q must be a real"),
    (dict(R=np.diag([1.0] * 7 + [0.0])), "R is not positive definite"),
    (dict(R=np.diag([1.0] * 7 + [-2.0])), "R is not positive definite"),
    (dict(R=np.eye(8) + 0.1 * np.tril(np.ones((8, 8)), -1)), "R is not symmetric"),
    (dict(dt=0.0), r"dt=0\.0"),
    (dict(dt=-0.01), r"dt=-0\.01"),
    (dict(dt=math.nan), r"dt=nan"),
    (dict(dt=math.inf), r"dt=inf"),
    (dict(dt="0.01"), r"dt='0\.01'"),
    (dict(dt=True), r"dt=True"),
    (dict(dt=1000.0), r"dt=1000\.0: the sample time must be from 1e-06 to 100 s"),
    (dict(dt=1e-300), r"dt=1e-300: the sample time must be from"),
    (dict(integral=("xE", "psi")), r"integral: 'psi' is not a state of this model"),
    (dict(integral=("xE", "xE")), r"integral: 'xE' is named twice"),
    (dict(integral=("bogus",)), r"'bogus' is not a state"),
    (dict(max_deviation={"bogus": 1.0}), r"max_deviation: unknown name 'bogus'"),
    (dict(max_deviation={"xE": 0.0}), r"max_deviation\['xE'\] = 0\.0"),
    (dict(max_deviation={"xE": -1}), r"max_deviation\['xE'\] = -1"),
    (dict(max_deviation={"xE": 1e-300}), r"max_deviation\['xE'\] = 1e-300: must be a number from 1e-09 to 1e\+09"),
    (dict(max_deviation={"phi": 1e300}), r"max_deviation\['phi'\] = 1e\+300: must be a number from"),
    (dict(Q=np.eye(10), max_deviation={"xE": 1.0}), r"max_deviation\['xE'\] has no effect: Q is given"),
    (dict(R=np.eye(8), max_deviation={"Omega1": 1.0}), r"max_deviation\['Omega1'\] has no effect: R is given"),
])
def test_bad_arguments_raise(lin_reduced, kw, match):
    with pytest.raises(InputError, match=match) as info:
        lqr(lin_reduced, **kw)
    assert "\n" not in str(info.value)


def test_small_or_spread_definite_weights_are_accepted(lin_reduced):
    """R = 1e-11 I and diag(1e7, 1e-3, ...) are positive definite: they were refused (the test was
    relative to max(1, |R|)). Both solve the Riccati equation (relative residual; python-control's
    own solution of the cheap-control case has 4.7e-6) with a stable loop; the well-scaled one
    gives python-control's gains."""
    import control

    A, B = lin_reduced.A, lin_reduced.B
    for R, tol in ((1e-11 * np.eye(8), 2e-6), (np.diag([1e7] + [1e-3] * 7), 1e-11)):
        d = lqr(lin_reduced, R=R, params=P)
        S = d.S
        res = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + d.Q
        assert np.abs(res).max() < tol * np.abs(d.Q).max()
        assert np.linalg.eigvals(A - B @ d.K).real.max() < -0.5
    K, _, _ = control.lqr(A, B, d.Q, R)
    np.testing.assert_allclose(d.K, K, rtol=1e-8, atol=1e-10 * np.abs(K).max())


def test_not_stabilizable_raises():
    # ẋ = x with no input authority: no stabilizing solution.
    with pytest.raises(InputError, match="stabiliz"):
        lqr(scalar_model(a=1.0, b=0.0), Q=[[1.0]], R=[[1.0]])
    with pytest.raises(InputError, match="stabiliz"):
        lqr(scalar_model(a=1.0, b=0.0), Q=[[1.0]], R=[[1.0]], dt=0.1)


def test_hand_made_model_needs_explicit_weights():
    with pytest.raises(InputError, match="no default maximum deviation for 'x'"):
        lqr(scalar_model(), R=[[1.0]])
    d = lqr(scalar_model(), max_deviation={"x": 0.5, "u": 2.0})
    assert d.K[0, 0] == pytest.approx(4.0)   # sqrt(q/r) = u_max / x_max


def test_not_a_linear_model():
    with pytest.raises(InputError, match="LinearModel"):
        lqr(np.eye(3))


# ------------------------------------------------------------------------------ yaw direction
def test_yaw_direction_at_hover(lin_full):
    B = lin_full.B
    d = yaw_direction(B)
    B_red = B[list(REDUCED_INDEX)]
    assert np.abs(B_red @ d).max() <= 1e-12 * np.abs(B_red).max() * np.abs(d).max()
    assert B[STATE_NAMES.index("r")] @ d == pytest.approx(1.0, rel=1e-12)
    expected = -(P.Jzz / (8 * P.b * P.hover_speed)) * np.array([1, 1, 1, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(d, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
    # Scaling the inputs does not change it here: the tilts cannot move r at hover.
    np.testing.assert_allclose(yaw_direction(B, input_scale=np.arange(1.0, 9.0)), expected,
                               rtol=1e-9, atol=1e-12 * np.abs(expected).max())


def test_yaw_direction_without_drag_torque_says_why_in_one_line():
    """b = 0: nothing yaws the vehicle at hover; the message names the likely cause and where to
    look (it advised a full design, which fails there too: r is uncontrollable)."""
    P0 = P.replace(b=0.0)
    B = tq.linearize(P0, tq.hover(P0), states="full").B
    with pytest.raises(InputError) as e:
        yaw_direction(B)
    msg = str(e.value)
    assert "b = 0" in msg and "analyze --states full" in msg and "\n" not in msg


def test_yaw_direction_at_tilted_hover():
    op = tq.trim(P, attitude=(0.0, 10 * DEG, 0.0))
    B = tq.linearize(P, op, states="full").B
    d = yaw_direction(B)
    B_red = B[list(REDUCED_INDEX)]
    assert np.abs(B_red @ d).max() <= 1e-12 * np.abs(B_red).max() * np.abs(d).max()
    assert B[STATE_NAMES.index("r")] @ d == pytest.approx(1.0, rel=1e-12)


def test_yaw_direction_impossible_without_drag_torque():
    P0 = P.replace(b=0.0)
    B = tq.linearize(P0, tq.hover(P0), states="full").B
    with pytest.raises(InputError, match="yaw"):
        yaw_direction(B)


# ------------------------------------------------------------------------------ controller
def test_controller_protocol(designs):
    c = LQRController(designs["LQI reduced on position"][2], P)
    assert isinstance(c, Controller)
    assert c.state_names == ("int_xE", "int_yE", "int_zE")
    np.testing.assert_array_equal(c.initial_state(), np.zeros(3))
    assert LQRController(designs["hover reduced"][2], P).state_names == ()


@pytest.mark.parametrize("case", list(CASES))
def test_command_at_reference_is_feedforward(designs, case):
    d = designs[case][2]
    c = LQRController(d, P)
    x_ref = np.array(OP.x)
    x_ref[9:12] = (1.0, -2.0, 3.0)
    x_ref[5] = 2.5
    ref = Setpoint(x=x_ref, u=OP.u)
    u, z = c(0.0, x_ref, c.initial_state(), ref, d.dt or 0.01)
    np.testing.assert_array_equal(u, ref.u)
    np.testing.assert_array_equal(z, c.initial_state())


def test_yaw_error_commands_along_yaw_direction_only(designs):
    d = designs["hover reduced"][2]
    c = LQRController(d, P)
    ref = Setpoint(x=OP.x, u=OP.u)
    x = np.array(OP.x)
    x[5], x[2] = 0.02, -0.01
    u, _ = c(0.0, x, c.initial_state(), ref, 0.01)
    du = u - ref.u
    v = -(c.yaw_gains[0] * x[2] + c.yaw_gains[1] * x[5])
    np.testing.assert_allclose(du, v * c.yaw_direction, rtol=1e-12, atol=1e-15)
    # A positive yaw error asks for a negative yaw acceleration: d < 0, so all signed speeds rise.
    assert v < 0 and np.all(du[:4] > 0) and np.abs(du[4:]).max() < 1e-12 * np.abs(du).max()
    # ... and it does not disturb the reduced states' derivatives to first order.
    B_full = tq.linearize(P, OP, states="full").B
    assert np.abs(B_full[list(REDUCED_INDEX)] @ du).max() < 1e-12 * np.abs(B_full).max() * np.abs(du).max()


def test_yaw_loop_is_stable_and_gains_override(designs, lin_full):
    for case in ("hover reduced", "discrete reduced 100 Hz"):
        d = designs[case][2]
        c = LQRController(d, P)
        A = lin_full.A[np.ix_([2, 5], [2, 5])] - np.outer([1.0, 0.0], c.yaw_gains)
        if d.dt is None:
            assert np.linalg.eigvals(A).real.max() < 0
        else:
            M = np.zeros((3, 3))
            M[:2, :2], M[0, 2] = lin_full.A[np.ix_([2, 5], [2, 5])], 1.0
            Ad = sla.expm(M * d.dt)
            Acl = Ad[:2, :2] - np.outer(Ad[:2, 2], c.yaw_gains)
            assert np.abs(np.linalg.eigvals(Acl)).max() < 1
    c = LQRController(designs["hover reduced"][2], P, yaw_gains=(1.0, 2.0))
    np.testing.assert_array_equal(c.yaw_gains, [1.0, 2.0])
    with pytest.raises(InputError, match="reduced"):
        LQRController(designs["hover full"][2], P, yaw_gains=(1.0, 2.0))
    with pytest.raises(InputError, match="yaw_gains"):
        LQRController(designs["hover reduced"][2], P, yaw_gains=(1.0,))
    assert LQRController(designs["hover full"][2], P).yaw_direction is None


def test_full_design_law(designs):
    d = designs["hover full"][2]
    c = LQRController(d, P)
    rng = np.random.default_rng(4)
    x = OP.x + 0.01 * rng.standard_normal(12)
    ref = Setpoint(x=OP.x, u=OP.u)
    u, _ = c(0.0, x, np.zeros(0), ref, 0.01)
    np.testing.assert_allclose(u, OP.u - d.K @ (x - OP.x), rtol=1e-13, atol=1e-10)


def test_angle_errors_are_wrapped(designs):
    d = designs["hover full"][2]
    c = LQRController(d, P)
    x_ref = np.array(OP.x)
    x_ref[5] = math.pi - 0.01
    ref = Setpoint(x=x_ref, u=OP.u)
    x = np.array(OP.x)
    x[5] = -math.pi + 0.01                    # 0.02 rad past the reference, not -2π + 0.02
    u, _ = c(0.0, x, np.zeros(0), ref, 0.01)
    e = np.zeros(12)
    e[5] = 0.02
    np.testing.assert_allclose(u, OP.u - d.K @ e, rtol=1e-9, atol=1e-9)


def test_integrators_and_batch(designs):
    d = designs["LQI full on position"][2]
    c = LQRController(d, P)
    rng = np.random.default_rng(0)
    X = OP.x + 0.05 * rng.standard_normal((5, 12))
    Z = 0.1 * rng.standard_normal((5, 3))
    ref = Setpoint(x=OP.x, u=OP.u)
    U, Zn = c(0.0, X, Z, ref, 0.02)
    for k in range(5):
        u, zn = c(0.0, X[k], Z[k], ref, 0.02)
        np.testing.assert_allclose(U[k], u, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(Zn[k], zn, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(zn, Z[k] + 0.02 * (X[k, 9:12] - OP.x[9:12]), rtol=1e-14)
        e = X[k] - OP.x
        np.testing.assert_allclose(u, OP.u - d.K @ np.concatenate([e, Z[k]]), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("case", ["discrete reduced 100 Hz", "discrete LQI full 100 Hz"])
def test_discrete_controller_closed_loop_equals_design(designs, case):
    """Run the controller on the ZOH-discretized linear plant: the sampled closed loop is exactly
    the design's ``A - B K`` (including the integrators' update)."""
    lin, _, d = designs[case]
    c = LQRController(d, P)
    n = len(lin.state_names)
    Ad, Bd = d.A[:n, :n], d.B[:n]
    rng = np.random.default_rng(1)
    dx = 0.01 * rng.standard_normal(n)
    xi = np.concatenate([dx, np.zeros(len(d.integral))])
    z = c.initial_state()
    ref = Setpoint(x=OP.x, u=OP.u)
    Acl = d.A - d.B @ d.K
    for _ in range(200):
        x_full = np.array(OP.x)
        x_full[[STATE_NAMES.index(s) for s in lin.state_names]] += dx
        u, z = c(0.0, x_full, z, ref, d.dt)
        dx = Ad @ dx + Bd @ (u - OP.u)
        xi = Acl @ xi
        np.testing.assert_allclose(np.concatenate([dx, z]), xi, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(xi) < 0.5 * 0.01 * math.sqrt(n)


def test_controller_rejects_bad_calls(designs):
    c = LQRController(designs["discrete reduced 100 Hz"][2], P)
    ref = Setpoint(x=OP.x, u=OP.u)
    with pytest.raises(InputError, match="differs from the discrete design's dt=0.01"):
        c(0.0, OP.x, np.zeros(0), ref, 0.02)
    with pytest.raises(InputError, match="12 numbers"):
        c(0.0, OP.x[:10], np.zeros(0), ref, 0.01)
    c2 = LQRController(designs["LQI reduced on position"][2], P)
    with pytest.raises(InputError, match="z must have 3 entries"):
        c2(0.0, OP.x, np.zeros(2), ref, 0.01)
    with pytest.raises(InputError, match="LinearModel|named states"):
        LQRController(lqr(scalar_model(), Q=[[1.0]], R=[[1.0]]), P)


def test_reduced_design_regulates_yaw_on_the_linear_full_model(designs, lin_full):
    """Reduced-state LQR + yaw loop on the 12-state linear model: every state decays, including r and ψ."""
    d = designs["hover reduced"][2]
    c = LQRController(d, P)
    # The combined law u = u0 - K_full δx is linear: read its gain column by column.
    ref = Setpoint(x=OP.x, u=OP.u)
    K_full = np.empty((8, 12))
    for j in range(12):
        x = np.array(OP.x)
        x[j] += 1e-3
        K_full[:, j] = -(c(0.0, x, np.zeros(0), ref, 0.01)[0] - OP.u) / 1e-3
    Acl = lin_full.A - lin_full.B @ K_full
    assert np.linalg.eigvals(Acl).real.max() < -0.5
    assert np.linalg.norm(sla.expm(Acl * 8.0), 2) < 0.05


def test_a_given_input_deviation_needs_no_default_headroom():
    """At a stopped rotor the default Ω deviation has no headroom to come from; one the caller
    gives (--max-deviation Omega1=...) was still refused with the advice to give it."""
    from tiltquad.control.weights import default_input_deviation

    u0 = np.array([0.0, -400.0, 400.0, -400.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="no actuator headroom for a default weight on Omega1"):
        default_input_deviation(u0, omega_max=838.0, alpha_max=1.0)
    dev = default_input_deviation(u0, omega_max=838.0, alpha_max=1.0, given=("Omega1",))
    assert dev[1] == pytest.approx(0.125 * 400.0) and dev[4] == pytest.approx(np.radians(20.0))

"""Linearization of the "full" fidelity with its actuator states (issue 13): exact Jacobians vs
central differences of the closed-form model, the trim residual, the DC elimination of the
actuators, the actuators' own poles, names and exports."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import fidelity as fd
from tiltquad._generated import full_model_jacobian
from tiltquad.linearize import ACTUATOR_STATE_NAMES, COMMAND_NAMES
from tiltquad.state import MODEL_PARAM_NAMES
from tiltquad.trim import RESIDUAL_TOL

from test_linearize import POINTS, assert_jacobian_matches_fd

P = tq.VehicleParams.default()
DEG = math.pi / 180
SECOND = dict(servo="second-order")


def smooth_actuators(params, tau=0.02):
    """Realistic second-order actuators with one motor time constant (the rates are smooth)."""
    return tq.Actuators.realistic(params, **SECOND).replace(tau_up=tau, tau_down=tau)


def augmented_rhs(params, act):
    """``ż(z, c)`` of the 24-state model from the closed-form full model (fidelity.dynamics_full)
    and the simulator's actuator law (Actuators.rates): independent of linearize's chain rule."""
    def f(z, c):
        cmd, _ = act.saturate_command(c)
        r = np.array(act.rates(z[12:].tolist(), cmd))
        body = fd.dynamics_full(z[:12], z[12:20], params, u_rate=r[:8], alpha_accel=r[8:])
        return np.concatenate([body, r])
    return f


@pytest.mark.parametrize("name", list(POINTS))
def test_full_jacobians_match_finite_differences_of_the_closed_form(name):
    op = tq.trim(P, **POINTS[name])
    act = smooth_actuators(P)
    lin = tq.linearize(P, op, states="full", fidelity="full", actuators=act)
    f = augmented_rhs(P, act)
    z0 = np.concatenate([op.x, op.u, np.zeros(4)])
    np.testing.assert_array_equal(lin.x0, z0)
    np.testing.assert_array_equal(lin.u0, op.u)
    assert_jacobian_matches_fd(lin.A, lambda z: f(z, op.u), z0.copy())
    assert_jacobian_matches_fd(lin.B, lambda c: f(z0, c), op.u.copy())


def test_generated_full_jacobian_matches_finite_differences_off_trim():
    """The 12 x 20 Jacobian of the twin where every rate is non-zero (spinning, tilting, accelerating),
    against central differences of fidelity.dynamics_full, for two assembly inertias."""
    rng = np.random.default_rng(4)
    for Q in (P, P.replace(JM_t=3 * P.JM, JM=2e-4)):
        pv = [getattr(Q, k) for k in MODEL_PARAM_NAMES] + [Q.JM_t]
        for _ in range(2):
            x = rng.normal(size=12) * np.r_[[2.0] * 3, [0.4] * 3, [3.0] * 3, [5.0] * 3]
            w = np.concatenate([rng.uniform(200, 800, 4) * [1, -1, 1, -1], rng.uniform(-1, 1, 4),
                                rng.normal(size=4) * 3e4, rng.normal(size=4) * 10.0, rng.normal(size=4) * 300.0])
            wind = rng.normal(size=3)
            A, B = full_model_jacobian()(x.tolist(), w.tolist(), pv, wind.tolist())

            def g(x, w):
                return fd.dynamics_full(x, w[:8], Q, u_rate=w[8:16], alpha_accel=w[16:], wind=wind)
            assert_jacobian_matches_fd(A, lambda xx: g(xx, w), x.copy())
            assert_jacobian_matches_fd(B, lambda ww: g(x, ww), w.copy())


@pytest.mark.parametrize("name", list(POINTS))
def test_trim_of_the_full_model_is_todays_trim_at_constant_inputs(name):
    """At z0 = [x0, u0, 0] with the command u0, the 24-state full model is at rest but for the
    position rates = v_I (the residual in the metadata, recomputed here), and its body rates equal
    today's model's."""
    op = tq.trim(P, **POINTS[name])
    act = tq.Actuators.realistic(P, **SECOND)
    lin = tq.linearize(P, op, states="full", fidelity="full")
    zdot = augmented_rhs(P, act)(lin.x0, op.u)
    required = np.zeros(24)
    required[9:12] = op.velocity
    residual = np.abs(zdot - required).max()
    assert residual <= RESIDUAL_TOL and lin.metadata["residual"] == residual
    np.testing.assert_allclose(zdot[:12], tq.dynamics(op.x, op.u, P), rtol=0, atol=1e-12)
    assert np.all(zdot[12:] == 0.0)


def dc_eliminated(lin, n_body):
    """Body model with the actuator states eliminated at DC: ȧ = 0 solved for a (generic solve)."""
    A11, A12 = lin.A[:n_body, :n_body], lin.A[:n_body, n_body:]
    A21, A22 = lin.A[n_body:, :n_body], lin.A[n_body:, n_body:]
    B1, B2 = lin.B[:n_body], lin.B[n_body:]
    assert np.all(A21 == 0.0)  # the actuators do not see the body
    return A11, B1 - A12 @ np.linalg.solve(A22, B2)


@pytest.mark.parametrize("name", list(POINTS))
def test_dc_elimination_of_the_actuators_recovers_the_quasi_static_model(name):
    """With JM_t = JM (turning an assembly changes nothing) the eliminated model is today's
    linearization at every trim point; with the default JM_t = JM/2 too at zero tilt, and at a tilt
    it is the full model's constant-input Jacobian (J(α) instead of J), which differs."""
    op = tq.trim(P, **POINTS[name])
    iso = P.replace(JM_t=P.JM)
    for Q in (iso, P):
        qs = tq.linearize(Q, op, states="full")
        A, B = dc_eliminated(tq.linearize(Q, op, states="full", fidelity="full"), 12)
        if Q is iso or not np.any(op.alpha):
            np.testing.assert_allclose(A, qs.A, rtol=1e-12, atol=1e-12 * np.abs(qs.A).max())
            np.testing.assert_allclose(B, qs.B, rtol=1e-12, atol=1e-12 * np.abs(qs.B).max())
        else:
            zero8, zero4 = np.zeros(8), np.zeros(4)
            assert_jacobian_matches_fd(A, lambda x: fd.dynamics_full(x, op.u, Q, u_rate=zero8, alpha_accel=zero4),
                                       op.x.copy())
            assert_jacobian_matches_fd(B, lambda u: fd.dynamics_full(op.x, u, Q, u_rate=zero8, alpha_accel=zero4),
                                       op.u.copy())
            assert np.abs(B - qs.B).max() > 1e-5 * np.abs(qs.B).max()  # J(α) ≠ J: small, far above rounding


def test_actuator_poles_and_reaction_torque_in_closed_form():
    """A is block triangular: its spectrum holds the motor poles -1/τ (τ the mean of tau_up and
    tau_down) and the servo poles -ζω_n ± jω_n sqrt(1 - ζ²), four each; the yaw rate answers a
    rotor-1 command through the motor reaction, ∂ṙ/∂c_Ω1 = -JM / (Jzz τ) at level hover."""
    act = tq.Actuators.realistic(P, **SECOND)
    lin = tq.linearize(P, tq.hover(P), states="full", fidelity="full", actuators=act)
    tau = (P.tau_up + P.tau_down) / 2
    wn, z = act.servo_omega_n, act.servo_zeta
    servo = complex(-z * wn, wn * math.sqrt(1 - z * z))
    eig = np.linalg.eigvals(lin.A)
    for pole, count in ((-1 / tau, 4), (servo, 4), (servo.conjugate(), 4)):
        assert np.sum(np.abs(eig - pole) < 1e-6 * abs(pole)) == count, pole
    np.testing.assert_allclose(np.diag(lin.A)[12:16], -1 / tau, rtol=1e-15)
    assert lin.B[2, 0] == pytest.approx(-P.JM / (P.Jzz * tau), rel=1e-12)


def test_names_layouts_and_exports():
    op = tq.hover(P)
    full = tq.linearize(P, op, states="full", fidelity="full")
    red = tq.linearize(P, op, fidelity="full")
    assert full.state_names == tq.STATE_NAMES + ACTUATOR_STATE_NAMES and full.input_names == COMMAND_NAMES
    assert ACTUATOR_STATE_NAMES[-1] == "alpha_dot4" and COMMAND_NAMES[0] == "Omega1_cmd"
    keep = [i for i in range(24) if i not in (2, 5)]
    assert red.state_names == tuple(full.state_names[i] for i in keep) and red.A.shape == (22, 22)
    np.testing.assert_array_equal(red.A, full.A[np.ix_(keep, keep)])
    np.testing.assert_array_equal(red.B, full.B[keep])
    ss = full.to_statespace("tq-full")
    np.testing.assert_array_equal(ss.A, full.A)
    assert ss.state_labels == list(full.state_names) and ss.input_labels == list(COMMAND_NAMES)
    text = repr(full)
    assert len(text) < 400 and "fidelity=full" in text and "24: p q r" in text and "alpha_dot1..4" in text
    back = tq.LinearModel.from_json(full.to_json())
    np.testing.assert_array_equal(back.A, full.A)
    assert back.state_names == full.state_names and json.loads(full.to_json())["metadata"]["fidelity"] == "full"
    tex = full.to_latex()
    assert "\\dot{\\alpha}_{4}" in tex and "\\Omega_{1}^{\\mathrm{cmd}}" in tex
    with pytest.raises(tq.LinearizationError, match=r"d\(phi_dot\)/d\(r\).*states='full'"):
        tq.linearize(P, tq.trim(P, **POINTS["10 deg pitched hover"]), fidelity="full")


@pytest.mark.parametrize("kwargs, match", [
    (dict(fidelity="exact"), r"unknown fidelity 'exact'"),
    (dict(fidelity="full", actuators="ideal"), r"needs realistic actuators with the second-order tilt servo, got ideal"),
    (dict(fidelity="full", actuators=tq.Actuators.realistic(P)), r"got realistic actuators with the first-order servo"),
    (dict(actuators=tq.Actuators.realistic(P, **SECOND)), r"actuators are used by fidelity='full' only"),
])
def test_bad_arguments_fail_in_one_line(kwargs, match):
    with pytest.raises(tq.InputError, match=match) as e:
        tq.linearize(P, tq.hover(P), **kwargs)
    assert "\n" not in str(e.value)


def test_actuator_cascade_keeps_the_hover_controllable():
    """PBH at every eigenvalue of the 22-state model: [A - λI, B] has full rank with all commands
    (the quasi-static reduced model is controllable there, and stable lags in series keep it so)."""
    lin = tq.linearize(P, tq.hover(P), fidelity="full")
    n = len(lin.state_names)
    for lam in np.linalg.eigvals(lin.A):
        s = np.linalg.svd(np.hstack([lin.A - lam * np.eye(n), lin.B]), compute_uv=False)
        assert s[-1] > 1e-9 * s[0], lam
    # the rotor commands alone cannot move the servos: PBH fails at the servo poles
    act = tq.Actuators.realistic(P, **SECOND)
    wn, z = act.servo_omega_n, act.servo_zeta
    servo = complex(-z * wn, wn * math.sqrt(1 - z * z))
    s = np.linalg.svd(np.hstack([lin.A - servo * np.eye(n), lin.B[:, :4]]), compute_uv=False)
    assert s[-1] < 1e-12 * s[0]

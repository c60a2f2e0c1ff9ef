"""Trim: operating points on the nonlinear model (residual <= 1e-9), objectives, limits, errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tiltquad import model
from tiltquad.errors import InputError, TiltquadError, TrimError
from tiltquad.params import VehicleParams
from tiltquad._virtual import least_norm as _least_norm
from tiltquad.state import SPIN_SIGNS
from tiltquad.trim import (
    RESIDUAL_TOL, Objective, OperatingPoint, TrimInputError, TrimStatus, _polish,
    _trim_general, hover, trim,
)

P = VehicleParams.default()
d = math.radians

CASES = {
    "level hover": dict(),
    "pitch 10 deg": dict(attitude=(0.0, d(10), 0.0)),
    "roll 20 deg": dict(attitude=(d(20), 0.0, 0.0)),
    "forward 3 m/s": dict(velocity=(3.0, 0.0, 0.0)),
    "combined": dict(attitude=(d(20), d(10), d(30)), velocity=(1.0, -2.0, 0.5)),
}


def sum_thrust_sq(op: OperatingPoint, params: VehicleParams = P) -> float:
    T = params.kp * op.Omega**2
    return float(T @ T)


def check_trim_point(op: OperatingPoint, params: VehicleParams, attitude, velocity) -> None:
    """The contract: x layout, zero derivatives except position rates = velocity, limits."""
    att, vel = np.asarray(attitude, float), np.asarray(velocity, float)
    R = model.rotation_matrix(att)
    np.testing.assert_array_equal(op.x[0:3], 0.0)
    np.testing.assert_array_equal(op.x[3:6], att)
    np.testing.assert_allclose(op.x[6:9], R.T @ vel, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(op.x[9:12], 0.0)
    target = np.concatenate([np.zeros(9), vel])
    err = np.max(np.abs(model.dynamics(op.x, op.u, params) - target))
    assert err <= RESIDUAL_TOL
    assert op.residual == pytest.approx(err, abs=1e-15)
    assert op.residual <= RESIDUAL_TOL
    assert all(s * w >= 0.0 for s, w in zip(SPIN_SIGNS, op.Omega))  # spins (+, -, +, -)
    assert np.all(np.abs(op.alpha) <= params.alpha_max)
    assert np.all(np.abs(op.Omega) <= params.omega_max)


# ---------------------------------------------------------------------------------- contract
@pytest.mark.parametrize("objective", list(Objective))
@pytest.mark.parametrize("case", list(CASES))
def test_trim_residual_and_layout(case, objective):
    kw = CASES[case]
    op = trim(P, objective=objective, **kw)
    check_trim_point(op, P, kw.get("attitude", (0, 0, 0)), kw.get("velocity", (0, 0, 0)))
    assert op.status is TrimStatus.CONVERGED
    assert op.objective is Objective(objective)


def test_level_hover_closed_form_exact():
    w = math.sqrt(P.m * P.g / (4.0 * P.kp))
    for op in (hover(P), trim(P)):
        assert op.Omega.tolist() == [w, -w, w, -w]
        assert op.alpha.tolist() == [0.0] * 4
        assert op.x.tolist() == [0.0] * 12
        assert op.residual <= RESIDUAL_TOL
        assert op.objective_value == pytest.approx((P.m * P.g) ** 2 / 4.0, rel=1e-12)
    assert 441.0 < w < 443.0  # DESIGN.md §2: about 442 rad/s


def test_general_solver_reproduces_closed_form_hover():
    closed = hover(P)
    for objective in Objective:
        general = _trim_general(P, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), objective)
        np.testing.assert_allclose(general.u, closed.u, rtol=1e-12, atol=1e-15)
    yawed = trim(P, attitude=(0.0, 0.0, 0.7))
    np.testing.assert_array_equal(yawed.u, closed.u)
    assert yawed.x[5] == 0.7


def test_forward_flight_thrust_balances_drag_and_weight():
    op = trim(P, velocity=(3.0, 0.0, 0.0))
    Omega, alpha = op.Omega, op.alpha
    F_T = model.thrust_force(Omega, alpha, P)
    F_D = model.drag_force(op.x[6:9], P)
    F_G = model.gravity_force(0.0, 0.0, P)
    np.testing.assert_allclose(F_T, -(F_D + F_G), rtol=1e-12, atol=1e-12)
    assert F_T[0] == pytest.approx(P.kdx * 3.0, rel=1e-12)
    assert F_T[2] == pytest.approx(P.m * P.g, rel=1e-12)
    # Rotors 1 and 3 tilt towards +x_B (α1 > 0 outwards, α3 < 0 inwards); 2 and 4 stay upright.
    assert alpha[0] > 0 > alpha[2] and alpha[1] == alpha[3] == 0.0
    # The tilted rotors' drag torque about x_B is cancelled by a thrust difference Z2 - Z4.
    M = model.thrust_moment(Omega, alpha, P) + model.rotor_drag_moment(Omega, alpha, P)
    np.testing.assert_allclose(M, 0.0, atol=1e-14)
    assert abs(Omega[1]) > abs(Omega[3])


def test_pitched_hover_tilt_matches_geometry():
    # Pure pitch: Z_i = m g cos θ / 4 on rotors 1 and 3, which alone supply F_x = -m g sin θ:
    # tilt atan(2 tan θ) on both, with opposite signs, for either objective.
    theta = d(10)
    ops = [trim(P, attitude=(0.0, theta, 0.0), objective=o) for o in Objective]
    expected = math.atan(2.0 * math.tan(theta))
    for op in ops:
        np.testing.assert_allclose(op.alpha, [-expected, 0.0, expected, 0.0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ops[0].u, ops[1].u, rtol=1e-12)  # the degenerate case: objectives agree


def test_least_norm_is_the_pseudo_inverse_of_the_model_wrench():
    # Assemble the 6x8 map (X, Z) -> (F_T, M_T + M_F) column by column from the model itself.
    def wrench(k, X, Z):
        Om, al = np.zeros(4), np.zeros(4)
        T = math.hypot(X, Z)
        Om[k], al[k] = SPIN_SIGNS[k] * math.sqrt(T / P.kp), math.atan2(X, Z)
        return np.concatenate([model.thrust_force(Om, al, P),
                               model.thrust_moment(Om, al, P) + model.rotor_drag_moment(Om, al, P)])
    A = np.column_stack([wrench(k, 1.0, 0.0) for k in range(4)] + [wrench(k, 0.0, 1.0) for k in range(4)])
    assert np.linalg.matrix_rank(A) == 6
    rng = np.random.default_rng(0)
    for _ in range(5):
        F, M = rng.normal(size=3), rng.normal(size=3) * 0.1
        X, Z = _least_norm(F, M, P.b / P.kp, P.l)
        np.testing.assert_allclose(np.r_[X, Z], np.linalg.pinv(A) @ np.r_[F, M], rtol=1e-10, atol=1e-12)
        # Linearity holds for any (X, Z): the model reproduces the wrench.
        np.testing.assert_allclose(A @ np.r_[X, Z], np.r_[F, M], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------- objectives
def test_objectives_trade_tilt_against_thrust():
    kw = CASES["combined"]
    thrust = trim(P, objective="min-thrust", **kw)
    tilt = trim(P, objective="min-tilt", **kw)
    max_tilt = lambda op: float(np.max(np.abs(op.alpha)))  # noqa: E731
    assert max_tilt(tilt) < max_tilt(thrust)
    assert sum_thrust_sq(thrust) < sum_thrust_sq(tilt)
    assert thrust.objective_value == pytest.approx(sum_thrust_sq(thrust), rel=1e-12)
    assert tilt.objective_value == pytest.approx(max_tilt(tilt), rel=1e-12)
    # min-tilt tilts each opposite pair equally (rotors 1/3 and 2/4).
    a = tilt.alpha
    assert abs(a[0]) == pytest.approx(abs(a[2]), rel=1e-12)
    assert abs(a[1]) == pytest.approx(abs(a[3]), rel=1e-12)


def test_objective_strings_and_unknown_objective():
    assert trim(P, attitude=(0.0, d(5), 0.0), objective="min-tilt").objective is Objective.MIN_TILT
    with pytest.raises(TrimInputError, match=r"'fastest'.*'min-thrust', 'min-tilt'"):
        trim(P, objective="fastest")
    with pytest.raises(ValueError):
        Objective("fastest")
    assert issubclass(TrimInputError, TiltquadError)


# ---------------------------------------------------------------------------------- limits
def test_tilt_limit_binds_but_feasible():
    kw = CASES["combined"]
    free = trim(P, objective="min-thrust", **kw)
    least = trim(P, objective="min-tilt", **kw)
    amax = 0.5 * (np.max(np.abs(free.alpha)) + least.objective_value)  # between the two optima
    Q = P.replace(alpha_max=float(amax))
    op = trim(Q, objective="min-thrust", **kw)
    check_trim_point(op, Q, kw["attitude"], kw["velocity"])
    assert op.status is TrimStatus.AT_LIMIT and "alpha" in op.message
    assert np.max(np.abs(op.alpha)) == pytest.approx(amax, rel=1e-12)
    assert sum_thrust_sq(free) < sum_thrust_sq(op, Q) < sum_thrust_sq(least, Q)


def test_speed_limit_binds_but_feasible():
    kw = CASES["combined"]
    free = trim(P, objective="min-thrust", **kw)
    Q = P.replace(omega_max=float(np.max(np.abs(free.Omega))) - 1.0)
    for objective in Objective:
        op = trim(Q, objective=objective, **kw)
        check_trim_point(op, Q, kw["attitude"], kw["velocity"])
        if objective is Objective.MIN_THRUST:
            assert op.status is TrimStatus.AT_LIMIT and "Omega" in op.message
            assert np.max(np.abs(op.Omega)) == pytest.approx(Q.omega_max, rel=1e-12)


def test_largest_pitch_and_roll_set_by_drag_torque():
    # Z of rotor 4 (pitch) or 3 (roll) reaches zero at tan(angle) = l / (2 b/kp): beyond it that
    # rotor would have to tilt past 90 deg to cancel the drag torque of the tilted pair.
    limit = math.atan(P.l / (2.0 * P.b / P.kp))
    assert math.degrees(limit) == pytest.approx(79.34, abs=0.01)
    for axis in (0, 1):
        ok = [0.0, 0.0, 0.0]
        ok[axis] = limit - 1e-6
        check_trim_point(trim(P, attitude=ok, objective="min-tilt"), P, ok, (0, 0, 0))
        bad = [0.0, 0.0, 0.0]
        bad[axis] = limit + 1e-3
        with pytest.raises(TrimError, match=r"must tilt more than 90 deg.*alpha_max = 90\.0 deg"):
            trim(P, attitude=bad, objective="min-tilt")


def test_infeasible_attitude_names_alpha_max_and_required_tilt():
    Q = P.replace(alpha_max=d(30))
    with pytest.raises(TrimError, match="alpha_max") as exc:
        trim(Q, attitude=(0.0, d(89), 0.0))
    assert "theta=89 psi=0 deg" in str(exc.value) and "\n" not in str(exc.value)
    needed = math.degrees(math.atan(2.0 * math.tan(d(30))))  # 49.1 deg on rotors 1 and 3
    with pytest.raises(TrimError, match=rf"rotors 1 and 3 need a tilt of {needed:.1f} deg but alpha_max = 30\.0 deg"):
        trim(Q, attitude=(0.0, d(30), 0.0))


def test_too_heavy_vehicle_names_omega_max():
    Q = P.replace(m=3.0)
    needed = math.sqrt(Q.m * Q.g / (4.0 * Q.kp))
    for call in (lambda: hover(Q), lambda: trim(Q)):
        with pytest.raises(TrimError, match=rf"{needed:.1f} rad/s.*omega_max = 838\.0 rad/s"):
            call()
    with pytest.raises(TrimError, match=r"need \|Omega\| = \d+\.\d+ rad/s but omega_max = 838\.0 rad/s"):
        trim(Q, attitude=(0.0, d(10), 0.0))


# ---------------------------------------------------------------------------------- inputs, result
@pytest.mark.parametrize("attitude, match", [
    ((0.0, d(90), 0.0), r"theta = 90 deg"),
    ((0.0, -d(120), 0.0), r"theta = -120 deg"),
    ((0.0, 0.1), r"3 finite"),
    ((0.0, float("nan"), 0.0), r"3 finite"),
    ("abc", r"3 real numbers"),
])
def test_bad_attitude_rejected(attitude, match):
    with pytest.raises(TrimInputError, match=match):
        trim(P, attitude=attitude)


def test_bad_velocity_rejected():
    with pytest.raises(TrimInputError, match="velocity"):
        trim(P, velocity=(1.0, float("inf"), 0.0))


def test_operating_point_is_frozen_validated_and_copied():
    x, u = np.zeros(12), hover(P).u.copy()
    op = OperatingPoint(x=x, u=u, residual=0.0, objective="min-thrust", objective_value=1.0,
                        status="converged", message="m", attitude=[0, 0, 0], velocity=(0, 0, 0))
    x[0] = 1.0
    assert op.x[0] == 0.0
    with pytest.raises(ValueError):
        op.u[0] = 1.0
    assert op.objective is Objective.MIN_THRUST and op.status is TrimStatus.CONVERGED
    assert op.attitude == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        OperatingPoint(x=np.zeros(11), u=u, residual=0.0, objective="min-thrust", objective_value=1.0,
                       status="converged", message="m", attitude=(0, 0, 0), velocity=(0, 0, 0))
    with pytest.raises(ValueError, match="finite"):
        OperatingPoint(x=x, u=np.full(8, np.nan), residual=0.0, objective="min-thrust",
                       objective_value=1.0, status="converged", message="m", attitude=(0, 0, 0),
                       velocity=(0, 0, 0))
    json.dumps(trim(P, **CASES["combined"]).to_dict())
    # one point: attitude = the state's Euler angles (wrapped), objective >= 0, speeds of their spin signs
    kw = dict(x=np.zeros(12), u=u, residual=0.0, objective="min-thrust", objective_value=1.0, status="converged",
              message="m", attitude=(0, 0, 0), velocity=(0, 0, 0))
    xt = np.zeros(12)
    xt[3] = 0.3
    for bad, text in ((dict(x=xt), r"attitude = \(0.0, 0.0, 0.0\) rad differs from the state's Euler angles \(0.3,"),
                      (dict(objective_value=-3.0), "objective_value = -3.0: must be >= 0"),
                      (dict(u=-u), r"u\[0\] = -441.6.* rotor 1 spins \+")):
        with pytest.raises(InputError, match=text) as e:
            OperatingPoint(**{**kw, **bad})
        assert "\n" not in str(e.value)
    OperatingPoint(**{**kw, "x": xt, "attitude": (0.3 - 2 * np.pi, 0, 0)})  # the same angle, wrapped


def test_polish_recovers_a_perturbed_point():
    op = trim(P, **CASES["combined"])
    target = np.concatenate([np.zeros(9), CASES["combined"]["velocity"]])
    u0 = op.u + 1e-4 * np.arange(1, 9)
    assert np.max(np.abs(model.dynamics(op.x, u0, P) - target)) > 1e-4
    u, residual, steps = _polish(op.x, u0, target, P)
    assert residual <= RESIDUAL_TOL and 1 <= steps <= 3


def test_degenerate_vehicles():
    # b = 0: the yaw equation is void; the solver keeps Z1 + Z3 = Z2 + Z4 (least norm).
    Q = P.replace(b=0.0)
    att = (d(15), d(10), 0.0)
    op = trim(Q, attitude=att)
    check_trim_point(op, Q, att, (0, 0, 0))
    Z = Q.kp * op.Omega**2 * np.cos(op.alpha)
    assert Z[0] + Z[2] == pytest.approx(Z[1] + Z[3], rel=1e-12)
    # g = 0 at rest: nothing to hold, every rotor stopped and upright.
    op = trim(P.replace(g=0.0), attitude=att)
    assert np.all(op.u == 0.0) and op.residual == 0.0


def test_trim_messages_keep_the_digits_that_matter():
    """89.9999 deg was printed "theta=90.0" (as if the < 90 deg rule were ignored); a velocity of
    1e300 m/s printed a capped 80-digit speed: it is refused as faster than MAX_SPEED."""
    from tiltquad.trim import MAX_SPEED

    with pytest.raises(TrimError, match=r"theta=89\.9999 psi=0 deg"):
        trim(P, attitude=(0.0, math.radians(89.9999), 0.0))
    with pytest.raises(InputError, match=rf"velocity = \[1e\+300, 0, 0\] m/s: faster than {MAX_SPEED:g} m/s"):
        trim(P, velocity=(1e300, 0.0, 0.0))

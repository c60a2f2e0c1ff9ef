"""Exact allocation (virtual inputs, limits, priority under saturation) and the allocation
controller, flown on the nonlinear model with the test's own fixed-step RK4 and ideal actuators."""

from __future__ import annotations

import math

import re

import numpy as np
import pytest

from tiltquad import model
from tiltquad.control.allocation import (
    Allocation, AllocationController, AllocationGains, Limit, allocate,
)
from tiltquad.control.base import Controller, Setpoint
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams
from tiltquad.state import SPIN_SIGNS
from tiltquad.trim import trim
from helpers import rk4

P = VehicleParams.default()
MG = P.m * P.g
TMAX = P.kp * P.omega_max**2
d = math.radians

VARIANTS = {
    "default": P,
    "alpha_max 40 deg": P.replace(alpha_max=d(40)),
    "alpha_max 120 deg": P.replace(alpha_max=d(120)),
    "b = 0": P.replace(b=0.0),
}


def wrench(u, params):
    """Thrust force and thrust + rotor drag moment on the nonlinear model."""
    Om, al = u[..., 0:4], u[..., 4:8]
    F = model.thrust_force(Om, al, params)
    M = model.thrust_moment(Om, al, params) + model.rotor_drag_moment(Om, al, params)
    return F, M


def random_inputs(rng, n, params, speed_fraction=1.0):
    """Inputs inside every limit: |Ω| <= omega_max (spin signs kept), |α| <= alpha_max."""
    mag = params.omega_max * speed_fraction * np.sqrt(rng.uniform(0.0, 1.0, (n, 4)))
    alpha = rng.uniform(-params.alpha_max, params.alpha_max, (n, 4))
    return np.concatenate([mag * np.asarray(SPIN_SIGNS), alpha], axis=1)


def check_limits(a: Allocation, params) -> None:
    Om, al = a.u[0:4], a.u[4:8]
    assert np.all(np.asarray(SPIN_SIGNS) * Om >= 0.0)
    assert np.all(np.abs(Om) <= params.omega_max)
    assert np.all(np.abs(al) <= params.alpha_max)
    np.testing.assert_allclose(a.X, params.kp * Om**2 * np.sin(al), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.Z, params.kp * Om**2 * np.cos(al), rtol=1e-12, atol=1e-12)


def assert_wrench(a: Allocation, F, M, rtol=1e-10) -> None:
    scale = max(np.max(np.abs(F)), MG)
    np.testing.assert_allclose(a.force, F, rtol=rtol, atol=rtol * scale)
    np.testing.assert_allclose(a.moment, M, rtol=rtol, atol=rtol * scale * P.l)


def virtual_matrix(params) -> np.ndarray:
    """The 6×8 map (X1..X4, Z1..Z4) -> (F, M), from the trim module's derivation."""
    c, l = params.b / params.kp, params.l
    return np.array([
        [1, 0, -1, 0, 0, 0, 0, 0],
        [0, 1, 0, -1, 0, 0, 0, 0],
        [0, 0, 0, 0, 1, 1, 1, 1],
        [-c, 0, c, 0, 0, l, 0, -l],
        [0, c, 0, -c, -l, 0, l, 0],
        [0, 0, 0, 0, -c, c, -c, c],
    ], dtype=float)


# ---------------------------------------------------------------------------------- exact
@pytest.mark.parametrize("name", list(VARIANTS))
def test_feasible_requests_are_reproduced_exactly(name):
    params = VARIANTS[name]
    rng = np.random.default_rng(4)
    U = random_inputs(rng, 400, params)
    F, M = wrench(U, params)
    for k in range(len(U)):
        a = allocate(F[k], M[k], params)
        assert not a.saturated, (k, a.message)
        assert a.message.startswith("exact")
        check_limits(a, params)
        assert_wrench(a, F[k], M[k])
        np.testing.assert_array_equal(a.force_requested, F[k])
        np.testing.assert_array_equal(a.moment_requested, M[k])


def test_unlimited_solution_is_the_weighted_least_squares_one():
    A = virtual_matrix(P)
    assert np.linalg.matrix_rank(A) == 6
    rng = np.random.default_rng(7)
    U = random_inputs(rng, 50, P, speed_fraction=0.6)
    U[:, 4:8] *= 0.3  # small tilts: the optimum stays inside the limits
    F, M = wrench(U, P)
    for w in (np.ones(8), rng.uniform(0.2, 5.0, 8)):
        Winv = np.diag(1.0 / w)
        pinv = Winv @ A.T @ np.linalg.inv(A @ Winv @ A.T)
        for k in range(len(U)):
            a = allocate(F[k], M[k], P, weights=w)
            v = pinv @ np.concatenate([F[k], M[k]])
            np.testing.assert_allclose(np.concatenate([a.X, a.Z]), v, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("attitude", [(0.0, d(10), 0.0), (d(20), 0.0, 0.0), (d(20), d(30), d(40))])
def test_tilted_hover_matches_min_thrust_trim(attitude):
    op = trim(P, attitude=attitude)
    F = -model.gravity_force(attitude[0], attitude[1], P)
    a = allocate(F, np.zeros(3), P)
    assert not a.saturated
    np.testing.assert_allclose(a.u, op.u, rtol=1e-10, atol=1e-10)


def test_limits_move_the_squeeze_not_the_wrench():
    # With alpha_max = 40 deg, rotor 1 (little Z) cannot take half of F_x: its partner takes more.
    params = P.replace(alpha_max=d(40))
    F, M = np.array([2.0, 0.0, MG]), np.array([0.0, 0.3, 0.0])  # pitch moment unloads rotor 1
    a = allocate(F, M, params)
    assert not a.saturated
    assert_wrench(a, F, M)
    assert Limit.ALPHA_MAX in a.active_limits[0] or Limit.ALPHA_MAX in a.active_limits[2]
    assert abs(a.X[0]) != pytest.approx(abs(a.X[2]))
    check_limits(a, params)


def test_zero_thrust_rotor_keeps_idle_tilt():
    a = allocate(np.zeros(3), np.zeros(3), P, idle_alpha=[0.1, -0.2, 0.3, 0.0])
    np.testing.assert_array_equal(a.u[0:4], 0.0)
    np.testing.assert_array_equal(a.u[4:8], [0.1, -0.2, 0.3, 0.0])
    assert all(Limit.STOPPED in lim for lim in a.active_limits)
    assert not a.saturated


# ---------------------------------------------------------------------------------- saturation
def hover_force(phi, theta):
    return -model.gravity_force(phi, theta, P)


@pytest.mark.parametrize("axis", ["pitch", "roll"])
def test_largest_hover_attitude_is_the_drag_torque_bound(axis):
    c = P.b / P.kp
    bound = math.atan(P.l / (2.0 * c))
    assert math.degrees(bound) == pytest.approx(79.34, abs=0.005)
    for angle, feasible in ((bound - 1e-6, True), (bound + 1e-6, False)):
        att = (0.0, angle) if axis == "pitch" else (angle, 0.0)
        a = allocate(hover_force(*att), np.zeros(3), P)
        assert a.saturated is not feasible, a.message
        check_limits(a, P)


def test_infeasible_horizontal_force_keeps_moment_and_vertical_force():
    F, M = np.array([30.0, -10.0, MG]), np.array([0.05, -0.02, 0.01])
    a = allocate(F, M, P)
    assert a.saturated and "horizontal force scaled" in a.message
    check_limits(a, P)
    np.testing.assert_allclose(a.moment, M, rtol=1e-9)
    assert a.force[2] == pytest.approx(MG, rel=1e-12)
    s = a.force[0] / F[0]
    assert 0.0 < s < 1.0
    assert a.force[1] == pytest.approx(s * F[1], rel=1e-9)
    assert any(Limit.OMEGA_MAX in lim for lim in a.active_limits)
    # The scale is the largest feasible: 0.1 % more is infeasible.
    assert allocate(F * [s * 1.001, s * 1.001, 1.0], M, P).saturated
    assert not allocate(F * [s * 0.999, s * 0.999, 1.0], M, P).saturated


def test_steep_hover_holds_attitude_and_gives_up_horizontal_force():
    F = hover_force(0.0, d(85))
    a = allocate(F, np.zeros(3), P)
    assert a.saturated
    check_limits(a, P)
    np.testing.assert_allclose(a.moment, 0.0, atol=1e-12)
    assert a.force[2] == pytest.approx(F[2], rel=1e-12)
    c = P.b / P.kp
    expected = F[2] * P.l / (2.0 * c * abs(F[0]))  # Z2 reaches 0
    assert a.force[0] / F[0] == pytest.approx(expected, rel=1e-9)
    assert Limit.STOPPED in a.active_limits[1]


def test_infeasible_roll_pitch_moment_is_scaled_and_thrust_raised():
    F, M = np.array([0.0, 0.0, 1.0]), np.array([0.5, -0.3, 0.0])  # needs about 4.7 N of lift
    a = allocate(F, M, P)
    assert a.saturated and "vertical force" in a.message
    check_limits(a, P)
    np.testing.assert_allclose(a.moment, M, rtol=1e-9, atol=1e-12)  # moment kept in full
    assert a.force[2] == pytest.approx(4 * 0.5 * M[0] / P.l, rel=1e-12)  # just enough: Z4 = 0
    assert Limit.STOPPED in a.active_limits[3]
    F2, M2 = np.array([0.0, 0.0, MG]), np.array([5.0, 3.0, 0.0])  # beyond any lift
    a = allocate(F2, M2, P)
    assert a.saturated and "roll/pitch moment scaled" in a.message
    check_limits(a, P)
    s = a.moment[0] / M2[0]
    assert 0.0 < s < 1.0 and a.moment[1] == pytest.approx(s * M2[1], rel=1e-9)


def test_yaw_gives_way_to_roll_and_pitch():
    F, M = np.array([0.0, 0.0, MG]), np.array([0.2, 0.1, 1.0])
    a = allocate(F, M, P)
    assert a.saturated and "yaw moment scaled" in a.message
    check_limits(a, P)
    np.testing.assert_allclose(a.moment[0:2], M[0:2], rtol=1e-9)
    assert a.force[2] == pytest.approx(MG, rel=1e-12)  # neither climbs nor sinks for yaw
    assert 0.0 < a.moment[2] < M[2]
    assert "vertical force" not in a.message


@pytest.mark.parametrize("fz, expected", [(30.0, 4 * TMAX), (-2.0, 0.0)])
def test_vertical_force_is_clipped_to_the_thrust_range(fz, expected):
    a = allocate([0.0, 0.0, fz], np.zeros(3), P)
    assert a.saturated
    check_limits(a, P)
    assert a.force[2] == pytest.approx(expected, abs=1e-9)
    limit = Limit.OMEGA_MAX if fz > 0 else Limit.STOPPED
    assert all(limit in lim for lim in a.active_limits)


def test_random_infeasible_requests_respect_limits_and_priority():
    rng = np.random.default_rng(11)
    n_sat = 0
    for _ in range(300):
        F = rng.normal(0.0, 8.0, 3) + [0.0, 0.0, MG]
        M = rng.normal(0.0, [0.4, 0.4, 0.1])
        a = allocate(F, M, P)
        check_limits(a, P)
        if a.saturated:
            n_sat += 1
            # Moments are only ever scaled (direction kept), horizontal force likewise.
            if np.linalg.norm(a.moment[0:2]) > 1e-9:
                s = np.dot(a.moment[0:2], M[0:2]) / np.dot(M[0:2], M[0:2])
                np.testing.assert_allclose(a.moment[0:2], s * M[0:2], atol=1e-9)
            h = np.dot(a.force[0:2], F[0:2]) / np.dot(F[0:2], F[0:2])
            assert -1e-12 <= h <= 1.0 + 1e-12
            np.testing.assert_allclose(a.force[0:2], h * F[0:2], atol=1e-9)
        else:
            assert_wrench(a, F, M)
    assert 30 < n_sat < 270


def test_b_zero_allocates_with_rank_five():
    params = VARIANTS["b = 0"]
    assert np.linalg.matrix_rank(virtual_matrix(params)) == 5
    a = allocate([0.0, 0.0, MG], np.zeros(3), params)
    assert not a.saturated
    np.testing.assert_allclose(a.u[0:4], params.hover_speed * np.asarray(SPIN_SIGNS), rtol=1e-12)
    F, M = np.array([1.0, -2.0, MG]), np.array([0.05, 0.02, 0.03])
    a = allocate(F, M, params)
    assert a.saturated and "not available (b = 0)" in a.message
    check_limits(a, params)
    assert_wrench(a, F, [M[0], M[1], 0.0])


def test_bad_inputs_raise():
    with pytest.raises(InputError):
        allocate([0.0, 0.0], np.zeros(3), P)
    with pytest.raises(InputError):
        allocate([0.0, 0.0, math.nan], np.zeros(3), P)
    with pytest.raises(InputError):
        allocate(np.zeros(3), np.zeros(3), P, weights=[1.0] * 7 + [0.0])
    with pytest.raises(InputError):
        AllocationGains(attitude_omega=-1.0)
    u0 = hover_u()
    # an option of another method is refused, in one line naming it (never silently ignored)
    for kw, match in (({"dt": "x", "priority": "bogus", "actuators": "x", "max_iterations": -3},
                       "dt, actuators, max_iterations: options of the incremental methods"),
                      ({"priority": "strict"}, "priority 'strict' is an option of method 'wls'"),
                      ({"u_now": u0, "method": "exact"}, "u_now: options of the incremental methods"),
                      ({"u_now": u0, "weights": "garbage"}, "weights: options of method 'exact' only"),
                      ({"u_now": u0, "idle_alpha": [0.0] * 4}, "idle_alpha: options of method 'exact' only"),
                      ({"method": 0}, "unknown allocation method 0"), ({"method": ""}, "unknown allocation method ''"),
                      ({"method": []}, r"unknown allocation method \[\]"),
                      ({"u_now": u0, "priority": {}}, "unknown allocation priority"),
                      ({"u_now": u0, "max_iterations": 0}, "max_iterations = 0: must be an integer >= 1")):
        with pytest.raises(InputError, match=match) as e:
            allocate([0.0, 0.0, 6.0], np.zeros(3), P, **kw)
        assert "\n" not in str(e.value)
    assert allocate([0.0, 0.0, 6.0], np.zeros(3), P, u_now=u0, max_iterations=np.int64(3)).iterations <= 3
    # actual speeds of the wrong sign are refused (reversed motors read as able to reach hover in
    # 10 ms); speeds above omega_max read as omega_max, tilts past alpha_max (an overshoot) as a start
    w = P.hover_speed
    for un, bad in (([-w, w, -w, w, 0, 0, 0, 0], "u_now[0] = -441.68"), ([1e300] * 8, "u_now[1] = 1e+300")):
        with pytest.raises(InputError, match=re.escape(bad)) as e:
            allocate([0.0, 0.0, 6.0], np.zeros(3), P, u_now=un, dt=0.01)
        assert "spins" in str(e.value) and "\n" not in str(e.value)
    a = allocate([0.0, 0.0, 6.0], np.zeros(3), P, u_now=[1e300, -1e300, 1e300, -1e300] * 2)  # no overflow warning
    assert np.all(np.abs(a.u[:4]) <= P.omega_max) and np.all(np.abs(a.u[4:]) <= P.alpha_max)
    with pytest.raises(InputError, match=r"allocator = \['wls'\]|unknown allocation method \['wls'\]"):
        AllocationController(P, allocator=["wls"])
    with pytest.raises(InputError):
        AllocationController(P, gains=AllocationGains(integral_pole=1.0))(
            0.0, np.zeros(12), np.zeros(8), Setpoint(x=np.zeros(12), u=np.zeros(8)), 0.005)


# ---------------------------------------------------------------------------------- controller
def hover_u(params=P):
    w = params.hover_speed
    return np.array([w, -w, w, -w, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("gains", [AllocationGains(), AllocationGains(integral_pole=0.5)])
def test_controller_at_the_reference_commands_hover_trim(gains):
    ctrl = AllocationController(P, gains=gains)
    assert isinstance(ctrl, Controller)
    z = ctrl.initial_state()
    assert z.shape == (len(ctrl.state_names),)
    for pos, psi in (((0.0, 0.0, 0.0), 0.0), ((1.5, -2.0, 3.0), 0.7)):
        x = np.zeros(12)
        x[9:12], x[5] = pos, psi
        ref = Setpoint(x=x, u=hover_u())
        u, z_next = ctrl(0.0, x, z, ref, 0.005)
        np.testing.assert_allclose(u, hover_u(), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(z_next[0:8], u)
        np.testing.assert_array_equal(z_next[8:], z[8:])


def fly(ctrl, x0, ref, t_final, dt=0.005, h=0.0025, plant=P):
    """Closed loop: controller every ``dt`` (zero-order hold), RK4 of model.dynamics with step h.

    (h = 1 ms gives the same results to 1e-10 rad and 1e-9 m on these manoeuvres.)
    """
    f = lambda x, u: model.dynamics(x, u, plant)
    x, z = np.array(x0, float), ctrl.initial_state()
    xs, sat = [x], []
    n_sub = round(dt / h)
    for k in range(round(t_final / dt)):
        alloc, z = ctrl.step(k * dt, x, z, ref, dt)
        u = np.array(alloc.u)
        sat.append(alloc.saturated)
        x = rk4(lambda y: f(y, u), x, h, n_sub)[-1]
        xs.append(x)
    return np.arange(len(xs)) * dt, np.array(xs), np.array(sat)


def test_holds_a_30_degree_pitched_hover():
    theta = d(30)
    op = trim(P, attitude=(0.0, theta, 0.0))
    ref = Setpoint(x=op.x, u=op.u)
    t, xs, sat = fly(AllocationController(P), np.zeros(12), ref, 5.0)
    assert np.all(np.isfinite(xs))
    assert not sat.any()
    late = t >= 3.0
    assert np.max(np.abs(xs[late, 4] - theta)) < d(0.2)
    assert np.max(np.abs(xs[late][:, [3, 5]])) < d(0.2)
    assert np.max(np.linalg.norm(xs[late, 9:12], axis=1)) < 0.02
    assert abs(xs[-1, 4] - theta) < 1e-6 and np.linalg.norm(xs[-1, 9:12]) < 1e-4


def test_translates_1_m_sideways_with_the_body_level():
    axis = 1  # y_I; along x_I the same laws act through the other rotor pair
    target = np.zeros(12)
    target[9 + axis] = 1.0
    ref = Setpoint(x=target, u=hover_u())
    t, xs, sat = fly(AllocationController(P), np.zeros(12), ref, 5.0)
    assert not sat.any()
    assert np.max(np.abs(xs[:, 3:5])) < d(1.0)
    assert np.linalg.norm(xs[-1, 9:12] - target[9:12]) < 0.02
    assert np.max(xs[:, 9 + axis]) < 1.0 + 0.01  # critically damped: no overshoot to speak of


def test_integral_action_removes_a_model_mismatch():
    plant = P.replace(m=1.1 * P.m)  # 10 % heavier than the controller believes
    ref = Setpoint(x=np.zeros(12), u=hover_u())
    _, xs, _ = fly(AllocationController(P), np.zeros(12), ref, 4.0, h=0.005, plant=plant)
    k_p = AllocationGains().position_gains[0]
    sag = 0.1 * P.g / k_p  # PD steady state: 0.1 m g = m k_p |e_z|
    assert xs[-1, 11] == pytest.approx(-sag, rel=0.02)
    ctrl = AllocationController(P, gains=AllocationGains(integral_pole=1.5))
    assert ctrl.state_names[-3:] == ("int_xE", "int_yE", "int_zE")
    _, xs, _ = fly(ctrl, np.zeros(12), ref, 8.0, h=0.005, plant=plant)
    assert abs(xs[-1, 11]) < 0.01 * sag
    assert np.max(np.abs(xs[:, 3:6])) < 1e-9  # a vertical disturbance never tilts the body


def test_exact_allocation_reports_its_wrench_and_status():
    """Without u_now allocate() is today's exact allocation; the new fields describe it."""
    from tiltquad.control.allocation import AllocationStatus, Method

    F, M = np.array([1.0, -0.5, MG]), np.array([0.02, 0.01, 0.003])
    a = allocate(F, M, P)
    assert a.method is Method.EXACT and a.iterations == 0 and a.status is AllocationStatus.EXACT
    np.testing.assert_allclose(a.wrench, np.r_[F, M], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.unallocated, 0.0, atol=1e-10)
    s = allocate([30.0, -10.0, MG], M, P)
    assert s.saturated and s.status is AllocationStatus.SATURATED
    np.testing.assert_array_equal(s.unallocated, np.r_[30.0, -10.0, MG, M] - s.wrench)
    assert abs(s.unallocated[0]) > 1.0


def test_controller_with_each_allocator_holds_hover():
    for allocator in ("wls", "pinv-clip", "sequential-desaturation"):
        ctrl = AllocationController(P, allocator=allocator)
        assert allocator in repr(ctrl)
        z = ctrl.initial_state()
        ref = Setpoint(x=np.zeros(12), u=hover_u())
        u, z_next = ctrl(0.0, np.zeros(12), z, ref, 0.002)
        np.testing.assert_allclose(u, hover_u(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(z_next[0:8], hover_u(), rtol=0, atol=1e-6)
    with pytest.raises(InputError, match="allocation method"):
        AllocationController(P, allocator="best")

"""Simulator: integrator order, actuator models, wind, events, trajectory files, input checks."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import tiltquad as tq
from tiltquad.control.base import Setpoint
from tiltquad.errors import InputError
from tiltquad.sim import (
    COS_THETA_MIN, ActuatorModel, Actuators, ConstantWind, DrydenTurbulence, EventKind, Gust1Cosine,
    Integrator, Progress, SimStatus, Trajectory, WindSum, simulate,
)
from tiltquad._scalar import body_rhs

from helpers import loglog_slope, rk4

P = tq.VehicleParams.default()
OP = tq.hover(P)
SPIN = np.array([1.0, -1.0, 1.0, -1.0])
W_H = P.hover_speed


class Constant:
    """Commands the same input at every update."""

    state_names = ()

    def __init__(self, u):
        self.u = np.array(u, dtype=np.float64)

    def initial_state(self):
        return np.zeros(0)

    def __call__(self, t, x, z, ref, dt):
        return self.u.copy(), z


class Schedule:
    """``u_before`` until ``t_switch``, then ``u_after``."""

    state_names = ()

    def __init__(self, u_before, u_after, t_switch):
        self.a, self.b, self.ts = np.array(u_before, float), np.array(u_after, float), t_switch

    def initial_state(self):
        return np.zeros(0)

    def __call__(self, t, x, z, ref, dt):
        return (self.a if t < self.ts else self.b).copy(), z


class PD:
    """A smooth linear feedback around hover, tuned by hand (test only): collective for height,
    differential speeds for roll, pitch and yaw, opposite tilts for horizontal position."""

    state_names = ()

    def __init__(self, gain=1.0):
        self.g = gain

    def initial_state(self):
        return np.zeros(0)

    def __call__(self, t, x, z, ref, dt):
        e, g = x - ref.x, self.g
        coll = -(203.0 * e[11] + 95.0 * e[8]) * g
        roll = -(272.0 * e[3] + 38.0 * e[0]) * g
        pitch = -(272.0 * e[4] + 38.0 * e[1]) * g
        yaw = -(397.0 * e[5] + 139.0 * e[2]) * g
        dx = -(0.82 * e[9] + 0.57 * e[6]) * g
        dy = -(0.82 * e[10] + 0.57 * e[7]) * g
        u = ref.u.copy()
        u[:4] += SPIN * np.array([coll - pitch - yaw, coll + roll + yaw, coll + pitch - yaw, coll - roll + yaw])
        u[4:] += np.array([dx, dy, -dx, -dy])
        return u, z


class Counter:
    """z counts the updates; records the times it was called."""

    state_names = ("n",)

    def __init__(self):
        self.times = []

    def initial_state(self):
        return np.zeros(1)

    def __call__(self, t, x, z, ref, dt):
        self.times.append(t)
        return OP.u.copy(), z + 1.0


def hover_u(dOmega=(0, 0, 0, 0), alpha=(0, 0, 0, 0)):
    return np.concatenate([SPIN * (W_H + np.asarray(dOmega, float)), np.asarray(alpha, float)])


X0 = np.array([0.5, -0.3, 0.2, 0.2, -0.15, 0.3, 0.3, -0.2, 0.1, 0.4, -0.3, 0.2])


# ---------------------------------------------------------------------------------------------
# the scalar twin of model.dynamics

def test_scalar_rhs_equals_model_dynamics():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(300, 12)) * np.r_[[3.0] * 3, [1.0] * 3, [5.0] * 3, [10.0] * 3]
    U = np.c_[SPIN * rng.uniform(0, 838, size=(300, 4)), rng.uniform(-1.6, 1.6, size=(300, 4))]
    Wd = rng.normal(size=(300, 3)) * 4.0
    f = body_rhs(P)
    ours = np.array([f(x.tolist(), u.tolist(), *w.tolist()) for x, u, w in zip(X, U, Wd)])
    ref = tq.dynamics(X, U, P, wind=Wd)
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    still = np.array([f(x.tolist(), u.tolist(), 0.0, 0.0, 0.0) for x, u in zip(X, U)])
    np.testing.assert_allclose(still, tq.dynamics(X, U, P), rtol=1e-12, atol=1e-12 * np.abs(ref).max())


# ---------------------------------------------------------------------------------------------
# integrators

def test_rk4_converges_at_fourth_order_on_the_closed_loop():
    # The controller updates every 20 ms at the same times for every dt, so the input sequence is
    # the same and the loop is smooth within each hold interval: fourth order.
    cdt = 0.02

    def run(dt):
        return simulate(P, PD(), x0=X0, t_final=1.0, dt=dt, controller_dt=cdt, actuators="ideal")

    fine = run(cdt / 128)
    assert fine.status is SimStatus.COMPLETED
    dts = [cdt / 2, cdt / 4, cdt / 8, cdt / 16]
    errs = [np.abs(run(dt).x[-1] - fine.x[-1]).max() for dt in dts]
    assert np.all(np.diff(errs) < 0)
    assert 3.8 < loglog_slope(dts, errs) < 4.2


@pytest.mark.parametrize("method, rtol, atol", [("adaptive", 1e-10, 1e-12), ("rk45", 1e-6, 1e-8)])
def test_adaptive_agrees_with_fine_rk4_within_tolerance(method, rtol, atol):
    cdt = 0.02
    fine = simulate(P, PD(), x0=X0, t_final=1.0, dt=cdt / 128, controller_dt=cdt, actuators="ideal")
    ad = simulate(P, PD(), x0=X0, t_final=1.0, dt=cdt / 4, controller_dt=cdt, actuators="ideal",
                  integrator=method, rtol=rtol, atol=atol)
    assert ad.status is SimStatus.COMPLETED and ad.n_samples == 201
    assert ad.settings["integrator"] == Integrator(method).value
    np.testing.assert_array_equal(ad.t, fine.t[::32])
    err = np.abs(ad.x - fine.x[::32]).max()
    assert err < 100 * (rtol * np.abs(fine.x).max() + atol)


def test_adaptive_with_realistic_actuators_agrees_with_rk4():
    kw = dict(x0=X0, t_final=0.5, controller_dt=0.01, actuators="realistic")
    a = simulate(P, PD(), dt=1e-3, integrator="dop853", rtol=1e-10, atol=1e-12, **kw)
    b = simulate(P, PD(), dt=1e-4, **kw)
    np.testing.assert_allclose(a.x, b.x[::10], atol=1e-6)
    np.testing.assert_allclose(a.u, b.u[::10], atol=1e-4)


def test_ideal_constant_command_reproduces_open_loop_dynamics():
    u = hover_u(dOmega=(12, -5, 3, 8), alpha=(0.05, -0.02, 0.03, 0.01))
    wind = (1.0, -0.5, 0.2)
    dt, n = 1e-3, 300
    tr = simulate(P, Constant(u), x0=X0, t_final=n * dt, dt=dt, actuators="ideal", wind=wind, controller_dt=0.01)
    direct = rk4(lambda x: tq.dynamics(x, u, P, wind=np.array(wind)), X0, dt, n)
    np.testing.assert_allclose(tr.x, direct, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(tr.u, np.broadcast_to(u, (n + 1, 8)))
    np.testing.assert_array_equal(tr.u_cmd, np.broadcast_to(u, (n + 1, 8)))
    np.testing.assert_array_equal(tr.t, np.arange(n + 1) * dt)
    np.testing.assert_array_equal(tr.reference, np.broadcast_to(OP.x, (n + 1, 12)))
    assert tr.status is SimStatus.COMPLETED and tr.events == () and np.all(tr.saturation_time == 0)


def test_hover_is_an_equilibrium():
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=1.0, dt=1e-3)
    assert np.abs(tr.x).max() < 1e-12
    np.testing.assert_array_equal(tr.u, np.broadcast_to(OP.u, tr.u.shape))


def test_controller_rate_zero_order_hold_and_z_record():
    c = Counter()
    tr = simulate(P, c, x0=OP.x, t_final=0.1, dt=1e-3, controller_dt=0.01, record_every=1)
    assert np.allclose(c.times, np.arange(10) * 0.01, rtol=0, atol=1e-15)
    assert tr.z_names == ("n",) and tr.z.shape == (101, 1)
    # z at sample k: the state the last update received; the final update time shows its z_next.
    expected = np.r_[np.repeat(np.arange(10.0), 10), 10.0]
    np.testing.assert_array_equal(tr.z[:, 0], expected)


def test_record_every_keeps_every_nth_and_the_last_sample():
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.105, dt=1e-3, record_every=10)
    np.testing.assert_allclose(tr.t, np.r_[np.arange(11) * 0.01, 0.105], rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# actuators

def test_rotor_step_response_has_tau_up_and_tau_down():
    dt = 1e-4
    step = hover_u(dOmega=(100, -100, 0, 0))
    tr = simulate(P, Constant(step), x0=OP.x, t_final=0.1, dt=dt, u0=OP.u)
    assert tr.status is SimStatus.COMPLETED
    np.testing.assert_array_equal(tr.u[0], OP.u)
    k_up, k_down = round(P.tau_up / dt), round(P.tau_down / dt)
    frac = 1.0 - math.exp(-1.0)
    rise = (np.abs(tr.u[k_up, 0]) - W_H) / 100.0
    fall = (W_H - np.abs(tr.u[k_down, 1])) / 100.0
    assert rise == pytest.approx(frac, rel=1e-9)
    assert fall == pytest.approx(frac, rel=1e-9)
    # the other rotors stay put; Omega2 keeps its sign
    np.testing.assert_array_equal(tr.u[:, 2], OP.u[2])
    assert np.all(tr.u[:, 1] < 0)


def test_tilt_servo_never_exceeds_its_rate_limit():
    dt = 1e-4
    cmd = hover_u(alpha=(0.5, -0.5, 0.1, 0.0))
    tr = simulate(P, Constant(cmd), x0=OP.x, t_final=0.15, dt=dt, u0=OP.u)
    rates = np.diff(tr.u[:, 4:], axis=0) / dt
    assert np.abs(rates).max() <= P.tilt_rate_max * (1 + 1e-9)
    assert np.abs(rates[:, 0]).max() >= P.tilt_rate_max * (1 - 1e-9)  # the big step is rate limited
    assert np.abs(rates[:, 2]).max() < P.tilt_rate_max  # 0.1 rad < rate_max * tau_servo: not limited
    np.testing.assert_allclose(tr.u[-1, 4:6], [0.5, -0.5], atol=1e-3)


def test_actuator_states_start_at_the_operating_point_by_default():
    """Realistic actuators start at the reference's input at t = 0 (the trim input), not at the
    first command, and lag from there; an explicit u0 (saturated) overrides it."""
    dt = 1e-3
    cmd = hover_u(dOmega=(50, 0, 0, 0), alpha=(0.2, 0, 0, 0))
    tr = simulate(P, Schedule(cmd, OP.u, 0.05), x0=OP.x, t_final=0.01, dt=dt)
    np.testing.assert_array_equal(tr.u[0], OP.u)  # the default reference: hover
    np.testing.assert_array_equal(tr.u_cmd[0], cmd)
    w1 = tr.u[:, 0]
    assert np.all(np.diff(w1) > 0) and w1[-1] < cmd[0]  # rotor 1 lags up from hover towards the command
    tau = Actuators.realistic(P).tau_servo  # 0.2 rad below the rate limit: a first-order lag from 0
    np.testing.assert_allclose(tr.u[:, 4], 0.2 * (1.0 - np.exp(-tr.t / tau)), rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(tr.u[:, 1:4], np.broadcast_to(OP.u[1:4], (11, 3)))  # unchanged commands: at rest
    # another reference: its input at t = 0
    u_ref = hover_u(dOmega=(10, -10, 10, -10))
    ref = tq.Setpoint(x=OP.x, u=u_ref)
    np.testing.assert_array_equal(simulate(P, Schedule(cmd, OP.u, 0.05), x0=OP.x, t_final=0.002, dt=dt,
                                           reference=ref).u[0], u_ref)
    # an explicit u0, saturated
    u0 = np.array([2000.0, 100.0, 400.0, -400.0, 0.1, 0.0, 2.0, -0.3])
    tr0 = simulate(P, Schedule(cmd, OP.u, 0.05), x0=OP.x, t_final=0.002, dt=dt, u0=u0)
    np.testing.assert_array_equal(tr0.u[0], [P.omega_max, 0.0, 400.0, -400.0, 0.1, 0.0, P.alpha_max, -0.3])
    # a run that starts at the trim point with its trim command starts in equilibrium
    eq = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.01, dt=dt)
    np.testing.assert_array_equal(eq.u, np.broadcast_to(OP.u, eq.u.shape))


@pytest.mark.parametrize("kind", ["ideal", "realistic"])
def test_saturation_clips_keeps_spin_sign_and_is_counted(kind):
    cmd = np.array([1000.0, 100.0, 400.0, -400.0, 0.1, 0.0, 2.0, -0.3])  # Omega1 > max, Omega2 wrong sign, alpha3 > max
    tr = simulate(P, Schedule(OP.u, cmd, 0.05), x0=OP.x, t_final=0.2, dt=1e-3, actuators=kind, controller_dt=0.01)
    assert tr.status is SimStatus.COMPLETED
    np.testing.assert_allclose(tr.saturation_time, [0.15, 0.15, 0, 0, 0, 0, 0.15, 0], rtol=0, atol=1e-12)
    assert np.all(tr.u[:, 0] <= P.omega_max) and np.all(tr.u[:, [0, 2]] >= 0) and np.all(tr.u[:, [1, 3]] <= 0)
    assert np.all(np.abs(tr.u[:, 4:]) <= P.alpha_max)
    np.testing.assert_array_equal(tr.u_cmd[-1], cmd)  # the raw command is recorded
    sat = [e for e in tr.events if e.kind is EventKind.SATURATION]
    assert [e.message.split()[0] for e in sat] == ["Omega1", "Omega2", "alpha3"]
    assert all(e.time == pytest.approx(0.05) for e in sat)
    assert "wrong spin sign" in sat[1].message
    if kind == "ideal":
        np.testing.assert_array_equal(tr.u[-1], [P.omega_max, 0.0, 400.0, -400.0, 0.1, 0.0, P.alpha_max, -0.3])
    assert "saturated: Omega1 0.15 s" in tr.message


def test_unsaturated_actuators_pass_commands_through():
    act = Actuators.ideal(P, saturate=False)
    cmd = np.array([1000.0, 100.0, 400.0, -400.0, 0.1, 0.0, 2.0, -0.3])
    tr = simulate(P, Constant(cmd), x0=OP.x, t_final=0.01, dt=1e-3, actuators=act)
    np.testing.assert_array_equal(tr.u[0], cmd)
    assert np.all(tr.saturation_time == 0)


def test_actuators_validate_and_name_their_kind():
    a = Actuators.realistic(P)
    assert a.kind is ActuatorModel.REALISTIC and a.tau_up == P.tau_up and a.tau_down == P.tau_down
    assert a.tilt_rate_max == P.tilt_rate_max and a.tau_servo == 0.02 and a.n_states == 8
    assert Actuators.ideal(P).n_states == 0
    with pytest.raises(InputError, match="tau_servo"):
        a.replace(tau_servo=0.0)
    with pytest.raises(InputError, match="'magic'"):
        Actuators(kind="magic", omega_max=1.0, alpha_max=1.0)


# ---------------------------------------------------------------------------------------------
# events

class NaNAfter(PD):
    def __init__(self, t_bad):
        super().__init__()
        self.t_bad = t_bad

    def __call__(self, t, x, z, ref, dt):
        u, z = super().__call__(t, x, z, ref, dt)
        if t >= self.t_bad:
            u[2] = np.nan
        return u, z


def test_nan_command_ends_with_diverged_and_keeps_the_trajectory():
    tr = simulate(P, NaNAfter(0.25), x0=X0, t_final=1.0, dt=1e-3, controller_dt=0.01)
    assert tr.status is SimStatus.DIVERGED
    assert "t = 0.25 s" in tr.message and "Omega3" in tr.message and "\n" not in tr.message
    assert tr.t[-1] == pytest.approx(0.25) and tr.n_samples == 251
    assert np.all(np.isfinite(tr.x))
    assert tr.events[-1].kind is EventKind.DIVERGED and tr.events[-1].time == pytest.approx(0.25)


def test_destabilizing_gain_diverges_with_time_in_message():
    act = Actuators.ideal(P, saturate=False)
    tr = simulate(P, PD(gain=-20.0), x0=X0, t_final=5.0, dt=1e-3, actuators=act)
    assert tr.status is SimStatus.DIVERGED, tr.message
    assert "between t = 0.004 s and 0.005 s" in tr.message
    assert tr.t[-1] < 5.0 and np.all(np.isfinite(tr.x))
    assert f"trajectory kept up to t = {tr.t[-1]:.6g} s" in tr.message
    assert tr.events[-1].kind is EventKind.DIVERGED and tr.events[-1].time > tr.t[-1] - 1e-12


def test_divergence_keeps_the_last_good_sample_when_decimating():
    act = Actuators.ideal(P, saturate=False)
    tr = simulate(P, PD(gain=-20.0), x0=X0, t_final=5.0, dt=1e-3, actuators=act, record_every=3)
    assert tr.status is SimStatus.DIVERGED
    np.testing.assert_allclose(tr.t, [0.0, 0.003, 0.004], rtol=0, atol=1e-15)


def test_adaptive_solver_reports_divergence_and_runaway():
    def bad_wind(t):
        return np.array([0.0, 0.0, np.nan if t > 0.0305 else 0.0])

    tr = simulate(P, PD(), x0=X0, t_final=1.0, dt=1e-3, controller_dt=0.01, integrator="adaptive", wind=bad_wind)
    assert tr.status is SimStatus.DIVERGED, tr.message
    assert "between t = 0.03 s and 0.04 s" in tr.message and tr.t[-1] == pytest.approx(0.03)
    # A blow-up that stays finite makes the error-controlled steps ever smaller: it is stopped.
    act = Actuators.ideal(P, saturate=False)
    tr = simulate(P, PD(gain=-20.0), x0=X0, t_final=5.0, dt=1e-3, actuators=act, integrator="adaptive")
    assert tr.status in (SimStatus.SOLVER_FAILED, SimStatus.DIVERGED) and "diverging" in tr.message
    assert tr.t[-1] < 0.01 and tr.events[-1].kind.value == tr.status.value


def test_euler_singularity_stops_with_status_singular():
    x0 = OP.x.copy()
    x0[4], x0[1] = math.radians(80.0), 2.0  # pitching up at 2 rad/s
    tr = simulate(P, Constant(OP.u), x0=x0, t_final=1.0, dt=1e-3, actuators="ideal")
    assert tr.status is SimStatus.SINGULAR
    assert abs(math.cos(tr.x[-1, 4])) < COS_THETA_MIN <= abs(math.cos(tr.x[-2, 4]))
    assert tr.events[-1].kind is EventKind.SINGULAR and "cos theta" in tr.message


def test_ground_contact_stops_with_status_ground():
    x0 = OP.x.copy()
    x0[11] = 0.1
    off = np.zeros(8)
    tr = simulate(P, Constant(off), x0=x0, t_final=1.0, dt=1e-3, actuators="ideal", ground=True)
    assert tr.status is SimStatus.GROUND and tr.x[-1, 11] < 0 <= tr.x[-2, 11]
    k = P.kdz / P.m  # free fall with linear drag: zE(t) = h - (g/k) (t - (1 - exp(-k t))/k)
    t_hit = brentq(lambda t: 0.1 - P.g / k * (t - (1 - math.exp(-k * t)) / k), 0.01, 1.0)
    assert t_hit <= tr.t[-1] < t_hit + 1e-3
    free = simulate(P, Constant(off), x0=x0, t_final=0.3, dt=1e-3, actuators="ideal")
    assert free.status is SimStatus.COMPLETED and free.x[-1, 11] < 0


# ---------------------------------------------------------------------------------------------
# wind

def test_gust_shape():
    g = Gust1Cosine((0.0, 3.0, -1.0), 1.0, 0.5)
    np.testing.assert_allclose(g(1.25), [0.0, 3.0, -1.0], rtol=1e-15)
    for t in (0.0, 0.999, 1.5001, 10.0):
        np.testing.assert_array_equal(g(t), np.zeros(3))
    np.testing.assert_allclose(g(1.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(g(1.5), 0.0, atol=1e-15)
    np.testing.assert_allclose(g(1.125), [0, 1.5, -0.5], rtol=1e-12)
    with pytest.raises(InputError, match="duration"):
        Gust1Cosine((0, 1, 0), 0.0, 0.0)


def test_dryden_is_reproducible_and_seeded():
    a = DrydenTurbulence(3, 1.5, 20.0, 5.0, dt=0.01)
    b = DrydenTurbulence(3, 1.5, 20.0, 5.0, dt=0.01)
    c = DrydenTurbulence(4, 1.5, 20.0, 5.0, dt=0.01)
    ts = [7.3, 0.0, 2.005, 50.0, 2.0]
    va = np.array([a(t) for t in ts])
    vb = np.array([b(t) for t in reversed(ts)])[::-1]  # query order does not matter
    np.testing.assert_array_equal(va, vb)
    assert np.abs(va - np.array([c(t) for t in ts])).max() > 0.1
    np.testing.assert_allclose(a(2.005), 0.5 * (a(2.0) + a(2.01)), rtol=1e-12)  # linear in between
    s = a.samples(100_000)
    np.testing.assert_allclose(s.std(axis=0), 1.5, rtol=0.15)
    assert a == b and a != c


def test_wind_sums():
    w = ConstantWind((1.0, 0.0, 0.0)) + Gust1Cosine((0.0, 2.0, 0.0), 0.0, 1.0)
    assert isinstance(w, WindSum) and len(w.terms) == 2
    np.testing.assert_allclose(w(0.5), [1.0, 2.0, 0.0])
    np.testing.assert_allclose(sum([ConstantWind(1.0), ConstantWind((0, 1, 0))])(0.0), [1, 2, 1])


def test_constant_wind_drifts_the_hovering_vehicle():
    wx = 2.0
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=2.0, dt=1e-3, actuators="ideal", wind=ConstantWind((wx, 0, 0)))
    t = tr.t
    # drag on the relative velocity, no moment: u' = -kdx/m (u - wx), the body stays level.
    u_exact = wx * (1 - np.exp(-P.kdx / P.m * t))
    x_exact = wx * (t - P.m / P.kdx * (1 - np.exp(-P.kdx / P.m * t)))
    np.testing.assert_allclose(tr.x[:, 6], u_exact, atol=1e-10)
    np.testing.assert_allclose(tr.x[:, 9], x_exact, atol=1e-10)
    assert np.abs(tr.x[:, [0, 1, 2, 3, 4, 5, 7, 8, 10, 11]]).max() < 1e-12


def test_gust_pushes_and_turbulence_acts():
    gust = Gust1Cosine((0.0, 3.0, 0.0), 0.1, 0.4)
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.6, dt=1e-3, actuators="ideal", wind=gust)
    assert np.all(tr.x[tr.t <= 0.1, 10] == 0) and tr.x[-1, 10] > 0.01
    turb = DrydenTurbulence(1, 1.0, 10.0, 5.0)
    a = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.3, dt=1e-3, actuators="ideal", wind=turb)
    b = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.3, dt=1e-3, actuators="ideal", wind=DrydenTurbulence(1, 1.0, 10.0, 5.0))
    np.testing.assert_array_equal(a.x, b.x)
    assert np.abs(a.x[-1, 6:9]).max() > 1e-3


# ---------------------------------------------------------------------------------------------
# trajectory files

def test_save_load_round_trip_is_exact(tmp_path):
    tr = simulate(P, NaNAfter(0.05), x0=X0, t_final=0.1, dt=1e-3, controller_dt=0.01,
                  wind=ConstantWind((1, 2, 3)))
    c = Counter()
    tr2 = simulate(P, c, x0=X0, t_final=0.02, dt=1e-3)
    for t in (tr, tr2):
        path = t.save(tmp_path / "run.npz")
        back = Trajectory.load(path)
        for name in ("t", "x", "u_cmd", "u", "reference", "z", "saturation_time"):
            a, b = getattr(t, name), getattr(back, name)
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), name
        assert back.events == t.events and back.status is t.status and back.message == t.message
        assert back.z_names == t.z_names and back.state_names == t.state_names and back.input_names == t.input_names
        assert dict(back.units) == dict(t.units) and dict(back.settings) == dict(t.settings)
    assert tr.status is SimStatus.DIVERGED and len(tr.events) >= 1
    with pytest.raises(InputError, match="not a saved"):
        Trajectory.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("junk")
    with pytest.raises(InputError, match="not a saved"):
        Trajectory.load(tmp_path / "junk.npz")


def test_to_csv_header_and_rows(tmp_path):
    tr = simulate(P, PD(), x0=X0, t_final=0.05, dt=1e-3)
    path = tr.to_csv(tmp_path / "out" / "trajectory.csv")
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    assert len(header) == 41 and len(lines) == 1 + tr.n_samples
    assert header[:3] == ["t [s]", "p [rad/s]", "q [rad/s]"]
    assert "phi [rad]" in header and "zE [m]" in header and "u [m/s]" in header
    assert header[13] == "Omega1_cmd [rad/s]" and header[20] == "alpha4_cmd [rad]"
    assert header[21] == "Omega1 [rad/s]" and header[28] == "alpha4 [rad]"
    assert header[29] == "p_ref [rad/s]" and header[40] == "zE_ref [m]"
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(data, tr.table())  # %.17g round-trips


def test_trajectory_arrays_are_read_only():
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.01, dt=1e-3)
    with pytest.raises(ValueError):
        tr.x[0, 0] = 1.0


# ---------------------------------------------------------------------------------------------
# progress

class _TTY(io.StringIO):
    def isatty(self):
        return True


def test_progress_option_is_silent_off_a_terminal(capsys):
    tr = simulate(P, Constant(OP.u), x0=OP.x, t_final=0.01, dt=1e-3, progress=True)
    assert tr.completed and capsys.readouterr().err == ""


def test_progress_draws_only_on_a_terminal_and_erases():
    s = _TTY()
    bar = Progress(10.0, stream=s, delay=0.0, interval=0.0)
    for i in range(128):
        bar.update(i * 0.05)
    assert "%" in s.getvalue() and "t = " in s.getvalue()
    bar.close()
    assert s.getvalue().endswith("\r")
    quiet = io.StringIO()
    bar = Progress(10.0, stream=quiet, delay=0.0, interval=0.0)
    for i in range(128):
        bar.update(i)
    bar.close()
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------------------------------------
# input checks

def _one_line(exc_info):
    msg = str(exc_info.value)
    assert "\n" not in msg and msg
    return msg


@pytest.mark.parametrize("kwargs, match", [
    (dict(integrator="euler"), "unknown integrator 'euler'"),
    (dict(integrator=3), "integrator"),
    (dict(actuators="perfect"), "unknown actuator model 'perfect'"),
    (dict(actuators=1), "actuators"),
    (dict(controller_dt=0.0015), "controller_dt = 0.0015 s is not an integer multiple of dt"),
    (dict(controller_dt=-0.01), "controller_dt"),
    (dict(x0=[0.0] * 11), r"x0 must have shape \(12,\)"),
    (dict(x0=[np.nan] + [0.0] * 11), "x0 must be finite"),
    (dict(x0=np.eye(3)), "x0"),
    (dict(t_final=0.0), "t_final = 0.0: must be > 0"),
    (dict(t_final=-1.0), "t_final"),
    (dict(t_final=float("inf")), "t_final"),
    (dict(t_final=0.0105), "t_final = 0.0105 s is not an integer multiple"),
    (dict(dt=0.0), "dt = 0.0"),
    (dict(dt=1.0), "longer than t_final"),
    (dict(record_every=0), "record_every"),
    (dict(u0=OP.u, actuators="ideal"), "u0"),
    (dict(u0=[1.0, 2.0]), "u0"),
    (dict(wind="strong"), "wind"),
    (dict(wind=lambda t: np.zeros(2)), r"wind\(0\)"),
    (dict(reference="hover"), "reference"),
    (dict(reference=lambda t: OP.x), "Setpoint"),
    (dict(rtol=0.0), "rtol"),
    (dict(ground="yes"), "ground"),
    (dict(x0=np.r_[[0.0] * 4, math.pi / 2, [0.0] * 7]), "singularity"),
    (dict(x0=np.r_[[0.0] * 11, -1.0], ground=True), "below the ground"),
])
def test_bad_options_raise_one_line_input_errors(kwargs, match):
    base = dict(x0=OP.x, t_final=0.1, dt=1e-3)
    base.update(kwargs)
    with pytest.raises(InputError, match=match) as exc:
        simulate(P, Constant(OP.u), **base)
    _one_line(exc)


def test_bad_controllers_raise_input_errors():
    with pytest.raises(InputError, match="does not implement") as exc:
        simulate(P, lambda t, x, z, r, dt: (OP.u, z), x0=OP.x, t_final=0.1, dt=1e-3)
    _one_line(exc)
    with pytest.raises(InputError, match=r"u_cmd of shape \(4,\)") as exc:
        simulate(P, Constant(OP.u[:4]), x0=OP.x, t_final=0.1, dt=1e-3)
    _one_line(exc)
    with pytest.raises(InputError, match="params"):
        simulate(P.to_dict(), Constant(OP.u), x0=OP.x, t_final=0.1, dt=1e-3)


def test_enums_accept_their_values():
    assert Integrator("adaptive") is Integrator.DOP853 and Integrator("rk4") is Integrator.RK4
    assert ActuatorModel("ideal") is ActuatorModel.IDEAL
    assert SimStatus("completed") is SimStatus.COMPLETED
    with pytest.raises(InputError, match="unknown simulation status"):
        SimStatus("fine")


"""The "full" fidelity: rotor and tilt reaction torques, tilt-dependent inertia (docs/model.md,
"Full fidelity: rotor and tilt reaction torques")."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import fidelity as fd
from tiltquad import symbolic
from tiltquad.state import SPIN_SIGNS

from helpers import rk4

P = tq.VehicleParams.default()


def random_point(rng, n=6):
    x = rng.normal(size=(n, 12)) * np.r_[[2.0] * 3, [0.5] * 3, [3.0] * 3, [10.0] * 3]
    u = np.concatenate([rng.uniform(-838, 838, (n, 4)), rng.uniform(-1.5, 1.5, (n, 4))], axis=1)
    u_rate = rng.normal(size=(n, 8)) * np.r_[[3e4] * 4, [10.0] * 4]
    alpha_accel = rng.normal(size=(n, 4)) * 300.0
    wind = rng.normal(size=(n, 3)) * 3.0
    return x, u, u_rate, alpha_accel, wind


def test_jm_t_default_is_half_jm_and_optional_in_files():
    assert P.JM_t == P.JM / 2 == 1.6785e-5
    d = P.to_dict()
    del d["JM_t"]
    Q = tq.VehicleParams.from_dict(d)
    assert Q.JM_t == Q.JM / 2
    with pytest.raises(tq.ParamsError, match=r"key 'JM_t' = -1.0"):
        P.replace(JM_t=-1.0)


def test_symbolic_axes_and_inertia_derive_the_numeric_ones():
    """The twin builds n_i = R_i(αi) e_z and J(α) from rotations; equal to the closed forms."""
    S = symbolic.symbols()
    T = symbolic.full_terms()
    rng = np.random.default_rng(3)
    for _ in range(3):
        alpha = rng.uniform(-1.5, 1.5, 4)
        sub = S.full_param_values(P) | dict(zip(S.inputs[4:], alpha))
        n = np.array(T["axes"].xreplace(sub).evalf(), dtype=float).T
        J = np.array(T["J_alpha"].xreplace(sub).evalf(), dtype=float)
        np.testing.assert_allclose(n, tq.rotor_axes(alpha) if hasattr(tq, "rotor_axes") else
                                   tq.model.rotor_axes(alpha), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(J, fd.inertia(alpha, P), rtol=1e-13, atol=1e-18)
        assert J[0, 1] == 0.0 and J[1, 0] == 0.0  # tilts along the arms never couple x and y


def test_symbolic_equals_numeric_full_at_random_points():
    rng = np.random.default_rng(11)
    f_sym = symbolic.full_dynamics_function()
    for Q in (P, P.replace(JM_t=3 * P.JM, JM=2e-4)):
        x, u, ur, aa, w = random_point(rng)
        num = tq.dynamics(x, u, Q, wind=w, fidelity="full", u_rate=ur, alpha_accel=aa)
        sym = f_sym(x, u, Q, w, u_rate=ur, alpha_accel=aa)
        np.testing.assert_allclose(num, sym, rtol=1e-12, atol=1e-12 * np.abs(sym).max())
        # the rates matter: the full model differs from the quasi-static one here
        assert np.abs(num[:, :3] - tq.dynamics(x, u, Q, wind=w)[:, :3]).max() > 1.0


def test_batch_equals_loop_of_points():
    rng = np.random.default_rng(5)
    x, u, ur, aa, w = random_point(rng, 4)
    batch = tq.dynamics(x, u, P, wind=w, fidelity="full", u_rate=ur, alpha_accel=aa)
    for k in range(4):
        one = tq.dynamics(x[k], u[k], P, wind=w[k], fidelity="full", u_rate=ur[k], alpha_accel=aa[k])
        assert np.array_equal(one, batch[k])


def test_constant_inputs_and_isotropic_assembly_reduce_to_quasi_static():
    """J(α) = J + (JM - JM_t) Σ (n nᵀ - e_z e_zᵀ): with JM_t = JM the assembly's inertia is
    isotropic, so turning it changes nothing, and with u_rate = alpha_accel = 0 the full model is
    today's model to rounding, at any tilt. With JM_t ≠ JM that holds only at α = 0."""
    rng = np.random.default_rng(7)
    x, u, ur, aa, w = random_point(rng, 8)
    zeros8, zeros4 = np.zeros((8, 8)), np.zeros((8, 4))
    Q = P.replace(JM_t=P.JM)
    qs = tq.dynamics(x, u, Q, wind=w)
    full = tq.dynamics(x, u, Q, wind=w, fidelity="full", u_rate=zeros8, alpha_accel=zeros4)
    np.testing.assert_allclose(full, qs, rtol=1e-13, atol=1e-13 * np.abs(qs).max())
    np.testing.assert_array_equal(fd.inertia(u[:, 4:], Q), np.broadcast_to(np.diag([Q.Jxx, Q.Jyy, Q.Jzz]), (8, 3, 3)))
    # default JM_t = JM/2: equal at zero tilt, different (J(α) ≠ J) at a tilt
    u0 = u.copy()
    u0[:, 4:] = 0.0
    np.testing.assert_allclose(tq.dynamics(x, u0, P, wind=w, fidelity="full", u_rate=zeros8, alpha_accel=zeros4),
                               tq.dynamics(x, u0, P, wind=w), rtol=1e-13, atol=1e-13 * np.abs(qs).max())
    diff = tq.dynamics(x, u, P, wind=w, fidelity="full", u_rate=zeros8, alpha_accel=zeros4) - tq.dynamics(x, u, P, wind=w)
    assert np.abs(diff[:, :3]).max() > 1e-4


def test_reaction_torque_of_a_spin_up_matches_the_issue_estimate():
    """Rotor 1 stepping from hover towards Ω_max through the 12.5 ms lag at the level hover:
    ṙ = -JM Ω̇ / Jzz ≈ -89 rad/s² (issue 13), nothing of it in the quasi-static model."""
    op = tq.hover(P)
    Om_dot = (P.omega_max - P.hover_speed) / P.tau_up
    ur = np.array([Om_dot, 0, 0, 0, 0, 0, 0, 0.0])
    full = tq.dynamics(op.x, op.u, P, fidelity="full", u_rate=ur, alpha_accel=np.zeros(4))
    assert full[2] == pytest.approx(-P.JM * Om_dot / P.Jzz, rel=1e-12)
    assert full[2] == pytest.approx(-88.7, abs=0.1)
    assert abs(tq.dynamics(op.x, op.u, P)[2]) < 1e-12


@pytest.mark.parametrize("bad, match", [
    (dict(fidelity="exact"), r"unknown fidelity 'exact'"),
    (dict(fidelity="full"), r"fidelity 'full' needs u_rate"),
    (dict(fidelity="full", u_rate=np.zeros(7), alpha_accel=np.zeros(4)), r"u_rate must have shape \(\.\.\., 8\)"),
    (dict(fidelity="full", u_rate=np.zeros(8), alpha_accel=[np.nan] * 4), r"alpha_accel"),
])
def test_bad_fidelity_arguments_fail_in_one_line(bad, match):
    op = tq.hover(P)
    with pytest.raises(tq.InputError, match=match) as e:
        tq.dynamics(op.x, op.u, P, **bad)
    assert "\n" not in str(e.value)


# ---------------------------------------------------------------------------- conservation
def free_space():
    """No gravity, no drag, no drag torque, no thrust: only internal torques act. VehicleParams
    refuses kp = 0 (a vehicle needs thrust), so it is set on the copy directly."""
    Q = P.replace(g=0.0, b=0.0, kdx=0.0, kdy=0.0, kdz=0.0)
    object.__setattr__(Q, "kp", 0.0)
    return Q


# Prescribed smooth actuator motions: Ωi(t) = si (A + B sin(wi t + ci)), αi(t) = a sin(vi t + di).
W_OM, C_OM = np.array([7.0, 11.0, 5.0, 9.0]), np.array([0.1, 1.3, 2.2, 0.7])
W_AL, C_AL = np.array([6.0, 4.0, 8.0, 10.0]), np.array([0.4, 2.0, 1.1, 0.2])
SIGN = np.array(SPIN_SIGNS)


def actuators_at(t):
    Om = SIGN * (500.0 + 300.0 * np.sin(W_OM * t + C_OM))
    Om_d = SIGN * 300.0 * W_OM * np.cos(W_OM * t + C_OM)
    al = 0.8 * np.sin(W_AL * t + C_AL)
    al_d = 0.8 * W_AL * np.cos(W_AL * t + C_AL)
    al_dd = -0.8 * W_AL**2 * np.sin(W_AL * t + C_AL)
    return np.r_[Om, al], np.r_[Om_d, al_d], al_dd


def momentum_drift(Q, fidelity, dt, t_final=0.5):
    """Largest |L(t) - L(0)| of the inertial angular momentum over an RK4 run with step dt."""
    def f(y):
        u, ur, aa = actuators_at(y[12])
        xd = tq.dynamics(y[:12], u, Q, fidelity=fidelity, u_rate=ur, alpha_accel=aa)
        return np.r_[xd, 1.0]
    x0 = np.zeros(12)
    x0[:3] = [1.0, -0.6, 0.8]
    x0[3:6] = [0.2, -0.1, 0.3]
    ys = rk4(f, np.r_[x0, 0.0], dt, round(t_final / dt))
    L = np.array([fd.inertial_angular_momentum(y[:12], actuators_at(y[12])[0], actuators_at(y[12])[1][4:], Q)
                  for y in ys])
    return np.abs(L - L[0]).max(), np.abs(L[0]).max()


def test_free_space_angular_momentum_is_conserved_to_rk4_order():
    """Motors changing speed and servos moving (internal torques only): the total angular momentum
    of body + assemblies + rotors drifts like dt⁴ under "full", down to < 1e-9; the quasi-static
    model, which leaves those torques out, drifts by the order of the momentum itself."""
    Q = free_space()
    steps = [4e-3, 2e-3, 1e-3, 5e-4]
    drift = [momentum_drift(Q, "full", dt)[0] for dt in steps]
    slopes = np.diff(np.log(drift)) / np.diff(np.log(steps))
    assert np.all((slopes > 3.6) & (slopes < 4.4)), (drift, slopes)
    assert drift[-1] < 1e-9
    qs, L0 = momentum_drift(Q, "quasi-static", steps[-1])
    assert qs > 0.3 * L0 and qs > 1e-3


# ---------------------------------------------------------------------------- actuators, simulate
class Schedule:
    """Open loop: the hover input, then at t = t_step rotor 1 and the tilts 1 and 3 step."""

    state_names = ()

    def __init__(self, u0, du, t_step=0.02):
        self.u0, self.du, self.t_step = np.asarray(u0, float), np.asarray(du, float), t_step

    def initial_state(self):
        return np.zeros(0)

    def __call__(self, t, x, z, ref, dt):
        return (self.u0 + (self.du if t >= self.t_step else 0.0)), z


def test_scalar_twin_equals_numpy_full():
    rng = np.random.default_rng(21)
    f = fd.scalar_rhs(P)
    x, u, ur, aa, w = random_point(rng, 20)
    ref = tq.dynamics(x, u, P, wind=w, fidelity="full", u_rate=ur, alpha_accel=aa)
    got = np.array([f(*(a.tolist() for a in (x[k], u[k], ur[k], aa[k])), *w[k]) for k in range(20)])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-13 * np.abs(ref).max())


def test_second_order_servo_step_overshoot_and_rate_limit():
    """Small step: overshoot exp(-ζπ/√(1-ζ²)) ≈ 1.5 % (ζ = 0.8); large step: the tilt rate
    approaches but never exceeds tilt_rate_max; α̈ stays finite (≤ 2ζω_n · 2 rate_max)."""
    act = tq.Actuators.realistic(P, servo="second-order")
    assert act.n_states == 12 and act.servo_omega_n == 50.0 and act.servo_zeta == 0.8
    dt, z, wn = 1e-4, act.servo_zeta, act.servo_omega_n
    for step in (0.02, 1.0):
        a = [0.0] * 12
        c = [0.0] * 4 + [step, 0.0, 0.0, 0.0]
        peak, max_rate, max_acc = 0.0, 0.0, 0.0
        for _ in range(int(0.5 / dt)):
            r = act.rates(a, c)
            max_acc = max(max_acc, abs(r[8]))
            a = [ai + dt * ri for ai, ri in zip(a, r)]  # explicit Euler is enough at this step
            peak, max_rate = max(peak, a[4]), max(max_rate, a[8])
        assert a[4] == pytest.approx(step, rel=1e-3)
        if step < 0.1:
            assert (peak - step) / step == pytest.approx(math.exp(-z * math.pi / math.sqrt(1 - z * z)), abs=2e-3)
        else:
            assert 0.99 * P.tilt_rate_max < max_rate <= P.tilt_rate_max
        assert max_acc <= 2 * z * wn * 2 * P.tilt_rate_max


def test_simulate_full_hover_is_an_equilibrium_and_needs_second_order_servos():
    op = tq.hover(P)
    ctrl = Schedule(op.u, np.zeros(8))
    tr = tq.simulate(P, ctrl, x0=op.x, t_final=0.1, dt=1e-3, fidelity="full")
    assert tr.status.value == "completed" and tr.settings["fidelity"] == "full"
    assert np.abs(tr.x).max() < 1e-12
    assert tr.settings["actuators"]["servo"] == "second-order"
    for bad in ("ideal", tq.Actuators.realistic(P)):
        with pytest.raises(tq.InputError, match=r"fidelity 'full' needs .* second-order servo"):
            tq.simulate(P, ctrl, x0=op.x, t_final=0.1, dt=1e-3, fidelity="full", actuators=bad)


def test_simulate_full_feels_the_reaction_torques():
    """Open loop from hover: rotor 1 steps up and rotors 1 and 3 (same spin) tilt their axes
    towards +x, as a translation along x commands (α1 = -α3). The quasi-static model with the
    same second-order servos sees only the thrust change; "full" adds the spin-up reaction about
    z and the gyroscopic roll torque 2 JM Ω α̇ of the two tilting rotors."""
    op = tq.hover(P)
    du = np.zeros(8)
    du[0], du[4], du[6] = 100.0, 0.3, -0.3
    ctrl = Schedule(op.u, du)
    act = tq.Actuators.realistic(P, servo="second-order")
    runs = {f: tq.simulate(P, ctrl, x0=op.x, t_final=0.1, dt=1e-3, actuators=act, fidelity=f)
            for f in ("quasi-static", "full")}
    qs, full = runs["quasi-static"], runs["full"]
    np.testing.assert_array_equal(qs.u, full.u)  # same actuator trajectories
    d_att = np.degrees(np.abs(full.x[:, 3:6] - qs.x[:, 3:6]).max(axis=0))
    assert d_att[0] > 2.0   # roll, degrees after 0.1 s
    assert full.x[-1, 2] < qs.x[-1, 2] - 0.1  # rotor 1 (CCW) spinning up yaws the body clockwise


# ---------------------------------------------------------------------------- compiled
def test_c_printed_from_the_twin_equals_numeric_full(tmp_path):
    """tq_dynamics_full_soa (C printed from symbolic.rhs_full) == tq.dynamics(fidelity="full")."""
    import ctypes
    import os

    import dataclasses

    from tiltquad.compiled import loader, toolchain
    from tiltquad.compiled.c_source import full_dynamics_source

    if toolchain.find_compiler(os.environ.get("CC")) is None:
        pytest.skip("no C compiler found")
    extra = full_dynamics_source()
    variants = [dataclasses.replace(v, extra=extra) for v in toolchain.variants(None, None)]
    lib, errors = None, []
    for v in variants:  # as the loader does: the first variant that builds here
        try:
            lib = loader.load_variant(v, cache=tmp_path).lib
            break
        except (RuntimeError, OSError) as exc:
            errors.append(str(exc)[:300])
    assert lib is not None, errors  # a compiler is there: the generated C must build
    fn = lib.tq_dynamics_full_soa
    dp = ctypes.c_void_p
    fn.argtypes = [ctypes.c_long] + [dp] * 7 + [ctypes.c_int]
    fn.restype = None
    rng = np.random.default_rng(31)
    n = 37  # not a multiple of the block: padded lanes
    x, u, ur, aa, w = random_point(rng, n)
    Q = P.replace(JM_t=2.5 * P.JM)
    prm = np.array([getattr(Q, k) for k in tq.state.MODEL_PARAM_NAMES] + [Q.JM_t])
    soa = [np.ascontiguousarray(a.T) for a in (x, u, ur, aa, np.tile(prm, (n, 1)), w)]
    out = np.empty((12, n))
    fn(n, *(a.ctypes.data for a in soa), out.ctypes.data, 1)
    ref = tq.dynamics(x, u, Q, wind=w, fidelity="full", u_rate=ur, alpha_accel=aa)
    np.testing.assert_allclose(out.T, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_batch_full_equals_simulate_full_and_refuses_mixed_servos():
    """simulate_batch(fidelity="full") (the compiled 24-state loop with tq_rhs_full printed from the
    twin) equals tq.simulate(fidelity="full") vehicle by vehicle; a second-order servo with the
    quasi-static batch, or "full" with first-order servos, is refused in one line."""
    from tiltquad.sim.scenarios import make_controller

    ctrl = make_controller("lqr", P, dt=1e-3)
    rng = np.random.default_rng(4)
    x0 = np.zeros((3, 12))
    x0[:, 9:12] = rng.normal(size=(3, 3)) * 0.3
    x0[:, 3:5] = rng.normal(size=(3, 2)) * 0.2
    b = tq.simulate_batch(P, ctrl, x0=x0, t_final=0.3, dt=1e-3, fidelity="full")
    for i in range(3):
        tr = tq.simulate(P, ctrl, x0=x0[i], t_final=0.3, dt=1e-3, fidelity="full")
        qs = tq.simulate(P, ctrl, x0=x0[i], t_final=0.3, dt=1e-3)
        np.testing.assert_allclose(b.final_state[i], tr.x[-1], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.final_actuators[i], tr.u[-1], rtol=1e-12, atol=1e-12)
        assert np.abs(tr.x[-1] - qs.x[-1]).max() > 1e-4  # the fidelity matters on these flights
    for kw in (dict(actuators=tq.Actuators.realistic(P, servo="second-order")),
               dict(actuators=tq.Actuators.realistic(P), fidelity="full")):
        with pytest.raises(tq.InputError, match="servo") as e:
            tq.simulate_batch(P, ctrl, x0=np.zeros(12), t_final=0.01, dt=1e-3, **kw)
        assert "\n" not in str(e.value)

"""First-principles invariants of the numeric model (tiltquad.model)."""

from __future__ import annotations

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import model
from helpers import Rx, Ry, Rz, hat, loglog_slope, rk4

P = tq.VehicleParams.default()


def random_states(rng, n, rate=2.0, angle=1.2, vel=5.0, pos=10.0):
    x = np.empty((n, 12))
    x[:, 0:3] = rng.uniform(-rate, rate, (n, 3))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4] = rng.uniform(-angle, angle, n)
    x[:, 5] = rng.uniform(-np.pi, np.pi, n)
    x[:, 6:9] = rng.uniform(-vel, vel, (n, 3))
    x[:, 9:12] = rng.uniform(-pos, pos, (n, 3))
    return x


def random_inputs(rng, n, signed=True):
    u = np.empty((n, 8))
    w = rng.uniform(0.0, P.omega_max, (n, 4))
    u[:, 0:4] = w * (rng.choice([-1.0, 1.0], (n, 4)) if signed else np.array([1, -1, 1, -1]))
    u[:, 4:8] = rng.uniform(-P.alpha_max, P.alpha_max, (n, 4))
    return u


def test_hover_is_equilibrium():
    w = np.sqrt(P.m * P.g / (4 * P.kp))
    u = np.array([w, -w, w, -w, 0, 0, 0, 0])
    for x_pos, psi in [((0, 0, 0), 0.0), ((3.0, -2.0, 10.0), 1.1)]:
        x = np.zeros(12)
        x[9:12] = x_pos
        x[5] = psi
        assert np.max(np.abs(tq.dynamics(x, u, P))) <= 1e-12


def test_batched_equals_scalar_bitwise():
    rng = np.random.default_rng(1)
    n = 200
    x, u = random_states(rng, n), random_inputs(rng, n)
    wind = rng.normal(0, 3, (n, 3))
    batched = tq.dynamics(x, u, P, wind=wind)
    looped = np.array([tq.dynamics(x[i], u[i], P, wind=wind[i]) for i in range(n)])
    assert batched.shape == (n, 12) and batched.dtype == np.float64
    assert np.array_equal(batched, looped)
    # Broadcasting a single input over a batch of states, and a 2-D batch.
    assert np.array_equal(tq.dynamics(x, u[0], P), np.array([tq.dynamics(xi, u[0], P) for xi in x]))
    grid = tq.dynamics(x.reshape(10, 20, 12), u.reshape(10, 20, 8), P)
    assert np.array_equal(grid.reshape(n, 12), tq.dynamics(x, u, P))


def test_single_point_twin_is_bitwise_the_numpy_path():
    """One (12,)/(8,) point goes to the scalar twin (sim/_scalar.py); a (1, 12)/(1, 8) batch goes
    through numpy. They agree bitwise, with and without wind, signed zeros included."""
    rng = np.random.default_rng(5)
    n = 300
    x, u = random_states(rng, n, angle=1.5, vel=50.0), random_inputs(rng, n)
    x[::3, 6:9] = -0.0  # v - R^T 0 would turn a -0.0 into +0.0: still air must not subtract
    u[::4, 4:8] = 0.0
    wind = rng.normal(0, 5, (n, 3))
    for i in range(n):
        assert model._single(x[i], u[i], None, P) is not None  # the fast path is taken
        single, batch = tq.dynamics(x[i], u[i], P), tq.dynamics(x[i][None], u[i][None], P)[0]
        assert np.array_equal(np.signbit(single), np.signbit(batch)) and np.array_equal(single, batch)
        assert np.array_equal(tq.dynamics(x[i], u[i], P, wind=wind[i]),
                              tq.dynamics(x[i][None], u[i][None], P, wind=wind[i][None])[0])
    out = tq.dynamics(x[0], u[0], P)
    assert out.shape == (12,) and out.dtype == np.float64
    # anything else takes the general path, with the same result
    assert model._single(x[0].tolist(), u[0], None, P) is None
    assert model._single(x[0], u[0], wind[0].tolist(), P) is None
    assert np.array_equal(tq.dynamics(x[0].tolist(), u[0].tolist(), P), out)
    bad = x[0].copy()
    bad[4] = np.inf
    assert model._single(bad, u[0], None, P) is None
    with pytest.raises(tq.InputError, match="^x must be finite"):
        tq.dynamics(bad, u[0], P)
    with pytest.raises(tq.InputError, match="^wind must be finite"):
        tq.dynamics(x[0], u[0], P, wind=np.array([0.0, np.nan, 0.0]))
    # a changed vehicle gets its own twin (the cache is by identity)
    P2 = P.replace(m=2 * P.m)
    assert not np.array_equal(tq.dynamics(x[0], u[0], P2), out)
    assert np.array_equal(tq.dynamics(x[0], u[0], P2), tq.dynamics(x[0][None], u[0][None], P2)[0])


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(\.\.\., 12\)"):
        tq.dynamics(np.zeros(10), np.zeros(8), P)
    with pytest.raises(ValueError, match=r"\(\.\.\., 8\)"):
        tq.dynamics(np.zeros(12), np.zeros(4), P)


def _inertial_momentum(x, JM_h, P):
    R = model.rotation_matrix(x[3:6])
    J = np.diag([P.Jxx, P.Jyy, P.Jzz])
    return R @ (J @ x[0:3] + JM_h)


def _energy(x, P):
    return 0.5 * (P.Jxx * x[0] ** 2 + P.Jyy * x[1] ** 2 + P.Jzz * x[2] ** 2)


def _conservation_errors(Pc, x0, u, t_final, steps):
    h = model.rotor_angular_momentum(u[:4], u[4:], Pc)
    f = lambda y: tq.dynamics(y, u, Pc)  # noqa: E731
    L0, E0 = _inertial_momentum(x0, h, Pc), _energy(x0, Pc)
    errs_L, errs_E = [], []
    for n in steps:
        traj = rk4(f, x0, t_final / n, n)
        assert np.min(np.abs(np.cos(traj[:, 4]))) > 0.3  # far from the Euler singularity
        errs_L.append(max(np.linalg.norm(_inertial_momentum(y, h, Pc) - L0) for y in traj) / np.linalg.norm(L0))
        errs_E.append(max(abs(_energy(y, Pc) - E0) for y in traj) / E0)
    return np.array(errs_L), np.array(errs_E)


def test_torque_free_tumbling_conserves_energy_and_momentum():
    """Rotors stopped, no drag, no gravity: E = ½ωᵀJω and the inertial R J ω are constant.

    A triaxial body (Jxx < Jyy < Jzz) spun near its intermediate axis makes the test sensitive to
    every sign of Euler's equations (eq. 6) and of the kinematics (eqs. 16, 18). The RK4 error must
    shrink at (at least) fourth order as dt halves; a wrong model drifts by O(1) whatever dt."""
    Pc = P.replace(kdx=0.0, kdy=0.0, kdz=0.0, g=0.0, Jyy=0.009)
    x0 = np.zeros(12)
    x0[0:3] = [3.0, 1.5, 3.0]
    x0[3:6] = [0.3, -0.2, 0.5]
    u = np.zeros(8)
    steps = [100, 200, 400, 800]
    eL, eE = _conservation_errors(Pc, x0, u, 2.0, steps)
    dts = 2.0 / np.array(steps)
    assert 3.6 < loglog_slope(dts, eL) < 4.4, eL
    assert loglog_slope(dts, eE) > 3.6, eE  # RK4 may superconverge on a quadratic invariant
    assert eL[-1] < 1e-9 and eE[-1] < 1e-9


def test_spinning_rotors_conserve_total_angular_momentum():
    """Rotors spinning at constant speed and tilt, b = 0, no drag or gravity, arranged so the thrust
    moments cancel (Ω1 = Ω3, α3 = -α1; Ω2 = Ω4, α4 = -α2) while h = JM Σ Ωi n_i ≠ 0 points in a
    general direction. The only moment is gyroscopic (eqs. 12–14), so the inertial angular momentum
    of body plus rotors R (J ω + h) and the body's kinetic energy are conserved (-ω × h does no
    work), at fourth order in dt."""
    Pc = P.replace(kdx=0.0, kdy=0.0, kdz=0.0, g=0.0, b=0.0, JM=3e-4, Jyy=0.009)
    u = np.array([600.0, -300.0, 600.0, -300.0, 0.5, 0.3, -0.5, -0.3])
    assert np.allclose(model.thrust_moment(u[:4], u[4:], Pc), 0.0, atol=1e-15)
    h = model.rotor_angular_momentum(u[:4], u[4:], Pc)
    assert np.all(np.abs(h) > 0.03)  # comparable with J ω below
    x0 = np.zeros(12)
    x0[0:3] = [1.0, 2.0, -1.5]
    x0[3:6] = [0.2, 0.1, -0.4]
    steps = [200, 400, 800, 1600]
    eL, eE = _conservation_errors(Pc, x0, u, 1.0, steps)
    dts = 1.0 / np.array(steps)
    assert 3.6 < loglog_slope(dts, eL) < 4.4, eL
    assert loglog_slope(dts, eE) > 3.6, eE
    assert eL[-1] < 1e-9 and eE[-1] < 1e-9


def test_free_fall_inertial_acceleration_is_minus_g():
    """Rotors off, no drag: from any attitude and body rates, d(R v)/dt = -g e_z exactly. R v is then
    linear in t, so a central difference along an RK4 trajectory has no truncation error."""
    Pc = P.replace(kdx=0.0, kdy=0.0, kdz=0.0)
    rng = np.random.default_rng(2)
    u = np.zeros(8)
    for x0 in random_states(rng, 5, rate=3.0, angle=1.0):
        dt, n = 1e-4, 200
        traj = rk4(lambda y: tq.dynamics(y, u, Pc), x0, dt, n)
        Rv = np.einsum("nij,nj->ni", model.rotation_matrix(traj[:, 3:6]), traj[:, 6:9])
        acc = (Rv[2:] - Rv[:-2]) / (2 * dt)
        np.testing.assert_allclose(acc, np.broadcast_to([0.0, 0.0, -Pc.g], acc.shape), atol=1e-7)
        # and position rates are R v (eq. 17): z falls as -g t²/2 from its initial rate
        z = traj[:, 11]
        t = dt * np.arange(n + 1)
        np.testing.assert_allclose(z, x0[11] + Rv[0, 2] * t - 0.5 * Pc.g * t**2, atol=1e-10)


def test_rotation_matrix_is_orthonormal():
    rng = np.random.default_rng(3)
    eul = rng.uniform(-np.pi, np.pi, (500, 3))
    R = model.rotation_matrix(eul)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=2e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=1e-14)
    # and it is the Z-Y-X product, written independently
    for e, Ri in zip(eul[:20], R[:20]):
        np.testing.assert_allclose(Ri, Rz(e[2]) @ Ry(e[1]) @ Rx(e[0]), rtol=1e-13, atol=1e-15)


def test_euler_kinematics_match_rotation_derivative():
    """The Euler rates of eq. 16 make Ṙ = R [ω]× (central difference along the rates)."""
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(200):
        eul = rng.uniform([-np.pi, -1.3, -np.pi], [np.pi, 1.3, np.pi])
        w = rng.uniform(-3, 3, 3)
        ed = model.euler_rates(eul, w)
        Rdot = (model.rotation_matrix(eul + h * ed) - model.rotation_matrix(eul - h * ed)) / (2 * h)
        np.testing.assert_allclose(Rdot, model.rotation_matrix(eul) @ hat(w), atol=2e-8 * (1 + np.abs(ed).max()))
        # W maps the rates back to ω exactly
        np.testing.assert_allclose(model.euler_rate_matrix(eul[0], eul[1]) @ ed, w, rtol=1e-12, atol=1e-12)


def test_gravity_is_rotated_weight():
    rng = np.random.default_rng(5)
    eul = rng.uniform(-np.pi, np.pi, (300, 3))
    R = model.rotation_matrix(eul)
    expected = np.einsum("nji,j->ni", R, [0.0, 0.0, -P.m * P.g])
    np.testing.assert_allclose(model.gravity_force(eul[:, 0], eul[:, 1], P), expected, rtol=1e-12, atol=1e-14)


def test_zero_tilt_matches_plus_quadrotor():
    """α = 0: the standard plus-configuration quadrotor (rotors 1, 3 CCW on ±x_B; 2, 4 CW on ±y_B),
    written here from its textbook form: F = [0, 0, ΣT], Mx = l(T2 - T4), My = l(T3 - T1),
    Mz = b(-Ω1² + Ω2² - Ω3² + Ω4²), gyroscopic JM Ωr [-q, p, 0] with Ωr = Ω1 + Ω2 + Ω3 + Ω4 (signed)."""
    rng = np.random.default_rng(6)
    Pc = P.replace(kdx=0.0, kdy=0.0, kdz=0.0, g=0.0)
    for _ in range(100):
        w = rng.uniform(0, P.omega_max, 4)
        Om = w * np.array([1, -1, 1, -1])
        x = np.zeros(12)
        x[0:3] = rng.uniform(-3, 3, 3)
        F, M = tq.body_wrench(x, np.concatenate([Om, np.zeros(4)]), Pc)
        T = P.kp * w**2
        p, q = x[0], x[1]
        Wr = Om.sum()
        np.testing.assert_allclose(F, [0, 0, T.sum()], rtol=1e-13, atol=1e-15)
        M_ref = [P.l * (T[1] - T[3]) - P.JM * Wr * q,
                 P.l * (T[2] - T[0]) + P.JM * Wr * p,
                 P.b * (-w[0] ** 2 + w[1] ** 2 - w[2] ** 2 + w[3] ** 2)]
        np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-14)


def test_half_turn_symmetry():
    """Turning the vehicle 180° about z_B relabels rotors 1↔3, 2↔4 (same spins) and flips the
    body x, y axes: φ, θ, p, q, u, v change sign, ψ gains π. The dynamics map onto themselves."""
    rng = np.random.default_rng(7)
    x, u = random_states(rng, 300), random_inputs(rng, 300)
    flip = np.array([-1, -1, 1, -1, -1, 1, -1, -1, 1, 1, 1, 1.0])
    x2 = x * flip
    x2[:, 5] += np.pi
    u2 = u[:, [2, 3, 0, 1, 6, 7, 4, 5]]
    f, f2 = tq.dynamics(x, u, P), tq.dynamics(x2, u2, P)
    np.testing.assert_allclose(f2, f * flip, rtol=1e-11, atol=1e-9)


def test_wind_acts_through_relative_velocity():
    """Wind changes only the velocity derivatives, by kd (Rᵀ w)/m; a vehicle drifting with the wind
    feels no drag."""
    rng = np.random.default_rng(8)
    x, u = random_states(rng, 50), random_inputs(rng, 50)
    wind = rng.normal(0, 4, (50, 3))
    d = tq.dynamics(x, u, P, wind=wind) - tq.dynamics(x, u, P)
    Rt_w = np.einsum("nji,nj->ni", model.rotation_matrix(x[:, 3:6]), wind)
    kd = np.array([P.kdx, P.kdy, P.kdz])
    np.testing.assert_allclose(d[:, 6:9], kd * Rt_w / P.m, rtol=1e-9, atol=1e-12)
    assert np.all(d[:, [0, 1, 2, 3, 4, 5, 9, 10, 11]] == 0.0)
    x_drift = x.copy()
    x_drift[:, 6:9] = Rt_w
    F, _ = tq.body_wrench(x_drift, u, P, wind=wind)
    F_nodrag = model.thrust_force(u[:, :4], u[:, 4:], P) + model.gravity_force(x[:, 3], x[:, 4], P)
    np.testing.assert_allclose(F, F_nodrag, rtol=1e-12, atol=1e-12)


def test_named_state_layouts_match_the_names():
    from tiltquad import state

    names = state.STATE_NAMES
    assert names[state.RATES] == ("p", "q", "r") and names[state.EULER] == ("phi", "theta", "psi")
    assert names[state.VELOCITY] == ("u", "v", "w") and names[state.POSITION] == ("xE", "yE", "zE")
    assert [names[i] for i in (state.YAW_RATE, state.PHI, state.THETA, state.PSI, state.ZE)] == \
        ["r", "phi", "theta", "psi", "zE"]
    assert state.INPUT_NAMES[state.OMEGA] == ("Omega1", "Omega2", "Omega3", "Omega4")
    assert state.INPUT_NAMES[state.ALPHA] == ("alpha1", "alpha2", "alpha3", "alpha4")
    assert (state.N_STATES, state.N_REDUCED_STATES, state.N_INPUTS) == (len(names), len(state.REDUCED_STATE_NAMES), 8)
    assert (state.BODY.stop, state.ACTUAL.start, state.ACTUAL.stop) == (12, 12, 20)

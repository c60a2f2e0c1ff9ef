"""The source document's printed equations that tiltquad does not use as printed, and why (docs/model.md).

Each test writes the printed form out numerically, shows the physical law it violates, and shows
that tiltquad's form satisfies it.
"""

from __future__ import annotations

import numpy as np

import tiltquad as tq
from tiltquad import model
from helpers import Rx, Ry, Rz, hat, rk4

P = tq.VehicleParams.default()
GAMMA = np.arange(4) * np.pi / 2
CG, SG = np.array(model.COS_GAMMA), np.array(model.SIN_GAMMA)


# ------------------------------------------------------------------ printed forms, transcribed
def printed_eq6_rates(omega, M, P):
    """Eq. 6 as printed: Jxx ṗ - q r (Jzz - Jyy) = Mx, etc., solved for ω̇."""
    p, q, r = omega
    return np.array([(M[0] + q * r * (P.Jzz - P.Jyy)) / P.Jxx,
                     (M[1] + p * r * (P.Jxx - P.Jzz)) / P.Jyy,
                     (M[2] + p * q * (P.Jyy - P.Jxx)) / P.Jzz])


def correct_rates(omega, M, P):
    J = np.array([P.Jxx, P.Jyy, P.Jzz])
    return (M - np.cross(omega, J * omega)) / J


def printed_eq12_14(omega, Omega, alpha, JM):
    """Eqs. 12–14 as printed (including the terms [r - sin αi])."""
    p, q, r = omega
    sa, ca = np.sin(alpha), np.cos(alpha)
    tx = np.sum((q * ca - (r - sa) * SG * sa) * JM * Omega)
    ty = np.sum((p * ca + (r - sa) * CG * sa) * JM * Omega)
    tz = np.sum((p * SG * sa - q * CG * sa) * JM * Omega)
    return np.array([tx, ty, tz])


def printed_eq15(Omega, alpha, b):
    sa, ca = np.sin(alpha), np.cos(alpha)
    O2 = Omega**2
    return b * np.array([-O2[0] * sa[0] + O2[2] * sa[2], O2[1] * sa[1] - O2[3] * sa[3],
                         np.sum(-np.sign(Omega) * ca * O2)])


def printed_eq16_W(phi, theta):
    return np.array([[1, 0, -np.sin(theta)],
                     [0, np.cos(phi), np.cos(phi) * np.cos(theta)],
                     [0, -np.sin(phi), np.cos(theta) * np.cos(phi)]])


def printed_eq18_R(phi, theta, psi):
    return Rx(phi) @ Ry(theta) @ Rz(psi)


# ------------------------------------------------------------------ attitude-only integrator
def rotate(omega_dot, omega0, R0, t_final, n):
    """Integrate ω̇ = omega_dot(ω, R), Ṙ = R [ω]× with RK4; returns (ω, R) trajectories."""
    def f(y):
        w, R = y[:3], y[3:].reshape(3, 3)
        return np.concatenate([omega_dot(w, R), (R @ hat(w)).ravel()])
    traj = rk4(f, np.concatenate([omega0, R0.ravel()]), t_final / n, n)
    return traj[:, :3], traj[:, 3:].reshape(-1, 3, 3)


def test_eq5_gravity_is_zyx_weight_not_printed_eq18():
    """Eq. 5 (bracket closed) is Rᵀ[0, 0, -mg] for R = Rz Ry Rx; with the printed eq. 18 it is not,
    even at ψ = 0. Read literally, the printed '-cos(φ cos θ)' would be a different function."""
    rng = np.random.default_rng(10)
    worst_printed18 = 0.0
    for phi, theta, psi in rng.uniform(-1.2, 1.2, (100, 3)):
        mg = P.m * P.g
        eq5 = mg * np.array([np.sin(theta), -np.sin(phi) * np.cos(theta), -np.cos(phi) * np.cos(theta)])
        zyx = (Rz(psi) @ Ry(theta) @ Rx(phi)).T @ [0, 0, -mg]
        np.testing.assert_allclose(eq5, zyx, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(model.gravity_force(phi, theta, P), eq5, rtol=1e-13, atol=1e-14)
        pr = printed_eq18_R(phi, theta, 0.0).T @ [0, 0, -mg]
        worst_printed18 = max(worst_printed18, np.abs(pr - eq5).max() / mg)
    assert worst_printed18 > 0.3
    phi, theta = 0.8, 0.6
    assert abs(-np.cos(phi * np.cos(theta)) - (-np.cos(phi) * np.cos(theta))) > 0.1


def test_eq6_printed_signs_break_angular_momentum_conservation():
    """Torque-free: the printed signs of eq. 6 still conserve ½ωᵀJω and |Jω| (both quadratic forms
    are blind to the sign of ω × Jω), but not the inertial vector R J ω, which Euler's equations
    J ω̇ + ω × Jω = 0 conserve."""
    Pj = P.replace(Jyy=0.009)
    J = np.array([Pj.Jxx, Pj.Jyy, Pj.Jzz])
    w0, R0 = np.array([3.0, 1.5, 3.0]), Rz(0.5) @ Ry(-0.2) @ Rx(0.3)
    L0 = R0 @ (J * w0)
    drift = {}
    for name, law in {"printed": printed_eq6_rates, "tiltquad": correct_rates}.items():
        w, R = rotate(lambda w, R: law(w, np.zeros(3), Pj), w0, R0, 2.0, 800)
        L = np.einsum("nij,nj->ni", R, J * w)
        drift[name] = np.abs(L - L0).max() / np.linalg.norm(L0)
        E = 0.5 * np.sum(J * w * w, axis=1)
        np.testing.assert_allclose(E, E[0], rtol=1e-8)  # both conserve energy
        np.testing.assert_allclose(np.linalg.norm(J * w, axis=1), np.linalg.norm(J * w0), rtol=1e-8)
    assert drift["tiltquad"] < 1e-9
    assert drift["printed"] > 0.5


def test_eq12_14_printed_gyroscopic_breaks_momentum_conservation():
    """Eqs. 12–14 as printed: (a) '[r - sin αi]' adds a pure number to a rate, so a motionless
    vehicle with tilted spinning rotors gets a moment; (b) the moment does work (ω · τ ≠ 0) where a
    gyroscopic moment cannot; (c) body + rotor angular momentum R (Jω + h) is not conserved.
    tiltquad's -ω × h has none of these defects."""
    rng = np.random.default_rng(11)
    Omega = np.array([600.0, -300.0, 600.0, -300.0])
    alpha = np.array([0.5, 0.3, -0.5, -0.3])
    # (a) at rest (J_M Ω sin²α ~ 1e-3 N m, comparable with the hover thrust-moment authority / 10)
    Om_h, a_h = np.array([450.0, -430.0, 440.0, -445.0]), np.array([0.5, 0.3, 0.1, 0.0])
    assert np.abs(printed_eq12_14(np.zeros(3), Om_h, a_h, P.JM)).max() > 1e-3
    assert np.array_equal(model.gyroscopic_moment(np.zeros(3), Om_h, a_h, P), np.zeros(3))
    # (b) power of the moment
    worst_power = 0.0
    for _ in range(50):
        w = rng.uniform(-3, 3, 3)
        a = rng.uniform(-1, 1, 4)
        Om = rng.uniform(100, 800, 4) * [1, -1, 1, -1]
        assert abs(w @ model.gyroscopic_moment(w, Om, a, P)) < 1e-15
        worst_power = max(worst_power, abs(w @ printed_eq12_14(w, Om, a, P.JM)))
    assert worst_power > 1e-2
    # (c) total angular momentum, moments from the gyroscopic term only (thrust moments cancel, b=0)
    Pc = P.replace(JM=3e-4, Jyy=0.009)
    J = np.array([Pc.Jxx, Pc.Jyy, Pc.Jzz])
    h = model.rotor_angular_momentum(Omega, alpha, Pc)
    w0, R0 = np.array([1.0, 2.0, -1.5]), Rz(-0.4) @ Ry(0.1) @ Rx(0.2)
    L0 = R0 @ (J * w0 + h)
    drift = {}
    for name, gyro in {"printed": lambda w: printed_eq12_14(w, Omega, alpha, Pc.JM),
                       "tiltquad": lambda w: model.gyroscopic_moment(w, Omega, alpha, Pc)}.items():
        w, R = rotate(lambda w, R: correct_rates(w, gyro(w), Pc), w0, R0, 1.0, 1600)
        L = np.einsum("nij,nj->ni", R, J * w + h)
        drift[name] = np.abs(L - L0).max() / np.linalg.norm(L0)
    assert drift["tiltquad"] < 1e-9
    assert drift["printed"] > 0.1


def test_eq15_printed_matches_for_the_source_spins():
    """Eq. 15 as printed equals -b Σ Ωi|Ωi| n_i when Ω1, Ω3 ≥ 0 and Ω2, Ω4 ≤ 0; its x and y rows
    (Ωi² without sign) do not hold for reversed spins, where tiltquad's form still does."""
    rng = np.random.default_rng(12)
    for _ in range(100):
        Om = rng.uniform(0, P.omega_max, 4) * [1, -1, 1, -1]
        a = rng.uniform(-P.alpha_max, P.alpha_max, 4)
        np.testing.assert_allclose(model.rotor_drag_moment(Om, a, P), printed_eq15(Om, a, P.b), rtol=1e-12, atol=1e-16)
    Om, a = np.array([-400.0, 400.0, -400.0, 400.0]), np.array([0.4, 0.2, 0.1, 0.3])
    ours = model.rotor_drag_moment(Om, a, P)
    assert np.abs(ours[:2] - printed_eq15(Om, a, P.b)[:2]).max() > 1e-3
    # reversing every spin reverses the reaction torque
    np.testing.assert_allclose(ours, -model.rotor_drag_moment(-Om, a, P), rtol=1e-15)


def test_eq16_printed_kinematics_contradict_rotation():
    """With the printed W (row 2 = [0, cos φ, cos φ cos θ]) the Euler rates do not make Ṙ = R [ω]×,
    and W is singular at φ = -45°, θ = 0, where nothing physical happens (det = cos φ cos θ (cos φ +
    sin φ)); tiltquad's W has det = cos θ."""
    rng = np.random.default_rng(13)
    h = 1e-6
    worst = 0.0
    for _ in range(100):
        eul = rng.uniform([-np.pi, -1.2, -np.pi], [np.pi, 1.2, np.pi])
        w = rng.uniform(-3, 3, 3)
        ed = np.linalg.solve(printed_eq16_W(eul[0], eul[1]), w)
        Rdot = (model.rotation_matrix(eul + h * ed) - model.rotation_matrix(eul - h * ed)) / (2 * h)
        worst = max(worst, np.abs(Rdot - model.rotation_matrix(eul) @ hat(w)).max())
        np.testing.assert_allclose(np.linalg.det(model.euler_rate_matrix(eul[0], eul[1])), np.cos(eul[1]), rtol=1e-12)
    assert worst > 0.5
    assert abs(np.linalg.det(printed_eq16_W(-np.pi / 4, 0.0))) < 1e-15
    assert abs(np.linalg.det(model.euler_rate_matrix(-np.pi / 4, 0.0))) == 1.0
    # Even at the level attitude the printed W is not the identity: it gives θ̇ = q - r, a spurious
    # -1 in the full 12-state hover A (d θ̇ / d r); tiltquad's gives θ̇ = q.
    np.testing.assert_allclose(np.linalg.inv(printed_eq16_W(0.0, 0.0)) @ [0, 1, 1], [0, 0, 1], atol=1e-15)
    np.testing.assert_array_equal(model.euler_rates([0.0, 0.0, 0.0], [0.0, 1.0, 1.0]), [0.0, 1.0, 1.0])


def test_eq18_printed_order_contradicts_eq5_and_eq16():
    """The printed product Rx Ry Rz is not the body-to-inertial matrix of the Z-Y-X angles: with
    it the kinematics of eq. 16 (which contain no ψ) fail Ṙ = R [ω]×, and its weight differs from
    eq. 5 (see the eq. 5 test). It agrees with Rz Ry Rx to first order in the angles, so the
    linearization at the level hover is unaffected; tilted points are not."""
    rng = np.random.default_rng(14)
    h = 1e-6
    worst = 0.0
    for _ in range(100):
        eul = rng.uniform([-1.2, -1.2, -np.pi], [1.2, 1.2, np.pi])
        w = rng.uniform(-3, 3, 3)
        ed = model.euler_rates(eul, w)
        Rp = lambda e: printed_eq18_R(*e)  # noqa: E731
        Rdot = (Rp(eul + h * ed) - Rp(eul - h * ed)) / (2 * h)
        worst = max(worst, np.abs(Rdot - Rp(eul) @ hat(w)).max())
    assert worst > 0.5
    for eps in (1e-2, 1e-3):
        e = eps * np.array([1.0, -0.7, 0.4])
        diff = np.abs(printed_eq18_R(*e) - model.rotation_matrix(e)).max()
        assert diff < 2 * eps**2  # second order: same A at the level hover
        assert diff > 0.1 * eps**2

"""Disk margins (tiltquad.robustness.margins) and the certified region of attraction."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import robustness as rb
from tiltquad.errors import InputError

P = tq.VehicleParams.default()
OP = tq.hover(P)
XYZ = ("xE", "yE", "zE")


@pytest.fixture(scope="module")
def lqi():
    return tq.design_default(P, OP, states="reduced", integral=XYZ)


@pytest.fixture(scope="module")
def lqi_discrete():
    return tq.design_default(P, OP, states="full", integral=XYZ, dt=0.002)


def siso(A, B, C, dt=None) -> rb.LoopModel:
    A = np.atleast_2d(A)
    return rb.LoopModel(A=A, B=np.reshape(B, (len(A), 1)), C=np.reshape(C, (1, len(A))), dt=dt, channel_names=("u",),
                        state_names=tuple(f"s{i}" for i in range(len(A))))


def closed_loop_eigs(lm: rb.LoopModel, gains) -> np.ndarray:
    """Eigenvalues of the loop closed with channel gains f_i (c = f u_cmd): A - B diag(f) C."""
    return np.linalg.eigvals(lm.A - (lm.B * np.asarray(gains)) @ lm.C)


def is_stable(lm, gains) -> bool:
    e = closed_loop_eigs(lm, gains)
    return bool(np.all(e.real < 0)) if lm.dt is None else bool(np.all(np.abs(e) < 1))


# ------------------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("k", [0.2, 0.5, 0.8])
def test_disk_of_an_allpass_loop_closed_form(k):
    # L = k (1 - s)/(1 + s): |L| = k, phase 0 -> -180 deg; S - 1/2 = (1 - L)/(2 (1 + L)) peaks at
    # w -> inf: alpha = 2 (1 - k)/(1 + k), gain interval [k, 1/k], cos PM = 2k / (1 + k^2).
    w = np.logspace(-2, 7, 3000)
    L = k * (1 - 1j * w) / (1 + 1j * w)
    alpha = 1 / np.abs(1 / (1 + L) - 0.5).max()
    assert alpha == pytest.approx(2 * (1 - k) / (1 + k), rel=1e-9)
    g0, g1, ph = rb.disk_interval(alpha, 0.0)
    assert (g0, g1) == (pytest.approx(k, rel=1e-9), pytest.approx(1 / k, rel=1e-9))
    assert ph == pytest.approx(math.degrees(math.acos(2 * k / (1 + k * k))), rel=1e-8)


@pytest.mark.parametrize("k", [0.5, 2.0, 10.0])
def test_siso_first_order_loop_closed_form(k):
    # L = k / (s + 1). Skew -1 (T-based): |T| = k / |jw + 1 + k| peaks at w -> 0: alpha = (1 + k)/k,
    # gains up to 1 + alpha; skew 0: |S - 1/2| -> 1/2 as w -> inf: alpha = 2.
    lm = siso([[-1.0]], [1.0], [k])
    m = rb.loop_margins(lm, skew=-1.0)
    assert m.omega == pytest.approx(1e-3)               # the grid's lowest frequency
    assert m.alpha == pytest.approx(abs(1e-3j + 1 + k) / k, rel=1e-12)  # (1 + k)/k to 1e-7
    assert m.loop_alpha[0] == pytest.approx(m.alpha, rel=1e-12)
    assert m.gain[0] == 0.0 and m.gain[1] == pytest.approx(1 + m.alpha, rel=1e-12)
    m0 = rb.loop_margins(lm, skew=0.0)
    assert m0.alpha == pytest.approx(2.0, rel=1e-6)


def test_integrator_loop_has_disk_margin_two_at_every_frequency():
    # L = wc / s: S - 1/2 = (s - wc) / (2 (s + wc)), |.| = 1/2 for all w: alpha = 2, [0, inf), 90 deg.
    m = rb.loop_margins(siso([[0.0]], [1.0], [3.0]), omega=np.logspace(-2, 3, 50))
    np.testing.assert_allclose(m.alpha_curve, 2.0, rtol=1e-12)
    assert m.gain[0] < 1e-12 and m.gain[1] > 1e12 and m.phase_deg == pytest.approx(90.0)


def test_one_step_delay_loop_closed_form():
    # L(z) = k / z (a pure one-sample delay): |L| = k, phase -w dt; S - 1/2 = (1 - L)/(2 (1 + L))
    # peaks at the Nyquist frequency (L = -k): alpha = 2 (1 - k)/(1 + k), gain interval [k, 1/k].
    k, dt = 0.5, 0.01
    lm = siso([[0.0]], [1.0], [k], dt=dt)  # x_{k+1} = u_k, y = k x: L = k / z
    m = rb.loop_margins(lm)
    assert m.alpha == pytest.approx(2 * (1 - k) / (1 + k), rel=1e-9)
    assert m.omega == pytest.approx(math.pi / dt, rel=1e-9)
    assert m.gain == (pytest.approx(k), pytest.approx(1 / k))


# ------------------------------------------------------------------------------ python-control
def _pc(L, w, skew):
    control = pytest.importorskip("control")
    return control.disk_margins(L, w, skew=skew)


def test_loop_at_a_time_matches_python_control_siso(lqi):
    pytest.importorskip("control")
    lm = rb.loop_model(lqi, P)
    w = np.logspace(-1, 3, 300)
    m = rb.margins(lqi, P, omega=w)
    for i in (0, 4):  # a rotor and a tilt channel, the other seven loops closed
        others = [j for j in range(8) if j != i]
        A_i = lm.A - lm.B[:, others] @ lm.C[others]
        L_i = siso(A_i, lm.B[:, i], lm.C[i]).to_statespace()
        DM, DGM, DPM = _pc(L_i, w, 0.0)
        assert m.loop_alpha[i] == pytest.approx(DM, abs=1e-6)
        g0, g1 = m.loop_gain[i]
        assert 20 * math.log10(min(1 / g0, g1)) == pytest.approx(DGM, abs=1e-6)
        assert m.loop_phase_deg[i] == pytest.approx(DPM, abs=1e-6)


# (The 12-channel output loop is left out: slycot's ab13md did not finish 60 frequencies in 60 s.)
@pytest.mark.parametrize("case,skew", [("seed-lqi", 0.0), ("seed-lqi", 0.5), ("seed-lqi", -1.0), ("full-lqi-dt", 0.0)])
def test_simultaneous_margin_matches_python_control_mimo(lqi, lqi_discrete, case, skew):
    pytest.importorskip("slycot")
    design = lqi_discrete if case == "full-lqi-dt" else lqi
    at = "input"
    w = np.logspace(-1, 3, 160)
    if case == "full-lqi-dt":
        w = w[w <= math.pi / 0.002]
    m = rb.margins(design, P, at=at, skew=skew, omega=w)
    DM, DGM, DPM = _pc(rb.loop_model(design, P, at=at).to_statespace(), w, skew)
    assert m.alpha == pytest.approx(DM, abs=1e-6)
    g0, g1 = m.gain
    assert 20 * math.log10(min(1 / g0, g1)) == pytest.approx(DGM, abs=1e-5)
    assert m.phase_deg == pytest.approx(DPM, abs=1e-5)


# ------------------------------------------------------------------------------ consistency
@pytest.mark.parametrize("states,dt,integral,at", [
    ("reduced", None, XYZ, "input"), ("full", None, None, "input"), ("reduced", 0.002, None, "input"),
    ("reduced", None, XYZ, "output"),
])
def test_simultaneous_margin_below_every_loop_at_a_time(states, dt, integral, at):
    d = tq.design_default(P, OP, states=states, dt=dt, integral=integral)
    m = rb.margins(d, P, at=at)
    assert m.stable
    assert m.alpha <= m.loop_alpha.min() + 1e-12
    assert m.alpha <= m.alpha_upper * (1 + 1e-9)
    assert np.all(m.alpha_curve >= m.alpha * (1 - 1e-12))
    assert len(repr(m)) < 400 and "array" not in repr(m)


def test_continuous_lqr_with_ideal_actuators_has_kalmans_guaranteed_margin():
    # Return-difference inequality with diagonal R: ||R^1/2 S R^-1/2|| <= 1, i.e. the S-disk (skew 1)
    # margin is >= 1 simultaneously: gains [1/2, inf) and 60 deg in every channel at once.
    for integral in (None, XYZ):
        d = tq.design_default(P, OP, states="full", integral=integral)
        m = rb.margins(d, P, skew=1.0, actuators="ideal")
        assert m.alpha >= 1.0 - 1e-9
        assert m.gain[0] <= 0.5 + 1e-9 and m.gain[1] > 1e12 and m.phase_deg >= 60.0 - 1e-6


@pytest.mark.parametrize("which", ["continuous", "discrete"])
def test_gains_inside_the_interval_keep_the_linear_loop_stable_and_the_disk_boundary_is_tight(lqi, lqi_discrete,
                                                                                               which):
    design = lqi if which == "continuous" else lqi_discrete
    lm = rb.loop_model(design, P)
    m = rb.margins(design, P)
    g0, g1 = m.gain
    # Every uniform real gain inside the certified interval, and random per-channel disk gains.
    for k in np.linspace(g0 * (1 + 1e-6), g1 * (1 - 1e-6), 41):
        assert is_stable(lm, np.full(8, k)), k
    rng = np.random.default_rng(3)
    for _ in range(50):
        delta = m.alpha * (1 - 1e-6) * rng.random(8) * np.exp(2j * np.pi * rng.random(8))
        assert is_stable(lm, rb.disk_gain(delta, m.skew))
    # Just outside: the worst diagonal disk perturbation (mu lower bound, here equal to the upper
    # bound) destabilises at 1 + 1e-4 of its size, not at 1 - 1e-4; the pole crosses at m.omega.
    assert m.alpha_upper == pytest.approx(m.alpha, rel=1e-6)
    delta = rb.worst_perturbation(m, design, P)
    assert np.abs(delta) == pytest.approx(np.full(8, m.alpha_upper), rel=1e-9)
    assert is_stable(lm, rb.disk_gain(delta * (1 - 1e-4), 0.0))
    assert not is_stable(lm, rb.disk_gain(delta * (1 + 1e-4), 0.0))
    e = closed_loop_eigs(lm, rb.disk_gain(delta, 0.0))
    s = e if lm.dt is None else np.log(e) / lm.dt
    assert np.min(np.abs(s - 1j * m.omega)) < 1e-4 * m.omega
    # The uniform *real* gain margin is wider than the disk interval (the disk is conservative
    # for a common real gain): find where a common gain k first destabilises.
    lo, hi = g1, 100.0
    assert is_stable(lm, np.full(8, lo))
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if is_stable(lm, np.full(8, mid)) else (lo, mid)
    assert lo > g1


def test_loop_at_a_time_boundary_is_exact(lqi):
    lm = rb.loop_model(lqi, P)
    m = rb.margins(lqi, P)
    i = int(np.argmin(m.loop_alpha))
    S = np.linalg.inv(np.eye(8) + lm.frequency_response([m.loop_omega[i]])[0])
    delta = 1.0 / (S[i, i] - 0.5)       # det(I - Delta M) = 1 - delta (S_ii - 1/2) = 0
    assert abs(delta) == pytest.approx(m.loop_alpha[i], rel=1e-9)
    for scale, stable in ((1 - 1e-4, True), (1 + 1e-4, False)):
        f = np.ones(8, dtype=complex)
        f[i] = rb.disk_gain(delta * scale, 0.0)
        assert is_stable(lm, f) is stable


def test_default_lqi_input_margin_covers_half_to_double(lqi, lqi_discrete):
    m = rb.margins(lqi, P)
    assert m.gain[0] <= 0.5 and m.gain[1] >= 2.0          # [0.459, 2.18]
    md = rb.margins(lqi_discrete, P)                      # sample-and-hold at 500 Hz costs some:
    assert md.gain[0] <= 0.5 and md.gain[1] >= 2.0        # [0.476, 2.10] (with 1.5 deg of roll and
    # pitch as Bryson's maximum deviation it was [0.518, 1.93]: the default is 2 deg for this)


def test_bad_options_raise_one_line(lqi, lqi_discrete):
    with pytest.raises(InputError, match="sideways"):
        rb.margins(lqi, P, at="sideways")
    with pytest.raises(InputError, match="skew"):
        rb.margins(lqi, P, skew=float("nan"))
    with pytest.raises(InputError, match="Nyquist"):
        rb.margins(lqi_discrete, P, omega=[1.0, 2000.0])
    with pytest.raises(InputError, match="omega"):
        rb.margins(lqi, P, omega=[-1.0])
    with pytest.raises(InputError, match="LQRDesign"):
        rb.margins("lqr", P)


# ------------------------------------------------------------------------------ region of attraction
def test_full_design_lyapunov_matrix_is_the_riccati_solution():
    for dt in (None, 0.002):
        d = tq.design_default(P, OP, states="full", integral=XYZ, dt=dt)
        cl = rb.ClosedLoop(tq.LQRController(d, P), P, 2)
        np.testing.assert_allclose(cl.P, d.S, rtol=1e-8, atol=1e-10 * np.abs(d.S).max())


def test_certified_region_contains_no_failing_flight(lqi):
    ctrl = tq.LQRController(lqi, P)
    R = rb.certified_region(ctrl, P, n_samples=2**12, n_probes=1024, seed=0)
    assert 0.0 < R.c < R.c_sampled
    assert R.worst_rate < 0.0 and R.remainder_max + R.safety * R.lipschitz * R.gap < R.decay_rate
    assert len(repr(R)) < 400
    # Extents agree with the ellipsoid: the point reaching extents[s] has V = c.
    Pinv = np.linalg.inv(R.P)
    i = R.state_names.index("phi")
    xi = Pinv[:, i] * math.sqrt(R.c / Pinv[i, i])
    assert xi[i] == pytest.approx(R.extents["phi"]) and xi @ R.P @ xi == pytest.approx(R.c)
    # 200 initial states on the boundary V = c (integrators at 0, as the simulator starts them).
    rng = np.random.default_rng(11)
    P12 = R.P[:12, :12]
    fails = []
    for _ in range(200):
        x = rng.normal(size=12)
        x *= math.sqrt(R.c / (x @ P12 @ x))
        tr = tq.simulate(P, ctrl, x0=x, t_final=0.4, dt=0.002, actuators="ideal")
        xi_end = np.concatenate([tr.x[-1], tr.z[-1]])
        if tr.status is not tq.SimStatus.COMPLETED or not xi_end @ R.P @ xi_end < R.c:
            fails.append(x)
    assert not fails


# ------------------------------------------------------------------------------ worst case
def test_worst_disk_margin_is_no_better_than_the_worst_monte_carlo_sample():
    from tiltquad.montecarlo.sampling import draw_samples
    from tiltquad.sim.scenarios import make_controller

    ctrl = make_controller("lqi", P)
    from tiltquad.montecarlo.uncertainty import Uncertainty

    U = Uncertainty.preset("default")
    w = rb.worst_case(ctrl, P, U, n_samples=12, n_seeds=5, maxiter=2, n_omega=80, seed=3)
    assert w.names == tuple(f"param_{k}" for k, _ in U.params)         # only the vehicle matters
    assert w.value <= w.start_value == pytest.approx(w.sample_values.min(), rel=0, abs=0)
    assert np.all(np.array(list(w.vertex.values())) >= w.lower) and np.all(np.array(list(w.vertex.values())) <= w.upper)
    # The worst sample's margin, recomputed independently: the fixed gains on the perturbed hover.
    s = draw_samples(U, P, tq.hover(P).x, seed=3, start=0, stop=12)
    k = int(np.argmin(w.sample_values))
    Pk = s.params[k]
    m = rb.margins(ctrl, Pk, omega=np.logspace(-3, 4, 80), actuators=tq.Actuators.realistic(Pk),
                   operating_point=tq.hover(Pk))
    assert m.alpha == pytest.approx(w.start_value, rel=1e-12)
    assert w.margins is not None and w.margins.alpha <= m.alpha + 1e-3 and 0.5 < w.margins.alpha < rb.margins(ctrl, P).alpha
    assert "differential evolution" in w.method


def test_worst_final_error_is_no_better_than_the_worst_monte_carlo_sample():
    from tiltquad.sim.scenarios import make_controller

    w = rb.worst_case(make_controller("lqi", P), P, metric="final_error", n_samples=24, n_seeds=6, maxiter=3,
                      seed=1, n_threads=1)
    assert w.value >= w.start_value == np.nanmax(w.sample_values) > 0.0
    assert {"dx0_phi", "wind_x", "wind_y", "param_m"} <= set(w.names)
    assert math.hypot(w.vertex["wind_x"], w.vertex["wind_y"]) <= 2.0 * (1 + 1e-12) or "wind_x" in w.at_bounds
    with pytest.raises(InputError, match="metric"):
        rb.worst_case(make_controller("lqi", P), P, metric="nope")


# ------------------------------------------------------------------------------ sampled region
def test_certified_region_contains_no_sampled_initial_state_that_fails():
    from tiltquad.sim.scenarios import make_controller

    ctrl = make_controller("lqi", P)
    R = rb.certified_region(ctrl, P, n_samples=2**10, n_probes=256, tol=0.1)
    assert R.c > 0
    # A box circumscribing the certified ellipsoid (its extents), integrators at 0.
    spans = {s: R.extents[s] for s in tq.STATE_NAMES}
    S = rb.sampled_region(ctrl, P, n=2500, n_axis=20, map_size=15, spans=spans, axis_spans=spans, t_final=1.0,
                          n_threads=1)
    Pxx = R.P[:12, :12]
    V = np.einsum("ni,ij,nj->n", S.offsets, Pxx, S.offsets)
    inside = V <= R.c
    assert inside.sum() >= 200 and (~inside).sum() >= 200
    assert S.recovered[inside].all()
    # Summaries: every axis sweep inside the certified axis offset recovered.
    for s in tq.STATE_NAMES:
        lo, hi = S.axis_reach[s]
        assert -lo >= R.axis_offsets[s] * (1 - 1e-9) - spans[s] / 20 and hi >= R.axis_offsets[s] - spans[s] / 20
    assert S.maps["phi-theta"]["recovered"].shape == (15, 15) and S.n_flights == 2500


def test_sampled_region_finds_the_edge_of_recovery():
    from tiltquad.sim.scenarios import make_controller

    S = rb.sampled_region(make_controller("lqi", P), P, n=1200, n_axis=10, map_size=11, t_final=3.0, seed=2,
                          n_threads=1, axis_spans={"p": 60.0, "phi": math.pi / 2})
    lo, hi = S.axis_reach["p"]
    assert 0 < hi < 60.0 and -60.0 < lo < 0         # a 60 rad/s roll rate is not recovered in 3 s...
    assert S.axis_reach["phi"] == (pytest.approx(-math.pi / 2), pytest.approx(math.pi / 2))  # ...90 deg of roll is
    assert 0.0 < S.fraction < 1.0 and not S.recovered.all()
    with pytest.raises(InputError, match="spans"):
        rb.sampled_region(make_controller("lqi", P), P, n=2000, spans={"nope": 1.0})


# ------------------------------------------------------------------------------ gain flights
@pytest.mark.parametrize("dt", [None, 0.002])
def test_gain_inside_the_certified_interval_never_destabilises_the_flights(dt):
    from tiltquad.sim.scenarios import make_controller

    ctrl = make_controller("lqi", P, dt=dt)
    G = rb.gain_flights(ctrl, P, n=120, t_final=8.0, n_threads=1)
    m = rb.margins(ctrl, P)
    assert G.certified == m.gain and G.k[0] == m.gain[0] and G.k[-1] == min(m.gain[1], 10.0)
    assert G.converged.all() and G.n_converged == 120
    # The real equal-gain interval of the linear loop contains the disk interval (the disk is conservative).
    lo, hi = G.linear
    assert lo < m.gain[0] and hi > m.gain[1]
    assert G.linear_outside["stable_below"] is False
    assert (G.linear_outside["stable_above"] is False) if math.isfinite(hi) else hi == math.inf


def test_scaled_gain_controller_scales_the_batch_law():
    from tiltquad.robustness.flights import _ScaledGain
    from tiltquad.sim.scenarios import make_controller

    ctrl = make_controller("lqi", P)
    K, idx = ctrl.gain_matrix()
    K3, idx3 = _ScaledGain(ctrl, 3.0).gain_matrix()
    np.testing.assert_array_equal(K3, 3.0 * K)
    np.testing.assert_array_equal(idx3, idx)
    x0 = OP.x + np.array([0, 0, 0, 0.05, 0, 0, 0, 0, 0, 0.1, 0, 0])
    r = tq.simulate_batch(P, [ctrl, _ScaledGain(ctrl, 1.0), _ScaledGain(ctrl, 0.01)], x0=x0, t_final=8.0, dt=2e-3,
                          actuators="ideal", n_threads=1)
    assert np.array_equal(r.final_state[0], r.final_state[1])     # k = 1: the controller itself
    assert r.final_position_error[0] < 0.01 and not (r.final_position_error[2] < 0.05)  # below the linear interval
    lm = rb.loop_model(ctrl, P, actuators="ideal")
    lo, _ = rb.linear_gain_interval(lm)
    assert 0.01 < lo < 0.5



def test_certified_region_of_a_loop_nothing_certifies_is_zero_not_a_crash():
    """A 0.1 Hz digital design (dt = 10 s) certifies no ball: the level search stops at 1e-12 of
    the scan's radius with c = 0 (it halved until the radius underflowed, then crashed)."""
    d = tq.design_default(P, OP, states="reduced", integral=XYZ, dt=10.0)
    R = rb.certified_region(d, P, n_samples=2**8, n_probes=64, tol=0.1)
    assert R.c == 0.0 and R.c_sampled >= 0.0 and math.isnan(R.worst_rate)
    assert all(v == 0.0 for v in R.extents.values())

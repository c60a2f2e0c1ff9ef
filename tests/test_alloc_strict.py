"""Strict priorities of the wls allocator (tiltquad.control.allocation.strict): the lexicographic
order, against independent references (scipy's bounded least squares, SLSQP, and a multi-start
nonlinear least squares on the moments alone)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares, lsq_linear, minimize

from tiltquad.control import allocators as A
from tiltquad.control.allocation import allocate
from tiltquad.control.allocation.strict import lsei_box
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams
from tiltquad.actuators import Actuators
from tiltquad.trim import hover

P = VehicleParams.default()
ACT = Actuators.realistic(P, tau_servo=0.02)
U_HOVER = np.array(hover(P).u)
MGL = P.m * P.g * P.l


def test_lsei_box_without_equalities_is_bounded_least_squares():
    rng = np.random.default_rng(1)
    for _ in range(20):
        Am, b = rng.normal(size=(5, 8)), rng.normal(size=5) * 3  # rank-deficient: 5 rows, 8 unknowns
        lo, hi = -rng.uniform(0.1, 1, 8), rng.uniform(0.1, 1, 8)
        x = lsei_box(Am, b, None, lo, hi, np.zeros(8))
        ref = lsq_linear(Am, b, bounds=(lo, hi), method="bvls", tol=1e-14)
        assert np.all(x >= lo) and np.all(x <= hi)
        # the optimal value (and A x) is unique, x itself need not be
        assert np.linalg.norm(Am @ x - b) == pytest.approx(np.linalg.norm(ref.fun), rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(Am @ x, Am @ ref.x, atol=1e-8)


def test_lsei_box_keeps_the_equalities_and_matches_slsqp():
    rng = np.random.default_rng(2)
    for _ in range(10):
        Am, b = rng.normal(size=(8, 8)), rng.normal(size=8) * 3
        E = rng.normal(size=(2, 8))
        lo, hi = -np.ones(8), np.ones(8)
        x0 = rng.uniform(-0.5, 0.5, 8)
        x = lsei_box(Am, b, E, lo, hi, x0)
        np.testing.assert_allclose(E @ x, E @ x0, atol=1e-12)
        assert np.all(x >= lo) and np.all(x <= hi)
        ref = minimize(lambda v: np.sum((Am @ v - b) ** 2), x0, jac=lambda v: 2 * Am.T @ (Am @ v - b),
                       bounds=list(zip(lo, hi)), constraints={"type": "eq", "fun": lambda v: E @ (v - x0), "jac": lambda v: E},
                       method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
        assert np.sum((Am @ x - b) ** 2) <= ref.fun * (1 + 1e-7) + 1e-12


def _moment_best(M, u_now, dt, starts):
    """Smallest |M(y) - M_des| / (m g l) over the reach box: multi-start scipy least squares."""
    V, Tm = A.wrench_matrix(P), P.kp * P.omega_max ** 2
    lo, hi = A.reach_box(u_now, P, dt, ACT)
    fun = lambda y: (A.wrench_map(y, V, Tm, jacobian=False)[0][3:] - M) / MGL
    jac = lambda y: A.wrench_map(y, V, Tm)[1][3:] / MGL
    rng = np.random.default_rng(0)
    best = np.inf
    for y0 in [np.clip(A.y_of(u, P), lo, hi) for u in starts] + [rng.uniform(lo, hi) for _ in range(4)]:
        y0 = np.clip(y0, lo + 1e-12 * (hi - lo), hi - 1e-12 * (hi - lo))
        r = least_squares(fun, y0, jac=jac, bounds=(lo, hi + 1e-300), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        best = min(best, float(np.linalg.norm(r.fun)))
    return best


def test_a_saturating_lateral_demand_never_costs_moment_accuracy_in_strict_mode():
    rng = np.random.default_rng(8)
    for k in range(8):
        M = rng.normal(0.0, [0.05, 0.05, 0.005])
        F = np.r_[rng.normal(0.0, 40.0, 2), P.m * P.g]  # far beyond the lateral reach in 10 ms
        a = allocate(F, M, P, u_now=U_HOVER, dt=0.01, priority="strict", actuators=ACT)
        m_only = allocate(np.r_[0.0, 0.0, P.m * P.g], M, P, u_now=U_HOVER, dt=0.01, priority="strict", actuators=ACT)
        assert np.linalg.norm(m_only.unallocated[3:]) < 1e-9 * MGL  # the moments alone are reachable
        assert np.linalg.norm(a.unallocated[3:]) < 1e-9 * MGL, (k, a.message)  # and stay met
        assert abs(a.unallocated[2]) < 1e-9 * P.m * P.g  # the vertical force too
        assert np.linalg.norm(a.unallocated[:2]) > 1.0  # while the lateral miss is > 1 N
        w = allocate(F, M, P, u_now=U_HOVER, dt=0.01, actuators=ACT)  # weighted: the trade is visible
        assert np.linalg.norm(w.unallocated[3:]) > 1e3 * np.linalg.norm(a.unallocated[3:]) or \
            np.linalg.norm(w.unallocated[:2]) <= np.linalg.norm(a.unallocated[:2]) + 1e-9


def test_unreachable_moments_get_the_best_moment_error_whatever_the_forces():
    """Moments out of reach in 2 ms: the strict moment error is the offline optimum of the moment
    level alone (to 1e-9 relative), with or without a large lateral and vertical demand."""
    rng = np.random.default_rng(9)
    dt = 0.002
    for k in range(4):
        M = rng.normal(0.0, [1.5, 1.5, 0.3])
        best = _moment_best(M, U_HOVER, dt, [U_HOVER])
        assert best > 1e-3  # out of reach
        for F in (np.r_[0.0, 0.0, P.m * P.g], np.r_[rng.normal(0.0, 30.0, 2), 2.0 * P.m * P.g]):
            a = allocate(F, M, P, u_now=U_HOVER, dt=dt, priority="strict", actuators=ACT, max_iterations=30)
            e = np.linalg.norm(a.unallocated[3:]) / MGL
            assert e <= best * (1 + 1e-9) + 1e-12, (k, e, best)


def test_a_reachable_lateral_demand_is_met_in_strict_mode():
    """A lateral force within one period's reach at hover is met as exactly as by the weighted
    wls (the second-order correction: without it the curvature of a step's moment, 1e8 times
    the lateral force in the merit, rejected every step and 0.05 N came out as 4e-5 N after the
    8 linearisations); the quasi-static dash with strict priorities then flies as the weighted one."""
    for f in ([0.05, 0.0], [0.0, -0.04], [0.03, 0.03]):
        a = allocate([*f, P.m * P.g], [0.0, 0.0, 0.0], P, u_now=U_HOVER, dt=0.002, actuators=ACT, priority="strict")
        assert a.status.value == "exact", a.message
        np.testing.assert_allclose(a.wrench, [*f, P.m * P.g, 0.0, 0.0, 0.0], rtol=0, atol=1e-9)


def test_the_correction_never_ends_the_solve_on_its_own_start():
    """A second-order correction that lands back on the start (better by rounding alone) is not
    taken: it would pass for a stall and end the solve (this demand stopped at a moment error of
    0.0505 m g l, reported converged; it gets the 0.0143 it had without the correction, below
    the weighted wls's 0.053)."""
    u_now = [441.81919339742893, -744.8774219153653, 776.8336542906294, -140.52531046839474,
             -0.8549796453219166, -1.3743757626283943, 1.0909437217157962, -0.12970383395743745]
    w = [3.8956591953162136, 3.2211968797755497, 9.342653963124965, -0.3719614121489863, 0.16549895240670448,
         0.08396825840271395]
    err = {p: np.linalg.norm(allocate(w[:3], w[3:], P, u_now=u_now, dt=0.02, actuators=ACT, priority=p).unallocated[3:])
           / MGL for p in ("strict", "weighted")}
    assert err["strict"] < 0.015 and err["strict"] < 0.3 * err["weighted"], err


def test_a_lateral_demand_never_stops_the_moments_short_at_a_stationary_point():
    """All levels solved at once stopped here at a stationary point of the nonlinear path with
    the roll/yaw moment 2.3e-4 / 2.4e-3 N m short (found by a hostile review), though the moments
    alone are met: the staged re-solve (moments, then + vertical, then all) meets them, and over
    random near-hover demands a lateral request never costs moment accuracy."""
    u_now = [437.9729097590239, -450.48504481002834, 416.1313323502666, -465.2579340147977,
             -0.5766849671136071, -0.6006705672852597, -0.4914433241240503, 0.01940338703106507]
    M, fz = [0.14033148279484278, 0.09443626830421611, -0.006451633525037862], 4.103051808951493
    alone = allocate([0.0, 0.0, fz], M, P, u_now=u_now, priority="strict")
    both = allocate([-10.889467019662064, -16.775562822978316, fz], M, P, u_now=u_now, priority="strict")
    assert np.max(np.abs(alone.unallocated[3:])) < 1e-12
    # met as allocate reports it (1e-9 of m g l; 6.4e-10 N m measured: the end that is 1.3 N
    # closer on the lateral force, the moments tied at that precision, strict._MET)
    assert np.max(np.abs(both.unallocated[3:])) < 1e-9 * MGL, both.message
    assert np.linalg.norm(both.unallocated[:2]) > 1.0  # the lateral force is what gives way
    rng = np.random.default_rng(3)
    for k in range(24):
        un = U_HOVER + np.r_[rng.normal(size=4) * 30 * np.array([1, -1, 1, -1]), rng.normal(size=4) * 0.3]
        dt = (None, 0.002, 0.01)[k % 3]
        fz, M, lat = P.m * P.g + rng.normal() * 2, rng.normal(size=3) * [0.2, 0.2, 0.05], rng.normal(size=2) * 15
        e0 = np.max(np.abs(allocate([0, 0, fz], M, P, u_now=un, dt=dt, priority="strict").unallocated[3:]))
        e1 = np.max(np.abs(allocate([*lat, fz], M, P, u_now=un, dt=dt, priority="strict").unallocated[3:]))
        assert e1 <= e0 + 1e-9, (k, e0, e1)


def test_strict_priority_is_refused_where_it_would_be_ignored():
    """pinv-clip and sequential-desaturation have their own fixed order: priority='strict' gave the
    same u as without it (moments unmet by 0.04 N m), now a one-line InputError; exact refused it
    already; the allocation controller refuses the pair when built, not mid-flight."""
    from tiltquad.control.allocation import AllocationController

    for method in ("pinv-clip", "sequential-desaturation"):
        with pytest.raises(InputError, match=f"priority = 'strict': only method 'wls'.*'{method}'") as e:
            allocate([1.0, -0.5, 8.0], [0.03, -0.02, 0.01], P, method=method, u_now=U_HOVER, dt=0.02,
                     priority="strict")
        assert "\n" not in str(e.value)
        with pytest.raises(InputError, match="only allocator 'wls' solves the levels in order"):
            AllocationController(P, allocator=method, priority="strict")


def test_a_demand_met_exactly_is_not_left_to_the_moments_only_stage():
    """Ends that meet a level to allocate's precision tie on it (strict._MET): the moments-only
    stage, 2e-33 against the full solve's 9e-20 on the moments, had been kept with 17 N of the
    21 N vertical force unallocated (status "saturated") for a demand exact and weighted wls meet
    (found by a hostile review); the moments and the vertical force are now met, and with room
    to converge the whole demand."""
    F = [-0.5065168133019846, -1.2797642775457179, 20.930842718974155]
    M = [0.28963353505853484, -0.15100488467789586, -0.014223154458983749]
    u_now = [454.02910515956194, -657.7988895998204, 226.82983731664606, -11.945271417302164,
             0.8540545117917309, -0.3193160714767147, 1.3976703900087646, -1.5257354070050337]
    assert allocate(F, M, P).status.value == "exact"
    s = allocate(F, M, P, u_now=u_now, priority="strict")
    assert np.max(np.abs(s.unallocated[2:])) < 1e-8 * MGL, s.message  # moments and vertical force met
    assert s.status.value in ("exact", "iteration limit")
    assert allocate(F, M, P, u_now=u_now, priority="strict", max_iterations=1000).status.value == "exact"

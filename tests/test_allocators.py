"""Incremental allocation within the actuators' limits (tiltquad.control.allocators): bounds and
reach, optimality against an offline multi-start least-squares optimum, the baselines and the
actuator-command inversion (strict priorities: test_alloc_strict)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltquad.control import allocators as A
from tiltquad.control.allocation import Allocation, AllocationController, AllocationGains, AllocationStatus, allocate
from tiltquad.control.base import Setpoint
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams
from tiltquad.actuators import Actuators
from tiltquad.state import SPIN_SIGNS
from tiltquad.trim import hover

P = VehicleParams.default()
TS = 0.02  # tilt servo time constant, s (the simulator's default)
ACT = Actuators.realistic(P, tau_servo=TS)
METHODS = ("wls", "pinv-clip", "sequential-desaturation")
V, TM = A.wrench_matrix(P), P.kp * P.omega_max**2


def wrench_of(u):
    return A.wrench_map(A.y_of(u, P), V, TM, jacobian=False)[0]


def random_case(rng, k):
    """A random current input and a demand: reachable in dt for even k, anywhere for odd k."""
    lo, hi = A.reach_box(np.zeros(8), P, None, ACT)
    u_now = A.inputs_of(rng.uniform(lo, hi), P)
    dt = (0.002, 0.02)[k % 3 == 0]
    blo, bhi = A.reach_box(u_now, P, dt, ACT)
    target = rng.uniform(blo, bhi) if k % 2 == 0 else rng.uniform(lo, hi)
    return u_now, dt, wrench_of(A.inputs_of(target, P)), (blo, bhi)


def in_box(u, box, tol=1e-15):
    y = A.y_of(u, P)
    return bool(np.all(y >= box[0] - tol) and np.all(y <= box[1] + tol))


def test_reach_box_is_what_the_simulated_actuators_reach():
    # Commands at the limits for dt, integrated finely with tiltquad.actuators' own rates.
    act = Actuators.realistic(P, tau_servo=TS)
    u_now = np.array([300.0, -500.0, 700.0, -838.0, 0.3, -1.0, 1.5, 0.0])
    dt = 0.01
    lo, hi = A.reach_box(u_now, P, dt, ACT)
    for sign in (-1.0, 1.0):
        c = [s * (P.omega_max if sign > 0 else 0.0) for s in SPIN_SIGNS] + [sign * P.alpha_max] * 4
        a = list(u_now)
        n = 20000
        for _ in range(n):  # RK4 of the actuator ODE
            k1 = act.rates(a, c)
            k2 = act.rates([ai + 0.5 * dt / n * ki for ai, ki in zip(a, k1)], c)
            k3 = act.rates([ai + 0.5 * dt / n * ki for ai, ki in zip(a, k2)], c)
            k4 = act.rates([ai + dt / n * ki for ai, ki in zip(a, k3)], c)
            a = [ai + dt / n / 6 * (p + 2 * q + 2 * r + s) for ai, p, q, r, s in zip(a, k1, k2, k3, k4)]
        y = A.y_of(a, P)
        np.testing.assert_allclose(y, hi if sign > 0 else lo, rtol=0, atol=1e-7)


def test_actuator_command_inversion_reaches_the_target():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, dt = rng.uniform(-1.5, 1.5), rng.choice([0.002, 0.01, 0.05])
        lo = A.servo_response(a, -P.alpha_max, dt, TS, P.tilt_rate_max)
        hi = A.servo_response(a, P.alpha_max, dt, TS, P.tilt_rate_max)
        target = rng.uniform(max(lo, -P.alpha_max), min(hi, P.alpha_max))
        c = A.servo_command(a, target, dt, TS, P.tilt_rate_max, P.alpha_max)
        assert abs(c) <= P.alpha_max
        assert A.servo_response(a, c, dt, TS, P.tilt_rate_max) == pytest.approx(target, abs=1e-12)
        w0 = rng.uniform(0.0, P.omega_max)
        w_lo, w_hi = w0 * math.exp(-dt / P.tau_down), P.omega_max - (P.omega_max - w0) * math.exp(-dt / P.tau_up)
        wt = rng.uniform(w_lo, w_hi)
        c = A.rotor_command(w0, wt, dt, P.tau_up, P.tau_down, P.omega_max)
        tau = P.tau_up if c > w0 else P.tau_down
        assert 0.0 <= c <= P.omega_max
        assert c + (w0 - c) * math.exp(-dt / tau) == pytest.approx(wt, rel=1e-12)


def test_servo_command_inverts_the_rate_limited_response():
    """servo_command (Newton on the rate-limited branch, no bisection) gives the command whose
    servo_response is the target to 1e-12, over random (a, target, dt) and servo constants: the
    linear branch, the rate-limited one (down to a hair below the full reach ``rmax dt``, where
    the response is flat in the command) and out-of-reach targets (the reach's end, ``a ± rmax
    dt``, commanded by ``a ± (rmax ts + rmax dt)`` exactly); then the clip to ``±amax``."""
    rng = np.random.default_rng(15)
    n_linear = n_rate = n_out = 0
    for k in range(3000):
        ts, rmax = rng.choice([0.005, 0.02, 0.05]), rng.choice([2.0, 10.0, 30.0])
        dt = float(rng.choice([0.001, 0.002, 0.01, 0.05, 0.2])) * rng.uniform(0.5, 1.5)
        a, reach, band = rng.uniform(-1.5, 1.5), rmax * dt, rmax * ts
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if k % 4 == 3:  # a hair below the full reach
            target = a + sign * reach * (1.0 - 10.0 ** rng.uniform(-15, -2))
        else:
            target = a + sign * reach * rng.uniform(0.0, 1.3)
        c = A.servo_command(a, target, dt, ts, rmax, math.inf)
        r = A.servo_response(a, c, dt, ts, rmax)
        if abs(target - a) >= reach:
            assert c == a + sign * (band + reach)
            assert r == pytest.approx(a + sign * reach, abs=1e-12)
            n_out += 1
        else:
            assert r == pytest.approx(target, abs=1e-12)
            if abs(target - a) <= band * (1.0 - math.exp(-dt / ts)):
                n_linear += 1
            else:
                assert band <= abs(c - a) <= band + reach
                n_rate += 1
        amax = rng.uniform(0.2, 1.6)
        assert A.servo_command(a, target, dt, ts, rmax, amax) == min(max(c, -amax), amax)
    assert min(n_linear, n_rate, n_out) > 300


def test_random_demands_bounds_optimality_and_baselines():
    """Targets of issue 14 on a small sample (the bench runs 10^5): every method within the reach
    box; wls within 1 % of the offline optimum (+1e-9 absolute: the rounding floor) on every
    demand here; never worse than a baseline; reachable demands reproduced to 1e-9."""
    rng = np.random.default_rng(14)
    n_ok, n = 0, 24
    for k in range(n):
        u_now, dt, w, box = random_case(rng, k)
        err = {}
        for m in METHODS:
            a = allocate(w[:3], w[3:], P, u_now=u_now, dt=dt, method=m)
            assert in_box(a.u, box), (k, m)
            err[m] = A.weighted_error(a.u, w, P)
        best, _ = A.best_achievable(w, u_now, P, dt, act=ACT, n_random=2, seed=k)
        best = min(best, *err.values())
        n_ok += err["wls"] <= 1.01 * best + 1e-9
        assert err["wls"] <= err["pinv-clip"] + 1e-9 and err["wls"] <= err["sequential-desaturation"] + 1e-9, k
        if k % 2 == 0:  # reachable
            assert err["wls"] < 1e-9, k
    assert n_ok == n


@pytest.mark.parametrize("method", METHODS + ("exact",))
def test_inside_the_limits_every_method_reproduces_the_wrench(method):
    rng = np.random.default_rng(5)
    for _ in range(10):
        u_now = A.inputs_of(np.concatenate([rng.uniform(0.2, 0.6, 4), rng.uniform(-0.5, 0.5, 4)]), P)
        u_t = A.inputs_of(A.y_of(u_now, P) + rng.uniform(-0.01, 0.01, 8), P)
        w = wrench_of(u_t)
        a = allocate(w[:3], w[3:], P, u_now=None if method == "exact" else u_now, method=method)
        assert a.status is AllocationStatus.EXACT and not a.saturated, a.message
        np.testing.assert_allclose(a.wrench, w, rtol=0, atol=1e-10)
        np.testing.assert_allclose(a.unallocated, 0.0, atol=1e-10)


def test_saturation_is_reported_with_the_unallocated_wrench():
    u = np.array(hover(P).u)
    a = allocate([5.0, 0.0, P.m * P.g], [0.0, 0.0, 0.0], P, u_now=u, dt=0.002)
    assert isinstance(a, Allocation) and a.method is A.Method.WLS
    assert a.saturated and a.status is AllocationStatus.SATURATED
    assert "unallocated" in a.message and "tilt reach in dt" in a.message
    np.testing.assert_allclose(a.unallocated, np.r_[5.0, 0, P.m * P.g, 0, 0, 0] - a.wrench, atol=1e-12)
    assert 4.8 < a.unallocated[0] < 5.0  # 2 ms of servo travel gives ~0.07 N
    assert a.iterations >= 1


@pytest.mark.parametrize("kw", [dict(), dict(backend="c"), dict(method="pinv-clip"),
                                dict(method="sequential-desaturation"), dict(priority="strict"),
                                dict(tilt_reaction=True), dict(dt=None)])
def test_an_incremental_allocation_is_a_valid_frozen_allocation(kw):
    """allocate builds its incremental results without __post_init__'s checks (Allocation._computed):
    every field is what the validating constructor makes of it, the arrays float64 of their sizes,
    read-only and owning their data (no writeable base behind a view); saturated and status agree
    with the wrench the model gives (a.unallocated), for a demand met, one out of reach and one
    cut short by the iteration bound."""
    import dataclasses

    kw = {"dt": 0.002, **kw}
    u = np.array(hover(P).u)
    for force, its in (([0.0, 0.0, 1.0001 * P.m * P.g], None), ([50.0, 0.0, P.m * P.g], None),
                       ([0.3, 0.2, 1.3 * P.m * P.g], 1)):
        a = allocate(force, [0.0, 0.0, 0.0], P, u_now=u, max_iterations=its, **kw)
        fields = {f.name: getattr(a, f.name) for f in dataclasses.fields(Allocation)}
        b = Allocation(**fields)
        for name, v in fields.items():
            w = getattr(b, name)
            if isinstance(v, np.ndarray):
                assert v.dtype == np.float64 and v.shape == w.shape and not v.flags.writeable, name
                assert v.base is None or not v.base.flags.writeable, name
                assert np.array_equal(v, w), name
            else:
                assert v == w, name
        miss = np.abs(a.unallocated)
        scale = 1e-9 * max(P.m * P.g, *map(abs, force))
        assert a.saturated == bool(miss[:3].max() > scale or miss[3:].max() > scale * P.l), (kw, force)
        if force[0] == 0.0:  # met
            assert a.status is AllocationStatus.EXACT and not a.saturated, (kw, a.status)
        elif force[0] == 50.0:  # out of reach
            assert a.saturated and a.status in (AllocationStatus.SATURATED, AllocationStatus.ITERATION_LIMIT)
        else:  # one linearisation allowed (per stage of the strict priorities)
            assert a.iterations <= 4
            if not kw.get("tilt_reaction") and kw["dt"] is not None:  # (that one ends out of reach at once;
                # without dt the second solve, from the exact allocation, meets it)
                assert a.status is AllocationStatus.ITERATION_LIMIT, (kw, a.status)
        assert (a.status is AllocationStatus.EXACT) == (not a.saturated and a.status is not AllocationStatus.ITERATION_LIMIT)
        assert a.message.startswith(f"{a.method.value}: {a.status.value}, {a.iterations} linearisations")
        with pytest.raises(ValueError):
            a.u[0] = 0.0
        with pytest.raises(ValueError):
            a.force_requested[0] = 0.0


def test_the_spin_sign_check_of_one_vehicle_is_the_array_check():
    """_check.spin_signs passes one vehicle's 4 floats without numpy (allocate's u_now) and takes
    the array path for anything else: a list of floats is refused exactly when its array is, in
    the same words (each rotor of the wrong sign in turn, with and without slack), and lists of
    ints, nested lists and NaN behave as their arrays."""
    from tiltquad._check import spin_signs

    def outcome(speeds, **kw):
        try:
            spin_signs(speeds, "u_now", **kw)
        except InputError as e:
            return str(e)
        return None

    w = [400.0 * s for s in SPIN_SIGNS]
    cases = [w, [int(v) for v in w], [-1e-7 * s for s in SPIN_SIGNS], [math.nan] * 4, [w] * 4]
    for r in range(4):
        bad = list(w)
        bad[r] = -bad[r]
        cases += [bad, [int(v) for v in bad], [w] * 3 + [bad]]
    for speeds in cases:
        for tol in (0.0, 1e-6):
            got, want = outcome(speeds, tol=tol, what="x"), outcome(np.array(speeds), tol=tol, what="x")
            assert got == want, (speeds, tol)
    assert outcome(w) is None and outcome([-1e-7 * s for s in SPIN_SIGNS], tol=1e-6) is None
    for r in range(4):
        bad = list(w)
        bad[r] = -bad[r]
        assert outcome(bad, what="x") == (f"u_now[{r}] = {bad[r]!r} rad/s: rotor {r + 1} spins "
                                          f"{'+-'[SPIN_SIGNS[r] < 0]} (SPIN_SIGNS); x")
    assert outcome([w] * 3 + [[-v for v in w]]).startswith("u_now[3, 0] = ")


def test_bad_arguments_raise_one_line_errors():
    u = np.array(hover(P).u)
    for kwargs, text in (({"method": "wls"}, "needs u_now"), ({"u_now": u, "method": "magic"}, "allocation method"),
                         ({"u_now": u, "dt": -1.0}, "dt"), ({"u_now": u, "priority": "loud"}, "priority"),
                         ({"u_now": u, "max_iterations": 0}, "max_iterations"), ({"u_now": u[:7]}, "u_now")):
        with pytest.raises(InputError, match=text) as e:
            allocate([0.0, 0.0, 6.0], np.zeros(3), P, **kwargs)
        assert "\n" not in str(e.value)


def _fly(name, allocator):
    from tiltquad.model import rotation_matrix
    from tiltquad.sim.scenarios import allocation_scenario
    from tiltquad.sim.simulate import simulate

    spec = allocation_scenario(name, P)
    ctrl = AllocationController(P, allocator=allocator, actuators=ACT)
    traj = simulate(P, ctrl, x0=spec.x0, t_final=spec.t_final, dt=1e-3, reference=spec.reference,
                    actuators=ACT, integrator="rk4", controller_dt=0.002)
    R, Rd = rotation_matrix(traj.x[:, 3:6]), rotation_matrix(traj.reference[:, 3:6])
    att = np.degrees(np.arccos(np.clip((np.einsum("nji,nji->n", Rd, R) - 1.0) / 2.0, -1.0, 1.0)))
    pos = np.linalg.norm(traj.x[:, 9:12] - traj.reference[:, 9:12], axis=1)
    return traj, att.max(), pos.max()


@pytest.mark.parametrize("name", ["dash", "pitch-step"])
def test_closed_loop_wls_beats_exact_and_never_clips(name):
    """Issue 14's scenario target against exact + clip (realistic actuators, 500 Hz controller):
    >= 30 % lower peak attitude error, no command clipped, every actuator within its limits."""
    traj_e, att_e, pos_e = _fly(name, "exact")
    traj_w, att_w, pos_w = _fly(name, "wls")
    assert traj_w.completed and traj_e.completed
    assert att_w <= 0.7 * att_e, (att_w, att_e)
    assert pos_w <= pos_e
    assert np.all(traj_w.saturation_time == 0.0)  # the wls commands are always within the limits
    assert np.all(np.abs(traj_w.u[:, 4:8]) <= P.alpha_max) and np.all(np.abs(traj_w.u[:, 0:4]) <= P.omega_max)
    if name == "pitch-step":  # exact + clip loses the attitude; wls stays near its actuator-free floor
        assert att_e > 40.0 and att_w < 11.0


def test_tilt_reaction_map_is_the_turned_angular_momentum():
    """``G (α - α_now)`` against the model's rotor axes: ``-J_M Σ Ω_i (n_i(α) - n_i(α_now)) / dt``
    to first order in the step (central difference), at random speeds, spins and tilts."""
    from tiltquad.model import rotor_axes

    rng = np.random.default_rng(21)
    dt = 0.002
    for _ in range(20):
        u_now = np.r_[rng.uniform(-900, 900, 4), rng.uniform(-1.2, 1.2, 4)]
        G = A.tilt_reaction_map(u_now, P, dt)
        d = rng.normal(size=4)
        eps = 1e-6
        h = lambda al: P.JM * (u_now[:4, None] * rotor_axes(al)).sum(axis=0)
        fd = -(h(u_now[4:] + eps * d) - h(u_now[4:] - eps * d)) / (2 * eps * dt)
        np.testing.assert_allclose(G @ d, fd, rtol=1e-7, atol=1e-9 * np.abs(G).max())


def test_planned_tilt_reaction_is_counted_toward_the_moment():
    """``allocate(..., tilt_reaction=True)``: the result's ``tilt_reaction`` is ``G (α - α_now)`` of
    its own tilts, and the rotors' moment plus it meets a reachable request (weighted and strict);
    the tilts are planned differently from ``tilt_reaction=False``; with ``J_M = 0`` the two agree
    bitwise."""
    rng = np.random.default_rng(8)
    dt = 0.02
    moved = 0
    for k in range(8):
        u_now = A.inputs_of(np.concatenate([rng.uniform(0.2, 0.6, 4), rng.uniform(-0.5, 0.5, 4)]), P)
        u_t = A.inputs_of(A.y_of(u_now, P) + np.r_[rng.uniform(-0.005, 0.005, 4), rng.uniform(-0.05, 0.05, 4)], P)
        w = wrench_of(u_t)
        priority = ("weighted", "strict")[k % 2]
        a = allocate(w[:3], w[3:], P, u_now=u_now, dt=dt, actuators=ACT, priority=priority, tilt_reaction=True)
        G = A.tilt_reaction_map(u_now, P, dt)
        np.testing.assert_allclose(a.tilt_reaction, G @ (a.alpha - u_now[4:]), rtol=1e-12, atol=1e-15)
        assert not a.saturated, a.message
        np.testing.assert_allclose(a.moment + a.tilt_reaction, w[3:], rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.unallocated, 0.0, atol=1e-9)
        plain = allocate(w[:3], w[3:], P, u_now=u_now, dt=dt, actuators=ACT, priority=priority)
        np.testing.assert_array_equal(plain.tilt_reaction, 0.0)
        moved += float(np.max(np.abs(a.alpha - plain.alpha))) > 1e-4
        P0 = P.replace(JM=0.0)
        still = allocate(w[:3], w[3:], P0, u_now=u_now, dt=dt, actuators=ACT, priority=priority, tilt_reaction=True)
        plain0 = allocate(w[:3], w[3:], P0, u_now=u_now, dt=dt, actuators=ACT, priority=priority)
        np.testing.assert_array_equal(still.u, plain0.u)
    assert moved >= 6  # the reaction changes the plan (up to 0.15 N m per rotor at 10 rad/s)


def test_tilt_reaction_is_planned_from_the_actual_tilts():
    """An actual tilt past alpha_max (the second-order servo's overshoot): the reported reaction is
    ``G (α - α_now)`` from that tilt, not from its clip to the reach box."""
    u_now = np.array(hover(P).u)
    u_now[4] = P.alpha_max + 0.01
    a = allocate([0.0, 0.0, P.m * P.g], [0.3, -0.2, 0.05], P, u_now=u_now, dt=0.002, actuators=ACT,
                 tilt_reaction=True)
    G = A.tilt_reaction_map(u_now, P, 0.002)
    np.testing.assert_allclose(a.tilt_reaction, G @ (a.alpha - u_now[4:]), rtol=1e-12, atol=1e-15)
    assert abs(a.alpha[0]) <= P.alpha_max


def test_tilt_reaction_bad_arguments_are_one_line_errors():
    u = np.array(hover(P).u)
    for dt in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="dt") as e:
            A.tilt_reaction_map(u, P, dt)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="u_now"):
        A.tilt_reaction_map(u[:7], P, 0.002)
    for kwargs, text in (({}, "method 'wls'"), ({"u_now": u}, "a dt"), ({"u_now": u, "dt": 0.002, "backend": "c"},
                                                                       "backend 'python'"),
                         ({"u_now": u, "dt": 0.002, "method": "pinv-clip"}, "method 'wls'"),
                         ({"u_now": u, "dt": 0.002, "tilt_reaction": 1}, "must be True or False")):
        kwargs = {"tilt_reaction": True, **kwargs}
        with pytest.raises(InputError, match=text) as e:
            allocate([0.0, 0.0, 6.0], np.zeros(3), P, **kwargs)
        assert "\n" not in str(e.value)


def test_a_step_the_damping_holds_short_is_not_taken_for_out_of_reach():
    """A pure thrust change is exactly linear, so the first damped QP's prediction matched the
    model and the solver stopped as if out of reach, 1e-8 N short, and reported 'saturated' (a
    hostile review): now it goes on while the damping, not the box, holds the step short."""
    u_hover = np.array(hover(P).u)
    for u_now, F, M, dt in ((u_hover, [0, 0, 10.0], [0, 0, 0], None), (u_hover, [0, 0, 12.0], [0, 0, 0], 0.5),
                            (u_hover, [0, 0, 10.0], [0.5, 0, 0], 0.5), (np.zeros(8), [0, 0, P.m * P.g], [0, 0, 0], None)):
        a = allocate(F, M, P, u_now=u_now, dt=dt, actuators=ACT)
        assert a.status is AllocationStatus.EXACT, a.message
        assert np.max(np.abs(a.unallocated)) < 1e-9
    # a demand out of reach still stops early, as saturated
    a = allocate([0, 0, 40.0], [0, 0, 0], P, u_now=u_hover, dt=0.002, actuators=ACT)
    assert a.status is AllocationStatus.SATURATED and a.iterations <= 3, a.message


def test_the_allocation_plans_within_the_actuators_own_limits():
    """Actuators with a lower omega_max and alpha_max than the vehicle's: the allocation stays
    within theirs (it planned within the vehicle's: 772 rad/s and 0.876 rad, reported exact)."""
    act = ACT.replace(omega_max=600.0, alpha_max=0.3)
    u_hover = np.array(hover(P).u)
    for F, M in (([2, 0, 20.0], [0, 0, 0]), ([6, 0, 9.0], [0, 0, 0.1])):
        a = allocate(F, M, P, u_now=u_hover, dt=0.05, actuators=act)
        assert np.all(np.abs(a.Omega) <= 600.0 + 1e-9) and np.all(np.abs(a.alpha) <= 0.3 + 1e-15), a.u
        assert a.saturated, a.message
    assert A.planning_params(P, ACT) is P
    Q = A.planning_params(P, act)
    assert (Q.omega_max, Q.alpha_max, Q.m, Q.kp) == (600.0, 0.3, P.m, P.kp)


def test_the_planned_tilt_reaction_stays_within_the_servo_rate():
    """A tilt past alpha_max that the servo cannot bring back within a tiny dt: the box is the
    limit itself and the planned reaction is that of a step at the rate limit, not of a jump
    (it was -1e8 N m at dt = 1e-12)."""
    u_now = np.array(hover(P).u)
    u_now[4] = P.alpha_max + 0.007
    bound = P.JM * np.sum(np.abs(u_now[:4])) * ACT.tilt_rate_max  # every servo at its rate limit
    for dt in (1e-12, 1e-6, 0.002):
        a = allocate([0.0, 0.0, P.m * P.g], [0.0, 0.0, 0.0], P, u_now=u_now, dt=dt, actuators=ACT, tilt_reaction=True)
        assert np.all(np.isfinite(a.tilt_reaction)) and np.max(np.abs(a.tilt_reaction)) <= bound * (1 + 1e-9), (dt, a.tilt_reaction)
        assert abs(a.alpha[0]) <= P.alpha_max
        lo, hi = A.reach_box(u_now, P, dt, ACT)
        assert np.all(lo <= hi) and hi[4] == P.alpha_max


def test_the_whole_range_also_starts_from_the_exact_allocation():
    """dt=None: the problem over the whole range is not convex (a tilt past 90° reverses a rotor's
    force); from hover the sequential QP reported reachable demands "saturated" (a downward force
    with alpha_max = pi: 5 N unallocated; 3 of 746 random demands on the default vehicle, up to
    7 N). An end short of the demand is set beside the one from the exact allocation: what exact
    meets, wls meets."""
    flip = P.replace(alpha_max=math.pi)
    for F, M in (([3.0, 0.0, 0.0], [0.0, 0.0, 0.0]), ([0.0, 0.0, 0.0], [0.3, 0.0, 0.0]), ([0.0, 0.0, -5.0], [0.0] * 3)):
        assert allocate(F, M, flip).status is AllocationStatus.EXACT
        a = allocate(F, M, flip, u_now=hover(flip).u)
        assert a.status is AllocationStatus.EXACT and np.max(np.abs(a.unallocated)) < 1e-9, (F, M, a.message)
    rng = np.random.default_rng(1)
    W = P.m * P.g
    met = 0
    for _ in range(120):
        s = rng.choice([0.3, 1.0, 2.0])
        F = rng.normal(size=3) * W * s * np.array([0.5, 0.5, 1.0]) + [0.0, 0.0, W]
        M = rng.normal(size=3) * W * P.l * s * np.array([0.3, 0.3, 0.05])
        if allocate(F, M, P).saturated:
            continue
        met += 1
        u_now = np.r_[rng.uniform(0, P.omega_max, 4) * np.asarray(SPIN_SIGNS), rng.uniform(-P.alpha_max, P.alpha_max, 4)]
        a = allocate(F, M, P, u_now=u_now)
        assert a.status is not AllocationStatus.SATURATED, (F.tolist(), M.tolist(), u_now.tolist(), a.message)
    assert met > 40


def test_the_controller_refuses_what_it_would_ignore_or_divide_by():
    """A hostile review: weights with an incremental allocator were ignored (allocate refuses
    them); a controller period of NaN, 0, -0.01 or 1e300 went into the integrators, 1e-300 raised
    ZeroDivisionError in the actuator-command inversion. All one-line InputErrors now."""
    with pytest.raises(InputError, match="weights: an option of allocator 'exact' only"):
        AllocationController(P, allocator="wls", weights=[1.0] * 8)
    for allocator in ("exact", "wls"):
        ctrl = AllocationController(P, allocator=allocator, gains=AllocationGains(integral_pole=1.0))
        op = hover(P)
        ref = Setpoint(x=op.x, u=op.u)
        z = ctrl.initial_state()
        for dt in (math.nan, 0.0, -0.01, 1e300, math.inf, 1e-300, True):
            with pytest.raises(InputError, match="the controller period must be from") as e:
                ctrl(0.0, op.x, z, ref, dt)
            assert "\n" not in str(e.value)
        ctrl(0.0, op.x, z, ref, 0.002)


def test_the_planned_tilt_reaction_reads_speeds_past_omega_max_as_omega_max():
    """allocate reads an actual speed above omega_max as omega_max; the tilt reaction map used it
    as given (at 1e300 rad/s a 1e-300 rad tilt step was credited with 0.02 N m)."""
    u = np.array(hover(P).u)
    u_max = u.copy()
    u_max[:4] = P.omega_max * np.asarray(SPIN_SIGNS)
    u_over = u.copy()
    u_over[:4] = 1e300 * np.asarray(SPIN_SIGNS)
    a, b = (allocate([1.0, 0.0, P.m * P.g], [0.0, 0.0, 0.0], P, u_now=un, dt=0.002, tilt_reaction=True)
            for un in (u_max, u_over))
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.tilt_reaction, b.tilt_reaction)


def test_unbounded_actuators_are_refused_as_the_actuators():
    """Actuators may have no speed or tilt limit (inf); an allocation cannot plan within that, and
    the refusal named the vehicle's parameter ("key 'omega_max' = inf") instead of the actuators'."""
    import dataclasses

    for name in ("omega_max", "alpha_max"):
        act = dataclasses.replace(Actuators.realistic(P), **{name: math.inf})
        for f in (lambda: allocate([0.0, 0.0, 6.0], [0.0] * 3, P, u_now=hover(P).u, dt=0.002, actuators=act),
                  lambda: AllocationController(P, allocator="wls", actuators=act)):
            with pytest.raises(InputError, match=f"actuators.{name} = inf: an allocation plans within finite limits"):
                f()


def test_a_bool_among_numbers_is_refused_like_a_bool_array():
    """numpy reads [True, 0, 6.0] as [1.0, 0.0, 6.0]; a bool array was refused and such a list
    taken as a force (a hostile review)."""
    from tiltquad._check import real_array

    for value in ([True, 0.0, 6.0], (0.0, np.bool_(False), 6.0), np.array([True, False, True])):
        with pytest.raises(InputError, match="must be real numbers") as e:
            real_array(value, "force")
        assert "\n" not in str(e.value)
        with pytest.raises(InputError, match=r"force = .*: must be 3 real numbers"):
            allocate(value, [0.0] * 3, P)
    np.testing.assert_array_equal(real_array([1, 0.0, 6], "force"), [1.0, 0.0, 6.0])

"""The wls allocator in C (tiltquad.compiled.c_alloc) against its Python twin
(tiltquad.control.allocators), and its cache entry's integrity record."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from tiltquad.actuators import Actuators
from tiltquad.compiled import c_alloc
from tiltquad.compiled.cache import recorded_digest
from tiltquad.compiled.kernel import LIB, Backend
from tiltquad.control import allocators as A
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams

P = VehicleParams.default()
ACT = Actuators.realistic(P, tau_servo=0.02)
SCALE = np.r_[[P.m * P.g] * 3, [P.m * P.g * P.l] * 3]


@pytest.fixture(scope="module")
def kernel():
    k = c_alloc.load_alloc_kernel()
    if k.backend is not Backend.C:
        pytest.skip(f"no C allocator: {k.reason}")
    return k


def _cases(n, seed):
    """Random actual inputs and demands: reachable in dt for even k, anywhere for odd k."""
    rng = np.random.default_rng(seed)
    V, Tm = A.wrench_matrix(P), P.kp * P.omega_max**2
    lo, hi = A.reach_box(np.zeros(8), P, None, ACT)
    U, W, D = [], [], []
    for k in range(n):
        u_now = A.inputs_of(rng.uniform(lo, hi), P)
        dt = (0.002, 0.01)[k % 3 == 0]
        box = A.reach_box(u_now, P, dt, ACT)
        target = rng.uniform(*box) if k % 2 == 0 else rng.uniform(lo, hi)
        U.append(u_now), W.append(A.wrench_map(target, V, Tm, jacobian=False)[0]), D.append(dt)
    return np.array(U), np.array(W), np.array(D)


@pytest.mark.parametrize("dt", [0.002, 0.01])
def test_c_allocator_is_the_python_twin(kernel, dt):
    """Same linearisation counts on every demand; the achieved wrench to 1e-12 (of m g, m g l) where
    the demand is reachable, 1e-8 where it is not, and the weighted error to 1e-11 relative on every
    demand; the inputs themselves to 1e-12 on >= 97 %. The rest differ along directions the cost
    hardly sees (the squeeze modes, or a saturated optimum's flat face, where the QP's curvature is
    only the 1e-10..1e-6 damping), which rounding moves: measured up to 1e-6 in y."""
    U, W, _ = _cases(400, 11)
    u, w, its, conv = c_alloc.wls_batch(W, U, c_alloc.pack_params(P, ACT), dt, kernel=kernel)
    close = 0
    for i in range(len(U)):
        lo, hi = A.reach_box(U[i], P, dt, ACT)
        y, it, cv = A.solve(A.Method.WLS, W[i], A.y_of(U[i], P), lo, hi, P, A.Priority.WEIGHTED, 8)
        assert it == its[i] and cv == conv[i], i
        yc = A.y_of(u[i], P)
        assert np.all(yc >= lo - 1e-15) and np.all(yc <= hi + 1e-15), i  # C keeps the bounds too
        w_py = A.wrench_map(y, A.wrench_matrix(P), P.kp * P.omega_max**2, jacobian=False)[0]
        e_py, e_c = A.weighted_error(A.inputs_of(y, P), W[i], P), A.weighted_error(u[i], W[i], P)
        met = e_py < 1e-9
        np.testing.assert_allclose(w[i] / SCALE, w_py / SCALE, rtol=0, atol=1e-12 if met else 1e-8)
        assert abs(e_c - e_py) <= 1e-11 * e_py + 1e-12, i
        close += float(np.max(np.abs(yc - y))) <= 1e-12
    assert close >= 0.97 * len(U), close


def test_c_allocator_per_vehicle_parameters_and_checks(kernel):
    U, W, _ = _cases(6, 12)
    heavy = P.replace(m=1.3 * P.m, kp=1.2 * P.kp)
    prm = np.array([c_alloc.pack_params(P if i % 2 else heavy, ACT) for i in range(6)])
    u, *_ = c_alloc.wls_batch(W, U, prm, 0.002, kernel=kernel)
    for i in range(6):
        one, *_ = c_alloc.wls_batch(W[i:i + 1], U[i:i + 1], prm[i], 0.002, kernel=kernel)
        np.testing.assert_array_equal(u[i], one[0])
    for bad, text in (((W[:, :5], U, prm[0], 0.002), "w_des"), ((W, U, prm[0, :10], 0.002), "prm"),
                      ((W, U, prm[0], -1.0), "dt"), ((W * np.nan, U, prm[0], 0.002), "finite"),
                      ((W, U * np.array([1, 1, 1, -1, 1, 1, 1, 1]), prm[0], 0.002), r"u_now\[0, 3\] = .*rotor 4 spins -")):
        with pytest.raises(InputError, match=text):
            c_alloc.wls_batch(*bad, kernel=kernel)
    with pytest.raises(InputError, match=r"u_now\[0, 0\] = .* rotor 1 spins \+"):  # as allocate() refuses it
        c_alloc.step_batch(W, -U, prm[0], 0.002, kernel=kernel)
    # both wrappers check what the C reads (a hostile review: ctypes wrapped 2**31 iterations to a
    # negative count, and step_batch took dt = 0 or -1, NaN demands and max_iterations = 0)
    neg, lag = prm[0].copy(), prm[0].copy()
    neg[c_alloc.PRM.index("omega_max")] = -1.0
    lag[c_alloc.PRM.index("tau_up")] = 0.0
    for f in (c_alloc.wls_batch, c_alloc.step_batch):
        for args, kw, text in (((W, U, prm[0], 0.002), {"max_iterations": 2 ** 31}, "max_iterations = 2147483648"),
                               ((W, U, prm[0], 0.002), {"max_iterations": 0}, "max_iterations = 0"),
                               ((W, U, prm[0], 0.0), {}, "dt = 0.0"), ((W, U, prm[0], -1.0), {}, "dt = -1.0"),
                               ((W, U, prm[0], True), {}, "dt = True"), ((W * np.nan, U, prm[0], 0.002), {}, "finite"),
                               ((W, U, neg, 0.002), {}, r"prm\[0\] omega_max = -1.0: must be > 0"),
                               ((W, U, lag, 0.002), {}, r"prm\[0\] tau_up = 0.0: must be > 0")):
            with pytest.raises(InputError, match=text) as e:
                f(*args, kernel=kernel, **kw)
            assert "\n" not in str(e.value)
        f(W, U, prm[0], 0.002, max_iterations=np.int64(8), kernel=kernel)  # as allocate takes it


def test_c_allocator_cache_entry_is_verified(kernel):
    """The library loaded is the one whose SHA-256 is recorded (the loader's integrity check)."""
    data = (kernel.path / LIB).read_bytes()
    assert recorded_digest(kernel.path, LIB) == hashlib.sha256(data).hexdigest()
    assert c_alloc.source() in (kernel.path / "tiltquad_kernel.c").read_text(encoding="utf-8")


def test_allocate_with_the_c_backend_is_the_python_allocation(kernel):
    from tiltquad.control.allocation import allocate

    U, W, D = _cases(60, 13)
    for u_now, w, dt in zip(U, W, D):
        a = allocate(w[:3], w[3:], P, u_now=u_now, dt=dt, actuators=ACT)
        b = allocate(w[:3], w[3:], P, u_now=u_now, dt=dt, actuators=ACT, backend="c")
        assert a.iterations == b.iterations and a.status is b.status and a.method is b.method
        np.testing.assert_allclose(b.wrench / SCALE, a.wrench / SCALE, rtol=0, atol=1e-12 if not a.saturated else 1e-8)
        np.testing.assert_allclose(b.unallocated, np.r_[w] - b.wrench, atol=1e-12)
    # strict and the baselines stay in Python: identical results
    u_now, w = U[1], W[1]
    for kw in ({"priority": "strict"}, {"method": "pinv-clip"}):
        a = allocate(w[:3], w[3:], P, u_now=u_now, dt=0.002, actuators=ACT, **kw)
        b = allocate(w[:3], w[3:], P, u_now=u_now, dt=0.002, actuators=ACT, backend="c", **kw)
        np.testing.assert_array_equal(a.u, b.u)
    with pytest.raises(InputError, match="backend") as e:
        allocate(w[:3], w[3:], P, u_now=u_now, dt=0.002, backend="fortran")
    assert "\n" not in str(e.value)


def test_c_commands_are_the_python_command_inversion(kernel):
    """tqa_step_batch = wls + the actuator-command inversion of the allocation controller
    (rotor_command, servo_command, servo_response), Python formulas evaluated here."""
    from tiltquad.state import SPIN_SIGNS

    U, W, _ = _cases(80, 14)
    dt = 0.002
    cmd, est, w, its, conv = c_alloc.step_batch(W, U, c_alloc.pack_params(P, ACT), dt, kernel=kernel)
    u_c, *_ = c_alloc.wls_batch(W, U, c_alloc.pack_params(P, ACT), dt, kernel=kernel)
    for i in range(len(U)):
        for r in range(4):
            w0 = min(abs(U[i, r]), P.omega_max)
            c = A.rotor_command(w0, abs(u_c[i, r]), dt, ACT.tau_up, ACT.tau_down, P.omega_max)
            tau = ACT.tau_up if c > w0 else ACT.tau_down
            assert cmd[i, r] == pytest.approx(SPIN_SIGNS[r] * c, rel=1e-13, abs=1e-9)
            assert est[i, r] == pytest.approx(SPIN_SIGNS[r] * (c + (w0 - c) * np.exp(-dt / tau)), rel=1e-13, abs=1e-9)
            a0 = min(max(U[i, 4 + r], -P.alpha_max), P.alpha_max)
            ca = A.servo_command(a0, u_c[i, 4 + r], dt, ACT.tau_servo, P.tilt_rate_max, P.alpha_max)
            # the same command, or (at the end of the reach the response is flat in the command:
            # a rate-limited move) one that moves the servo the same
            resp = A.servo_response(a0, cmd[i, 4 + r], dt, ACT.tau_servo, P.tilt_rate_max)
            assert resp == pytest.approx(A.servo_response(a0, ca, dt, ACT.tau_servo, P.tilt_rate_max), abs=1e-12)
            assert abs(cmd[i, 4 + r]) <= P.alpha_max
            assert est[i, 4 + r] == pytest.approx(A.servo_response(a0, ca, dt, ACT.tau_servo, P.tilt_rate_max), abs=1e-12)
            # the actual input reached is the allocation's (within its reach box)
            assert est[i, 4 + r] == pytest.approx(u_c[i, 4 + r], abs=1e-9)


def test_closed_loop_with_the_c_allocator_flies_the_python_flight(kernel):
    """pitch-step (servo rate binding) with AllocationController(allocator='wls'): the C and the
    Python allocator give the same flight (measured 2e-10 in the state)."""
    from tiltquad.control.allocation import AllocationController
    from tiltquad.sim.scenarios import allocation_scenario
    from tiltquad.sim.simulate import simulate

    spec = allocation_scenario("pitch-step", P)
    x = {}
    for backend in ("python", "c"):
        ctrl = AllocationController(P, allocator="wls", actuators=ACT, backend=backend)
        x[backend] = simulate(P, ctrl, x0=spec.x0, t_final=spec.t_final, dt=1e-3, reference=spec.reference,
                              actuators=ACT, integrator="rk4", controller_dt=2e-3).x
    np.testing.assert_allclose(x["c"], x["python"], rtol=0, atol=1e-8)

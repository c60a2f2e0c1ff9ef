"""The allocation controller in C (tiltquad.compiled.c_alloc_ctrl) against its Python step, and
flown by simulate_batch against tq.simulate."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_lane_metrics

from tiltquad.actuators import Actuators
from tiltquad.compiled import c_alloc_ctrl
from tiltquad.compiled.kernel import Backend
from tiltquad.control import allocators as A
from tiltquad.control.allocation import AllocationController, AllocationGains
from tiltquad.control.base import Setpoint
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams
from tiltquad.trim import hover

P = VehicleParams.default()


@pytest.fixture(scope="module")
def kernel():
    k = c_alloc_ctrl.load_ctrl_kernel()
    if k.backend is not Backend.C:
        pytest.skip(f"no C allocation controller: {k.reason}")
    return k


def _states(ctrl, n, seed):
    """Random measured states, controller states and references around hover (some far off)."""
    rng = np.random.default_rng(seed)
    hv = hover(P)
    X, Z, R = [], [], []
    for k in range(n):
        near = k % 2 == 0  # small errors near hover (met in dt) and large ones (saturated)
        s = 0.002 if near else 0.6
        x = hv.x + s * rng.normal(size=12) * np.r_[[2.0] * 3, [0.5] * 3, [1.0] * 3, [1.0] * 3]
        r = hv.x + s * rng.normal(size=12) * np.r_[[1.0] * 3, [0.5] * 3, [1.0] * 3, [1.0] * 3]
        z = ctrl.initial_state()
        z[:4] *= rng.uniform(0.995, 1.005, size=4) if near else rng.uniform(0.3, 1.4, size=4)
        z[:4] = np.clip(z[:4] * np.array([1, -1, 1, -1]), 0.0, P.omega_max) * np.array([1, -1, 1, -1])
        z[4:8] = rng.uniform(-1.2, 1.2, size=4) * (k % 3 != 0) * (0.005 if near else 1.0)
        if z.size > 8:
            z[8:] = rng.normal(size=3) * (1e-4 if near else 0.1)
        X.append(x), Z.append(z), R.append(r)
    return np.array(X), np.array(Z), np.array(R)


@pytest.mark.parametrize("integral,servo", [(False, "first-order"), (True, "first-order"), (False, "second-order")])
def test_c_controller_step_is_the_python_step(kernel, integral, servo):
    """One step of AllocationController(allocator='wls', backend='c') in C equals the Python step
    on random states (half near hover and met, half far off and saturated): the linearisation
    counts and the saturated flag are the same, the command and the next state (the propagated
    actuator estimate, the integrators) to 1e-12 of omega_max and rad (measured ~4e-16). A
    saturated step's servo command may differ (~1e-10 measured) where its target is the end of
    the reach: the response is flat in the command there (rate-limited over the whole period)
    and the bisection's end moves with rounding; the tilt it gives does not. (Ulp differences
    of the demand, from the compiler's contractions, can move a saturated wls optimum along a
    flat face: 1e-10 rad seen with large integrator states; not in these cases.)"""
    gains = AllocationGains(integral_pole=0.8) if integral else None
    act = Actuators.realistic(P, tau_servo=0.02, servo=servo)  # second-order: no motor-lag inversion
    ctrl = AllocationController(P, allocator="wls", actuators=act, gains=gains, backend="c")
    X, Z, R = _states(ctrl, 120, 21 + integral)
    dt = 2e-3
    row = c_alloc_ctrl.controller_row(ctrl)
    u, zn, its, sat = c_alloc_ctrl.step_batch(X, Z, R, row, dt, kernel=kernel)
    n_sat = 0
    for i in range(len(X)):
        alloc, u_py, z_py = ctrl._step(0.0, X[i], Z[i], Setpoint(x=R[i], u=np.zeros(8)), dt)
        assert alloc.iterations == its[i] and alloc.saturated == sat[i], i
        np.testing.assert_allclose(u[i, :4] / P.omega_max, u_py[:4] / P.omega_max, rtol=0, atol=1e-12, err_msg=str(i))
        # a servo command: the same, or (a target at the end of the reach, where the response is
        # flat in the command: rate-limited over the whole period) one that moves the servo the same
        a0 = np.clip(Z[i, 4:8], -P.alpha_max, P.alpha_max)
        resp = [[A.servo_response(a, c, dt, act.tau_servo, act.tilt_rate_max) for a, c in zip(a0, cmd)]
                for cmd in (u[i, 4:], u_py[4:])]
        np.testing.assert_allclose(resp[0], resp[1], rtol=0, atol=1e-12, err_msg=str(i))
        if not sat[i]:
            np.testing.assert_allclose(u[i, 4:], u_py[4:], rtol=0, atol=1e-12, err_msg=str(i))
        np.testing.assert_allclose(zn[i, :4] / P.omega_max, z_py[:4] / P.omega_max, rtol=0, atol=1e-12, err_msg=str(i))
        np.testing.assert_allclose(zn[i, 4:8], z_py[4:8], rtol=0, atol=1e-12, err_msg=str(i))
        np.testing.assert_allclose(zn[i, 8:], z_py[8:], rtol=0, atol=1e-12, err_msg=str(i))
        n_sat += bool(sat[i])
    assert 10 <= n_sat <= len(X) - 10  # both branches of the integrators exercised


def test_c_controller_rows_refuse_what_is_not_in_c():
    for kw, text in (({"allocator": "exact"}, "allocator = 'exact'"), ({"allocator": "pinv-clip"}, "'pinv-clip'"),
                     ({"allocator": "wls", "priority": "strict"}, "priority = 'strict'"),
                     ({"allocator": "wls", "actuators": "ideal"}, "actuators = 'ideal'")):
        with pytest.raises(InputError, match=text) as e:
            c_alloc_ctrl.controller_row(AllocationController(P, **kw))
        assert "\n" not in str(e.value)


# ------------------------------------------------------------------ simulate_batch flies it
@pytest.fixture(scope="module")
def batch_kernel():
    from tiltquad.sim.batch.c_backend import load_batch_kernel

    k = load_batch_kernel()
    if k.backend is not Backend.C:
        pytest.skip(f"no batched C kernel: {k.reason}")
    return k


def _vehicles():
    return [P, P.replace(m=1.06 * P.m, Jyy=0.93 * P.Jyy, kdx=1.2 * P.kdx),
            P.replace(kp=0.96 * P.kp, b=1.05 * P.b, Jxx=1.08 * P.Jxx, tilt_rate_max=0.9 * P.tilt_rate_max)]


@pytest.mark.parametrize("name,integral", [("pitch-step", False), ("dash", True)])
def test_batch_flies_the_allocation_controller_as_simulate(batch_kernel, name, integral):
    """3 perturbed vehicles, one nominal AllocationController(allocator='wls') for all (pitch-step:
    the servo rate binds) or one per vehicle inverting its own model, with integrators (dash): each
    vehicle's batch flight equals tq.simulate with the same controller (backend='c') to 1e-9 on
    the final state, the integrators and the scenario's metrics (measured: the state within
    3e-10 over the whole flight, 5e-12 at the end; metrics 1.3e-9 deg, 5e-10 rel). The actual
    inputs to 1e-9 of omega_max and u_prev to 2e-9, both to 1e-7 rad: ulp differences move the
    tilts along the squeeze modes, which change no wrench (1.1e-8 rad measured), and the rotor
    speeds of the saturated steps, where wls polishes to 1e-7 of its error (1.1e-9 of omega_max
    measured, since its out-of-reach test was tightened from 1e-6 so that it is never worse than
    the baselines)."""
    import tiltquad as tq
    from tiltquad.sim.scenarios import allocation_scenario, metrics

    vehicles = _vehicles()
    spec = allocation_scenario(name, P)
    gains = AllocationGains(integral_pole=0.8) if integral else None
    if integral:
        ctrls = [AllocationController(p, allocator="wls", gains=gains, backend="c") for p in vehicles]
    else:
        ctrls = [AllocationController(P, allocator="wls", backend="c")] * 3
    x0 = np.array([spec.x0, spec.x0 + np.r_[np.zeros(9), 0.05, -0.05, 0.02], spec.x0 + np.r_[0.1, np.zeros(11)]])
    res = tq.simulate_batch(vehicles, ctrls if integral else ctrls[0], x0=x0, t_final=spec.t_final, dt=1e-3,
                            controller_dt=2e-3, reference=spec.reference, scenario=spec, record_every=1)
    assert res.backend == "c" and res.z_names == ctrls[0].state_names
    got = res.metrics(spec)
    for i, p in enumerate(vehicles):
        tr = tq.simulate(p, ctrls[i], x0=x0[i], t_final=spec.t_final, dt=1e-3, controller_dt=2e-3,
                         reference=spec.reference, integrator="rk4")
        assert res.status[i] == tr.status.value == "completed"
        np.testing.assert_allclose(res.final_state[i], tr.x[-1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.x[i], tr.x, rtol=0, atol=1e-9)  # the recorded flight
        np.testing.assert_allclose(res.z[i][:, :4] / P.omega_max, tr.z[:, :4] / P.omega_max, rtol=0, atol=2e-9)
        for a, b in ((res.final_actuators[i], tr.u[-1]), (res.final_z[i, :8], tr.z[-1, :8])):
            np.testing.assert_allclose(a[:4] / P.omega_max, b[:4] / P.omega_max, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a[4:], b[4:], rtol=0, atol=1e-7)
        np.testing.assert_allclose(res.final_z[i, 8:], tr.z[-1, 8:], rtol=0, atol=1e-9)
        assert_lane_metrics(got, i, metrics(tr, spec, p), rel=1e-9, abs=1e-9)


def test_batch_allocation_controller_is_the_same_alone_and_in_a_batch(batch_kernel):
    """A vehicle's flight does not depend on the others (nor on its lane: 9 vehicles, two blocks)."""
    import tiltquad as tq
    from tiltquad.sim.scenarios import allocation_scenario

    spec = allocation_scenario("pitch-step", P)
    ctrl = AllocationController(P, allocator="wls")
    x0 = spec.x0 + np.outer(np.linspace(0.0, 0.1, 9), np.r_[np.zeros(9), 1.0, -1.0, 0.5])
    kw = dict(t_final=0.6, dt=1e-3, controller_dt=2e-3, reference=spec.reference)
    res = tq.simulate_batch(P, ctrl, x0=x0, **kw)
    one = tq.simulate_batch(P, ctrl, x0=x0[8], **kw)
    np.testing.assert_array_equal(res.final_state[8], one.final_state[0])
    np.testing.assert_array_equal(res.final_z[8], one.final_z[0])


def test_batch_allocation_controller_with_faults_flies_as_simulate(batch_kernel):
    """Faults act on the held command as for an affine law (the controller does not know of them):
    a stuck servo, a failed rotor and none, pitch-step's first second, each vehicle as tq.simulate
    to 1e-8 (measured 6e-10: the failed rotor's flight tumbles afterwards, where rounding grows
    to mm by 1.5 s)."""
    import tiltquad as tq
    from tiltquad.sim.faults import RotorFailure, ServoStuck
    from tiltquad.sim.scenarios import allocation_scenario

    vehicles = _vehicles()
    spec = allocation_scenario("pitch-step", P)
    ctrl = AllocationController(P, allocator="wls", backend="c")
    faults = [[ServoStuck(2, 0.6)], [RotorFailure(3, 0.8)], None]
    kw = dict(x0=spec.x0, t_final=1.0, dt=1e-3, controller_dt=2e-3, reference=spec.reference)
    res = tq.simulate_batch(vehicles, ctrl, faults=faults, **kw)
    for i, p in enumerate(vehicles):
        tr = tq.simulate(p, ctrl, faults=faults[i], integrator="rk4", **kw)
        assert res.status[i] == tr.status.value == "completed"
        np.testing.assert_allclose(res.final_state[i], tr.x[-1], rtol=0, atol=1e-8)
        assert res.max_abs_theta[i] == pytest.approx(np.max(np.abs(tr.x[:, 4])), abs=1e-9)
        np.testing.assert_allclose(res.saturation_time[i], tr.saturation_time, rtol=0, atol=1e-12)


def test_batch_allocation_controller_full_fidelity_flies_as_simulate(batch_kernel):
    """Fidelity "full" (second-order servos; the controller plans with them, so it commands the
    allocated rotor speeds without the motor-lag inversion): pitch-step, 3 perturbed vehicles,
    each as tq.simulate to 1e-9 on the final state (5.9e-10 measured) and 3e-8 relative on the
    metrics (the hold attitude error, 3.4°, 1.3e-8 relative measured). Both fly the same C
    allocator (bitwise); the differences are the last bits of the Python and C laws, amplified
    through the 45° step: they moved from 4e-9 to 1.3e-8 when the allocator's QR changed rounding."""
    import tiltquad as tq
    from tiltquad.actuators import ServoModel
    from tiltquad.sim.scenarios import allocation_scenario, metrics

    vehicles = _vehicles()
    spec = allocation_scenario("pitch-step", P)
    ctrl = AllocationController(P, allocator="wls", backend="c",
                                actuators=Actuators.realistic(P, servo=ServoModel.SECOND_ORDER))
    kw = dict(x0=spec.x0, t_final=spec.t_final, dt=1e-3, controller_dt=2e-3, reference=spec.reference, fidelity="full")
    res = tq.simulate_batch(vehicles, ctrl, scenario=spec, **kw)
    got = res.metrics(spec)
    for i, p in enumerate(vehicles):
        tr = tq.simulate(p, ctrl, integrator="rk4", actuators=Actuators.realistic(p, servo=ServoModel.SECOND_ORDER), **kw)
        assert res.status[i] == tr.status.value == "completed"
        np.testing.assert_allclose(res.final_state[i], tr.x[-1], rtol=0, atol=1e-9)
        assert_lane_metrics(got, i, metrics(tr, spec, p), rel=3e-8, abs=1e-9)


def test_batch_allocation_controller_refusals(batch_kernel):
    import tiltquad as tq
    from tiltquad.sim.faults import RotorFailure

    hv = hover(P)
    kw = dict(x0=hv.x, t_final=0.01, dt=1e-3)
    cases = [
        (AllocationController(P), {}, "allocator = 'exact'"),
        (AllocationController(P, allocator="sequential-desaturation"), {}, "'sequential-desaturation'"),
        (AllocationController(P, allocator="wls"), {"faults": [RotorFailure(1, 0.005)], "recovery": object()},
         "recovery = "),
        (AllocationController(P, allocator="wls"), {"backend": "numpy"}, "backend = 'numpy'"),
        ([AllocationController(P, allocator="wls"), AllocationController(P, allocator="wls",
          gains=AllocationGains(integral_pole=1.0))], {"x0": np.array([hv.x, hv.x])}, "same state"),
    ]
    for ctrl, extra, text in cases:
        with pytest.raises(InputError, match=text) as e:
            tq.simulate_batch(P, ctrl, **{**kw, **extra})
        assert "\n" not in str(e.value)


def test_c_controller_step_plans_within_the_actuators_limits(kernel):
    """Planning actuators with their own omega_max and alpha_max (below the vehicle's): the C step
    commands within them as the Python step does (it clipped at the vehicle's 838 rad/s)."""
    act = Actuators.realistic(P, tau_servo=0.02).replace(omega_max=600.0, alpha_max=0.3)
    ctrl = AllocationController(P, allocator="wls", actuators=act)
    X, Z, R = _states(ctrl, 40, 5)
    row = c_alloc_ctrl.controller_row(ctrl)
    u, zn, its, sat = c_alloc_ctrl.step_batch(X, Z, R, row, 2e-3, kernel=kernel)
    assert np.all(np.abs(u[:, :4]) <= 600.0) and np.all(np.abs(u[:, 4:]) <= 0.3)
    for i in range(len(X)):
        _, u_py, z_py = ctrl._step(0.0, X[i], Z[i], Setpoint(x=R[i], u=np.zeros(8)), 2e-3)
        np.testing.assert_allclose(u[i, :4], u_py[:4], rtol=0, atol=1e-9, err_msg=str(i))
        np.testing.assert_allclose(zn[i, :8], z_py[:8], rtol=0, atol=1e-9, err_msg=str(i))

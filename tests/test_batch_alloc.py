"""The allocation controller in C (tiltquad.compiled.c_alloc_ctrl) against its Python step, and
flown by simulate_batch against tq.simulate."""

from __future__ import annotations

import numpy as np
import pytest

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


@pytest.mark.parametrize("integral", [False, True])
def test_c_controller_step_is_the_python_step(kernel, integral):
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
    act = Actuators.realistic(P, tau_servo=0.02)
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

"""Scenario targets of the default vehicle (realistic actuators, default controllers).

These are correctness thresholds of the closed loop on the nonlinear model, not timings.
"""

from __future__ import annotations

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.sim.linear import linear_vs_nonlinear
from tiltquad.sim.scenarios import make_controller, run_scenario, scenario

P = tq.VehicleParams.default()


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name, controller="lqr", **kw):
        key = (name, controller, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = run_scenario(name, P, controller=controller, **kw)
        return cache[key]
    return get


@pytest.mark.parametrize("name", ["translate-level", "translate-level-x"])
def test_translate_level(runs, name):
    m = runs(name).metrics
    assert m["status"] == "completed"
    assert m["final_position_error_m"] < 0.02
    assert m["max_abs_phi_deg"] < 1.0 and m["max_abs_theta_deg"] < 1.0
    assert m["max_abs_alpha_deg"] > 3.0  # the tilts, not the body, moved it


def test_hover_recovery(runs):
    r = runs("hover-recovery")
    m = r.metrics
    assert m["status"] == "completed" and m["saturated_fraction"] < 0.05
    traj = r.trajectory
    after = traj.t >= 5.0
    pos = np.linalg.norm(traj.x[after, 9:12], axis=1)
    att = np.degrees(np.abs(traj.x[after, 3:6]))
    assert pos.max() < 0.01 and att.max() < 0.5


def test_tilted_hover(runs):
    r = runs("tilted-hover")
    traj = r.trajectory
    pitch = (traj.t >= 3.0) & (traj.t < 5.0)
    roll = traj.t >= 8.0
    assert np.abs(np.degrees(traj.x[pitch, 4]) - 10.0).max() < 0.2
    assert np.abs(np.degrees(traj.x[roll, 3]) - 10.0).max() < 0.2
    assert r.metrics["hold_position_error_m"] < 0.02


def test_gust_with_lqi(runs):
    r = runs("gust", "lqi")
    traj = r.trajectory
    err = np.linalg.norm(traj.x[:, 9:12], axis=1)
    assert err.max() > 0.05  # the gust did push it
    assert err[traj.t >= 8.0].max() < 0.02
    assert r.metrics["peak_position_error_m"] == pytest.approx(err.max())


def test_allocation_holds_30_degrees_pitch(runs):
    m = runs("tilted-hover", "allocation", tilt_deg=30.0).metrics
    assert m["status"] == "completed"
    assert m["hold_attitude_error_deg"] < 0.2 and m["hold_position_error_m"] < 0.02


def test_ideal_actuators_run(runs):
    m = runs("translate-level", actuators="ideal").metrics
    assert m["status"] == "completed" and m["final_position_error_m"] < 0.02


def test_square_completes_level(runs):
    m = runs("square", "allocation").metrics
    assert m["status"] == "completed" and m["max_abs_phi_deg"] < 1.0 and m["final_position_error_m"] < 0.02


def test_unknown_scenario_and_controller():
    with pytest.raises(tq.InputError, match="unknown scenario 'loop'"):
        scenario("loop", P)
    with pytest.raises(tq.InputError, match="unknown controller 'pid'"):
        make_controller("pid", P)


@pytest.mark.parametrize("kind", ["lqr", "lqi"])
def test_linear_and_nonlinear_agree_for_small_perturbations(kind):
    """The nonlinear-minus-linear difference is second order in the perturbation: halving δx0
    quarters it."""
    ctrl = make_controller(kind, P, dt=2e-3)
    base = np.array([0.1, -0.1, 0.05, 0.05, 0.2, -0.1, 0.1, 0.3, -0.2, 0.1])
    errs = [linear_vs_nonlinear(P, ctrl, e * base, t_final=2.0).max_error for e in (0.5, 0.25)]
    assert 3.6 < errs[0] / errs[1] < 4.4
    cmp = linear_vs_nonlinear(P, ctrl, 0.25 * base, t_final=2.0)
    assert cmp.max_error < 0.05 * np.abs(cmp.x_linear).max()  # within 5 % at 7.5 cm / 3 deg
    np.testing.assert_array_equal(cmp.x_linear[0], cmp.x_nonlinear[0])


def test_a_flight_that_ended_early_holds_nothing():
    """Rotors off from 0.1 m: the flight hits the ground before any hold window. Its hold errors
    are None (as settling_time_s), never the perfect 0.0 they read before (a walkthrough found
    'hold_position_error_m: 0.0' for a rotor failure that crashed)."""
    from tiltquad.sim.scenarios import metrics

    class Off:
        state_names = ()

        def initial_state(self):
            return np.zeros(0)

        def __call__(self, t, x, z, ref, dt):
            return np.zeros(8), z

    Pd = tq.VehicleParams.default()
    spec = scenario("hover-recovery", Pd)
    x0 = spec.x0.copy()
    x0[11] = 0.1
    tr = tq.simulate(Pd, Off(), x0=x0, t_final=spec.t_final, dt=1e-3, actuators="ideal", ground=True,
                     reference=spec.reference)
    m = metrics(tr, spec, Pd)
    assert m["status"] == "ground" and m["settling_time_s"] is None
    assert m["hold_position_error_m"] is None and m["hold_attitude_error_deg"] is None


def test_a_hold_window_never_reached_holds_nothing():
    """A flight cut before its hold window (t_final 2 s, the window is 5-6 s): None in Python,
    NaN in the batch, as the settled errors of a flight that ended early (both read 0.0)."""
    from tiltquad.sim.scenarios import metrics

    Pd = tq.VehicleParams.default()
    spec = scenario("hover-recovery", Pd)
    ctrl = make_controller("lqr", Pd, dt=2e-3)
    tr = tq.simulate(Pd, ctrl, x0=spec.x0, t_final=2.0, dt=1e-3, controller_dt=2e-3, reference=spec.reference,
                     integrator="rk4")
    m = metrics(tr, spec, Pd)
    assert m["status"] == "completed" and m["hold_position_error_m"] is None and m["hold_attitude_error_deg"] is None
    full = metrics(tq.simulate(Pd, ctrl, x0=spec.x0, t_final=spec.t_final, dt=1e-3, controller_dt=2e-3,
                               reference=spec.reference, integrator="rk4"), spec, Pd)
    assert 0.0 < full["hold_position_error_m"] < 0.01
    res = tq.simulate_batch(Pd, ctrl, x0=np.tile(spec.x0, (2, 1)), t_final=2.0, dt=1e-3, controller_dt=2e-3,
                            reference=spec.reference, scenario=spec)
    got = res.metrics(spec)
    assert np.all(np.isnan(got["hold_position_error_m"])) and np.all(np.isnan(got["hold_attitude_error_deg"]))


def test_reaction_compensation_is_refused_for_the_lqr():
    """The LQR has no tilt-gyroscopic compensation to switch: the option was silently ignored."""
    for value in (True, False):
        with pytest.raises(tq.InputError, match="only the allocation controller compensates") as e:
            run_scenario("hover-recovery", P, controller="lqr", fidelity="full", reaction_compensation=value)
        assert "\n" not in str(e.value)

"""Actuator faults in the simulator (tiltquad.sim.faults): the physics of a stopped rotor and a
stuck servo, the unchanged fault-free run, input checks, and flying through a stuck servo."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.control.base import Setpoint
from tiltquad.errors import InputError
from tiltquad.sim.faults import RotorFailure, ServoStuck, recovery_controller
from tiltquad.sim.scenarios import make_controller
from tiltquad.state import ALPHA, EULER, OMEGA, POSITION, ZE
from tiltquad.trim import hover

P = tq.VehicleParams.default()
HV = hover(P)


def _level(z=3.0):
    x = HV.x.copy()
    x[ZE] = z
    return x, Setpoint(x=x, u=HV.u)


def _fly(faults, t_final=0.3, controller=None, reference=None, **kw):
    x0, level = _level()
    ctrl = controller if controller is not None else make_controller("lqr", P, dt=2e-3)
    return tq.simulate(P, ctrl, x0=x0, t_final=t_final, dt=1e-3, controller_dt=2e-3,
                       reference=reference if reference is not None else level, faults=faults, **kw)


def test_stopped_rotor_spins_down_with_the_motor_lag():
    tr = _fly([RotorFailure(2, 0.1)])
    t, a = tr.t, tr.u
    k0 = int(np.argmin(np.abs(t - 0.1)))
    om0 = a[k0, OMEGA][1]
    assert abs(om0) > 100.0
    # after the fault the command is 0: dΩ/dt = -Ω / tau_down, RK4 at 1 ms
    for dk in (10, 50, 150):
        expected = om0 * math.exp(-(t[k0 + dk] - t[k0]) / P.tau_down)
        assert a[k0 + dk, OMEGA][1] == pytest.approx(expected, rel=1e-6)
    assert np.all(tr.u_cmd[k0:, OMEGA][:, 1] != 0.0)   # the raw command is the controller's


def test_stuck_servo_holds_its_tilt_exactly():
    x0, level = _level()
    x0[EULER] = [0.2, -0.1, 0.0]          # the controller moves the tilts
    ctrl = make_controller("lqr", P, dt=2e-3)
    tr = tq.simulate(P, ctrl, x0=x0, t_final=0.3, dt=1e-3, controller_dt=2e-3, reference=level,
                     faults=[ServoStuck(3, 0.05)])
    k0 = int(np.argmin(np.abs(tr.t - 0.05)))
    al = tr.u[:, ALPHA][:, 2]
    assert np.ptp(al[:k0 + 1]) > 1e-3                 # it moved before
    assert np.all(al[k0:] == al[k0])                  # and not after
    assert np.ptp(tr.u_cmd[k0:, ALPHA][:, 2]) > 1e-3  # while the controller asks it to


def test_no_fault_run_is_unchanged():
    a = _fly(None, t_final=0.1)
    b = _fly([], t_final=0.1)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)


@pytest.mark.parametrize("faults,text", [
    ([RotorFailure(1, 0.0015)], "fault time 0.0015 s"),
    (["x"], "fault 'x'"),
    (3, "faults = 3"),
])
def test_bad_faults_one_line(faults, text):
    with pytest.raises(InputError) as e:
        _fly(faults, t_final=0.01)
    assert text in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("k,text", [(5, "fault rotor 5"), (True, "fault rotor True")])
def test_bad_fault_rotor(k, text):
    with pytest.raises(InputError, match=text):
        RotorFailure(k, 1.0)


def test_flying_through_a_stuck_servo_meets_the_targets():
    """Servo 1 freezes at 1 s in hover at 3 m; 20 ms later the LQI at the post-failure hover takes
    over. 5 s after the failure: no ground contact, altitude loss <= 1 m, within 0.3 m of the hover
    point and 2 deg of the post-failure attitude."""
    x0, level = _level()
    fault = ServoStuck(1, 1.0)
    ctrl, ref, case = recovery_controller(P, make_controller("lqi", P, dt=2e-3), [fault],
                                          position=[0.0, 0.0, 3.0], dt=2e-3, level=level)
    assert case.strict is not None
    tr = tq.simulate(P, ctrl, x0=x0, t_final=6.0, dt=1e-3, controller_dt=2e-3, reference=ref, ground=True,
                     faults=[fault], record_every=10)
    assert tr.completed
    x = tr.x
    assert 3.0 - x[:, ZE].min() <= 1.0
    assert np.linalg.norm(x[-1, POSITION] - [0.0, 0.0, 3.0]) <= 0.3
    assert np.degrees(np.abs(x[-1, EULER][:2] - np.array(case.strict.attitude[:2]))).max() <= 2.0
    assert np.all(tr.u[tr.t >= 1.0][:, ALPHA][:, 0] == tr.u[tr.t >= 1.0][0, ALPHA][0])


def test_servo_stuck_scenario_reports_recovery():
    from tiltquad.sim.faults import run_failure_scenario

    r = run_failure_scenario("servo-stuck", P, rotor=2, record_every=10)
    rec = r.metrics["recovery"]
    assert rec["targets_met"] and not rec["ground_contact"]
    assert rec["evaluated_at_s"] == pytest.approx(6.0)
    assert rec["altitude_loss_m"] <= 1e-3 and rec["position_error_m"] <= 1e-2
    assert r.spec.name == "servo-stuck" and "servo 2 freezes" in r.spec.description
    with pytest.raises(InputError, match="unknown failure scenario 'x'"):
        run_failure_scenario("x", P)


def test_rotor_failure_relaxed_recovery_rotor_1():
    """Rotor 1 stops at 1 s: the relaxed-hover LQR catches the vehicle (no ground contact, the
    relaxed attitude within 2 deg 5 s later); the altitude and position targets are not met
    (1.67 m lost, 1.68 m away: recorded in the report, asserted loosely here)."""
    from tiltquad.sim.faults import run_failure_scenario

    r = run_failure_scenario("rotor-failure", P, rotor=1, record_every=10)
    rec = r.metrics["recovery"]
    assert r.trajectory.completed and not rec["ground_contact"] and rec["hover_kind"] == "relaxed"
    assert rec["attitude_error_deg"] <= 2.0
    assert 1.0 < rec["altitude_loss_m"] < 2.5 and rec["position_error_m"] < 3.0
    spin = r.trajectory.x[-1, 0:3]
    assert np.linalg.norm(spin) == pytest.approx(20.0, rel=0.05)

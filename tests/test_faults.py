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


def test_relaxed_linearization_exact_vs_central_differences():
    """The regulator's (A, B) on [p q r bx by u v w zE] equal central differences of the model
    written in those coordinates (b = R^T e_z, bz = sqrt(1 - bx^2 - by^2), bdot = b x w, zEdot = b.v),
    off the hover (moving, tilted, inputs perturbed)."""
    from tiltquad.envelope import failed_hover
    from tiltquad.model import dynamics
    from tiltquad.sim.faults import relaxed_linearization, relaxed_state

    rh = failed_hover(P, (1,), relaxed=True).relaxed
    x = np.array(rh.x)
    x[EULER] += [0.1, -0.2, 0.7]
    x[6:9] = [0.3, -0.2, 0.1]
    u = np.array(rh.u) + np.random.default_rng(0).normal(0.0, 1.0, 8) * np.r_[[20.0] * 4, [0.05] * 4]

    def f(s, u):
        bx, by = s[3], s[4]
        bz = math.sqrt(1.0 - bx * bx - by * by)
        xx = np.zeros(12)
        xx[0:3], xx[6:9], xx[ZE] = s[0:3], s[5:8], s[8]
        xx[EULER] = [math.atan2(by, bz), -math.asin(bx), 0.3]
        xd, b = dynamics(xx, u, P), np.array([bx, by, bz])
        return np.concatenate([xd[0:3], np.cross(b, s[0:3])[:2], xd[6:9], [b @ s[5:8]]])

    A, B = relaxed_linearization(P, x, u)
    s0, h = relaxed_state(x), 1e-6
    Af = np.column_stack([(f(s0 + h * e, u) - f(s0 - h * e, u)) / (2 * h) for e in np.eye(9)])
    Bf = np.column_stack([(f(s0, u + h * e) - f(s0, u - h * e)) / (2 * h) for e in np.eye(8)])
    assert np.abs(A - Af).max() <= 1e-8 * np.abs(A).max()
    assert np.abs(B - Bf).max() <= 1e-8 * np.abs(B).max()


def test_recovery_attitude_error_is_wrapped():
    """Roll/pitch 2 pi away from the hover's are 0 deg away (was 360 deg unwrapped)."""
    from types import SimpleNamespace

    from tiltquad.sim.events import SimStatus
    from tiltquad.sim.faults import recovery_metrics

    hov = np.zeros(12)
    hov[EULER] = [0.1, -0.12, 0.0]
    x = np.tile(hov, (3, 1))
    x[:, ZE] = [3.0, 2.5, 2.9]
    x[-1, EULER] = [0.1 + 2 * math.pi + math.radians(0.5), -0.12 - 2 * math.pi, 4.0]
    tr = SimpleNamespace(t=np.array([0.0, 1.0, 2.0]), x=x, status=SimStatus.COMPLETED, completed=True)
    m = recovery_metrics(tr, np.array([0.0, 0.0, 3.0]), hov, 2.0)
    assert m["attitude_error_deg"] == pytest.approx(0.5, abs=1e-9)
    assert m["tilt_error_deg"] == pytest.approx(0.5, rel=0.05)
    assert m["altitude_loss_m"] == pytest.approx(0.5) and m["position_error_m"] == pytest.approx(0.1)
    phi = 0.1 + math.radians(0.5)
    assert m["max_tilt_deg"] == pytest.approx(math.degrees(math.acos(math.cos(phi) * math.cos(0.12))), rel=1e-12)


#: The vehicle's symmetries as inertial maps of the position (envelope.symmetry.GROUP): rotor 1 ->
#: rotor k is C2 (k = 3) or a mirror (k = 2, 4).
_S = {2: np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), 3: np.diag([-1.0, -1.0, 1.0]),
      4: np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])}


def test_relaxed_regulator_gains_are_conjugate_under_the_symmetries():
    """The LQR of rotor k's failure is rotor 1's conjugated by the symmetry (states: rates det S * S,
    b and v by S; inputs: rotor permutation, speeds times det S), to 1e-9 relative."""
    from tiltquad.envelope import failed_hover
    from tiltquad.envelope.symmetry import GROUP
    from tiltquad.sim.faults import RelaxedHoverLQR

    def gain(k):
        rh = failed_hover(P, (k,), relaxed=True).relaxed
        return RelaxedHoverLQR(P, rh, [k - 1], [0.0, 0.0, 3.0], dt=2e-3).K

    K1 = gain(1)
    for name, S, perm in GROUP[1:]:
        k = perm[0] + 1
        det = round(float(np.linalg.det(S)))
        Ts = np.zeros((9, 9))
        Ts[0:3, 0:3], Ts[3:5, 3:5], Ts[5:8, 5:8], Ts[8, 8] = det * S, S[:2, :2], S, 1.0
        Tu = np.zeros((8, 8))
        for i in range(4):
            Tu[perm[i], i], Tu[4 + perm[i], 4 + i] = det, 1.0
        keep1, keepk = [i for i in range(8) if i != 0], [i for i in range(8) if i != k - 1]
        expected = (Tu[np.ix_(keepk, keep1)] @ K1 @ Ts.T)
        assert np.abs(gain(k) - expected).max() <= 1e-9 * np.abs(K1).max(), name


@pytest.fixture(scope="module")
def rotor_flights():
    """Rotor k stops at 1 s in hover at 3 m (realistic actuators, 20 ms detection), flown 1.5 s past
    the failure (through the transition) for k = 1..4."""
    from tiltquad.sim.faults import run_failure_scenario

    return {k: run_failure_scenario("rotor-failure", P, rotor=k, record_every=10, t_final=2.5) for k in (1, 2, 3, 4)}


def test_rotor_failure_recoveries_are_symmetric(rotor_flights):
    """The four single-rotor failures are one case (C2 and the two mirrors map them onto each
    other): height, the mapped horizontal position and |omega| agree; C2 to rounding, the mirrors
    to 1e-5 (Euler-angle integration is not mirror-equivariant, only the controller is)."""
    a = rotor_flights[1].trajectory
    for k, tol in ((3, 1e-9), (2, 1e-5), (4, 1e-5)):
        b = rotor_flights[k].trajectory
        assert b.status == a.status and b.t.shape == a.t.shape
        assert np.abs(a.x[:, POSITION] @ _S[k].T - b.x[:, POSITION]).max() <= tol
        assert np.abs(np.linalg.norm(a.x[:, 0:3], axis=1) - np.linalg.norm(b.x[:, 0:3], axis=1)).max() <= 10 * tol
        ra, rb = rotor_flights[1].metrics["recovery"], rotor_flights[k].metrics["recovery"]
        for key in ("altitude_loss_m", "position_error_m", "tilt_error_deg", "max_tilt_deg"):
            assert rb[key] == pytest.approx(ra[key], abs=10 * tol), key


def test_rotor_failure_relaxed_recovery_rotor_2():
    """Rotor 2 stops at 1 s (it hit the ground at 2.24 s with the Euler-angle regulator): the
    relaxed-hover LQR catches it, no ground contact, within 2 deg of the relaxed attitude and
    spinning at the relaxed hover's rate 5 s later. The altitude and position targets are not met:
    the transition tumbles (the body z axis passes 127 deg from the vertical), 2.7 m are lost and
    the vehicle ends 1.6 m away (module docstring: why)."""
    from tiltquad.envelope import failed_hover
    from tiltquad.sim.faults import run_failure_scenario

    r = run_failure_scenario("rotor-failure", P, rotor=2, record_every=10)
    rec = r.metrics["recovery"]
    assert r.trajectory.completed and not rec["ground_contact"] and rec["hover_kind"] == "relaxed"
    assert rec["evaluated_at_s"] == pytest.approx(6.0)
    assert rec["attitude_error_deg"] <= 2.0 and rec["tilt_error_deg"] <= 2.0
    rh = failed_hover(P, (2,), relaxed=True).relaxed
    assert rec["spin_rate_rad_s"] == pytest.approx(float(np.linalg.norm(rh.x[0:3])), rel=0.01)
    assert rec["max_tilt_deg"] > 90.0 and 1.0 < rec["altitude_loss_m"] < 3.0 and not rec["targets_met"]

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
    ([ServoStuck(2, 0.01)], "fault time 0.01 s: at or after the end of the flight (t_final = 0.01 s)"),
    ([RotorFailure(1, 5.0)], "fault time 5.0 s: at or after the end"),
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


def _hold_attitude_deg(r, n_angles: int) -> float:
    """Largest |Euler error| (first ``n_angles``), wrapped by atan2, over the last second."""
    t0, t1, sp = r.spec.holds[0]
    w = (r.trajectory.t >= t0 - 1e-12) & (r.trajectory.t <= t1 + 1e-12)
    d = r.trajectory.x[w][:, EULER] - sp.x[EULER]
    return float(np.degrees(np.abs(np.arctan2(np.sin(d), np.cos(d)))[:, :n_angles].max()))


def test_servo_stuck_scenario_reports_recovery():
    from tiltquad.sim.faults import run_failure_scenario

    r = run_failure_scenario("servo-stuck", P, rotor=2, record_every=10)
    rec = r.metrics["recovery"]
    assert rec["targets_met"] and not rec["ground_contact"]
    assert rec["evaluated_at_s"] == pytest.approx(6.0)
    assert rec["altitude_loss_m"] <= 1e-3 and rec["position_error_m"] <= 1e-2
    assert r.spec.name == "servo-stuck" and "servo 2 freezes" in r.spec.description
    assert r.spec.hold_yaw  # a strict hover holds yaw: its hold error counts all three angles
    assert r.metrics["hold_attitude_error_deg"] == pytest.approx(_hold_attitude_deg(r, 3), rel=1e-12)
    with pytest.raises(InputError, match="unknown failure scenario 'x'"):
        run_failure_scenario("x", P)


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


def _relaxed_controller(k=1):
    from tiltquad.envelope import failed_hover
    from tiltquad.sim.faults import RelaxedHoverController

    rh = failed_hover(P, (k,), relaxed=True, spin="natural").relaxed
    return RelaxedHoverController(P, rh, (k,), [0.0, 0.0, 3.0])


def test_relaxed_allocation_meets_the_five_reachable_components_and_the_fixed_yaw():
    """Rotor 1 lost: for reachable demands the allocated inputs give the demanded force, Mx and My
    on the model to 1e-9 N (N m), and the yaw moment is the fixed combination of the reachable set,
    Mz = c Fz - (2c/l)(My - c Fy), c = b/kp, to rounding. A demand below My = c Fy (the one-sided
    pitch) is met on Mx, Fz at the cost of lateral force, and still lies in the set."""
    from tiltquad.model import rotor_drag_moment, thrust_force, thrust_moment

    ctrl = _relaxed_controller(1)
    c, l = P.b / P.kp, P.l
    rng = np.random.default_rng(0)

    def wrench(u):
        return (thrust_force(u[OMEGA], u[ALPHA], P),
                thrust_moment(u[OMEGA], u[ALPHA], P) + rotor_drag_moment(u[OMEGA], u[ALPHA], P))

    for _ in range(20):
        F = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(5.0, 8.0)])
        M = np.array([rng.uniform(-0.1, 0.1), c * F[1] + rng.uniform(0.01, 0.2), rng.uniform(-1, 1)])
        u = ctrl.allocate(F, M)
        assert u[0] == 0.0 and np.all(np.abs(u[OMEGA]) <= P.omega_max) and np.all(np.abs(u[ALPHA]) <= P.alpha_max)
        Fu, Mu = wrench(u)
        assert np.abs(Fu - F).max() <= 1e-9 and np.abs(Mu[:2] - M[:2]).max() <= 1e-9
        assert Mu[2] == pytest.approx(c * Fu[2] - 2 * c / l * (Mu[1] - c * Fu[1]), abs=1e-14)
    # My = -0.05 with Fy = 0 is outside (My >= c Fy): rotor 3 idles (My = c Fy) and the weighted
    # least squares min wF^2 Fy^2 + wM^2 (c Fy - My_d)^2 buys pitch with lateral force,
    # Fy = wM^2 c My_d / (wM^2 c^2 + wF^2)
    from tiltquad.sim.faults import RELAXED_WEIGHTS

    wF, wM = RELAXED_WEIGHTS[0], RELAXED_WEIGHTS[3] / l
    Fu, Mu = wrench(ctrl.allocate([0.0, 0.0, 6.67], [0.0, -0.05, 0.0]))
    assert Fu[1] == pytest.approx(wM**2 * c * -0.05 / (wM**2 * c**2 + wF**2), rel=1e-9)
    assert Mu[1] == pytest.approx(c * Fu[1], abs=1e-12) and abs(Mu[0]) <= 1e-9 and abs(Fu[2] - 6.67) <= 1e-9


def test_relaxed_wrench_demand_closed_form_before_the_spin():
    """Before the vehicle spins (blend s = 0) the demand is F_B = R^T m (a + g e_z) - F_drag(v_B)
    with a = -wp^2 e - 2 wp v (vertical: wz), the drag compensated with its sign (+kd v), and
    M = J k2 k1 (e_z x R^T e_z) at zero rates and zero previous command; a demand that would point
    the force down is held at a = -g/2."""
    from tiltquad.model import rotation_matrix

    ctrl = _relaxed_controller(1)
    J = np.diag([P.Jxx, P.Jyy, P.Jzz])
    x = np.zeros(12)
    x[EULER] = [0.05, -0.08, 0.3]
    x[6:9] = [0.2, -0.1, 0.3]
    x[POSITION] = [0.4, -0.3, 3.2]
    F, M, z = ctrl.wrench_demand(x, np.zeros(14), 2e-3)
    R = rotation_matrix(x[EULER])
    e, v = x[POSITION] - [0.0, 0.0, 3.0], R @ x[6:9]
    wp, wz = ctrl.omega_p, ctrl.omega_z
    a = np.array([-wp**2 * e[0] - 2 * wp * v[0], -wp**2 * e[1] - 2 * wp * v[1], -wz**2 * e[2] - 2 * wz * v[2]])
    F_ref = R.T @ (P.m * (a + [0.0, 0.0, P.g])) + np.array([P.kdx, P.kdy, P.kdz]) * x[6:9]
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-12)
    n = R.T @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(M, J @ (ctrl.k_2 * ctrl.k_1 * np.cross([0.0, 0.0, 1.0], n)), rtol=1e-12, atol=1e-15)
    assert np.array_equal(z[8:], np.zeros(6))          # the integrals wait for the spin
    x[POSITION][2], x[6:9] = 9.0, 0.0                  # 6 m too high: a = -4 * 6 would point F down
    F, _, _ = ctrl.wrench_demand(x, np.zeros(14), 2e-3)
    np.testing.assert_allclose(R @ F, [P.m * (-wp**2 * 0.4), P.m * (-wp**2 * -0.3), P.m * 0.5 * P.g], rtol=1e-12)


def test_rate_integral_takes_out_a_mis_known_inertia():
    """The vehicle's inertia 7 % over (Jxx, Jyy) and 3 % under (Jzz) the design's: without the rate
    integral the spinning hover settles 8.0 deg from the hover's axis, with it 4.9 deg (6 s)."""
    from tiltquad.sim.faults import failure_scenario, recovery_metrics

    V = P.replace(Jxx=P.Jxx * 1.07, Jyy=P.Jyy * 1.07, Jzz=P.Jzz * 0.97)
    spec, faults = failure_scenario("rotor-failure", P)
    tilt = {}
    for k_ib in (1.0, 0.0):
        ctrl, ref, case = recovery_controller(P, make_controller("lqi", P, dt=2e-3), faults, position=spec.x0[POSITION],
                                              dt=2e-3, level=spec.reference(0.0), hover_kind="relaxed")
        ctrl.recovery.k_ib = k_ib
        tr = tq.simulate(V, ctrl, x0=spec.x0, t_final=6.0, dt=1e-3, controller_dt=2e-3, reference=ref,
                         actuators="realistic", ground=True, faults=faults, record_every=10)
        m = recovery_metrics(tr, spec.x0[POSITION], case.relaxed.x, 6.0)
        assert tr.completed and m["altitude_loss_m"] <= 0.1
        tilt[k_ib] = m["tilt_error_deg"]
    assert tilt[1.0] <= 0.7 * tilt[0.0] and tilt[0.0] > 6.0


def test_relaxed_controller_bad_input_one_line():
    from tiltquad.envelope import failed_hover
    from tiltquad.sim.faults import RelaxedHoverController

    rh = failed_hover(P, (1,), relaxed=True, spin="natural").relaxed
    for kw, text in ((dict(weights=(1, 2)), "weights = (1, 2)"), (dict(k_1=-1.0), "k_1"),
                     (dict(weights=(True, 1, 1, 1)), "weights = (True"), (dict(weights=(0, 0, 0, 0)), "weights"),
                     (dict(weights=(1, float("nan"), 1, 1)), "weights"),
                     (dict(spin_blend=(5.0, 1.0)), "spin_blend = (5.0, 1.0)"), (dict(spin_blend="ab"), "spin_blend"),
                     (dict(spin_blend=(1, 2, 3)), "spin_blend"), (dict(spin_blend=None), "spin_blend"),
                     (dict(position=[0.0, 3.0]), "position"), (dict(position=[0.0, float("nan"), 3.0]), "position"),
                     (dict(stuck_tilts=[1]), "stuck_tilts"), (dict(failed_rotors=(1, 2, 3, 4)), "no rotor left"),
                     (dict(failed_rotors=(5,)), "fault rotor 5"), (dict(failed_rotors=(2,)), "rotor(s) (2,)"),
                     (dict(relaxed=None), "relaxed must be a RelaxedHover")):
        args = dict(params=P, relaxed=rh, failed_rotors=(1,), position=[0.0, 0.0, 3.0])
        args.update(kw)
        with pytest.raises(InputError) as e:
            RelaxedHoverController(**args)
        assert text in str(e.value) and "\n" not in str(e.value), kw
    with pytest.raises(InputError, match="at least one failed rotor"):
        RelaxedHoverController(P, rh, (), [0.0, 0.0, 3.0])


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


def test_rotor_failure_recovery_meets_the_targets():
    """Rotor 1 stops at 1 s in hover at 3 m (realistic actuators, 20 ms detection): the relaxed-hover
    controller spins the vehicle up the way the drag torque turns it and holds the hover point.
    5 s after the failure: no ground contact, 2.5 mm lost (target 1 m), 0.19 m from the hover point
    (0.3 m), 0.91 deg from the hover's roll/pitch (2 deg), no tumble (body z at most 34 deg from
    the vertical), spinning within 5 % of the hover's rate (36.4 against 34.9 rad/s)."""
    from tiltquad.envelope import failed_hover
    from tiltquad.sim.faults import run_failure_scenario

    r = run_failure_scenario("rotor-failure", P, rotor=1, record_every=10)
    rec = r.metrics["recovery"]
    assert r.trajectory.completed and rec["hover_kind"] == "relaxed" and rec["targets_met"]
    assert rec["evaluated_at_s"] == pytest.approx(6.0)
    assert rec["altitude_loss_m"] <= 0.02 and rec["position_error_m"] <= 0.25
    assert rec["attitude_error_deg"] <= 1.2 and rec["max_tilt_deg"] <= 40.0
    rh = failed_hover(P, (1,), relaxed=True, spin="natural").relaxed
    assert rh.spin_rate > 0.0
    # the hold attitude error of a spinning hover is roll and pitch (yaw is not held: counted, it
    # read 179.8 deg): 2.76 deg at most from the hover's over the last second (0.91 at its end)
    assert not r.spec.hold_yaw
    assert r.metrics["hold_attitude_error_deg"] == pytest.approx(_hold_attitude_deg(r, 2), rel=1e-12)
    assert r.metrics["hold_attitude_error_deg"] <= 3.0 < 90.0 < _hold_attitude_deg(r, 3)
    assert rec["spin_rate_rad_s"] == pytest.approx(abs(rh.spin_rate), rel=0.05)


def test_saturation_event_of_a_failed_rotor_reports_the_clip_not_the_fault():
    """Rotor 2 (spin -) fails at 0.1 s and the LQR asks it for -844 rad/s: the event reads 'clipped
    to -838 rad/s (limit)', the saturation, not '0 rad/s (wrong spin sign)', the fault's forcing."""
    from tiltquad.control.lqr import LQRController, design_default
    from tiltquad.sim.faults import RotorFailure
    from tiltquad.sim.simulate import simulate

    op = tq.hover(P)
    ctrl = LQRController(design_default(P, op, dt=2e-3), P)
    tr = simulate(P, ctrl, x0=op.x, t_final=0.3, dt=1e-3, controller_dt=2e-3, faults=[RotorFailure(2, 0.1)])
    msgs = [e.message for e in tr.events if e.message.startswith("Omega2 command")]
    assert msgs and all("wrong spin sign" not in m for m in msgs)
    assert f"clipped to {-P.omega_max:.6g} rad/s (limit)" in msgs[0]

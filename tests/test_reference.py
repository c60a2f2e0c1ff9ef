"""Pose references (tiltquad.reference): minimum snap, closed forms, kinematics, feedforward."""

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.reference import (Harmonic, PoseTrajectory, TrajectoryReference, circle, feasibility, feedforward,
                                lemniscate, min_snap)

P = tq.VehicleParams.default()
TIMES = np.array([0.0, 1.0, 2.5, 3.2, 5.0])
WAYPOINTS = np.array([[0.0, 0.0, 1.0], [1.0, 0.5, 1.2], [0.3, 2.0, 0.8], [-1.0, 1.0, 1.0], [0.0, 0.0, 1.0]])


def test_min_snap_continuous_to_the_sixth_derivative_at_interior_waypoints():
    c = min_snap(TIMES, WAYPOINTS)
    for k, t in enumerate(TIMES):
        d = c.derivatives(t, 6)
        assert np.allclose(d[0], WAYPOINTS[k], rtol=0, atol=1e-9)
    for t in TIMES[1:-1]:
        # Evaluate each side's polynomial exactly at the knot.
        k = int(np.searchsorted(TIMES, t)) - 1
        h0, h1 = TIMES[k + 1] - TIMES[k], TIMES[k + 2] - TIMES[k + 1]
        from tiltquad.reference.curves import _basis
        for d in range(7):
            left = _basis(1.0, d) @ c.coeffs[k] / h0**d
            right = _basis(0.0, d) @ c.coeffs[k + 1] / h1**d
            scale = max(1.0, np.abs(left).max())
            assert np.abs(left - right).max() <= 1e-9 * scale, (t, d)


def test_min_snap_boundary_conditions_and_rest_to_rest_closed_form():
    start = np.array([[0.5, 0.0, -0.2], [0.1, 0.2, 0.0], [0.0, 0.0, 0.3]])
    end = np.array([[0.0, -0.4, 0.0], [0.0, 0.0, 0.1], [-0.2, 0.0, 0.0]])
    c = min_snap(TIMES, WAYPOINTS, start=start, end=end)
    assert np.allclose(c.derivatives(TIMES[0], 3)[1:], start, atol=1e-9)
    assert np.allclose(c.derivatives(TIMES[-1], 3)[1:], end, atol=1e-9)
    # One segment from rest to rest: p0 + (p1 - p0)(35 s^4 - 84 s^5 + 70 s^6 - 20 s^7).
    T, p0, p1 = 2.0, np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, 0.5])
    c1 = min_snap([0.0, T], [p0, p1])
    for t in np.linspace(0.0, T, 9):
        s = t / T
        f = 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7
        df = (140 * s**3 - 420 * s**4 + 420 * s**5 - 140 * s**6) / T
        d4f = (840 - 10080 * s + 25200 * s**2 - 16800 * s**3) / T**4
        d = c1.derivatives(t, 4)
        assert np.allclose(d[0], p0 + f * (p1 - p0), atol=1e-12)
        assert np.allclose(d[1], df * (p1 - p0), atol=1e-12)
        assert np.allclose(d[4], d4f * (p1 - p0), atol=1e-9)
    # Rest: holds the end values outside its span.
    assert np.array_equal(c1.derivatives(T + 1.0, 2), np.array([p1, np.zeros(3), np.zeros(3)]))


def test_min_snap_has_less_snap_than_another_interpolant():
    # The optimum: perturbing the coefficients along a direction that keeps every constraint
    # (interpolation, boundary, continuity) can only raise the integral of |snap|^2.
    c = min_snap(TIMES[:3], WAYPOINTS[:3, :1])
    ts = np.linspace(0.0, TIMES[2], 2001)

    def cost(curve):
        return np.trapezoid([curve.derivatives(t, 4)[4, 0] ** 2 for t in ts], ts)

    # The bump t^5 (1 - t)^5 on segment 0 (0..1 s) vanishes with 4 derivatives at both ends, so
    # it keeps every interpolation, boundary and C^4 continuity condition.
    from tiltquad.reference.curves import PiecewisePolynomial
    bump = np.polynomial.Polynomial([0, 0, 0, 0, 0, 1, -5, 10, -10, 5, -1])
    base = cost(c)
    for eps in (1e-2, -1e-2):
        class Bumped:
            @staticmethod
            def derivatives(t, order=4, eps=eps):
                d = c.derivatives(t, order)
                if 0.0 < t < 1.0:
                    for k in range(order + 1):
                        d[k, 0] += eps * bump.deriv(k)(t)
                return d
        assert cost(Bumped) > base * (1 + 1e-9)
    assert isinstance(c, PiecewisePolynomial)


def test_min_snap_rejects_bad_input_in_one_line():
    for times, w, text in (([0.0, 0.0], [[0.0], [1.0]], "strictly increasing"),
                           ([0.0, 1.0], [[0.0], [1.0], [2.0]], "shape"),
                           ([0.0, math.nan], [[0.0], [1.0]], "times")):
        with pytest.raises(InputError, match=text) as e:
            min_snap(times, w)
        assert "\n" not in str(e.value)


def test_circle_and_lemniscate_derivatives_match_the_closed_forms():
    r, v = 1.5, 2.0
    c = circle(center=(1.0, 2.0, 3.0), radius=r, speed=v, phase=0.3)
    w = v / r
    for t in (0.0, 0.7, 3.1):
        d = c.derivatives(t, 4)
        a = w * t + 0.3
        assert np.allclose(d[0], [1 + r * math.cos(a), 2 + r * math.sin(a), 3.0], atol=1e-12)
        assert np.allclose(d[1], [-r * w * math.sin(a), r * w * math.cos(a), 0.0], atol=1e-12)
        assert np.allclose(d[2], [-r * w**2 * math.cos(a), -r * w**2 * math.sin(a), 0.0], atol=1e-12)
        assert np.allclose(d[4], [r * w**4 * math.cos(a), r * w**4 * math.sin(a), 0.0], atol=1e-12)
        assert math.isclose(np.linalg.norm(d[1]), v, rel_tol=1e-12)
    lem = lemniscate(size=2.0, period=8.0)
    w = 2 * math.pi / 8.0
    d = lem.derivatives(1.0, 3)
    assert np.allclose(d[0], [2 * math.sin(w), math.sin(2 * w), 1.0], atol=1e-12)
    assert np.allclose(d[3], [-2 * w**3 * math.cos(w), -8 * w**3 * math.cos(2 * w), 0.0], atol=1e-12)


def _trajectory():
    pos = min_snap(TIMES, WAYPOINTS)
    att = min_snap([0.0, 2.0, 5.0], np.radians([[0.0, 0.0, 0.0], [15.0, -25.0, 90.0], [-5.0, 30.0, 200.0]]))
    return PoseTrajectory(pos, att)


def test_body_rates_and_accelerations_match_finite_differences_of_the_attitude():
    tr = _trajectory()
    h = 1e-5
    for t in (0.4, 1.7, 3.9):
        s = tr.sample(t)
        R0, Rp, Rm = (tr.sample(t + d).rotation for d in (0.0, h, -h))
        # Ṙ = R [ω]×  ->  [ω]× = Rᵀ Ṙ
        S = R0.T @ (Rp - Rm) / (2 * h)
        assert np.allclose([S[2, 1], S[0, 2], S[1, 0]], s.omega, rtol=1e-7, atol=1e-8)
        w_dot = (tr.sample(t + h).omega - tr.sample(t - h).omega) / (2 * h)
        assert np.allclose(w_dot, s.omega_dot, rtol=1e-6, atol=1e-7)
        vb_dot = (tr.sample(t + h).velocity_body - tr.sample(t - h).velocity_body) / (2 * h)
        assert np.allclose(vb_dot, s.velocity_body_dot, rtol=1e-6, atol=1e-7)


def test_feedforward_makes_the_model_follow_the_trajectory_exactly():
    tr = _trajectory()
    worst = 0.0
    for t in np.linspace(0.0, tr.duration, 41):
        s = tr.sample(float(t))
        a = feedforward(P, s)
        assert not a.saturated, (t, a.message)
        xdot = tq.dynamics(s.state(), a.u, P)
        worst = max(worst, float(np.abs(xdot - s.state_derivative()).max()))
    assert worst <= 1e-9
    # With wind too (drag on the air-relative velocity).
    s = tr.sample(1.3)
    wind = np.array([2.0, -1.0, 0.3])
    a = feedforward(P, s, wind=wind)
    assert np.abs(tq.dynamics(s.state(), a.u, P, wind=wind) - s.state_derivative()).max() <= 1e-9


def test_feedforward_integrates_to_the_trajectory_with_ideal_inputs():
    tr = PoseTrajectory(circle(radius=1.0, speed=1.0),
                        Harmonic(offset=0.0, rate=(0, 0, 1.0), amplitude=(0, math.radians(20), 0),
                                 omega=(0, 1.0, 0), phase=0.0), duration=1.0)
    x = tr.sample(0.0).state()
    dt = 2e-3

    def f(t, x):
        return tq.dynamics(x, feedforward(P, tr.sample(t)).u, P)

    for k in range(50):  # RK4 with the feedforward evaluated at the stage times
        t = k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.abs(x - tr.sample(50 * dt).state()).max() <= 1e-9


def test_reference_and_feasibility():
    tr = _trajectory()
    ref = TrajectoryReference(P, tr, lead=True)
    sp = ref(1.0)
    assert np.allclose(sp.x, tr.sample(1.0).state())
    rep = feasibility(P, tr, step=0.05)
    assert rep["feasible"] and rep["saturated_times"] == [] and 0.3 < rep["peak_speed_fraction"] < 1.0
    # Hovering pitched 80 deg is refused at construction (Euler singularity).
    with pytest.raises(InputError, match="theta"):
        PoseTrajectory(circle(), Harmonic(offset=(0.0, math.radians(85), 0.0), rate=0, amplitude=0, omega=0,
                                          phase=0), duration=1.0)
    # A violent manoeuvre saturates, and the report says when.
    fast = PoseTrajectory(circle(radius=0.5, speed=6.0), Harmonic(offset=(0.0, 0.0, 0.0), rate=0, amplitude=0, omega=0, phase=0),
                          duration=0.5)
    rep = feasibility(P, fast, step=0.05)
    assert not rep["feasible"] and rep["saturated_times"][0] == 0.0 and "saturated" in rep["first_message"]


def test_quadcopter_trajectory_is_flown_with_tilts_locked_and_pose_scenarios_are_named():
    from tiltquad.reference.pose import quadcopter_trajectory
    from tiltquad.reference.scenarios import pose_inspect

    tr, _ = pose_inspect()
    q = quadcopter_trajectory(tr, P)
    for t in (3.0, 4.2, 6.0):
        s = q.sample(t)
        a = feedforward(P, s, locked_tilts=True)
        assert not a.saturated and np.all(a.u[4:] == 0.0)
        # Exact up to the central differences of the flat attitude's rates.
        assert np.abs(tq.dynamics(s.state(), a.u, P) - s.state_derivative()).max() < 1e-4
        # It cannot hold the pose's 30 deg pitch: its pitch is the thrust direction's.
        assert abs(math.degrees(s.euler[1])) < 5.0 and math.degrees(tr.sample(t).euler[1]) > 29.9
    with pytest.raises(InputError, match="pose scenario") as e:
        tq.sim.scenarios.run_pose_scenario("pose-square", P)
    assert "\n" not in str(e.value)


_TOML = """duration = 1.0
[[waypoint]]
t = 0.0
position = [0.0, 0.0, 1.0]
[[waypoint]]
t = 1.0
position = [0.3, 0.0, 1.0]
attitude_deg = [0.0, 10.0, 20.0]
"""


@pytest.mark.parametrize("text, message", [
    (_TOML.replace("duration", "durtion"), "unknown key 'durtion'"),
    (_TOML.replace("t = 1.0", "t = 0.0"), "strictly increase"),
    (_TOML.replace("t = 1.0", "t = 1e-9").replace("duration = 1.0", "duration = 0.5"),
     "1e-09 s after the previous waypoint; waypoints must be at least 0.01 s apart"),
    (_TOML.replace("[0.3, 0.0, 1.0]", "[0.3, 1.0]"), "waypoint[1].position"),
    (_TOML.replace("[0.0, 10.0, 20.0]", "[0.0, 85.0, 20.0]"), "pitch = 85.0: |pitch| must be < 80 deg"),
    (_TOML.replace("[0.0, 10.0, 20.0]", "[0.0, 10.0, 3600.5]"), "yaw = 3600.5: |yaw| must be <= 3600 deg"),
    (_TOML.replace("t = 1.0", "t = true"), "waypoint[1].t"),
    ("[[waypoint]]\nt = 0.0\nposition = [0, 0, 1]\n", "2 to 200"),
    ("duration = [", "not valid TOML"),
])
def test_fly_refuses_a_bad_trajectory_file_in_one_line(tmp_path, capsys, text, message):
    from tiltquad.cli import main

    f = tmp_path / "t.toml"
    f.write_text(text)
    code = main(["fly", str(f), "-o", str(tmp_path / "out"), "--no-plots"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_trajectory_file_limits_are_as_documented(tmp_path):
    """|yaw| <= 3600 deg is allowed (it was refused at exactly 3600 with 'must be within ±3600');
    |roll| < 180 deg strictly."""
    from tiltquad.reference.trajectory_file import load_trajectory

    f = tmp_path / "t.toml"
    f.write_text(_TOML.replace("[0.0, 10.0, 20.0]", "[0.0, 10.0, -3600.0]"))
    load_trajectory(f)
    f.write_text(_TOML.replace("[0.0, 10.0, 20.0]", "[180.0, 10.0, 0.0]"))
    with pytest.raises(InputError, match=r"roll = 180.0: \|roll\| must be < 180 deg"):
        load_trajectory(f)


def test_fly_writes_a_run_folder(tmp_path, capsys):
    import json

    from tiltquad.cli import main

    f = tmp_path / "t.toml"
    f.write_text(_TOML)
    code = main(["fly", str(f), "-o", str(tmp_path / "out"), "--no-plots"])
    out = capsys.readouterr().out
    assert code == 0 and "RMS position error" in out
    assert out.index("feasibility (wrench set") < out.index("RMS position error") and "stays inside the attainable" in out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scenario"] == "fly" and summary["controller"] == "scheduled"
    assert summary["metrics"]["rms_position_error_m"] < 0.005 and summary["metrics"]["rms_attitude_error_deg"] < 0.1
    assert (tmp_path / "out" / "trajectory.csv").exists() and (tmp_path / "out" / "tiltquad-run.json").exists()
    # The pose it is judged against, for the report: the file's first waypoint at t = 0.
    pose = np.loadtxt(tmp_path / "out" / "pose_reference.csv", delimiter=",", skiprows=1)
    assert pose.shape[1] == 7 and pose[0, 0] == 0.0 and np.allclose(pose[0, 1:], [0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def test_full_fidelity_correction_meets_the_full_moment_balance():
    from tiltquad.fidelity import dynamics_full
    from tiltquad.reference.scenarios import pose_circle
    from tiltquad.state import ALPHA, RATES

    tr, _ = pose_circle()
    ref = TrajectoryReference(P, tr, lead=True, servo=(50.0, 0.8), full=True)
    t, h = 1.0, 2e-3
    u, up, um = ref.inputs(t), ref.inputs(t + h), ref.inputs(t - h)
    ud, udd = (up - um) / (2 * h), (up - 2 * u + um) / h**2
    s = tr.sample(t)
    before = dynamics_full(s.state(), u, P, u_rate=ud, alpha_accel=udd[ALPHA])[RATES] - s.omega_dot
    u2 = ref._full(s, u, ud, udd)
    after = dynamics_full(s.state(), u2, P, u_rate=ud, alpha_accel=udd[ALPHA])[RATES] - s.omega_dot
    assert np.abs(before).max() > 0.1 and np.abs(after).max() < 1e-4
    # Translation is the same in both models: the corrected input keeps the force.
    assert np.allclose(tq.dynamics(s.state(), u2, P)[6:9], s.velocity_body_dot, atol=1e-9)


def test_fly_trajectory_flies_the_full_fidelity_model():
    """fidelity="full" flies the second-order servos and the full model (it once failed on an import).
    This 1 s file trajectory (0.3 m, 10° pitch and 20° yaw, rest to rest) is flown at 0.02 cm /
    0.026° RMS quasi-static and at 1.85 cm / 4.8° under "full" (measured): the fast yaw through
    the tilts is where the reaction torques bite; the bounds below hold those numbers."""
    from tiltquad.reference.trajectory_file import fly_trajectory, parse_trajectory

    import tomllib

    traj = parse_trajectory(tomllib.loads(_TOML), "test")
    P = tq.VehicleParams.default()
    qs = fly_trajectory(traj, P)
    full = fly_trajectory(traj, P, fidelity="full")
    assert full.trajectory.status.value == "completed"
    assert qs.metrics["rms_position_error_m"] < 0.001 and qs.metrics["rms_attitude_error_deg"] < 0.05
    assert full.metrics["rms_position_error_m"] < 0.025 and full.metrics["rms_attitude_error_deg"] < 6.0
    assert full.metrics["rms_position_error_m"] != qs.metrics["rms_position_error_m"]


def test_an_integer_past_the_float_range_in_a_trajectory_file_is_one_line():
    """A 300-digit integer as a position or the duration raised OverflowError (a traceback) from
    the finiteness check; the params and uncertainty files already said "must be a finite number"."""
    from tiltquad.reference.trajectory_file import parse_trajectory

    big = 10 ** 400
    for data, where in (({"waypoint": [{"t": 0.0, "position": [0, 0, big]}, {"t": 1.0, "position": [0, 0, 1]}]},
                         r"waypoint\[0\]\.position\[2\]"),
                        ({"duration": big, "waypoint": [{"t": 0.0, "position": [0, 0, 1]}, {"t": 1.0, "position": [0, 0, 1]}]},
                         "duration")):
        with pytest.raises(InputError, match=where + " = 1000.*: must be a finite number") as e:
            parse_trajectory(data)
        assert "\n" not in str(e.value)

"""Gain schedules over the tilted-hover manifold and the trajectory-tracking controller."""

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.control.lqr import design_default
from tiltquad.control.schedule import GainSchedule, TrackingController
from tiltquad.errors import InputError
from tiltquad.reference import PoseTrajectory, TrajectoryReference, min_snap
from tiltquad.state import ALPHA, EULER, POSITION

P = tq.VehicleParams.default()
PHI = np.radians([-10.0, 0.0, 10.0])
THETA = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])


@pytest.fixture(scope="module")
def schedule():
    return GainSchedule.build(P, PHI, THETA, dt=2e-3)


def test_scheduled_gains_equal_the_point_designs_at_the_nodes(schedule):
    for ph in PHI:
        for th in THETA:
            d = design_default(P, tq.trim(P, attitude=(ph, th, 0.0)), states="full", dt=2e-3)
            K = schedule.gains(ph, th)
            assert np.abs(K - d.K).max() <= 1e-10 * np.abs(d.K).max()
            assert np.allclose(schedule.trim_input(ph, th), d.u0, rtol=1e-12, atol=1e-12)


def test_scheduled_gains_vary_smoothly_between_nodes(schedule):
    # Along a line across several cells: second differences of every entry shrink like h^2
    # (a C^2 interpolant; a bilinear one would have kinks of order h at the nodes).
    th = np.radians(np.linspace(-18.0, 18.0, 721))
    Ks = np.array([schedule.gains(math.radians(3.0), t) for t in th])
    scale = np.abs(Ks).max()
    d1 = np.abs(np.diff(Ks, axis=0)).max() / scale
    d2 = np.abs(np.diff(Ks, 2, axis=0)).max() / scale
    assert d1 < 5e-3 and d2 < 5e-5
    # Between nodes the gains lie near the point design there (interpolation error small).
    mid = design_default(P, tq.trim(P, attitude=(math.radians(5.0), math.radians(15.0), 0.0)), states="full", dt=2e-3)
    assert np.abs(schedule.gains(math.radians(5.0), math.radians(15.0)) - mid.K).max() < 0.02 * np.abs(mid.K).max()
    # Outside the grid the attitude is clamped to the edge.
    assert np.array_equal(schedule.gains(0.0, math.radians(40.0)), schedule.gains(0.0, THETA[-1]))


def test_schedule_save_load_roundtrip_and_validation(schedule, tmp_path):
    path = schedule.save(tmp_path / "s.npz")
    back = GainSchedule.load(path)
    assert np.array_equal(back.K, schedule.K) and back.dt == schedule.dt and back.integral == ()
    assert np.array_equal(back.gains(0.03, 0.1), schedule.gains(0.03, 0.1))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a gain schedule") as e:
        GainSchedule.load(bad)
    assert "\n" not in str(e.value)
    # A file with a wrong shape is refused, naming the field.
    with np.load(path) as z:
        f = dict(z)
    f["K"] = f["K"][:, :, :, :5]
    np.savez(tmp_path / "shape.npz", **f)
    with pytest.raises(InputError, match="K must have shape"):
        GainSchedule.load(tmp_path / "shape.npz")
    with pytest.raises(InputError, match="increasing"):
        GainSchedule(phi=[0.0, 0.0], theta=[0.0], K=np.zeros((2, 1, 8, 12)), u0=np.zeros((2, 1, 8)))


def test_tracking_controller_flies_a_pose_trajectory_with_realistic_actuators(schedule):
    # Pitch to 15 deg while moving 1 m sideways: feedforward + scheduled feedback.
    pos = min_snap([0.2, 1.7], [[0.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    att = min_snap([0.0, 1.0], [[0.0, 0.0, 0.0], [0.0, math.radians(15.0), math.radians(20.0)]])
    tr = PoseTrajectory(pos, att, duration=2.0)
    ref = TrajectoryReference(P, tr, lead=True)
    traj = tq.simulate(P, TrackingController(schedule), x0=ref(0.0).x, t_final=2.0, dt=1e-3, reference=ref,
                       actuators="realistic", controller_dt=2e-3, record_every=2)
    assert traj.completed
    e = np.linalg.norm(traj.x[:, POSITION] - traj.reference[:, POSITION], axis=1)
    ea = tq.control.base.angle_error(traj.x[:, EULER], traj.reference[:, EULER])
    assert np.sqrt(np.mean(e**2)) < 0.005
    assert np.degrees(np.abs(ea).max()) < 0.1
    assert np.degrees(np.abs(traj.u[:, ALPHA]).max()) > 10.0  # the tilts did the work


def test_locked_tilt_schedule_has_no_tilt_gains():
    s = GainSchedule.locked_tilt(P, dt=2e-3)
    K = s.gains(0.2, 0.3)
    assert np.all(K[ALPHA] == 0.0) and np.abs(K[:4]).max() > 1.0 and s.locked_tilts


def test_time_varying_lqr_is_stationary_at_a_trim_and_tracks_a_trajectory():
    from tiltquad.control.schedule import TimeVaryingLQR
    from tiltquad.reference import Harmonic

    # Along a constant tilted hover the terminal cost is the Riccati fixed point: every K_k is
    # the infinite-horizon discrete design there.
    att = (0.0, math.radians(12.0), 0.0)
    hold = PoseTrajectory(Harmonic(offset=(0.0, 0.0, 1.0), rate=0, amplitude=0, omega=0, phase=0),
                          Harmonic(offset=att, rate=0, amplitude=0, omega=0, phase=0), duration=0.02)
    tv = TimeVaryingLQR(P, TrajectoryReference(P, hold), t_final=0.02, dt=2e-3)
    d = design_default(P, tq.trim(P, attitude=att), states="full", dt=2e-3)
    assert tv.K.shape == (11, 8, 12)
    assert np.abs(tv.K - d.K).max() <= 1e-7 * np.abs(d.K).max()
    # And it flies a pose trajectory (pitch and yaw while moving sideways) with realistic actuators.
    pos = min_snap([0.0, 1.0], [[0.0, 0.0, 1.0], [0.0, 0.5, 1.0]])
    ang = min_snap([0.0, 1.0], [[0.0, 0.0, 0.0], [0.0, math.radians(15.0), math.radians(30.0)]])
    ref = TrajectoryReference(P, PoseTrajectory(pos, ang, duration=1.2), lead=True)
    ctrl = TimeVaryingLQR(P, ref, t_final=1.2, dt=2e-3)
    traj = tq.simulate(P, ctrl, x0=ref(0.0).x, t_final=1.2, dt=1e-3, reference=ref, actuators="realistic",
                       controller_dt=2e-3, record_every=2)
    e = np.linalg.norm(traj.x[:, POSITION] - traj.reference[:, POSITION], axis=1)
    assert traj.completed and e.max() < 0.005

"""simulate_batch flying the pose controllers (issue 15): TrackingController and TimeVaryingLQR.

Each vehicle of a batch along pose-circle / pose-inspect agrees with ``tq.simulate`` flying the
same controller along the same reference (realistic actuators, both fidelities) to 1e-12 of each
quantity's scale (``test_batch.assert_close``, the scale of each physical vector: :func:`close`). The batch folds the yaw rotation of the position
error into the tabulated gains and interpolates the schedule for all updates at once
(``GainSchedule.gains_at``), so it agrees to rounding, not bitwise. ``tq.simulate`` is given the
batch's own samples of the reference (a lookup, same numbers) so that the feedforward is computed
once per test.
"""

from __future__ import annotations

import numpy as np
import pytest

import tiltquad as tq
from test_batch import assert_close, kernel  # noqa: F401  (the fixture)
from tiltquad.actuators import DEFAULT_SERVO_OMEGA_N, DEFAULT_SERVO_ZETA
from tiltquad.control.base import Setpoint
from tiltquad.control.lqr import LQRController, design_default
from tiltquad.control.schedule import TrackingController
from tiltquad.errors import InputError
from tiltquad.reference.scenarios import pose_schedule
from tiltquad.sim import batch as B
from tiltquad.sim.batch.problem import _reference_table

P0 = tq.VehicleParams.default()
FIELDS = ("m", "kp", "b", "Jxx", "Jyy", "Jzz", "kdx", "kdy", "kdz", "tau_up", "tau_down")


GROUPS = {12: (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)), 8: (slice(0, 4), slice(4, 8)), 3: (slice(0, 3),)}


def close(a, ref, name):
    """``assert_close`` with the scale of each physical vector (rates, angles, velocities,
    positions; speeds, tilts; integrators): a pitch-only flight keeps the roll quantities at
    rounding noise (1e-15 absolute), which is no scale of its own."""
    ref = np.asarray(ref)
    if ref.size == 0:
        return 0.0
    top = np.abs(ref).reshape(-1, ref.shape[-1]).max(axis=0)
    over = top.copy()
    for g in GROUPS.get(ref.shape[-1], ()):
        over[g] = top[g].max()
    return assert_close(a, ref, name, over=over[None, :])


def perturbed(rng, n):
    """The default vehicle and n - 1 others, each parameter within +-5 %."""
    return [P0] + [P0.replace(**{k: getattr(P0, k) * rng.uniform(0.95, 1.05) for k in FIELDS}) for _ in range(n - 1)]


def lookup(reference, t_final, dt):
    """The batch's samples of ``reference`` as a callable t -> Setpoint (the same numbers)."""
    n = int(round(t_final / dt))
    table = _reference_table(reference, [P0], np.zeros(1, dtype=np.int64), 1, np.arange(n + 1) * dt)[:, 0]
    return lambda t: Setpoint(x=table[int(round(t / dt)), :12], u=table[int(round(t / dt)), 12:])


def fly_both(pb, vehicles, x0, t_final, **kw):
    res = B.simulate_batch(vehicles, pb.controller, x0=x0, t_final=t_final, dt=pb.dt, controller_dt=pb.controller_dt,
                           reference=pb.reference, actuators=pb.actuators, fidelity=pb.fidelity, record_every=1, **kw)
    ref = lookup(pb.reference, t_final, pb.dt)
    trs = [tq.simulate(p, pb.controller, x0=x0[i], t_final=t_final, dt=pb.dt, controller_dt=pb.controller_dt,
                       reference=ref, actuators=pb.actuators, fidelity=pb.fidelity) for i, p in enumerate(vehicles)]
    return res, trs


CASES = [  # (scenario, fidelity, integral, controller, t_final)
    ("pose-circle", "quasi-static", ("xE", "yE", "zE"), "scheduled", 0.5),
    ("pose-circle", "full", (), "scheduled", 0.2),
    ("pose-inspect", "quasi-static", (), "scheduled", 0.9),   # the pitch-up starts at 0.5 s
    ("pose-inspect", "full", ("xE", "yE", "zE"), "scheduled", 0.9),
    ("pose-circle", "quasi-static", (), "tvlqr", 0.2),
]


@pytest.mark.parametrize("name,fidelity,integral,controller,t_final", CASES)
def test_pose_flights_equal_simulate_per_vehicle(kernel, name, fidelity, integral, controller, t_final):
    rng = np.random.default_rng(len(name) + len(integral) + len(fidelity))
    pb = B.pose_batch(name, P0, fidelity=fidelity, integral=integral, controller=controller, t_final=t_final)
    assert pb.t_final == pytest.approx(t_final)
    vehicles = perturbed(rng, 3)
    x0 = np.tile(pb.x0, (3, 1))
    x0[1:, 9:12] += rng.uniform(-0.05, 0.05, (2, 3))
    x0[1:, 3:6] += rng.uniform(-0.03, 0.03, (2, 3))
    res, trs = fly_both(pb, vehicles, x0, t_final)
    assert res.completed.all()
    worst = 0.0
    for i, tr in enumerate(trs):
        assert tr.status.value == "completed"
        np.testing.assert_array_equal(res.t, tr.t)
        for f in ("x", "u", "u_cmd", "z"):
            worst = max(worst, close(getattr(res, f)[i], getattr(tr, f), f"{name} vehicle {i} {f}"))
        np.testing.assert_allclose(res.saturation_time[i], tr.saturation_time, rtol=0, atol=1e-15)
        m = pb.controller_dt / pb.dt
        keep = np.arange(tr.t.size) % round(m) == 0
        keep[-1] = True
        ep = np.linalg.norm(tr.x[keep, 9:12] - tr.reference[keep, 9:12], axis=1)
        np.testing.assert_allclose(res.rms_position_error[i], np.sqrt(np.mean(ep**2)), rtol=1e-12, atol=1e-15)
    # the trajectory is really flown: moving, pitching, and the vehicles differ
    assert np.ptp(res.x[0, :, 4]) > 0.01 and not np.array_equal(res.x[0], res.x[1])
    print(f"{name} {fidelity} {controller}: max difference / scale {worst:.2e}")


def test_pose_batch_builds_what_run_pose_flies(kernel):
    """pose_batch's reference, controller, start and grid are fly_trajectory's (the code run_pose
    runs), and PoseBatch.run is simulate_batch with them."""
    pb = B.pose_batch("pose-circle", P0)
    ref = pb.reference
    assert pb.t_final == pytest.approx(6.3) and (pb.dt, pb.controller_dt) == (1e-3, 2e-3)
    assert ref.lead and ref.lead_step == 2e-3 and ref.servo is None and not ref.full and not ref.locked_tilts
    assert pb.controller.schedule is pose_schedule(P0, dt=2e-3)
    np.testing.assert_array_equal(pb.x0, ref(0.0).x)
    np.testing.assert_allclose(pb.x0[9:12], pb.trajectory.sample(0.0).position, rtol=0, atol=1e-15)
    full = B.pose_batch("pose-circle", P0, fidelity="full")
    assert full.reference.full and full.reference.servo == (DEFAULT_SERVO_OMEGA_N, DEFAULT_SERVO_ZETA)
    a = pb.run(P0, t_final=0.1)
    b = B.simulate_batch(P0, pb.controller, x0=pb.x0, t_final=0.1, dt=1e-3, controller_dt=2e-3, reference=ref)
    np.testing.assert_array_equal(a.final_state, b.final_state)


def test_a_vehicle_is_bitwise_the_same_alone_or_in_a_batch(kernel):
    rng = np.random.default_rng(5)
    pb = B.pose_batch("pose-circle", P0, integral=("xE", "yE", "zE"))
    vehicles = perturbed(rng, 5)
    x0 = np.tile(pb.x0, (5, 1)) + np.r_[np.zeros(9), 0.02, -0.02, 0.01] * rng.uniform(-1, 1, (5, 1))
    kw = dict(t_final=0.2, record_every=3)
    five = pb.run(vehicles, x0=x0, **kw)
    one_thread = pb.run(vehicles, x0=x0, n_threads=1, **kw)
    for i in (0, 3):
        one = pb.run(vehicles[i], x0=x0[i], **kw)
        for f in ("final_state", "final_z", "x", "u", "u_cmd", "z", "rms_position_error", "max_position_error"):
            np.testing.assert_array_equal(getattr(one, f)[0], getattr(five, f)[i], err_msg=f)
            np.testing.assert_array_equal(getattr(one_thread, f)[i], getattr(five, f)[i], err_msg=f)


def test_numpy_backend_equals_the_compiled_loop_for_tracking(kernel):
    rng = np.random.default_rng(8)
    pb = B.pose_batch("pose-inspect", P0, integral=("xE", "yE", "zE"))
    vehicles = perturbed(rng, 3)
    x0 = np.tile(pb.x0, (3, 1)) + rng.uniform(-0.02, 0.02, (3, 12))
    kw = dict(t_final=0.8, record_every=1)
    c, f = pb.run(vehicles, x0=x0, **kw), pb.run(vehicles, x0=x0, backend="numpy", **kw)
    assert f.backend == "numpy"
    for name in ("x", "u", "u_cmd", "z", "final_state"):
        a, b = getattr(f, name), getattr(c, name)
        assert_close(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]), name)
    np.testing.assert_allclose(f.rms_position_error, c.rms_position_error, rtol=1e-12, atol=1e-15)


def test_locked_tilt_schedule_keeps_the_tilts_at_zero_like_simulate(kernel):
    pb = B.pose_batch("pose-inspect", P0, locked_tilts=True)
    res, (tr,) = fly_both(pb, [P0], pb.x0[None], 0.8)
    np.testing.assert_array_equal(res.u_cmd[0, :-1, 4:], 0.0)
    assert_close(res.x[0], tr.x, "x")
    assert_close(res.u_cmd[0], tr.u_cmd, "u_cmd")


def test_tracking_controllers_must_share_one_schedule(kernel):
    pb = B.pose_batch("pose-circle", P0)
    other = TrackingController(pose_schedule(P0, dt=2e-3, integral=("xE", "yE", "zE")))
    kw = dict(x0=pb.x0, t_final=0.01, dt=1e-3, controller_dt=2e-3, reference=pb.reference)
    with pytest.raises(InputError, match="one TrackingController for all vehicles") as e:
        B.simulate_batch([P0, P0], [pb.controller, other], **kw)
    assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="cannot be mixed"):
        B.simulate_batch([P0, P0], [pb.controller, LQRController(design_default(P0, tq.hover(P0), dt=2e-3), P0)], **kw)
    with pytest.raises(InputError, match="schedule's dt"):
        B.simulate_batch(P0, pb.controller, **{**kw, "controller_dt": 1e-3})
    same = TrackingController(pb.controller.schedule)  # another object, the same schedule: accepted
    res = B.simulate_batch([P0, P0], [pb.controller, same], **kw)
    np.testing.assert_array_equal(res.final_state[0], res.final_state[1])

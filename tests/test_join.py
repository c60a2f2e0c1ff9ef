"""Joining a trajectory from the start (reference/join.py): the blend's closed form, the joined
set-point, and simulate_batch's in-loop join against ``tq.simulate`` flying each vehicle's own
:class:`JoinedReference` (issue 15's Monte Carlo starts each flight off its trajectory)."""

from __future__ import annotations

import numpy as np
import pytest

import tiltquad as tq
from test_batch import kernel  # noqa: F401  (the fixture)
from test_batch_tracking import close, lookup, perturbed
from tiltquad.control.base import Setpoint
from tiltquad.errors import InputError
from tiltquad.model import rotation_matrix
from tiltquad.reference import JoinedReference
from tiltquad.reference.join import join_blend
from tiltquad.sim import batch as B
from tiltquad.sim.faults import RotorFailure

P0 = tq.VehicleParams.default()


def test_the_blend_is_the_septic_smoothstep_continuous_to_snap():
    T = 1.7
    # s(τ) = 1 - (35 τ⁴ - 84 τ⁵ + 70 τ⁶ - 20 τ⁷): its derivatives 1..3 vanish at τ = 0 and 1
    S = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
    for k in (1, 2, 3):
        assert S.deriv(k)(0.0) == 0.0 and abs(S.deriv(k)(1.0)) < 1e-12
    t = np.linspace(-0.5, 2.5, 3001)
    s, ds = join_blend(t, T)
    tau = np.clip(t / T, 0, 1)
    np.testing.assert_allclose(s, 1 - S(tau), rtol=0, atol=1e-14)
    np.testing.assert_allclose(ds, -S.deriv()(tau) / T * ((t > 0) & (t < T)), rtol=0, atol=1e-13)
    assert s[t <= 0].min() == 1.0 and s[t >= T].max() == 0.0 and np.all(ds[t >= T] == 0.0)
    # the peak of the join's acceleration: 7.51 |d| / T² (the module docstring's bound)
    assert np.max(np.abs(S.deriv(2)(np.linspace(0, 1, 100001)))) == pytest.approx(7.5132, abs=1e-4)


def test_the_joined_setpoint_starts_at_the_offset_and_is_the_base_after_the_join():
    pb = B.pose_batch("pose-circle", P0, t_final=0.5)
    base = lookup(pb.reference, 3.0, pb.dt)
    d = np.array([0.12, -0.05, 0.08])
    J = JoinedReference(base, d, 2.0)
    np.testing.assert_allclose(J(0.0).x[9:12], base(0.0).x[9:12] + d, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(J(0.0).x[6:9], base(0.0).x[6:9])        # ṡ(0) = 0
    np.testing.assert_array_equal(J(2.5).x, base(2.5).x)
    for t in (0.3, 0.9, 1.4):  # the inertial velocity is the base's plus d ṡ
        s, ds = join_blend(t, 2.0)
        R = rotation_matrix(base(t).x[3:6])
        np.testing.assert_allclose(R @ J(t).x[6:9], R @ base(t).x[6:9] + d * ds, rtol=0, atol=1e-15)
        np.testing.assert_allclose(J(t).x[9:12], base(t).x[9:12] + d * s, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(J(t).x[:6], base(t).x[:6])
        np.testing.assert_array_equal(J(t).u, base(t).u)


@pytest.mark.parametrize("fidelity,integral", [("quasi-static", ("xE", "yE", "zE")), ("full", ())])
def test_batch_join_equals_simulate_flying_each_vehicles_joined_reference(kernel, fidelity, integral):
    rng = np.random.default_rng(11 + len(integral))
    t_final = 0.4
    pb = B.pose_batch("pose-circle", P0, fidelity=fidelity, integral=integral, t_final=t_final)
    vehicles = perturbed(rng, 3)
    d = rng.uniform(-0.2, 0.2, (3, 3))
    x0 = np.tile(pb.x0, (3, 1))
    x0[:, 9:12] += d
    x0[1:, 3:5] += rng.uniform(-0.05, 0.05, (2, 2))
    res = pb.run(vehicles, x0=x0, reference=JoinedReference(pb.reference, d, 1.0), record_every=1)
    base = lookup(pb.reference, t_final, pb.dt)
    for i, p in enumerate(vehicles):
        tr = tq.simulate(p, pb.controller, x0=x0[i], t_final=t_final, dt=pb.dt, controller_dt=pb.controller_dt,
                         reference=JoinedReference(base, d[i], 1.0), actuators=pb.actuators, fidelity=fidelity)
        assert tr.status.value == res.status[i] == "completed"
        for f in ("x", "u", "u_cmd", "z", "reference"):
            close(getattr(res, f)[i], getattr(tr, f), f"vehicle {i} {f}")
        keep = np.arange(tr.t.size) % 2 == 0
        keep[-1] = True
        ep = np.linalg.norm(tr.x[keep, 9:12] - tr.reference[keep, 9:12], axis=1)
        np.testing.assert_allclose(res.rms_position_error[i], np.sqrt(np.mean(ep ** 2)), rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(res.final_position_error[i], np.linalg.norm(tr.x[-1, 9:12] - tr.reference[-1, 9:12]),
                                   rtol=1e-9, atol=1e-12)
    # joined, the start is on the reference: the error is a fraction of the unjoined flight's
    plain = pb.run(vehicles, x0=x0)
    print("joined RMS", res.rms_position_error, "plain", plain.rms_position_error)
    assert np.all(plain.rms_position_error > 3 * res.rms_position_error)


def test_numpy_backend_joins_as_the_compiled_loop(kernel):
    rng = np.random.default_rng(3)
    pb = B.pose_batch("pose-inspect", P0, integral=("xE", "yE", "zE"), t_final=0.6)
    d = rng.uniform(-0.2, 0.2, (2, 3))
    x0 = np.tile(pb.x0, (2, 1))
    x0[:, 9:12] += d
    kw = dict(x0=x0, reference=JoinedReference(pb.reference, d, 0.5), record_every=1)
    vehicles = perturbed(rng, 2)
    c, f = pb.run(vehicles, **kw), pb.run(vehicles, backend="numpy", **kw)
    assert f.backend == "numpy"
    for name in ("x", "u", "u_cmd", "z", "reference"):
        close(getattr(f, name).reshape(-1, getattr(f, name).shape[-1]),
              getattr(c, name).reshape(-1, getattr(c, name).shape[-1]), name)
    np.testing.assert_allclose(f.rms_position_error, c.rms_position_error, rtol=1e-12, atol=1e-15)


def test_bad_joins_are_one_line_errors(kernel):
    pb = B.pose_batch("pose-circle", P0, t_final=0.1)
    cases = [
        (lambda: JoinedReference(pb.reference, [0.1, 0.2], 1.0), "offset must have shape"),
        (lambda: JoinedReference(pb.reference, np.zeros((2, 3)), 0.0), "duration = 0.0"),
        (lambda: JoinedReference(pb.reference, [0.1, np.nan, 0.0], 1.0), "offset"),
        (lambda: JoinedReference(3.0, [0.0, 0.0, 0.0], 1.0), "base = float"),
        (lambda: JoinedReference(pb.reference, np.zeros((2, 3)), 1.0)(0.0), "batch reference"),
        (lambda: pb.run([P0] * 3, reference=JoinedReference(pb.reference, np.zeros((2, 3)), 1.0)),
         "2 join offsets for 3 vehicles"),
        (lambda: B.simulate_batch(P0, pb.controller, reference=JoinedReference(pb.reference, np.zeros(3), 1.0),
                                  faults=[RotorFailure(1, 0.05)], x0=pb.x0, t_final=0.1, dt=1e-3,
                                  controller_dt=2e-3),
         "cannot be flown with faults"),
    ]
    for call, match in cases:
        with pytest.raises(InputError, match=match) as e:
            call()
        assert "\n" not in str(e.value)


def test_a_setpoint_base_and_numpy_durations_are_accepted(kernel):
    sp = Setpoint(x=np.r_[np.zeros(9), 0.0, 0.0, 1.0], u=tq.hover(P0).u)
    J = JoinedReference(sp, [0.1, 0.0, -0.1], np.float32(1.5))
    assert J.duration == 1.5 and isinstance(J.duration, float)
    np.testing.assert_allclose(J(0.0).x[9:12], [0.1, 0.0, 0.9], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(J(2.0).x, sp.x)
    # flown from the offset start, the constant reference joined: the vehicle glides in to it
    x0 = sp.x.copy()
    x0[9:12] += [0.1, 0.0, -0.1]
    ctrl = tq.LQRController(tq.design_default(P0, tq.hover(P0), dt=2e-3), P0)
    res = B.simulate_batch(P0, ctrl, x0=x0, t_final=2.0, dt=1e-3, controller_dt=2e-3,
                           reference=JoinedReference(sp, [0.1, 0.0, -0.1], 1.5))
    assert res.completed.all() and res.final_position_error[0] < 0.02


def test_pose_batch_memo_takes_an_iterator_of_integrators_once(kernel):
    a = B.pose_batch("pose-circle", P0, integral=(c for c in ("xE", "yE", "zE")), t_final=0.1)
    assert len(a.controller.state_names) == 3
    b = B.pose_batch("pose-circle", P0, integral=("xE", "yE", "zE"), t_final=0.1)
    assert b is a
    assert B.pose_batch("pose-circle", P0, t_final=0.1).controller.state_names == ()


def test_a_join_refuses_a_scenario(kernel):
    from tiltquad.sim.scenarios import scenario

    pb = B.pose_batch("pose-circle", P0, t_final=0.1)
    with pytest.raises(InputError, match="scenario's metrics"):
        B.simulate_batch(P0, pb.controller, x0=pb.x0, t_final=0.1, dt=1e-3, controller_dt=2e-3,
                         reference=JoinedReference(pb.reference, np.zeros(3), 1.0),
                         scenario=scenario("hover-recovery", P0))

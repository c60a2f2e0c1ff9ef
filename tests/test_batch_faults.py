"""Faults and reconfiguration in simulate_batch (issue 12): the same flight as tq.simulate.

``tq.simulate(faults=...)`` applies a fault to the held saturated command at every controller
update from its step on; the batch does the same per vehicle (fault steps per actuator). With
``recovery`` each faulted vehicle flies what ``recovery_controller`` builds for its faults (the
nominal LQI, then the recovery LQI with the lost actuator forced, along the recovery reference),
switched at its own time. Compared with ``test_batch.assert_close`` (1e-12 of each quantity's
scale over the flight, vector-wise like test_batch_tracking).
"""

from __future__ import annotations

import numpy as np
import pytest

import tiltquad as tq
from test_batch import kernel, random_vehicles  # noqa: F401  (the fixture)
from test_batch_tracking import close
from tiltquad.errors import InputError
from tiltquad.sim import batch as B
from tiltquad.sim.faults import RotorFailure, ServoStuck, failure_scenario, recovery_controller
from tiltquad.sim.scenarios import make_controller

P0 = tq.VehicleParams.default()
SPEC, _ = failure_scenario("rotor-failure", P0)
LEVEL = SPEC.reference(0.0)
KW = dict(dt=1e-3, controller_dt=2e-3, ground=True)


def compare(res, i, tr, what):
    assert tr.status.value == res.status[i], what
    k = tr.n_samples
    for f in ("x", "u", "u_cmd"):
        close(getattr(res, f)[i, :k], getattr(tr, f), f"{what} {f}")
    if tr.z.shape[1] == res.z.shape[2]:
        close(res.z[i, :k], tr.z, f"{what} z")
    ref = res.reference[i] if res.reference.ndim == 3 else res.reference
    close(ref[:k], tr.reference, f"{what} reference")
    np.testing.assert_allclose(res.saturation_time[i], tr.saturation_time, rtol=0, atol=1e-15)


@pytest.mark.parametrize("actuators,fidelity", [("realistic", "quasi-static"), ("ideal", "quasi-static")])
def test_faults_without_reconfiguration_equal_simulate(kernel, actuators, fidelity):
    """Shared and per-vehicle faults (the nominal LQI keeps flying), random vehicles."""
    rng = np.random.default_rng(3)
    vehicles = random_vehicles(rng, 4)
    ctrl = make_controller("lqi", P0, dt=2e-3)
    x0 = np.tile(SPEC.x0, (4, 1))
    shared = [RotorFailure(2, 0.1), ServoStuck(3, 0.06)]
    per = B.vehicle_faults(["rotor", "servo", "rotor", "servo"], [1, 4, 3, 2], [0.1, 0.2, 0.04, 0.0])
    per[1] = per[1] + [RotorFailure(4, 0.3)]
    T = 0.5
    for faults in (shared, per):
        res = B.simulate_batch(vehicles, ctrl, x0=x0, t_final=T, reference=LEVEL, faults=faults, record_every=1,
                               actuators=actuators, fidelity=fidelity, **KW)
        for i, p in enumerate(vehicles):
            fl = faults if faults is shared else faults[i]
            tr = tq.simulate(p, ctrl, x0=x0[i], t_final=T, reference=LEVEL, faults=fl, actuators=actuators,
                             fidelity=fidelity, **KW)
            compare(res, i, tr, f"vehicle {i} {fl}")
        if faults is shared:  # rotor 2 stops at step 100 (at once, or decaying), servo 3 holds from step 60
            if actuators == "ideal":
                np.testing.assert_array_equal(res.u[:, 100:, 1], 0.0)
            else:
                assert np.all(np.abs(res.u[:, -1, 1]) < 0.5 * np.abs(res.u[:, 100, 1]))
            if fidelity == "quasi-static":
                np.testing.assert_array_equal(res.u[:, 60:, 6], res.u[:, 60:61, 6] + 0 * res.u[:, 60:, 6])


def test_recovery_equals_simulate_with_recovery_controller(kernel):
    """The issue's test: a rotor failure and a stuck servo, flown with reconfiguration by
    tq.simulate (recovery_controller) and by simulate_batch (faults + Recovery), per vehicle:
    failure times that differ (one reference table per case, read at offsets), a vehicle without
    fault, a perturbed vehicle."""
    rng = np.random.default_rng(12)
    pert = random_vehicles(rng, 1)[0]
    vehicles = [P0, P0, P0, pert, P0]
    faults = [[RotorFailure(1, 0.1)], [RotorFailure(1, 0.16)], [ServoStuck(2, 0.1)], [ServoStuck(2, 0.06)], None]
    nominal = make_controller("lqi", P0, dt=2e-3)
    T = 0.7
    snap = np.array([0.5, 0.6, 0.55, 0.45, 0.7])  # e.g. a time after each failure
    res = B.simulate_batch(vehicles, nominal, x0=SPEC.x0, t_final=T, faults=faults, recovery=B.Recovery(P0, LEVEL),
                           record_every=1, snapshot_time=snap, **KW)
    assert res.z_names == ("nominal.int_xE", "nominal.int_yE", "nominal.int_zE", "recovery.int_xE",
                           "recovery.int_yE", "recovery.int_zE")
    for i, (p, fl) in enumerate(zip(vehicles, faults)):
        if fl:
            ctrl, ref, _ = recovery_controller(P0, nominal, fl, position=SPEC.x0[9:12], dt=2e-3, level=LEVEL)
        else:
            ctrl, ref = nominal, LEVEL
        tr = tq.simulate(p, ctrl, x0=SPEC.x0, t_final=T, reference=ref, faults=fl, **KW)
        compare(res, i, tr, f"vehicle {i} {fl}")
        np.testing.assert_allclose(res.min_altitude[i], tr.x[:, 11].min(), rtol=1e-12)
        k = int(np.argmin(np.abs(tr.t - snap[i])))
        close(res.snapshot_state[i][None], tr.x[k][None], f"vehicle {i} snapshot")
        if fl:  # reconfigured: the lost actuator's command is forced from the switch on
            k = int(round((fl[0].time + 0.02) / 1e-3))
            j = fl[0].rotor - 1 + (4 if isinstance(fl[0], ServoStuck) else 0)
            assert np.all(res.u_cmd[i, k:, j] == tr.u_cmd[k:, j]) and res.u_cmd[i, k - 2, j] != res.u_cmd[i, k, j]
            if isinstance(fl[0], RotorFailure):
                assert np.ptp(res.reference[i, k:, 3:6]) > 1e-3  # the attitude reference moves
            else:  # frozen at its hover tilt, 0: the level hover stays the best one (by symmetry)
                assert np.abs(res.reference[i, k:, 3:6]).max() <= 1e-7
    np.testing.assert_array_equal(res.reference[4], np.broadcast_to(LEVEL.x, res.reference[4].shape))


def test_recovery_numpy_equals_c_and_a_vehicle_is_independent_of_the_batch(kernel):
    faults = B.vehicle_faults(["rotor", "servo", "rotor"], [3, 1, 3], [0.04, 0.02, 0.08])
    nominal = make_controller("lqi", P0, dt=2e-3)
    kw = dict(x0=SPEC.x0, t_final=0.2, recovery=B.Recovery(P0, LEVEL), record_every=1, snapshot_time=0.15, **KW)
    c = B.simulate_batch(P0, nominal, faults=faults, **kw)
    f = B.simulate_batch(P0, nominal, faults=faults, backend="numpy", **kw)
    for name in ("x", "u", "u_cmd", "z", "reference", "snapshot_state"):
        a, b = getattr(f, name), getattr(c, name)
        close(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]), name)
    np.testing.assert_allclose(f.min_altitude, c.min_altitude, rtol=1e-12)
    np.testing.assert_array_equal(c.snapshot_state, c.x[:, 150])
    one = B.simulate_batch(P0, nominal, faults=[faults[2]], **kw)
    for name in ("x", "u", "u_cmd", "z", "final_state"):
        np.testing.assert_array_equal(getattr(one, name)[0], getattr(c, name)[2], err_msg=name)


def test_fault_inputs_raise_one_line_errors(kernel):
    nominal = make_controller("lqi", P0, dt=2e-3)
    kw = dict(x0=np.tile(SPEC.x0, (2, 1)), t_final=0.05, **KW)
    cases = [
        (dict(faults=[[RotorFailure(1, 0.01)]] * 3), "inconsistent numbers of vehicles"),
        (dict(faults=[RotorFailure(1, 0.003)]), "multiple of the controller period"),
        (dict(faults=[RotorFailure(1, 0.05)]), r"0\.05 s: at or after the end of the flight \(t_final = 0\.05 s\)"),
        (dict(faults=["rotor 1"]), "must be None, a fault or a list"),
        (dict(faults=[RotorFailure(1, 0.01)], recovery=B.Recovery(P0, LEVEL), reference=tq.hover(P0)), "leave reference None"),
        (dict(faults=None, recovery="strict"), "recovery must be"),
        (dict(faults=[RotorFailure(1, 0.01)], fidelity="full"), "first-order tilt servo"),  # as tq.simulate
        (dict(snapshot_time=[0.01, np.nan]), "snapshot_time must be finite"),
        (dict(snapshot_time=[0.01, 0.02, 0.03]), "inconsistent numbers of vehicles"),
    ]
    for extra, match in cases:
        with pytest.raises(InputError, match=match) as e:
            B.simulate_batch(P0, nominal, **{**kw, **extra})
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="RelaxedHoverController"):
        B.Recovery(P0, LEVEL, hover_kind="relaxed")
    with pytest.raises(InputError, match="fault kind"):
        B.vehicle_faults("motor", 1, 0.0)


def test_a_vehicle_stopping_between_kept_samples_says_where_its_record_ends():
    """record_every = 10 and a ground contact at 0.093 s: the trajectory ends at the kept sample
    0.09 s and its message says so (it claimed its last sample at 0.093 s); the state at the stop
    is final_state, equal to tq.simulate's last sample."""
    from tiltquad.control.lqr import LQRController, design_default

    op = tq.hover(P0)
    ctrl = LQRController(design_default(P0, op, dt=2e-3), P0)
    x0 = np.zeros(12)
    x0[9], x0[11] = 0.1, 0.01
    kw = dict(x0=x0, t_final=1.0, dt=1e-3, controller_dt=2e-3, ground=True, faults=[RotorFailure(1, 0.0)])
    res = B.simulate_batch(P0, ctrl, record_every=10, **{**kw, "x0": x0[None]})
    tr = res.trajectory(0)
    ref = tq.simulate(P0, ctrl, **kw)
    assert ref.status.value == "ground" and res.last_time[0] == pytest.approx(ref.t[-1], abs=1e-12)
    assert tr.t[-1] == pytest.approx(0.09) and tr.t[-1] < res.last_time[0]
    assert f"recorded to t = {tr.t[-1]:.6g} s" in tr.message
    np.testing.assert_allclose(res.final_state[0], ref.x[-1], rtol=1e-9, atol=1e-12)

"""The allocators side by side (tiltquad.sim.allocation_compare): verdict rules and, under the
full model (issue 13), issue 14's target on pitch-step against exact + clip."""

from __future__ import annotations

import json

import numpy as np

import pytest

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.params import VehicleParams
from tiltquad.sim import allocation_compare as C

P = VehicleParams.default()


def _row(att, allocator="wls", fidelity="quasi-static", actuators="realistic", scenario="pitch-step"):
    return {"scenario": scenario, "fidelity": fidelity, "allocator": allocator, "actuators": actuators,
            "peak_att_deg": att}


@pytest.mark.parametrize("wls, other, floor, verdict", [
    (7.0, 10.0, 1.0, "met"), (7.01, 10.0, 1.0, "missed"), (9.0, 10.0, 7.5, "impossible"),
    (0.05, 0.09, 0.0, "tie"), (0.05, 0.2, 0.0, "met")])
def test_verdicts(wls, other, floor, verdict):
    rows = [_row(floor, "exact", actuators="ideal"), _row(wls), _row(other, "exact"),
            _row(other, "sequential-desaturation")]
    (t,) = C._targets(rows)
    assert t["verdict_vs_exact"] == verdict == t["verdict_vs_sequential-desaturation"]
    assert t["reduction_vs_exact"] == pytest.approx(1.0 - wls / other, rel=1e-15)
    assert t["possible_vs_exact"] == pytest.approx(1.0 - floor / other, rel=1e-15)


def test_bad_choices_are_one_line_errors():
    for kw in ({"scenarios": ("hover",)}, {"allocators": ("magic",)}, {"fidelities": ()}, {"scenarios": None},
               {"scenarios": 5}, {"scenarios": "dash"}, {"allocators": (["wls"],)}):
        with pytest.raises(InputError, match="must be a non-empty list of") as e:
            C.compare_allocators(P, **kw)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="quasi-static"):
        C.fly_allocation("dash", "exact", P, fidelity="full", actuators="ideal")


def test_pitch_step_full_model_wls_beats_exact_by_30_percent(tmp_path):
    """fidelity='full' (second-order servo, tilt accelerations in the moment balance): wls keeps
    the peak attitude error >= 30 % below exact + clip, every command within the limits."""
    doc = C.compare_allocators(P, scenarios=("pitch-step",), allocators=("exact", "wls"), fidelities=("full",),
                               floor=False)
    rows = {r["allocator"]: r for r in doc["rows"]}
    assert rows["wls"]["status"] == rows["exact"]["status"] == "completed"
    assert rows["wls"]["peak_att_deg"] <= 0.7 * rows["exact"]["peak_att_deg"], rows
    assert rows["wls"]["commands_within_limits"] and rows["wls"]["clipped_frac"] == 0.0
    (t,) = doc["targets"]
    assert t["verdict_vs_exact"] == "met"
    path = C.write_comparison(doc, tmp_path)
    assert json.loads(path.read_text(encoding="utf-8")) == json.loads(json.dumps(doc))


def test_wls_at_hover_under_the_full_model_settles():
    """With second-order planning actuators the controller commands the allocated rotor speeds
    (no motor-lag inversion, controller module docstring): from a 0.57° roll offset the tilts
    settle (1.1° at 0.1 s, 0.05° at 1 s, measured). Inverting the motor lag there grew the tilt
    commands to a ±50° limit cycle by 1 s: the spin-up reaction torque the full model adds."""
    from tiltquad.actuators import Actuators
    from tiltquad.control.allocation import AllocationController

    act = Actuators.realistic(P, servo="second-order")
    x0 = np.array(tq.hover(P).x)
    x0[3] += 0.01
    tr = tq.simulate(P, AllocationController(P, allocator="wls", actuators=act), x0=x0, t_final=1.0, dt=1e-3,
                     controller_dt=2e-3, actuators=act, fidelity="full")
    a = np.degrees(np.abs(np.asarray(tr.u)[:, 4:]).max(axis=1))
    late = a[tr.t >= 0.8]
    assert tr.status.value == "completed" and late.max() < 0.15 and late.max() < 0.2 * a[tr.t <= 0.1].max(), late.max()
    assert np.degrees(np.abs(tr.x[:, 3:5]).max()) < 0.6


def test_the_full_dash_error_is_the_tilt_gyroscopic_reaction():
    """Why no allocator keeps the dash level under fidelity='full' (16-20° peak, against 0.00-0.34°
    quasi-static): the rotors' angular momentum turned with the tilts, ``-J_M Ω α̇ ∂n/∂α`` (the
    controller compensates ``-ω × h`` but not ``ḣ``). With J_M = 0 (and J_M,t = 0) the same flights
    stay within 0.5° (measured 0.50° exact, 0.28° wls); with J_M,t alone at 0 nothing changes."""
    rows = {a: C.fly_allocation("dash", a, P, fidelity="full") for a in ("exact", "wls")}
    still = {a: C.fly_allocation("dash", a, P.replace(JM=0.0, JM_t=0.0), fidelity="full") for a in ("exact", "wls")}
    for a in rows:
        assert rows[a]["peak_att_deg"] > 10.0 and still[a]["peak_att_deg"] < 0.6, (a, rows[a], still[a])


def test_reaction_compensation_estimates_the_actuators_exactly_and_levels_the_dash():
    """reaction_compensation=True: the controller's estimate of Ω, α (integrated under its own
    saturated commands) is the simulator's actual input, bitwise, at every controller update;
    adding the tilt part of ḣ to the allocated moment cuts the full-model dash's peak attitude error
    by more than half (measured 20.05 -> 7.30° exact, 16.59 -> 5.80° wls)."""
    from tiltquad.actuators import Actuators
    from tiltquad.control.allocation import AllocationController
    from tiltquad.sim.scenarios import allocation_scenario

    act = Actuators.realistic(P, servo="second-order")
    spec = allocation_scenario("dash", P)
    peaks = {}
    for a in ("exact", "wls"):
        for comp in (False, True):
            ctrl = AllocationController(P, allocator=a, actuators=act, reaction_compensation=comp)
            tr = tq.simulate(P, ctrl, x0=spec.x0, t_final=spec.t_final, dt=1e-3, reference=spec.reference,
                             actuators=act, controller_dt=2e-3, fidelity="full")
            assert tr.status.value == "completed"
            peaks[a, comp] = C._attitude_error_deg(tr).max()
            if comp:
                k = np.arange(0, tr.t.size, 2)
                np.testing.assert_array_equal(np.asarray(tr.z)[k, -12:-4], np.asarray(tr.u)[k])
                assert ctrl.state_names[-1] == "alpha_dot4_est"
    for a in ("exact", "wls"):
        assert peaks[a, True] < 0.5 * peaks[a, False], peaks


def test_reaction_compensation_needs_second_order_servos_and_is_python_only():
    from tiltquad.actuators import Actuators
    from tiltquad.control.allocation import AllocationController

    for bad, match in ((dict(), "second-order planning servos"), (dict(actuators="ideal"), "second-order"),
                       (dict(reaction_compensation=1), "must be True, False")):
        kw = {"reaction_compensation": True, **bad}
        with pytest.raises(InputError, match=match) as e:
            AllocationController(P, allocator="wls", **kw)
        assert "\n" not in str(e.value)
    act = Actuators.realistic(P, servo="second-order")
    ctrl = AllocationController(P, allocator="wls", actuators=act, reaction_compensation=True)
    with pytest.raises(InputError, match="reaction_compensation=True: not in the compiled step"):
        tq.simulate_batch(P, ctrl, x0=tq.hover(P).x, t_final=0.01, dt=1e-3, controller_dt=2e-3, actuators=act,
                          fidelity="full")


def test_the_square_under_the_full_model_stays_level_with_the_default_allocation_controller():
    """run_scenario('square', controller='allocation', fidelity='full') builds the allocation controller
    for the model it flies (second-order servos, reaction compensation on): max |φ|, |θ| 0.51°, 0.52°
    (measured; the scenario's target < 1°), where the uncompensated controller reaches 4.0°."""
    from tiltquad.sim.scenarios import make_controller, run_scenario

    r = run_scenario("square", P, controller="allocation", fidelity="full")
    m = r.metrics
    assert r.controller_object.reaction_compensation and m["status"] == "completed"
    assert max(m["max_abs_phi_deg"], m["max_abs_theta_deg"]) < 1.0 and m["final_position_error_m"] < 0.02, m
    off = run_scenario("square", P, controller="allocation", fidelity="full", reaction_compensation=False).metrics
    assert max(off["max_abs_phi_deg"], off["max_abs_theta_deg"]) > 3.0, off
    assert not make_controller("allocation", P).reaction_compensation  # quasi-static: nothing to compensate
    for kw, match in ((dict(reaction_compensation=True), "is for fidelity 'full'"),
                      (dict(reaction_compensation="yes", fidelity="full"), "must be True, False or None")):
        with pytest.raises(InputError, match=match) as e:
            make_controller("allocation", P, **kw)
        assert "\n" not in str(e.value)


def test_planned_tilt_reaction_levels_the_full_dash_further():
    """reaction_compensation='planned': wls plans the reaction torque of its own tilt step
    (allocate(..., tilt_reaction=True)) instead of adding the current one to the moment; on the
    full-model dash the peak attitude error falls from 5.80° ("rate") to 5.14° (measured), every
    command within the limits (the second-order servo itself, driven at its rate limit more
    often, overshoots alpha_max by 2.0 mrad: the plan is first order, the servo model has no end
    stop), and the controller keeps no second-order estimate."""
    from tiltquad.actuators import Actuators
    from tiltquad.control.allocation import AllocationController

    rate = C.fly_allocation("dash", "wls", P, fidelity="full", reaction_compensation=True)
    planned = C.fly_allocation("dash", "wls", P, fidelity="full", reaction_compensation="planned")
    assert planned["reaction_compensation"] == "planned" and rate["reaction_compensation"] is True
    assert planned["status"] == "completed" and planned["commands_within_limits"]
    assert planned["tilt_overshoot_mrad"] < 2.5, planned
    assert planned["peak_att_deg"] < 0.92 * rate["peak_att_deg"], (planned, rate)
    act = Actuators.realistic(P, servo="second-order")
    ctrl = AllocationController(P, allocator="wls", actuators=act, reaction_compensation="planned")
    assert ctrl.reaction_compensation and ctrl.reaction_mode == "planned" and len(ctrl.state_names) == 8
    assert "reaction_compensation='planned'" in repr(ctrl)
    for kw, match in ((dict(allocator="exact"), "needs allocator 'wls'"), (dict(backend="c"), "backend 'python'"),
                      (dict(reaction_compensation="later"), "'rate' or 'planned'")):
        kw = {"allocator": "wls", "actuators": act, "reaction_compensation": "planned", **kw}
        with pytest.raises(InputError, match=match) as e:
            AllocationController(P, **kw)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="reaction_compensation='planned': not in the compiled step"):
        tq.simulate_batch(P, ctrl, x0=tq.hover(P).x, t_final=0.01, dt=1e-3, controller_dt=2e-3, actuators=act,
                          fidelity="full")
    for kw, match in ((dict(reaction_compensation="later"), "True, False, 'rate' or 'planned'"),
                      (dict(reaction_compensation=np.array([1, 2])), "True, False, 'rate' or 'planned'"),
                      (dict(priority="bogus"), "allocation priority")):
        for fly in (lambda: C.fly_allocation("dash", "exact", P, **kw), lambda: C.compare_allocators(P, **kw)):
            with pytest.raises(InputError, match=match) as e:  # before anything flies
                fly()
            assert "\n" not in str(e.value)
    assert C._options(np.True_, "strict") == (True, "strict") and C._options("rate", "weighted") == (True, "weighted")

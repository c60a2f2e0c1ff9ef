"""Monte Carlo of a rotor failure (issue 12) and of a pose flight (issue 15): reproducible draws, the
recovery measures against a closed-form flight, the batch engine against one tq.simulate per
sample, the rates and their Wilson intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.montecarlo import special as sp
from tiltquad.montecarlo import wilson_interval

pytest.importorskip("tiltquad.sim.batch")
P = tq.VehicleParams.default()
SHORT = dict(fault_window=(0.3, 0.5), after=1.0, seed=4)


def test_fault_draws_are_per_sample_and_on_the_grid():
    r10, t10 = sp._fault_draws(3, 10, (1, 2, 3, 4), (0.5, 1.5))
    r4, t4 = sp._fault_draws(3, 4, (1, 2, 3, 4), (0.5, 1.5))
    np.testing.assert_array_equal(r10[:4], r4)
    np.testing.assert_array_equal(t10[:4], t4)
    assert set(r10) <= {1, 2, 3, 4} and np.all((t10 >= 0.5) & (t10 <= 1.5))
    np.testing.assert_allclose(t10 / sp.RECORD_DT, np.round(t10 / sp.RECORD_DT), atol=1e-9)
    r, _ = sp._fault_draws(3, 4000, (2, 4), (0.5, 1.5))
    assert set(r) == {2, 4} and abs(np.mean(r == 2) - 0.5) < 0.05
    assert not np.array_equal(sp._fault_draws(4, 10, (1, 2, 3, 4), (0.5, 1.5))[1], t10)


def test_measures_of_a_closed_form_flight():
    """Falling 0.1 m/s from 3 m, drifting 0.05 m/s in x, rolled 1 deg more than the post-failure
    hover, failure at 1 s, evaluated at 2 s: the numbers in closed form."""
    t = np.arange(0, 301) * 0.01
    x = np.zeros((len(t), 12))
    x[:, 9], x[:, 11] = 0.05 * t, 3.0 - 0.1 * t
    x[:, 3] = math.radians(-5.0)
    hover = np.radians([-6.0, 0.0])
    m = sp._measure(t, x, "completed", math.nan, 1.0, 1.0, np.array([0.0, 0.0, 3.0]), hover)
    assert m["evaluated_at_s"] == pytest.approx(2.0, abs=1e-12)
    assert m["altitude_loss_m"] == pytest.approx(0.2, rel=1e-12)
    assert m["position_error_m"] == pytest.approx(math.hypot(0.1, 0.2), rel=1e-12)
    assert m["attitude_error_deg"] == pytest.approx(1.0, rel=1e-12)
    assert m["survived"] and m["recovered"] and not m["ground_contact"]
    # ground contact before the evaluation time: neither survived nor recovered
    m = sp._measure(t[:151], x[:151], "ground", 1.5, 1.0, 1.0, np.array([0.0, 0.0, 3.0]), hover)
    assert m["ground_contact"] and not m["survived"] and not m["recovered"] and m["evaluated_at_s"] == 1.5
    # 3 deg off the hover attitude: survived, not recovered
    x[:, 3] = math.radians(-3.0)
    m = sp._measure(t, x, "completed", math.nan, 1.0, 1.0, np.array([0.0, 0.0, 3.0]), hover)
    assert m["survived"] and not m["recovered"] and m["attitude_error_deg"] == pytest.approx(3.0, rel=1e-12)


def test_failure_batch_engine_equals_a_simulate_per_sample():
    """The compiled batch (faults + strict recovery) against one tq.simulate per sample, each
    measure; the summary's rates are the columns' and carry Wilson's interval."""
    batch = sp.failure_campaign(4, engine="batch", hover_kind="strict", **SHORT)
    loop = sp.failure_campaign(4, engine="loop", hover_kind="strict", **SHORT)
    np.testing.assert_array_equal(batch.columns["rotor"], loop.columns["rotor"])
    np.testing.assert_array_equal(batch.columns["status"], loop.columns["status"])
    for k in ("altitude_loss_m", "position_error_m", "attitude_error_deg", "evaluated_at_s"):
        np.testing.assert_allclose(batch.columns[k], loop.columns[k], rtol=1e-9, atol=1e-9, err_msg=k)
    for k in ("survived", "recovered", "ground_contact"):
        np.testing.assert_array_equal(batch.columns[k], loop.columns[k])
    s = batch.summary
    k = int(np.count_nonzero(batch.columns["recovered"]))
    assert s["k"] == k and s["n"] == 4 and s["wilson_95"] == list(wilson_interval(k, 4))
    for r, v in s["per_rotor"].items():
        sel = batch.columns["rotor"] == int(r)
        assert v["survived"]["k"] == int(np.count_nonzero(batch.columns["survived"][sel])) and v["survived"]["n"] == sel.sum()
    assert "rotor-failure" in repr(batch) and len(repr(batch)) < 400


def test_failure_loop_engine_in_worker_processes_equals_one_process():
    """The relaxed-hover campaign (the default: loop engine) flown in 2 spawned processes gives the
    same columns, bit for bit, as in this process."""
    one = sp.failure_campaign(2, **SHORT)
    two = sp.failure_campaign(2, workers=2, **SHORT)
    assert one.summary["engine"] == "loop" and one.summary["hover_kind"] == "relaxed"
    assert one.columns.keys() == two.columns.keys()
    for k in one.columns:
        np.testing.assert_array_equal(one.columns[k], two.columns[k], err_msg=k)
    c = one.columns            # the lean a hover needs against each sample's wind, closed form
    lean = np.degrees(np.arctan(0.5 * (c["param_kdx"] + c["param_kdy"]) * np.hypot(c["wind_x"], c["wind_y"])
                                / (c["param_m"] * tq.VehicleParams.default().g)))
    np.testing.assert_allclose(c["lean_for_wind_deg"], lean, rtol=1e-12)
    assert np.all(lean > 0.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(engine="gpu"), r"engine = 'gpu'"),
    (dict(workers=0), r"workers"),
    (dict(engine="batch", hover_kind="relaxed"), r"'relaxed' \(engine 'loop'\)"),
    (dict(rotors=(5,)), r"rotor"),
    (dict(fault_window=(1.0, 0.5)), r"fault_window"),
    (dict(params="default"), r"params must be a VehicleParams"),
])
def test_failure_campaign_bad_input_one_line(kwargs, match):
    with pytest.raises(tq.InputError, match=match) as e:
        sp.failure_campaign(2, **kwargs)
    assert "\n" not in str(e.value)


class FakePose:
    """A stand-in for pose_batch's PoseBatch: RMS error = |m / m_nominal - 1| (so success is a closed
    form of the sampled mass), 100 steps a vehicle, 0.5 s a call."""

    x0 = np.zeros(12)
    calls: list = []
    refs: list = []
    t_final, controller_dt, dt = 6.3, 0.1, 0.1
    reference = staticmethod(lambda t: None)
    from tiltquad.reference.scenarios import pose_circle
    trajectory = pose_circle()[0]

    def run(self, params, x0=None, wind=None, reference=None, **kw):
        from types import SimpleNamespace

        FakePose.refs.append(reference)
        ps = [params] if isinstance(params, tq.VehicleParams) else list(params)
        FakePose.calls.append((len(ps), None if x0 is None else np.array(x0), None if wind is None else np.array(wind)))
        m = np.array([p.m for p in ps])
        return SimpleNamespace(status=np.array(["completed"] * (len(ps) - 1) + ["ground"]),
                               rms_position_error=np.abs(m / P.m - 1.0), final_position_error=np.zeros(len(ps)),
                               vehicle_steps=100 * len(ps), wall_seconds=0.5)


def test_pose_campaign_bookkeeping(monkeypatch):
    """Success = completed and RMS <= tol on every sample, the chunks' samples are the campaign's
    (offsets added to the start, the sampled wind), steps/s over the campaign's calls only."""
    monkeypatch.setattr("tiltquad.sim.batch.pose.pose_batch", lambda *a, **k: FakePose())
    FakePose.calls, FakePose.refs = [], []
    c = sp.pose_campaign(10, seed=2, tol=0.03, chunk_size=4, join=0.0)
    s = sp.draw_samples(sp.Uncertainty.preset(), P, np.zeros(12), seed=2, start=0, stop=10)
    rms = np.abs(np.array([p.m for p in s.params]) / P.m - 1.0)
    last = np.zeros(10, dtype=bool)
    last[[3, 7, 9]] = True  # the fake's last vehicle of each chunk hit the ground
    np.testing.assert_array_equal(c.columns["success"], (rms <= 0.03) & ~last)
    assert [n for n, _, _ in FakePose.calls] == [1, 4, 4, 2]  # the nominal warm-up, then the chunks
    np.testing.assert_array_equal(FakePose.calls[2][1], s.dx0[4:8])
    np.testing.assert_array_equal(FakePose.calls[3][2], s.wind[8:10])
    assert c.summary["k"] == int(c.columns["success"].sum()) and c.summary["rms_position_error_m"]["max"] == rms.max()
    assert c.summary["timing"]["vehicle_steps_per_s"] == pytest.approx(1000 / 1.5)
    floor = sp.pose_rms_floor(s.dx0[:, 9:12], s.params, s.wind, duration=6.3, max_reference_speed=1.0,
                              max_reference_acceleration=1.0)  # the circle: 1 m/s, 1 m/s² everywhere
    np.testing.assert_allclose(c.columns["rms_floor_m"], floor, rtol=1e-9)
    assert c.summary["success_ceiling"]["k"] == int(np.sum(floor <= 0.03)) and c.summary["success_ceiling"]["n"] == 10
    assert c.summary["join_s"] == 0.0 and all(r is None or r is FakePose.reference for r in FakePose.refs)
    # the default: each chunk's flights joined from their own starts (the floor no longer applies)
    FakePose.calls, FakePose.refs = [], []
    j = sp.pose_campaign(10, seed=2, tol=0.03, chunk_size=4)
    assert j.summary["join_s"] == sp.POSE_JOIN_S == 2.0 and j.summary["success_ceiling"] is None
    joins = [r for r in FakePose.refs if isinstance(r, tq.reference.JoinedReference)]
    assert len(joins) == 3 and all(r.base is FakePose.reference and r.duration == 2.0 for r in joins)
    np.testing.assert_array_equal(joins[1].offset, s.dx0[4:8, 9:12])
    np.testing.assert_array_equal(j.columns["success"], c.columns["success"])  # the fake ignores the reference


def test_cli_rotor_failure(capsys):
    from helpers import run_cli

    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "3", "--seed", "4", "--format", "json")
    assert code == 0, err
    doc = __import__("json").loads(out)
    ref = sp.failure_campaign(3, seed=4)
    assert doc["k"] == ref.summary["k"] and doc["survived"] == ref.summary["survived"] and doc["n"] == 3
    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "3", "--seed", "4", "--require", "1")
    assert code == (0 if ref.summary["rate"] == 1.0 else 1) and f"{ref.summary['k']} of 3 recovered" in out
    # --engine batch alone flies the strict hover, its only one (it was refused: the CLI defaulted
    # --hover-kind to relaxed); asking for both is refused in one line
    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "2", "--engine", "batch",
                             "--format", "json")
    doc = __import__("json").loads(out)
    assert code in (0, 1) and doc["engine"] == "batch" and doc["hover_kind"] == "strict", err
    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "2", "--engine", "batch",
                             "--hover-kind", "relaxed")
    assert code == 2 and "'relaxed' (engine 'loop')" in err and err.count("\n") == 1, err
    assert ref.summary["engine"] == "loop" and ref.summary["hover_kind"] == "relaxed"   # the defaults


def test_cli_takes_an_uncertainty_file(capsys, tmp_path):
    from helpers import run_cli

    f = tmp_path / "u.toml"
    f.write_text('[params]\nm = { dist = "uniform", rel = 0.05 }\n')
    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "2", "--seed", "1",
                             "--uncertainty", str(f), "--format", "json")
    assert code == 0, err
    ref = sp.failure_campaign(2, seed=1, uncertainty=sp.Uncertainty.from_dict({"params": {"m": {"dist": "uniform", "rel": 0.05}}}))
    assert __import__("json").loads(out)["k"] == ref.summary["k"]
    assert set(c for c in ref.columns if c.startswith(("param_", "dx0_", "wind_"))) == {"param_m"}
    f.write_text('[params]\nm = { dist = "uniform", rel = "x" }\n')
    code, out, err = run_cli(capsys, "montecarlo-special", "rotor-failure", "--n", "2", "--uncertainty", str(f))
    assert code == 2 and err.count("\n") == 1 and "u.toml" in err, err


def test_cli_pose_campaign_join(capsys, monkeypatch):
    """--join reaches pose_campaign (default POSE_JOIN_S), and the output says how the flights were commanded."""
    from helpers import run_cli
    from tiltquad.cli import cli

    monkeypatch.setattr("tiltquad.sim.batch.pose.pose_batch", lambda *a, **k: FakePose())
    (opt,) = [o for o in cli.commands["montecarlo-special"].params if o.name == "join"]
    assert opt.default == sp.POSE_JOIN_S
    FakePose.refs = []
    code, out, err = run_cli(capsys, "montecarlo-special", "pose-circle", "--n", "5", "--join", "1.5")
    assert code == 0 and "joined from each start over 1.5 s" in out
    assert [r.duration for r in FakePose.refs if r is not None and r is not FakePose.reference] == [1.5]
    code, out, err = run_cli(capsys, "montecarlo-special", "pose-circle", "--n", "5", "--join", "0")
    assert code == 0 and "commanded from t = 0 (no join)" in out and "at most" in out
    code, out, err = run_cli(capsys, "montecarlo-special", "pose-circle", "--n", "5", "--join", "-1")
    assert code == 2 and "--join" in err and "Traceback" not in err

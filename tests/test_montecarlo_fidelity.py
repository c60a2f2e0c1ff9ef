"""Monte Carlo under the "full" fidelity (issue 13): the campaign's rows are simulate_batch(fidelity=
"full") of each sampled vehicle, the loop engine (tq.simulate) agrees, and the fidelity is part of
the run (a resume with the other one is refused in one line; the command line says the same)."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

import tiltquad as tq
from helpers import run_cli
from tiltquad.montecarlo import METRIC_NAMES, MonteCarloError

mc = importlib.import_module("tiltquad.montecarlo")
batch = pytest.importorskip("tiltquad.sim.batch")

P = tq.VehicleParams.default()
KW = dict(uncertainty=None, seed=3, t_final=0.3, plots=False, controller="lqi")
N = 4


@pytest.fixture(scope="module")
def full_campaign():
    return mc.montecarlo("hover-recovery", n=N, chunk_size=N, engine="batch", fidelity="full", **KW)


def test_campaign_rows_are_simulate_batch_full_per_vehicle(full_campaign):
    """Each sampled vehicle flown alone by simulate_batch(fidelity="full") gives its row bitwise;
    the quasi-static campaign of the same samples differs (the fidelity reaches the flights)."""
    res = full_campaign
    assert res.run["fidelity"] == "full" and res.summary["run"]["fidelity"] == "full"
    spec = tq.sim.scenarios.scenario("hover-recovery", P)
    ctrl = tq.sim.scenarios.make_controller("lqi", P, dt=2e-3)
    s = mc.draw_samples(mc.Uncertainty.preset(), P, spec.x0, seed=3, start=0, stop=N)
    for i in range(N):
        one = batch.simulate_batch([s.params[i]], ctrl, x0=spec.x0[None, :] + s.dx0[i:i + 1], t_final=0.3, dt=1e-3,
                                   controller_dt=2e-3, reference=spec.reference, wind=s.wind[i:i + 1],
                                   actuators="realistic", scenario=spec, fidelity="full")
        m = one.metrics(spec)
        assert str(m["status"][0]) == res.column("status")[i]
        for k in METRIC_NAMES:
            v = np.nan if m[k][0] is None else float(m[k][0])
            assert np.array_equal(v, res.column(k)[i], equal_nan=True), (i, k)
    qs = mc.montecarlo("hover-recovery", n=N, chunk_size=N, engine="batch", **KW)
    assert qs.run["fidelity"] == "quasi-static"
    assert np.abs(qs.column("peak_position_error_m") - res.column("peak_position_error_m")).max() > 1e-9


def test_loop_engine_under_full_agrees_with_the_batch(full_campaign):
    """tq.simulate(fidelity="full") per sample (the scalar twin) against the compiled batch."""
    loop = mc.montecarlo("hover-recovery", n=2, chunk_size=2, engine="loop", fidelity="full", **KW)
    for k in METRIC_NAMES:
        np.testing.assert_allclose(loop.column(k), full_campaign.column(k)[:2], rtol=1e-9, atol=1e-12, err_msg=k)


def test_fidelity_is_part_of_the_run(tmp_path):
    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=2, out_dir=out, fidelity="full", **KW)
    assert json.loads((out / "manifest.json").read_text())["run"]["fidelity"] == "full"
    with pytest.raises(MonteCarloError, match=r"belongs to another run \(fidelity: manifest full, this run quasi-static\)") as e:
        mc.montecarlo("hover-recovery", n=2, out_dir=out, resume=True, **KW)
    assert "\n" not in str(e.value)
    again = mc.montecarlo("hover-recovery", n=2, out_dir=out, resume=True, fidelity="full", **KW)
    assert again.chunks_reused == 1 and again.chunks_computed == 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(fidelity="exact"), r"unknown fidelity 'exact'"),
    (dict(fidelity="full", actuators="ideal"), r"fidelity 'full' needs actuators 'realistic'.*got actuators 'ideal'"),
])
def test_bad_fidelity_one_line(kwargs, match):
    with pytest.raises(tq.InputError, match=match) as e:
        mc.montecarlo("hover-recovery", n=2, **{**KW, **kwargs})
    assert "\n" not in str(e.value)


def test_cli_fidelity_and_resume_refusal(capsys, tmp_path):
    base = ["montecarlo", "hover-recovery", "--n", "2", "--t-final", "0.1", "--no-plots", "-o", str(tmp_path / "a")]
    code, out, err = run_cli(capsys, *base, "--fidelity", "full", "--format", "json")
    assert code == 0, err
    assert json.loads(out)["summary"]["run"]["fidelity"] == "full"
    code, out, err = run_cli(capsys, *base, "--resume")
    assert code == 2 and "fidelity: manifest full, this run quasi-static" in err and err.count("\n") == 1, err

"""Monte Carlo defaults that do not mislead (issue 11, item 1): the default campaign of every
scenario succeeds, the API and the command line share their defaults, a controller without
integral action under a steady wind warns why it fails, the inputs are ranked by what drives the
error, and the percentile table says how many values are finite."""

from __future__ import annotations

import importlib
import inspect
import json
import re

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.cli import montecarlo_command
from helpers import run_cli
from tiltquad.montecarlo import NoIntegralActionWarning, steady_error_warning

mc = importlib.import_module("tiltquad.montecarlo")  # the module, not the function tq.montecarlo

SCENARIOS = [s.value for s in tq.sim.scenarios.Scenario]
# a steady wind and vehicle errors that leave no steady error (inertia, drag, initial offsets)
WIND_ONLY = {"params": {"Jxx": {"dist": "uniform", "rel": 0.1}, "kdx": {"dist": "uniform", "rel": 0.2}},
             "initial": {"xE": {"dist": "uniform", "half_width": 0.2}, "phi_deg": {"dist": "uniform", "half_width": 5.0}},
             "wind": {"disc": {"radius": 2.0}}}




@pytest.mark.parametrize("scenario", SCENARIOS)
def test_default_campaign_of_every_scenario_succeeds(scenario):
    """Default controller (lqi) and uncertainty (uncertainty-default, steady wind up to 2 m/s):
    every scenario at >= 95 % (measured: 100 % of 500 flights on each), and no warning (the
    test settings turn a warning into an error)."""
    res = mc.montecarlo(scenario, n=24, seed=1, plots=False)
    assert res.run["controller"] == "lqi"
    assert res.run["uncertainty"] == mc.Uncertainty.preset().to_dict()
    assert res.summary["warnings"] == []
    assert set(res.column("status")) == {"completed"}
    assert res.success_rate >= 0.95, mc.render_summary(res.summary)


def test_api_and_cli_share_their_defaults(capsys, tmp_path):
    sig = inspect.signature(mc.montecarlo).parameters
    assert sig["uncertainty"].default is None and sig["controller"].default == "lqi"
    opts = {p.name: p for p in montecarlo_command.params}
    assert opts["controller"].default == "lqi" and opts["uncertainty_file"].default is None
    # the call of the issue, literally
    res = tq.montecarlo("gust", n=10)
    assert res.n == 10 and res.success_rate == 1.0 and res.run["controller"] == "lqi"
    # the command line without --controller and --uncertainty flies the same flights
    code, out, err = run_cli(capsys, "montecarlo", "gust", "--n", "10", "--no-plots", "-o", str(tmp_path / "cli"),
                             "--format", "json")
    assert code == 0, err
    doc = json.loads(out)["summary"]
    assert doc["run"] == json.loads(json.dumps(res.summary["run"]))
    cli_err = [w["final_position_error_m"] for w in doc["worst"]]
    assert cli_err == [w["final_position_error_m"] for w in res.summary["worst"]]


def test_lqr_under_the_default_wind_warns_why_it_fails():
    with pytest.warns(NoIntegralActionWarning) as record:
        res = mc.montecarlo("gust", n=16, seed=1, controller="lqr", plots=False)
    assert len(record) == 1
    text = str(record[0].message)
    assert "\n" not in text and text == res.summary["warnings"][0] and len(res.summary["warnings"]) == 1
    assert text.startswith("controller 'lqr' has no integral action, but the uncertainty has a steady wind "
                           "(wind.disc) and a thrust/weight error (params.m, params.kp)")
    assert "controller 'lqi' (the default) is designed for it" in text
    assert res.success_rate == 0.0  # what the warning announces (0.4 % of 500 flights with seed 0)


def test_cli_prints_the_warning_as_one_line(capsys, tmp_path):
    """The command line shows it as one `tiltquad: warning: ...` line on stderr (the test
    settings make warnings errors: here it is let through to the CLI's display), and keeps it in
    the text summary and in summary.json."""
    import warnings

    text = steady_error_warning("lqr", mc.Uncertainty.preset())
    out_dir = tmp_path / "lqr"
    with warnings.catch_warnings():
        warnings.simplefilter("always", NoIntegralActionWarning)
        code, out, err = run_cli(capsys, "montecarlo", "hover-recovery", "--n", "2", "--t-final", "0.2",
                                 "--controller", "lqr", "--no-plots", "-o", str(out_dir))
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("tiltquad: warning:")]
    assert lines == [f"tiltquad: warning: {text}"]
    assert f"\nwarning: {text}\n" in out
    assert json.loads((out_dir / "summary.json").read_text())["warnings"] == [text]


def test_when_the_warning_applies():
    preset = mc.Uncertainty.preset()
    assert steady_error_warning("lqi", preset) is None
    assert "controller 'allocation' has no integral action" in steady_error_warning("allocation", preset)
    mass = mc.Uncertainty.from_dict({"params": {"m": {"dist": "uniform", "rel": 0.05}, "Jxx": {"dist": "uniform", "rel": 0.1}}})
    assert "a thrust/weight error (params.m):" in steady_error_warning("lqr", mass)
    assert "wind" not in steady_error_warning("lqr", mass)
    wind_z = mc.Uncertainty.from_dict({"wind": {"z": {"dist": "uniform", "half_width": 0.5}}})
    assert "a steady wind (wind.z):" in steady_error_warning("lqr", wind_z)
    # inertia, drag and initial offsets leave no steady error: no warning, and none raised
    calm = mc.Uncertainty.from_dict({k: v for k, v in WIND_ONLY.items() if k != "wind"})
    assert steady_error_warning("lqr", calm) is None
    res = mc.montecarlo("hover-recovery", n=8, uncertainty=calm, controller="lqr", seed=1, plots=False)
    assert res.summary["warnings"] == [] and res.success_rate == 1.0


def test_ranking_puts_the_wind_first_for_lqr_under_wind():
    with pytest.warns(NoIntegralActionWarning, match=r"steady wind \(wind\.disc\)"):
        res = mc.montecarlo("gust", n=32, uncertainty=WIND_ONLY, controller="lqr", seed=1, plots=False,
                            success_tol=0.3)
    d = res.summary["drivers"]
    assert d["target"] == "final_position_error_m"
    ranking = d["ranking"]
    names = [r["variable"] for r in ranking]
    first = ranking[0]
    assert first["variable"] == "wind_speed" and first["rho"] > 0.9  # measured 0.968
    # every varying input once (wind_z of a disc is 0 for every flight: not ranked), strongest first
    assert sorted(names) == sorted(["param_Jxx", "param_kdx", "dx0_phi", "dx0_xE", "wind_x", "wind_y", "wind_speed"])
    scores = [r["score"] for r in ranking]
    assert scores == sorted(scores, reverse=True)
    assert all(r["score"] == max(abs(r["rho"]), abs(r["rho_abs"])) for r in ranking)
    # the calmer half succeeds more often
    assert first["success_rate_low"] > first["success_rate_high"] and first["n_low"] + first["n_high"] == 32
    # the Spearman coefficient itself: scipy on the column and the error
    from scipy.stats import spearmanr

    w = np.hypot(res.column("wind_x"), res.column("wind_y"))
    assert first["rho"] == pytest.approx(spearmanr(w, res.column("final_position_error_m")).statistic, rel=1e-12)
    # the terminal summary shows the top 5
    text = mc.render_summary(res.summary)
    block = text.split("what drives final_position_error_m")[1].split("worst samples:")[0]
    rows = [ln.split()[0] for ln in block.strip().splitlines()[3:]]
    assert rows == names[:5]
    json.dumps(res.summary, allow_nan=False)


def test_drivers_of_a_known_table():
    """A V-shaped effect (error grows with |x - median| either way) is found by rho_abs; a flight
    that did not complete counts as the largest error; constant inputs are not ranked."""
    n = 41
    x = np.linspace(-1.0, 1.0, n)
    y = np.cos(np.arange(n))  # unrelated
    err = 0.1 * np.abs(x) + 1e-3 * np.arange(n) / n
    status = np.array(["completed"] * n, dtype=object)
    status[0] = "diverged"
    err[0] = np.nan
    table = {"param_m": x, "param_kp": y, "wind_z": np.zeros(n), "status": status, "final_position_error_m": err}
    d = mc.drivers(table, success_tol=0.05)
    names = [r["variable"] for r in d["ranking"]]
    assert names[0] == "param_m" and set(names) == {"param_m", "param_kp"}
    top = d["ranking"][0]
    assert top["rho_abs"] > 0.95 and abs(top["rho"]) < 0.2
    assert mc.drivers({k: v[:2] for k, v in table.items()}, success_tol=0.05)["ranking"] == []
    # a flight that stopped with a *finite* error (singular, ground) is also ranked the largest
    # (it was ranked by its raw error: here the smallest)
    k = 6
    z = np.arange(k, dtype=float)
    st = np.array(["singular", "ground"] + ["completed"] * (k - 2), dtype=object)
    e = np.array([0.0, 0.001] + [1.0 - 0.1 * i for i in range(k - 2)])  # stopped early, small errors
    d = mc.drivers({"param_m": z, "status": st, "final_position_error_m": e}, success_tol=0.05)
    raw = d["ranking"][0]["rho"]
    from scipy.stats import spearmanr
    expect = spearmanr(z, np.where(st == "completed", e, np.inf)).statistic
    assert raw == pytest.approx(expect, abs=1e-12) and raw != pytest.approx(spearmanr(z, e).statistic, abs=1e-3)


def test_percentile_table_counts_finite_values():
    n = 20
    table = {"sample": np.arange(n), "param_m": np.linspace(0.6, 0.8, n), "redraws": np.zeros(n, int),
             "status": np.array(["completed"] * n, dtype=object), "final_position_error_m": np.linspace(0, 0.1, n),
             "settling_time_s": np.where(np.arange(n) == 3, 7.72, np.nan)}
    s = mc.summarize(table, scenario="gust")
    assert s["percentiles"]["settling_time_s"]["n_finite"] == 1
    lines = mc.render_summary(s).splitlines()
    header = next(ln for ln in lines if ln.startswith("metric"))
    assert header.split() == ["metric", "p5", "p50", "p95", "finite"]
    assert re.fullmatch(r"settling_time_s\s+7\.72\s+7\.72\s+7\.72\s+1/20",
                        next(ln for ln in lines if ln.startswith("settling_time_s")))
    assert next(ln for ln in lines if ln.startswith("final_position_error_m")).split()[-1] == "20/20"

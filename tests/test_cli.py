"""The command line: outputs, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import tiltquad as tq
from helpers import run_cli as run

P = tq.VehicleParams.default()




def test_params_json_and_toml_round_trip(capsys, tmp_path):
    code, out, _ = run(capsys, "params", "--format", "json")
    assert code == 0 and json.loads(out) == P.to_dict()
    code, out, _ = run(capsys, "params", "--format", "toml")
    (tmp_path / "p.toml").write_text(out)
    assert tq.load_params(tmp_path / "p.toml") == P
    code, out, _ = run(capsys, "params", str(tmp_path / "p.toml"))
    assert code == 0 and "omega_max" in out and "441.684" in out


@pytest.mark.parametrize("args, fragment", [
    (["params", "MISSING.toml"], "MISSING.toml: cannot read"),
    (["params", "--format", "yaml"], "'yaml' is not one of"),
    (["nosuchcommand"], "No such command"),
    (["equations", "--format", "pdf"], "'pdf' is not one of"),
])
def test_errors_are_one_line_exit_2(capsys, args, fragment):
    code, out, err = run(capsys, *args)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("tiltquad: error:") and fragment in err
    assert "Traceback" not in err


def test_bad_value_in_file(capsys, tmp_path):
    data = P.to_dict()
    data["m"] = -1.0
    path = tmp_path / "neg.toml"
    path.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
    code, _, err = run(capsys, "params", str(path))
    assert code == 2 and "neg.toml" in err and "key 'm' = -1.0" in err and err.count("\n") == 1


def test_python_dash_m_entry_point(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tiltquad", "params", str(tmp_path / "x.toml")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_console_entry_freezes_the_collector_only_for_a_process_that_ends(monkeypatch, capsys):
    """``console_main`` (the ``tiltquad`` command, ``python -m tiltquad``) returns main's exit code
    and then freezes the collector (a faster exit); ``main``, called in-process, does not."""
    import gc

    from tiltquad import cli as cli_module

    frozen = []
    monkeypatch.setattr(gc, "freeze", lambda: frozen.append(True))
    monkeypatch.setattr(sys, "argv", ["tiltquad", "trim", "--attitude-deg", "0,10"])
    assert cli_module.main(["trim"]) == 0 and frozen == []
    assert cli_module.console_main() == 2 and frozen == [True]
    assert "attitude" in capsys.readouterr().err
    proc = subprocess.run([sys.executable, "-m", "tiltquad", "trim", "--format", "json"], capture_output=True, text=True)
    assert proc.returncode == 0 and json.loads(proc.stdout)["residual"] <= 1e-9


def test_trim_json(capsys):
    code, out, _ = run(capsys, "trim", "--attitude-deg", "0,10,0", "--format", "json")
    d = json.loads(out)
    assert code == 0 and d["residual"] <= 1e-9 and abs(d["x"]["theta"] - 0.17453292519943295) < 1e-15
    assert d["u"]["Omega1"] > 0 > d["u"]["Omega2"]


def test_linearize_formats(capsys, tmp_path):
    code, out, _ = run(capsys, "linearize", "--states", "reduced", "--format", "table")
    assert code == 0 and "A =" in out and "alpha4" in out and "zE" in out
    code, out, _ = run(capsys, "linearize", "--format", "json")
    d = json.loads(out)
    assert d["state_names"] == list(tq.state.REDUCED_STATE_NAMES) and len(d["B"][0]) == 8
    code, _, err = run(capsys, "linearize", "--states", "full", "--attitude-deg", "0,10,0",
                       "--format", "mat", "-o", str(tmp_path / "a.mat"))
    assert code == 0 and (tmp_path / "a.mat").stat().st_size > 0
    code, out, _ = run(capsys, "linearize", "--symbolic", "--format", "text")
    assert code == 0 and "k_p" in out or "kₚ" in out
    assert out.startswith("states (A, B): p q r phi theta psi u v w xE yE zE\n")
    assert run(capsys, "linearize", "--symbolic")[1] == out  # text by default
    code, _, err = run(capsys, "linearize", "--symbolic", "--attitude-deg", "0,10,0", "--states", "full")
    assert code == 2 and "it takes no --attitude-deg, --states" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("args, fragment", [
    (["trim", "--attitude-deg", "0,100"], "--attitude-deg '0,100': expected three finite numbers"),
    (["trim", "--attitude-deg", "0,89.9,0"], "alpha_max"),
    (["trim", "--objective", "fastest"], "'fastest' is not one of"),
    (["linearize", "--attitude-deg", "0,10,0"], "--states full"),
    (["linearize", "--format", "mat"], "give -o FILE"),
    (["analyze", "--outputs", "xE,nope"], "'nope' is not a state"),
    # options that do not apply are refused, never silently ignored
    (["simulate", "gust", "--tilt-deg", "30", "--no-plots"], "--tilt-deg: only tilted-hover flies a tilt"),
    (["simulate", "nosuch"], "'gust', 'rotor-failure', 'servo-stuck', 'pose-circle', 'pose-inspect'"),
    (["montecarlo", "rotor-failure", "--n", "3"], "its campaign is `tiltquad montecarlo-special rotor-failure`"),
    (["montecarlo", "servo-stuck", "--n", "3"], "servo-stuck: no Monte Carlo campaign flies it"),
    (["montecarlo", "hover-recovery", "--n", "3", "--resume", "--force"], "either --resume (continue"),
    # the command line's errors name its flags, not the API's parameters
    (["montecarlo", "hover-recovery", "--n", "0"], "Invalid value for '--n': 0"),
    (["montecarlo", "hover-recovery", "--n", "3", "--workers", "0"], "Invalid value for '--workers': 0"),
    (["montecarlo", "hover-recovery", "--n", "3", "--success-tol", "-1"], "Invalid value for '--success-tol'"),
    (["montecarlo", "hover-recovery", "--n", "3", "--t-final", "0"], "Invalid value for '--t-final'"),
    (["montecarlo-special", "rotor-failure", "--n", "3", "--join", "3"], "--join is for the pose flights only"),
    (["montecarlo-special", "pose-circle", "--n", "3", "--workers", "2"], "--workers is for rotor-failure only"),
    (["envelope", "--stuck-tilt", "1=10", "--stuck-tilt", "1=20"], "servo 1 is given twice"),
    (["envelope", "--stuck-tilt", "1=200"], "--stuck-tilt 1=200: beyond alpha_max = 90 deg"),
    (["montecarlo", "hover-recovery", "--n", "4", "--tilt-deg", "45"], "only tilted-hover flies a tilt (not hover-recovery)"),
    (["simulate", "rotor-failure", "--rotor", "1", "--tilt-deg", "30"], "only tilted-hover flies a tilt (not rotor-failure)"),
    (["linearize", "--format", "json", "-o", "/proc/x.json"], "No such file or directory: /proc/x.json"),
])
def test_point_errors_one_line(capsys, args, fragment):
    code, _, err = run(capsys, *args)
    assert code == 2 and err.count("\n") == 1 and fragment in err, err


def test_analyze_table_and_json(capsys):
    code, out, _ = run(capsys, "analyze")
    assert code == 0 and "tilts" in out and "w, zE" in out
    code, out, _ = run(capsys, "analyze", "--format", "json", "--states", "full")
    d = json.loads(out)
    assert d["controllability"]["tilts"]["rank"] == 8


def test_lqr_command(capsys):
    code, out, _ = run(capsys, "lqr", "--integral", "xE,yE,zE", "--format", "json")
    d = json.loads(out)
    assert code == 0 and len(d["K"]) == 8 and len(d["K"][0]) == 13 and d["state_names"][-1] == "int_zE"
    assert all(p[0] < 0 for p in d["poles"])
    code, out, _ = run(capsys, "lqr", "--dt", "0.002")
    assert code == 0 and "closed-loop poles" in out
    # --integral none is the LQR, as robustness reads it (both through cli.common.integral_names)
    plain = run(capsys, "lqr", "--format", "json")[1]
    code, out, _ = run(capsys, "lqr", "--integral", " None ", "--format", "json")
    assert code == 0 and out == plain and len(json.loads(out)["K"][0]) == 10


def test_simulate_writes_outputs(capsys, tmp_path):
    out_dir = tmp_path / "run"
    code, out, err = run(capsys, "simulate", "hover-recovery", "-o", str(out_dir), "--format", "json")
    assert code == 0, err
    d = json.loads(out)
    assert d["status"] == "completed" and d["metrics"]["final_position_error_m"] < 0.01
    header = (out_dir / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["t [s]", "p [rad/s]"] and "Omega1_cmd [rad/s]" in header and "xE_ref [m]" in header
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["scenario"] == "hover-recovery" and summary["params"] == P.to_dict()
    assert (out_dir / "plots" / "states.png").stat().st_size > 10_000
    assert tq.Trajectory.load(out_dir / "trajectory.npz").n_samples == 6001
    # The command's second process started drawing before the design files and the final
    # summary were written: its figures are the ones one process draws from the finished folder.
    from tiltquad.report.static import build_static

    again = build_static([out_dir], tmp_path / "again", formats=("png",), subfolders=False)
    assert sorted(p.name for p in again) == sorted(p.name for p in (out_dir / "plots").iterdir())
    assert len(again) == 5 and all(p.read_bytes() == (out_dir / "plots" / p.name).read_bytes() for p in again)


@pytest.mark.parametrize("args, fragment", [
    (["simulate", "loop"], "unknown scenario 'loop'"),
    (["simulate", "gust", "--controller", "pid"], "'pid' is not one of"),
    (["simulate", "gust", "--params", "nope.toml"], "nope.toml: cannot read"),
    (["simulate", "gust", "--dt", "0.003"], "multiple"),
    (["lqr", "--integral", "xE,bogus"], "bogus"),
])
def test_simulate_errors_one_line(capsys, args, fragment, tmp_path):
    code, _, err = run(capsys, *args, *(["-o", str(tmp_path / "x")] if args[0] == "simulate" else []))
    assert code == 2 and err.count("\n") == 1 and fragment in err, err


def test_report_from_folder(capsys, tmp_path):
    run_dir = tmp_path / "flight"
    assert run(capsys, "simulate", "gust", "-o", str(run_dir), "--no-plots")[0] == 0
    code, out, err = run(capsys, "report", "--from", str(run_dir), "-o", str(tmp_path / "rep"))
    assert code == 0, err
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "gust" in html and "<math" in html
    code, _, err = run(capsys, "report", "--from", str(tmp_path / "empty"), "-o", str(tmp_path / "rep2"))
    assert code == 2 and "no result the report reads there" in err and err.count("\n") == 1


def test_report_from_an_envelope_folder(capsys, tmp_path):
    # one quick case (rotors 1 and 3: no hover, found without a search); the 22-case table is
    # tests/test_envelope.py's
    assert run(capsys, "envelope", "--failed-rotor", "1", "--failed-rotor", "3", "--step-deg", "15",
               "-o", str(tmp_path / "env"))[0] == 0
    code, _, err = run(capsys, "report", "--from", str(tmp_path / "env"), "-o", str(tmp_path / "rep"))
    assert code == 0, err
    assert '<section id="envelope">' in (tmp_path / "rep" / "report.html").read_text()


def test_a_saved_design_flies_again_and_weights_come_from_the_cli(capsys, tmp_path):
    first = tmp_path / "first"
    code, out, err = run(capsys, "simulate", "hover-recovery", "--controller", "lqi", "-o", str(first), "--no-plots",
                         "--format", "json")
    assert code == 0, err
    again = tmp_path / "again"
    code, out2, err = run(capsys, "simulate", "hover-recovery", "--design", str(first / "lqr.json"),
                          "-o", str(again), "--no-plots", "--format", "json", "--record-every", "10")
    assert code == 0, err
    a, b = json.loads(out), json.loads(out2)
    assert b["controller"] == "lqi"
    assert b["metrics"]["final_position_error_m"] == pytest.approx(a["metrics"]["final_position_error_m"], rel=1e-9)
    assert json.loads((again / "lqr.json").read_text())["K"] == json.loads((first / "lqr.json").read_text())["K"]
    assert len((again / "trajectory.csv").read_text().splitlines()) == 602  # header + every 10th of 6000 steps + t=0
    tuned = tmp_path / "tuned"
    code, out3, err = run(capsys, "simulate", "hover-recovery", "--controller", "lqi", "--max-deviation",
                          "xE=0.1,yE=0.1,zE=0.1", "-o", str(tuned), "--no-plots", "--format", "json")
    assert code == 0, err
    assert json.loads((tuned / "lqr.json").read_text())["max_deviation"]["xE"] == 0.1
    assert json.loads(out3)["metrics"]["final_position_error_m"] != a["metrics"]["final_position_error_m"]


@pytest.mark.parametrize("args, fragment", [
    (["--max-deviation", "xE=x"], "--max-deviation 'xE=x': expected NAME=VALUE"),
    (["--max-deviation", "bogus=1"], "max_deviation: unknown name 'bogus'"),
    (["--max-deviation", "xE=0.2", "--design", "lqr.json"], "give either --design or --max-deviation"),
    (["--design", "missing.json"], "missing.json: cannot read result file"),
    (["--record-every", "0"], "record_every"),
    (["--design", "lqr.json", "--controller", "lqi"], "give either --design or --controller"),
    (["--design", "lqr.json", "--controller-dt", "0.004"], "give either --design or --controller-dt"),
])
def test_design_options_errors_one_line(capsys, tmp_path, args, fragment):
    code, _, err = run(capsys, "simulate", "hover-recovery", "-o", str(tmp_path / "x"), "--no-plots", *args)
    assert code == 2 and err.count("\n") == 1 and fragment in err, err
    assert not (tmp_path / "x").exists()


def test_a_design_for_another_vehicle_is_refused(capsys, tmp_path):
    first = tmp_path / "first"
    assert run(capsys, "simulate", "hover-recovery", "-o", str(first), "--no-plots")[0] == 0
    data = P.to_dict()
    data["m"] = 0.8
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
    code, _, err = run(capsys, "simulate", "hover-recovery", "--design", str(first / "lqr.json"), "--params",
                       str(heavy), "-o", str(tmp_path / "x"), "--no-plots")
    assert code == 2 and "its gains differ from this vehicle's redesign" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_report_from_runs_shows_their_vehicle_and_keeps_foreign_files(capsys, tmp_path):
    """``report --from`` shows the vehicle that flew (its summary.json), not the default preset;
    a report.html that is not a tiltquad report is never replaced without --force."""
    data = P.to_dict()
    data["m"] = 0.8
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
    run_dir = tmp_path / "heavy_run"
    assert run(capsys, "simulate", "hover-recovery", "--params", str(heavy), "-o", str(run_dir), "--no-plots")[0] == 0
    code, _, err = run(capsys, "report", "--from", str(run_dir), "-o", str(tmp_path / "rep"))
    assert code == 0, err
    page = (tmp_path / "rep" / "report.html").read_text()
    assert f"vehicle from {run_dir / 'summary.json'}" in page
    # a recorded vehicle that is not valid: the default preset, and the page says why (the key)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["params"]["kdx"] = -0.25
    (run_dir / "summary.json").write_text(json.dumps(summary))
    assert run(capsys, "report", "--from", str(run_dir), "-o", str(tmp_path / "rep2"))[0] == 0
    page = (tmp_path / "rep2" / "report.html").read_text()
    assert "default preset hummingbird-tilt (not the flight&#39;s: " in page
    assert "key &#39;kdx&#39; = -0.25: must be &gt;= 0" in page
    assert "this flight&#39;s recorded vehicle is not valid" in page
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.html").write_text("my notes")
    code, _, err = run(capsys, "report", "--from", str(run_dir), "-o", str(mine))
    assert code == 2 and "is not a tiltquad report" in err and err.count("\n") == 1, err
    assert (mine / "report.html").read_text() == "my notes"
    assert run(capsys, "report", "--from", str(run_dir), "-o", str(mine), "--force")[0] == 0
    assert "tiltquad" in (mine / "report.html").read_text()[:4096]


def test_demo_refuses_a_foreign_report_before_flying_and_force_replaces_it(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.html").write_text("mine")
    code, _, err = run(capsys, "demo", "-o", str(out))
    assert code == 2 and "is not a tiltquad report" in err and err.count("\n") == 1, err
    assert not (out / "translate-level").exists() and (out / "report.html").read_text() == "mine"  # nothing flown
    code, _, err = run(capsys, "demo", "-o", str(out), "--force")
    assert code == 0, err
    assert '<meta name="generator" content="tiltquad' in (out / "report.html").read_text()[:4096]


def test_metric_table_prints_number_lists_like_numbers():
    """A metric that is a list of numbers (the post-failure attitude pair) prints with 6 significant
    digits per element, as the scalars do, not as Python's 17-digit repr."""
    from tiltquad._format import table

    out = table([("post_failure_attitude_deg", [0.10357338214942917, 7.49196823970203]), ("n", 3)],
                header=("metric", "value"))
    assert "[0.103573, 7.49197]" in out and "0.10357338" not in out
    assert table([("labels", ["a", "b"])]).split() == ["labels", "['a',", "'b']"]  # not numbers: as given


def test_lqr_takes_the_max_deviation_its_error_advises(capsys, tmp_path):
    """The headroom error says "--max-deviation Omega1=..."; lqr had no such option. Now it has,
    with simulate's meaning: the gains are those of the API with the same weights."""
    code, out, _ = run(capsys, "lqr", "--max-deviation", "xE=0.5,phi=0.05", "--format", "json")
    assert code == 0
    ref = tq.design_default(P, tq.hover(P), max_deviation={"xE": 0.5, "phi": 0.05})
    np.testing.assert_array_equal(np.array(json.loads(out)["K"]), ref.K)
    assert json.loads(run(capsys, "lqr", "--format", "json")[1])["K"] != json.loads(out)["K"]
    for value, text in (("xE=1e-300", "max_deviation['xE'] = 1e-300"), ("xE=0.2,xE=0.3", "'xE' is given twice"),
                        ("Omega1=1e9", "R's eigenvalues span 8.21e+18x")):
        code, _, err = run(capsys, "lqr", "--max-deviation", value)
        assert code == 2 and err.count("\n") == 1 and text in err, err
    # at a stopped rotor (g = 0) the default weight has no headroom; given, the design goes on
    # (to the honest Riccati failure: no thrust authority there)
    g0 = tmp_path / "g0.toml"
    g0.write_text("\n".join("g = 0.0" if line.startswith("g =") else line
                            for line in run(capsys, "params", "--format", "toml")[1].splitlines()))
    assert "no actuator headroom" in run(capsys, "lqr", "--params", str(g0))[2]
    err = run(capsys, "lqr", "--params", str(g0), "--max-deviation", "Omega1=10,Omega2=10,Omega3=10,Omega4=10")[2]
    assert "no actuator headroom" not in err and "no stabilizing Riccati solution" in err


def test_deprecated_states_name_warns_in_the_documented_format(capsys):
    code, _, err = run(capsys, "analyze", "--states", "seed")
    assert code == 0 and err.startswith("tiltquad: warning: --states seed is deprecated")


def test_every_option_of_every_command_has_a_help_text():
    """Issue 11: every option says what it does in --help (montecarlo --engine and --actuators and
    montecarlo-special --seed said only their defaults)."""
    import click

    from tiltquad.cli import cli

    missing = []
    for name, cmd in cli.commands.items():
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.hidden and not (p.help or "").strip():
                missing.append(f"{name} {p.opts[0]}")
    assert missing == []


@pytest.mark.parametrize("args", [["simulate", "hover-recovery"], ["montecarlo", "gust", "--n", "2"], ["demo"],
                                  ["report"], ["robustness"]])
def test_an_empty_output_folder_is_refused(capsys, tmp_path, monkeypatch, args):
    """``-o ''`` read as the default folder (simulate, montecarlo) or as the current one (report,
    demo); it is refused in one line, nothing written."""
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *args, "-o", "")
    assert code == 2 and "-o '': an empty path; give a folder" in err and err.count("\n") == 1, err
    assert list(tmp_path.iterdir()) == []

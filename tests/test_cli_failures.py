"""``tiltquad simulate rotor-failure --rotor K`` / ``servo-stuck --servo K`` (and the pose scenarios'
options): one-line errors with exit code 2, the help, and the run folder of a flight through a
stuck servo checked against its own trajectory file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import run_cli as run
from tiltquad.report import load_run


def test_simulate_help_lists_the_failure_scenarios(capsys):
    code, out, _ = run(capsys, "simulate", "--help")
    text = " ".join(out.split())
    assert code == 0
    assert "rotor-failure --rotor K" in text and "servo-stuck --servo K" in text and "pose-circle" in text
    assert "--detection-delay" in text and "--hover-kind" in text


@pytest.mark.parametrize("args, fragment", [
    (["rotor-failure", "--rotor", "5"], "--rotor 5: must be a rotor number 1..4"),
    (["rotor-failure", "--rotor", "0"], "--rotor 0: must be a rotor number 1..4"),
    (["servo-stuck", "--servo", "-1"], "--servo -1: must be a rotor number 1..4"),
    (["rotor-failure"], "rotor-failure needs --rotor K (1..4)"),
    (["servo-stuck"], "servo-stuck needs --servo K (1..4)"),
    (["servo-stuck", "--servo", "1", "--rotor", "2"], "--rotor: servo-stuck takes --servo K"),
    (["rotor-failure", "--rotor", "1", "--servo", "2"], "--servo: rotor-failure takes --rotor K"),
    (["hover-recovery", "--rotor", "1"], "--rotor: only for the scenarios rotor-failure, servo-stuck"),
    (["pose-circle", "--servo", "1"], "--servo: only for rotor-failure and servo-stuck, not pose-circle"),
    (["rotor-failure", "--rotor", "1", "--locked-tilts"], "--locked-tilts: only for pose-circle and pose-inspect"),
    (["rotor-failure", "--rotor", "1", "--detection-delay", "2"], "--detection-delay 2.0: must be in [0, 1] s"),
    (["rotor-failure", "--rotor", "1", "--max-deviation", "xE=1"], "rotor-failure: flies its own controller design"),
    (["pose-circle", "--controller", "lqi"], "pose-circle: flies its own controller design"),
    (["rotor-failure", "--rotor", "x"], "'x' is not a valid integer"),
])
def test_bad_failure_options_are_one_line_exit_2(capsys, tmp_path, args, fragment):
    code, _, err = run(capsys, "simulate", *args, "-o", str(tmp_path / "never"))
    assert code == 2 and err.count("\n") == 1 and fragment in err and "Traceback" not in err, err
    assert not (tmp_path / "never").exists()


def test_servo_stuck_run_folder_records_the_fault(capsys, tmp_path):
    out = tmp_path / "stuck"
    code, text, err = run(capsys, "simulate", "servo-stuck", "--servo", "2", "--record-every", "10", "--no-plots",
                          "-o", str(out), "--format", "json")
    assert code == 0, err
    printed = json.loads(text)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "servo-stuck" and "servo 2 freezes at 1 s" in summary["description"]
    assert summary["faults"] == [{"kind": "servo-stuck", "rotor": 2, "time": 1.0, "reconfigured_s": 1.02}]
    assert "recovery" not in summary["metrics"] and summary["recovery"] == printed["metrics"]["recovery"]
    run_ = load_run(out)
    t, X, U = run_.t, run_.states(), run_.inputs()
    # The servo freezes at 1 s at the level hover's tilt, 0: its tilt stays there, and the level hover
    # stays the largest-margin one (by symmetry; the search finds it to 1e-6 deg), which the vehicle holds.
    after = t >= 1.0
    assert np.all(U[after, 5] == U[after, 5][0])
    att = np.degrees(X[-1, 3:5])
    assert np.abs(summary["recovery"]["post_failure_attitude_deg"]).max() <= 1e-5
    assert np.allclose(att, summary["recovery"]["post_failure_attitude_deg"], atol=1e-3)
    # The summary's recovery measures are those of the recorded trajectory.
    rec = summary["recovery"]
    assert rec["altitude_loss_m"] == 3.0 - X[:, 11].min()
    i = int(np.argmin(np.abs(t - 6.0)))
    assert rec["position_error_m"] == pytest.approx(np.linalg.norm(X[i, 9:12] - [0.0, 0.0, 3.0]), rel=1e-12)
    assert rec["targets_met"] and not rec["ground_contact"] and rec["hover_kind"] == "strict"
    assert run_.faults() == [{"kind": "servo-stuck", "rotor": 2, "time": 1.0, "reconfigured_s": 1.02}]

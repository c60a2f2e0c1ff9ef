"""Run folders (issue "Hardening", findings 5, 9, 11): nothing a user wrote is overwritten, no
stale file of an earlier run survives, a killed write leaves the old run intact, exit codes, and
one-line warnings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import tiltquad as tq
from tiltquad import _rundir
from helpers import run_cli as run
from tiltquad.errors import InputError

P = tq.VehicleParams.default()




def test_simulate_refuses_a_users_folder_and_leaves_it_untouched(capsys, tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "trajectory.csv").write_text("my own data\n")
    (folder / "summary.json").write_text('{"mine": true}')
    code, _, err = run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots")
    assert code == 2 and err.count("\n") == 1 and "is not empty and is not a tiltquad simulate run" in err
    assert (folder / "trajectory.csv").read_text() == "my own data\n"
    assert (folder / "summary.json").read_text() == '{"mine": true}'
    # --force replaces it with a complete run
    code, _, err = run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots", "--force")
    assert code == 0, err
    assert json.loads((folder / "summary.json").read_text())["scenario"] == "hover-recovery"
    assert _rundir.run_kind(folder) == "simulate"


def test_rerun_with_another_controller_leaves_no_stale_files(capsys, tmp_path):
    folder = tmp_path / "run"
    assert run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots")[0] == 0
    assert (folder / "lqr.json").is_file() and (folder / "linear.json").is_file()
    code, _, err = run(capsys, "simulate", "hover-recovery", "--controller", "allocation", "-o", str(folder),
                       "--no-plots")
    assert code == 0, err
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["summary.json", "tiltquad-run.json", "trajectory.csv", "trajectory.npz"]
    assert json.loads((folder / "summary.json").read_text())["controller"] == "allocation"
    # no temporary siblings left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_rerun_never_deletes_what_its_run_did_not_write(capsys, tmp_path):
    """Re-running into a run folder replaces it whole: a Monte Carlo run or a report the user put
    inside it would be deleted without a word. The marker lists what the run wrote; anything else
    there is refused in one line naming it (and kept), unless --force."""
    folder = tmp_path / "run"
    assert run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots")[0] == 0
    marker = json.loads((folder / _rundir.MARKER).read_text())
    assert marker["kind"] == "simulate" and sorted(marker["entries"]) == sorted(
        p.name for p in folder.iterdir() if p.name != _rundir.MARKER)
    (folder / "mc").mkdir()
    (folder / "mc" / "results.csv").write_text("mine")
    (folder / "report.html").write_text("<p>mine</p>")
    code, _, err = run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots")
    assert code == 2 and "'mc' and 1 more, which it did not write" in err and len(err.strip().splitlines()) == 1
    assert (folder / "mc" / "results.csv").read_text() == "mine" and (folder / "report.html").is_file()
    (folder / "report.html").unlink()
    code, _, err = run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots")
    assert code == 2 and "holds 'mc', which it did not write" in err
    assert run(capsys, "simulate", "hover-recovery", "-o", str(folder), "--no-plots", "--force")[0] == 0
    assert not (folder / "mc").exists()
    # an older marker without the list: replaced as before
    _rundir.write_marker(folder, "simulate")
    (folder / "extra.txt").write_text("x")
    assert _rundir.check_target(folder, "simulate") == folder


def test_a_write_killed_midway_leaves_the_old_run(tmp_path):
    folder = tmp_path / "run"
    with _rundir.staged_folder(folder, "simulate") as tmp:
        (tmp / "summary.json").write_text('{"run": 1}')
    with pytest.raises(KeyboardInterrupt):
        with _rundir.staged_folder(folder, "simulate") as tmp:
            (tmp / "summary.json").write_text('{"run": 2}')
            (tmp / "trajectory.csv").write_text("half")
            raise KeyboardInterrupt  # the process is stopped mid-write
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json", "tiltquad-run.json"]
    assert (folder / "summary.json").read_text() == '{"run": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_check_target_kinds(tmp_path):
    assert _rundir.check_target(tmp_path / "new", "simulate") == tmp_path / "new"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _rundir.check_target(empty, "montecarlo") == empty
    sim = tmp_path / "sim"
    sim.mkdir()
    _rundir.write_marker(sim, "simulate")
    with pytest.raises(InputError, match="holds a tiltquad simulate run, not a montecarlo run"):
        _rundir.check_target(sim, "montecarlo")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(InputError, match="exists and is not a folder"):
        _rundir.check_target(a_file, "simulate", force=True)
    link = tmp_path / "link"
    link.symlink_to(sim)
    with pytest.raises(InputError, match="symbolic link"):
        _rundir.check_target(link, "simulate")
    # a marker that is not a regular small JSON file with a known kind is not a run
    (empty / _rundir.MARKER).write_text('{"kind": "evil"}')
    assert _rundir.run_kind(empty) is None
    with pytest.raises(InputError, match="is not empty"):
        _rundir.check_target(empty, "simulate")
    with pytest.raises(InputError, match="run kind 'other'"):
        _rundir.check_target(empty, "other")


def test_check_target_refuses_the_current_folder_and_its_parents(tmp_path, monkeypatch):
    """A run replaces its folder whole: the current folder (or one above it) would be pulled from
    under the process (the rename failed after the work, or the old run went into a hidden folder
    and the new one was stranded); refused in one line before anything runs, --force or not."""
    here = tmp_path / "a" / "b"
    here.mkdir(parents=True)
    monkeypatch.chdir(here)
    for target in (".", "..", str(here), "../b", str(tmp_path)):
        for force in (False, True):
            with pytest.raises(InputError, match="is the current folder or holds it") as e:
                _rundir.check_target(target, "envelope", force=force)
            assert "\n" not in str(e.value)
    assert _rundir.check_target("c", "simulate") == Path("c")  # below it: fine


def test_staged_folder_uses_absolute_paths(tmp_path, monkeypatch):
    """A relative target replaced from another current folder: the swap does not depend on it."""
    (tmp_path / "x").mkdir()
    monkeypatch.chdir(tmp_path / "x")
    with _rundir.staged_folder("../run", "simulate") as tmp:
        (tmp / "f").write_text("1")
    assert (tmp_path / "run" / "f").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "x"]


def test_envelope_folder_from_before_markers_is_an_envelope_run(tmp_path):
    """A folder holding only the envelope's own files, its envelope.json of kind "tiltquad envelope"
    (written before run markers), is replaced without --force; a user's own margin_nominal.csv,
    a foreign envelope.json or any other file in it is not."""
    from tiltquad.envelope.export import is_envelope_folder

    old = tmp_path / "old"
    old.mkdir()
    (old / "margin_nominal.csv").write_text("x")
    with pytest.raises(InputError, match="is not empty and is not a tiltquad envelope run"):
        _rundir.check_target(old, "envelope", legacy=is_envelope_folder)   # no envelope.json: a user's file
    (old / "envelope.json").write_text('{"kind": "mine"}')
    with pytest.raises(InputError, match="is not empty and is not a tiltquad envelope run"):
        _rundir.check_target(old, "envelope", legacy=is_envelope_folder)
    for name in ("margin_nominal.npz", "margin_case.png"):
        (old / name).write_text("x")
    (old / "envelope.json").write_text('{"kind": "tiltquad envelope", "maps": {}}')
    assert _rundir.check_target(old, "envelope", legacy=is_envelope_folder) == old
    (old / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="is not empty and is not a tiltquad envelope run"):
        _rundir.check_target(old, "envelope", legacy=is_envelope_folder)


def test_flight_that_ends_early_exits_1(capsys, tmp_path):
    code, out, err = run(capsys, "simulate", "tilted-hover", "--tilt-deg", "70", "-o", str(tmp_path / "r"),
                         "--no-plots", "--format", "json")
    assert code == 1
    assert json.loads(out)["status"] == "singular"
    assert "ended early: singular" in err and "Traceback" not in err
    assert (tmp_path / "r" / "summary.json").is_file()  # the results are still written


def test_params_warns_in_one_line_when_the_vehicle_cannot_hover(capsys, tmp_path):
    data = P.to_dict()
    data["m"] = 3.0  # thrust/weight 0.816
    path = tmp_path / "heavy.toml"
    path.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
    code, out, err = run(capsys, "params", str(path))
    assert code == 0 and "thrust/weight" in out
    lines = err.splitlines()
    assert lines[0].startswith("tiltquad: warning: thrust/weight 0.816 < 1") and "cannot hover" in lines[0]
    assert lines[1].startswith("tiltquad: warning: hover speed 927.7 rad/s") and "exceeds omega_max 838" in lines[1]
    assert len(lines) == 2
    code, _, err = run(capsys, "params")
    assert code == 0 and err == ""


def test_a_huge_value_is_not_echoed_whole(capsys, tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(f'm = "{"x" * 200_000}"\n')
    code, _, err = run(capsys, "params", str(path))
    assert code == 2 and err.count("\n") == 1 and len(err) <= 420


def test_sigterm_mid_write_leaves_no_staged_folder(tmp_path):
    """``kill`` (SIGTERM) while the run folder is being written: exit 143, the old run intact and
    no hidden ``.run.*.tmp`` sibling left (it was left, 3 MB each, and never cleaned)."""
    import signal
    import subprocess
    import sys
    import time

    folder = tmp_path / "run"
    args = [sys.executable, "-m", "tiltquad", "simulate", "hover-recovery", "-o", str(folder), "--no-plots"]
    assert subprocess.run(args, capture_output=True).returncode == 0
    before = (folder / "summary.json").read_bytes()
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".run.*.tmp")) and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    staged = bool(list(tmp_path.glob(".run.*.tmp")))
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert staged, "the run ended before its folder was staged"
    assert p.returncode == 143 and b"Traceback" not in err, err
    assert sorted(q.name for q in tmp_path.iterdir()) == ["run"]
    assert (folder / "summary.json").read_bytes() == before


def test_a_replacement_that_cannot_move_the_old_run_leaves_no_trash(tmp_path, monkeypatch):
    """The old run cannot be moved aside (a read-only parent, say): the error, the old run as it
    was, and no empty ``.run.*.old`` folder beside it."""
    folder = tmp_path / "run"
    with _rundir.staged_folder(folder, "simulate") as tmp:
        (tmp / "summary.json").write_text('{"run": 1}')
    real = _rundir.os.rename

    def refuse(src, dst):
        if Path(src) == folder.absolute():
            raise PermissionError(13, "Permission denied", str(src))
        return real(src, dst)

    monkeypatch.setattr(_rundir.os, "rename", refuse)
    with pytest.raises(PermissionError):
        with _rundir.staged_folder(folder, "simulate") as tmp:
            (tmp / "summary.json").write_text('{"run": 2}')
    assert sorted(q.name for q in tmp_path.iterdir()) == ["run"]
    assert (folder / "summary.json").read_text() == '{"run": 1}'

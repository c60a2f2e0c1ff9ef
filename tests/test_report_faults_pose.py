"""The report's fault flights (a stopped rotor drawn grey without thrust, the "Envelope and failures"
recovery table) and pose flights (the reference pose as a ghost vehicle, tracking errors), checked
on the page's own data: the figures are read back from the compressed payload of report.html."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

import tiltquad as tq
from helpers import Rx, Ry, Rz
from tiltquad.errors import InputError

pytest.importorskip("plotly", reason="the report needs plotly (the 'report' extra)")
pytest.importorskip("jinja2", reason="the report needs jinja2 (the 'report' extra)")

from test_report import figures_of, make_flight  # noqa: E402
from tiltquad.report import build_report, load_run  # noqa: E402
from tiltquad.report.geometry import BOX_CORNERS, BODY_HALF, frame_indices  # noqa: E402
from tiltquad.report.run_folder import POSE_COLUMNS, POSE_FILE  # noqa: E402
from tiltquad.report.viewer import N_RIM, viewer_figure  # noqa: E402

P = tq.VehicleParams.default()
T_FAIL = 2.0


def _with_summary(folder, **extra):
    s = json.loads((folder / "summary.json").read_text())
    s.update(extra)
    (folder / "summary.json").write_text(json.dumps(s))
    return folder


@pytest.fixture(scope="module")
def fault_flight(tmp_path_factory):
    d = make_flight(tmp_path_factory.mktemp("faults") / "rotor-failure", name="rotor-failure", files="summary")
    return _with_summary(d, faults=[{"kind": "rotor-failure", "rotor": 3, "time": T_FAIL, "reconfigured_s": 2.02},
                                    {"kind": "servo-stuck", "rotor": 1, "time": 3.0}],
                         recovery={"ground_contact": False, "altitude_loss_m": 0.25, "position_error_m": 0.125,
                                   "attitude_error_deg": 1.5, "evaluated_at_s": 5.0, "hover_kind": "strict",
                                   "post_failure_margin": 0.0625, "targets_met": True,
                                   "post_failure_attitude_deg": [1.0, 2.0]})


#: A reference pose offset from the fixture's flight by a known rotation and translation.
D_YAW, D_PITCH, D_POS = 0.3, 0.2, np.array([0.1, -0.2, 0.05])


@pytest.fixture(scope="module")
def pose_flight(tmp_path_factory):
    d = make_flight(tmp_path_factory.mktemp("pose") / "fly", name="fly", files="summary")
    run = load_run(d)
    X, t = run.states(), run.t
    rows = np.column_stack([t, X[:, 9:12] + D_POS, X[:, 3], X[:, 4] + D_PITCH, X[:, 5] + D_YAW])
    (d / POSE_FILE).write_text(",".join(POSE_COLUMNS) + "\n" + "\n".join(",".join(f"{v:.17g}" for v in r) for r in rows))
    return d


def test_stopped_rotor_is_grey_without_thrust_after_its_failure(fault_flight):
    v = viewer_figure(load_run(fault_flight), P)
    names = [d.name for d in v.figure.data]
    discs = names.index(next(n for n in names if n and n.startswith("rotors")))
    thrust = names.index(next(n for n in names if n and n.startswith("thrust k")))
    moving = v.frames[0]["traces"]
    X, U = load_run(fault_flight).states(), load_run(fault_flight).inputs()
    idx = frame_indices(load_run(fault_flight).t, 200)
    before = after = 0
    for f, fr in enumerate(v.frames):
        t = v.times[f]
        colors = fr["data"][moving.index(discs)]["facecolor"]
        assert len(colors) == 4 * N_RIM
        rotor3, rotor1 = set(colors[2 * N_RIM:3 * N_RIM]), set(colors[:N_RIM])
        seg = np.column_stack([fr["data"][moving.index(thrust)][c] for c in "xyz"]).reshape(4, 3, 3)
        if t >= T_FAIL:
            after += 1
            assert rotor3 == {"rgba(127,127,127,0.85)"} and np.isnan(seg[2, 1]).all()
        else:
            before += 1
            assert rotor3 == {"rgba(214,39,40,0.45)"} and np.isfinite(seg[2, 1]).all()   # its CCW colour
        assert (rotor1 == {"rgba(148,103,189,0.6)"}) == (t >= 3.0)                  # the frozen servo 1
        # The other rotors' thrust keeps its length kp Ω² (times the drawing scale).
        x, u = X[idx[f]], U[idx[f]]
        for r in (0, 1, 3):
            length = np.linalg.norm(seg[r, 1] - seg[r, 0])
            assert length == pytest.approx(v.thrust_scale * v.scale * P.kp * u[r] ** 2, rel=1e-5, abs=1e-6)
        assert ("rotor 3 stopped at 2.00 s" in v.info[f]) == (t >= T_FAIL)
    assert before > 10 and after > 10


def test_recovery_flight_in_the_envelope_section(fault_flight, tmp_path):
    text = build_report([fault_flight], out=tmp_path).read_text("utf-8")
    assert '<section id="envelope">' in text and '<a href="#envelope">8 Envelope</a>' in text
    m = text[text.index('id="envelope-recoveries"'):]
    m = m[:m.index("</table>")]
    assert '<a href="#flight-1-rotor-failure">rotor-failure</a>' in m and 'id="flight-1-rotor-failure"' in text
    assert "rotor 3 stops at 2 s, servo 1 freezes at 3 s" in m
    assert ">0.25<" in m and ">0.125<" in m and ">1.5<" in m and ">0.0625<" in m and ">strict<" in m
    assert "Rotor 3 stops at t = 2 s (controller reconfigured at 2.02 s): drawn grey, no thrust" in text
    assert "<code>recovery.altitude_loss_m</code>" in text and "<code>faults" not in text   # settings rows
    viewer = next(f for f in figures_of(text).values() if "frames" in f)
    colors = [fr["data"][4]["facecolor"][2 * N_RIM] for fr in viewer["frames"]]
    assert colors == ["rgba(127,127,127,0.85)" if t >= T_FAIL else "rgba(214,39,40,0.45)" for t in viewer["times"]]


@pytest.mark.parametrize("faults, key", [
    ([{"kind": "rotor-failure", "rotor": 5, "time": 1.0}], "faults[0].rotor: expected a rotor number 1..4"),
    ([{"kind": "meteor", "rotor": 1, "time": 1.0}], "faults[0].kind"),
    ([{"kind": "servo-stuck", "rotor": 1, "time": -1.0}], "faults[0].time: expected a time >= 0 s"),
    ([{"kind": "servo-stuck", "rotor": True, "time": 1.0}], "faults[0].rotor"),
    ({"kind": "servo-stuck"}, "faults: expected a list of at most 8 faults"),
    ([{"kind": "servo-stuck", "rotor": 1, "time": 1.0}] * 9, "faults: expected a list of at most 8 faults"),
])
def test_malformed_faults_are_refused_in_one_line(fault_flight, tmp_path, faults, key):
    d = tmp_path / "bad"
    shutil.copytree(fault_flight, d)
    _with_summary(d, faults=faults)
    with pytest.raises(InputError, match=r"summary.json: " + key.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")) as e:
        load_run(d)
    assert "\n" not in str(e.value)


def test_ghost_vehicle_is_the_reference_pose(pose_flight):
    run = load_run(pose_flight)
    v = viewer_figure(run, P)
    names = [d.name for d in v.figure.data]
    ghost = names.index("reference pose (ghost)")
    moving = v.frames[0]["traces"]
    assert len(moving) == 10
    X = run.states()
    idx = frame_indices(run.t, 200)
    for f in range(0, len(v.frames), 17):
        x = X[idx[f]]
        body = np.column_stack([v.frames[f]["data"][moving.index(ghost)][c] for c in "xyz"]).astype(float)
        # Independent: R = Rz(psi) Ry(theta) Rx(phi) of the offset pose, about the offset position.
        R = Rz(x[5] + D_YAW) @ Ry(x[4] + D_PITCH) @ Rx(x[3])
        want = x[9:12] + D_POS + (BOX_CORNERS * np.asarray(BODY_HALF) * P.l * v.scale) @ R.T
        assert np.allclose(body, want, atol=2e-6)
        hubs = np.column_stack([v.frames[f]["data"][moving.index(ghost) + 1][c] for c in "xyz"]).astype(float)
        arm1 = R @ np.array([P.l * v.scale, 0.0, 0.0])
        assert np.allclose(hubs[0], x[9:12] + D_POS + arm1, atol=2e-6) and np.isnan(hubs[2]).all()


def test_tracking_errors_against_the_pose(pose_flight, tmp_path):
    from tiltquad.report.figures import tracking_errors

    t, ep, ea = tracking_errors(load_run(pose_flight))
    assert np.allclose(ep, np.linalg.norm(D_POS), rtol=1e-12)
    # The flown attitude R and the reference Rz(ψ+a) Ry(θ+b) Rx(φ): the relative rotation's angle.
    X = load_run(pose_flight).states()
    want = []
    for x in X[::25]:
        Rf, Rr = Rz(x[5]) @ Ry(x[4]) @ Rx(x[3]), Rz(x[5] + D_YAW) @ Ry(x[4] + D_PITCH) @ Rx(x[3])
        want.append(math.acos(np.clip((np.trace(Rf.T @ Rr) - 1.0) / 2.0, -1.0, 1.0)))
    assert np.allclose(ea[::25], want, atol=1e-7)
    text = build_report([pose_flight], out=tmp_path).read_text("utf-8")
    assert "Tracking errors against the pose reference" in text and "The translucent green vehicle" in text
    rms = 1e3 * np.linalg.norm(D_POS)
    assert f"RMS position error <b>{rms:.4g} mm</b>" in text
    fig = next(f for f in figures_of(text).values() if "position error |p" in json.dumps(f["layout"]))
    assert len(fig["data"]) == 2 and len(fig["data"][0]["x"]) <= 601
    assert np.allclose(fig["data"][0]["y"], rms, rtol=1e-6)


def test_bad_pose_file_is_refused(pose_flight, tmp_path):
    d = tmp_path / "bad"
    shutil.copytree(pose_flight, d)
    (d / POSE_FILE).write_text("t [s],xE [m]\n0,1\n")
    with pytest.raises(InputError, match=r"pose_reference.csv: no column 'yE'"):
        load_run(d)
    (d / POSE_FILE).write_text(",".join(POSE_COLUMNS) + "\n1,0,0,0,0,0,0\n0,0,0,0,nan,0,0\n")
    with pytest.raises(InputError, match=r"pose_reference.csv: expected finite rows with non-decreasing times"):
        load_run(d)

"""The report's quasi-static vs full fidelity section (issue 13): its numbers against the trajectory
files read independently and against closed forms, the pairing of folders, escaping, the overlay."""

from __future__ import annotations

import json
import math
import shutil
from types import MappingProxyType

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.report import fidelity_section as fs
from tiltquad.report._load import Run, Table, load_folder
from tiltquad.report.html import _environment
from tiltquad.report.sections import Context, num

P = tq.VehicleParams.default()


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    out = tmp_path_factory.mktemp("fidelity")
    return fs.fly_both("hover-recovery", P, out, t_final=1.0)


def read_csv(folder):
    """Positions (n, 3) and Euler angles (n, 3) straight from trajectory.csv (numpy, not the report's reader)."""
    path = folder / "trajectory.csv"
    head = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    col = {h.split(" [")[0]: k for k, h in enumerate(head)}
    return data[:, [col[n] for n in ("xE", "yE", "zE")]], data[:, [col[n] for n in ("phi", "theta", "psi")]]


def render(sections) -> str:
    return _environment().get_template("fidelity.html.j2").render(fidelity=sections)


def test_section_numbers_are_the_trajectories_differences(folders):
    qs_dir, full_dir = folders
    assert qs_dir.name == "hover-recovery-quasi-static" and full_dir.name == "hover-recovery-full"
    qs, full = load_folder(qs_dir), load_folder(full_dir)
    assert fs.run_fidelity(qs) == "quasi-static" and fs.run_fidelity(full) == "full"
    ctx = Context()
    sec = fs.fidelity_section(0, qs, full, ctx.add)
    pq, eq = read_csv(qs_dir)
    pf, ef = read_csv(full_dir)
    dp = np.linalg.norm(pf - pq, axis=1)
    de = np.degrees(np.abs((ef - eq + np.pi) % (2 * np.pi) - np.pi)).max(axis=1)
    assert sec["peak_position_m"] == pytest.approx(dp.max(), rel=1e-12)
    assert sec["rms_position_m"] == pytest.approx(math.sqrt(np.mean(dp ** 2)), rel=1e-12)
    assert sec["peak_attitude_deg"] == pytest.approx(de.max(), rel=1e-12)
    assert sec["rms_attitude_deg"] == pytest.approx(math.sqrt(np.mean(de ** 2)), rel=1e-12)
    rows = {r["name"]: r for r in sec["rows"]}
    assert rows["zE"]["peak"] == pytest.approx(np.abs(pf[:, 2] - pq[:, 2]).max(), rel=1e-12)
    assert rows["theta"]["rms"] == pytest.approx(math.sqrt(np.mean(np.degrees(ef[:, 1] - eq[:, 1]) ** 2)), rel=1e-12)
    # the two flights really differ (the reaction torques act), and far less than the flight itself
    assert 1e-5 < sec["peak_position_m"] < 0.1 and sec["peak_attitude_deg"] > 1e-3
    assert sec["metrics"][0]["qs"] == json.loads((qs_dir / "summary.json").read_text())["metrics"]["final_position_error_m"]
    # the page shows those numbers
    page = render([sec])
    for v in (sec["peak_position_m"], sec["rms_position_m"], sec["peak_attitude_deg"], rows["zE"]["peak"]):
        assert f">{num(v, 4)}<" in page or f"{num(v, 4)} m" in page or f"{num(v, 4)}°" in page, v
    # the overlay: the two flights, then the differences, as recorded
    assert sec["figures"] == ["fig0"] and len(ctx.figures) == 1
    fig = fs.fidelity_figure(fs.compare_flights(qs, full))
    assert len(fig.data) == 14 and [fig.data[k].name for k in (0, 1, 12)] == ["quasi-static", "full", "difference"]
    np.testing.assert_allclose(fig.data[1].y, pf[:, 0], rtol=1e-6, atol=1e-9)  # float32 on the page
    np.testing.assert_allclose(fig.data[12].y, 1e3 * dp, rtol=1e-6, atol=1e-9)


def synthetic(t, xE, phi, *, fidelity, scenario="s", controller="lqr"):
    cols = {"t": np.asarray(t, dtype=float)}
    for n in tq.STATE_NAMES:
        cols[n] = np.zeros(len(t))
    cols["xE"], cols["phi"] = np.asarray(xE, dtype=float), np.asarray(phi, dtype=float)
    settings = {} if fidelity is None else {"fidelity": fidelity}
    return Run(path=__import__("pathlib").Path(f"/tmp/{scenario}-{fidelity}"),
               trajectory=Table(columns=MappingProxyType(cols), units=MappingProxyType({})),
               summary={"scenario": scenario, "controller": controller, "settings": settings})


def test_closed_forms_with_different_grids_and_wrapped_angles():
    """Full flight on a finer grid, linear in t (interpolation exact): |Δp| = a t; roll near ±π
    differs by 0.02 rad once wrapped, not by 2π - 0.02."""
    a = 0.003
    tq_, tf = np.linspace(0.0, 2.0, 21), np.linspace(0.0, 2.5, 101)
    qs = synthetic(tq_, np.zeros(21), np.full(21, math.pi - 0.01), fidelity="quasi-static")
    full = synthetic(tf, a * tf, np.full(101, -math.pi + 0.01), fidelity="full")
    c = fs.compare_flights(qs, full)
    np.testing.assert_array_equal(c["t"], tq_)
    assert c["peak_position_m"] == pytest.approx(a * 2.0, rel=1e-12)
    assert c["rms_position_m"] == pytest.approx(a * math.sqrt(np.mean(tq_ ** 2)), rel=1e-12)
    assert c["peak_attitude_deg"] == pytest.approx(math.degrees(0.02), rel=1e-9)
    assert c["rows"][1]["t_peak"] == 2.0


def test_pairs_of_one_scenario_and_controller():
    t = [0.0, 1.0]
    a, b = synthetic(t, t, t, fidelity="quasi-static"), synthetic(t, t, t, fidelity="full")
    old = synthetic(t, t, t, fidelity=None)  # flown before the choice existed: quasi-static
    other = synthetic(t, t, t, fidelity="full", scenario="other")
    bogus = synthetic(t, t, t, fidelity="<bogus>")
    lqi = synthetic(t, t, t, fidelity="quasi-static", controller="lqi")
    assert fs.fidelity_pairs([a, other, bogus, b]) == [(a, b)]
    assert fs.fidelity_pairs([b, a]) == [(a, b)]
    assert fs.fidelity_pairs([old, b, a]) == [(old, b)]
    assert fs.fidelity_pairs([lqi, b]) == [] and fs.run_fidelity(bogus) is None
    assert len(fs.fidelity_sections([a, b, old, other], Context().add)) == 1


def test_names_and_paths_are_escaped(folders, tmp_path):
    evil = "<script>alert(1)</script>"
    dirs = []
    for src in folders:
        dst = tmp_path / f"x{len(dirs)}<b>"
        shutil.copytree(src, dst)
        s = json.loads((dst / "summary.json").read_text())
        s["scenario"], s["controller"] = evil, "<i>lqr</i>"
        (dst / "summary.json").write_text(json.dumps(s))
        dirs.append(load_folder(dst))
    page = render(fs.fidelity_sections(dirs, Context().add))
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page and "&lt;i&gt;lqr&lt;/i&gt;" in page
    assert "<script>" not in page and "<i>lqr" not in page and "x0&lt;b&gt;" in page

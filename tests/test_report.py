"""The flight report: reading result folders, the self-contained page, its sections, static figures.

The result folders are fabricated here (``make_flight``): a closed-loop sideways translation with
the body level and the rotors tilted, integrated with RK4 of ``tq.dynamics`` under a hand-made
LQR (from finite-difference Jacobians, so no SymPy) with first-order actuators. The report must
only read such folders, whatever wrote them.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

pytest.importorskip("plotly", reason="the report needs plotly (the 'report' extra)")
pytest.importorskip("jinja2", reason="the report needs jinja2 (the 'report' extra)")
pytest.importorskip("latex2mathml", reason="the report needs latex2mathml (the 'report' extra)")

from tiltquad.report import build_report, build_static, load_run, read_csv  # noqa: E402
from tiltquad.report._errata import ERRATA, errata_rows  # noqa: E402
from tiltquad.report._pack import inflate_b64, unpack_figures  # noqa: E402
from tiltquad.report.geometry import frame_indices, vehicle_pose  # noqa: E402
from tiltquad.report.vehicle import max_tilted_hover, param_sources, parameter_rows  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
P = tq.VehicleParams.default()
UNITS = dict(zip(STATE_NAMES, STATE_UNITS)) | dict(zip(INPUT_NAMES, INPUT_UNITS))


# ---------------------------------------------------------------------------------- fixture data
def _fd_linear_model(params, op, h=1e-6) -> tq.LinearModel:
    """Central-difference Jacobians of tq.dynamics at op (a stand-in for tq.linearize)."""
    f = lambda x, u: tq.dynamics(x, u, params)  # noqa: E731
    A = np.column_stack([(f(op.x + h * e, op.u) - f(op.x - h * e, op.u)) / (2 * h) for e in np.eye(12)])
    du = h * np.maximum(1.0, np.abs(op.u))
    B = np.column_stack([(f(op.x, op.u + d * e) - f(op.x, op.u - d * e)) / (2 * d) for e, d in zip(np.eye(8), du)])
    return tq.LinearModel(A=A, B=B, C=np.eye(12), D=np.zeros((12, 8)), state_names=STATE_NAMES,
                          input_names=INPUT_NAMES, output_names=STATE_NAMES, x0=op.x, u0=op.u, states="full",
                          metadata={"residual": op.residual, "status": op.status.value})


def _lqr(lin):
    import scipy.linalg

    # Bryson weights: attitude held tight, tilts cheap, so the vehicle translates with a level body.
    Q = np.diag(1 / np.array([2, 2, 2, 0.02, 0.02, 0.1, 1, 1, 1, 0.2, 0.2, 0.2]) ** 2)
    R = np.diag(1 / np.array([60, 60, 60, 60, 0.3, 0.3, 0.3, 0.3]) ** 2)
    S = scipy.linalg.solve_continuous_are(lin.A, lin.B, Q, R)
    K = np.linalg.solve(R, lin.B.T @ S)
    return K, np.linalg.eigvals(lin.A - lin.B @ K), Q, R


def _reference(t, y1):
    s = np.clip((t - 0.5) / 2.5, 0.0, 1.0)
    r = np.zeros(12)
    r[10] = y1 * s**3 * (10 - 15 * s + 6 * s * s)
    r[7] = y1 * 30 * s**2 * (1 - s) ** 2 / 2.5
    return r


def _fly(params, K, *, t_final, dt, y1):
    """RK4 of the 12 states and 8 first-order actuators under u = u0 - K (x - r(t)), clipped."""
    u0 = tq.hover(params).u
    lo = np.array([0, -params.omega_max, 0, -params.omega_max] + [-params.alpha_max] * 4)
    hi = np.array([params.omega_max, 0, params.omega_max, 0] + [params.alpha_max] * 4)
    tau = np.array([params.tau_up] * 4 + [0.04] * 4)

    def f(y, uc):
        return np.concatenate([tq.dynamics(y[:12], y[12:], params), (uc - y[12:]) / tau])

    y = np.concatenate([np.zeros(12), u0])
    rows = []
    n = int(round(t_final / dt))
    for k in range(n + 1):
        t = k * dt
        r = _reference(t, y1)
        uc = u0 - K @ (y[:12] - r)
        rows.append(np.concatenate([[t], y[:12], uc, y[12:], r]))
        uc = np.clip(uc, lo, hi)
        k1 = f(y, uc)
        k2 = f(y + dt / 2 * k1, uc)
        k3 = f(y + dt / 2 * k2, uc)
        k4 = f(y + dt * k3, uc)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(rows)


def _write_csv(path: Path, header, data) -> None:
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        np.savetxt(fh, data, fmt="%.17g", delimiter=",")


def make_flight(path, params=P, *, name="sideways", files="all", t_final=5.0, dt=0.01, y1=2.0) -> Path:
    """Fabricate the output folder of ``tiltquad simulate`` for a sideways translation.

    ``files``: ``"all"`` (trajectory, summary, linear, analysis, lqr, linear_vs_nonlinear),
    ``"summary"`` (trajectory and summary) or ``"minimal"`` (trajectory only, commanded inputs only).
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    lin = _fd_linear_model(params, tq.hover(params))
    K, poles, Q, R = _lqr(lin)
    table = _fly(params, K, t_final=t_final, dt=dt, y1=y1)
    header = (["t [s]"] + [f"{s} [{UNITS[s]}]" for s in STATE_NAMES] + [f"{s}_cmd [{UNITS[s]}]" for s in INPUT_NAMES]
              + [f"{s} [{UNITS[s]}]" for s in INPUT_NAMES] + [f"{s}_ref [{UNITS[s]}]" for s in STATE_NAMES])
    if files == "minimal":  # no actual inputs, no reference: the viewer falls back to the commands
        keep = list(range(21))
        _write_csv(path / "trajectory.csv", [header[k] for k in keep], table[:, keep])
        return path
    _write_csv(path / "trajectory.csv", header, table)
    X = table[:, 1:13]
    summary = {
        "scenario": name, "controller": "lqr (test fixture)", "status": "completed",
        "message": f"reached t_final = {t_final:g} s",
        "metrics": {"rms_error_yE_m": float(np.sqrt(np.mean((X[:, 10] - table[:, 39]) ** 2))),
                    "max_abs_phi_deg": float(np.degrees(np.abs(X[:, 3]).max())),
                    "max_abs_tilt_deg": float(np.degrees(np.abs(table[:, 25:29]).max()))},
        "events": [{"time": 0.5, "kind": "saturation", "message": "alpha2 command clipped (fixture)"}],
        "params": params.to_dict(), "settings": {"dt": dt, "integrator": "rk4"}, "fixture": True,
    }
    (path / "summary.json").write_text(json.dumps(summary, indent=1))
    if files == "summary":
        return path
    (path / "linear.json").write_text(lin.to_json())
    (path / "analysis.json").write_text(json.dumps(tq.analyze(lin).to_dict()))
    (path / "lqr.json").write_text(json.dumps({
        "K": K.tolist(), "state_names": list(STATE_NAMES), "input_names": list(INPUT_NAMES),
        "poles": [[float(z.real), float(z.imag)] for z in poles], "Q": Q.tolist(), "R": R.tolist(),
        "convention": "u = u0 - K (x - x0)", "dt": None}))
    # The linear closed loop driven by the same reference, against the nonlinear flight.
    Acl, BK = lin.A - lin.B @ K, lin.B @ K
    t = table[:, 0]
    XL = np.zeros_like(X)
    for k in range(len(t) - 1):
        h, x = t[k + 1] - t[k], XL[k]
        g = lambda s, x: Acl @ x + BK @ _reference(s, y1)  # noqa: E731
        k1 = g(t[k], x)
        k2 = g(t[k] + h / 2, x + h / 2 * k1)
        k3 = g(t[k] + h / 2, x + h / 2 * k2)
        k4 = g(t[k] + h, x + h * k3)
        XL[k + 1] = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    cols, data = ["t [s]"], [t]
    for k, s in enumerate(STATE_NAMES):
        cols += [f"{s}_linear [{UNITS[s]}]", f"{s}_nonlinear [{UNITS[s]}]"]
        data += [XL[:, k], X[:, k]]
    _write_csv(path / "linear_vs_nonlinear.csv", cols, np.column_stack(data))
    return path


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    base = tmp_path_factory.mktemp("flights")
    return {"all": make_flight(base / "sideways"), "minimal": make_flight(base / "bare", files="minimal"),
            "summary": make_flight(base / "short", name="short hop", files="summary", t_final=2.0, y1=0.5)}


@pytest.fixture(scope="module")
def report(flights, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    path = build_report([flights["all"], flights["minimal"], flights["summary"]], out=out)
    return path, path.read_text("utf-8")


# ---------------------------------------------------------------------------------- reading
def test_csv_columns_are_found_by_header_name(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text(' "zE [m]" ,t [s],  phi[rad] ,extra,Omega1_cmd [rad/s]\n1,0,0.5,7,400\n2,0.1,0.25,8,401\n')
    tab = read_csv(p)
    assert tab.names == ("zE", "t", "phi", "extra", "Omega1_cmd")
    assert tab.units == {"zE": "m", "t": "s", "phi": "rad", "extra": "", "Omega1_cmd": "rad/s"}
    assert tab["t"].tolist() == [0.0, 0.1] and tab["zE"].tolist() == [1.0, 2.0] and tab["phi"][1] == 0.25
    with pytest.raises(InputError, match="no column 'psi'"):
        tab["psi"]


@pytest.mark.parametrize("text, fragment", [
    ("t [s],t [s]\n0,1\n", "appears twice"),
    ("t [s],x\n0,abc\n", "line 2: a cell is not a number"),
    ("t [s],x\n0,1\n0.1\n", "line 3: 1 cells, header has 2"),
    ("", "empty file"),
])
def test_malformed_csv_is_one_line_error_naming_the_file(tmp_path, text, fragment):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=re.escape(fragment)) as exc:
        read_csv(p)
    assert "bad.csv" in str(exc.value) and "\n" not in str(exc.value)


def test_trajectory_from_a_folder(flights):
    run = load_run(flights["all"])
    assert run.name == "sideways"
    X, U, Uc, ref = run.states(), run.inputs(), run.commands(), run.reference()
    assert X.shape == (501, 12) and U.shape == Uc.shape == (501, 8) and ref.shape == (501, 12)
    assert X[-1, 10] == pytest.approx(2.0, abs=0.1)            # moved 2 m along y
    assert np.abs(X[:, 3:5]).max() < 0.02                       # with a level body
    assert np.abs(U[:, 5]).max() > 0.2                          # by tilting rotors 2 and 4
    assert not np.array_equal(U, Uc)                            # actuators lag the commands
    assert run.linear["state_names"] == list(STATE_NAMES) and run.lqr is not None
    assert run.analysis is not None and run.linear_vs_nonlinear is not None
    assert run.metrics()["max_abs_tilt_deg"] > 10 and run.events()[0]["kind"] == "saturation"


def test_optional_files_may_be_missing(flights):
    run = load_run(flights["minimal"])
    assert run.summary == {} and run.name == "bare"
    assert run.linear is run.analysis is run.lqr is run.linear_vs_nonlinear is None
    assert run.reference() is None and run.metrics() == {} and run.events() == []
    np.testing.assert_array_equal(run.inputs(), run.commands())  # no actual inputs: the commands


def test_missing_folder_or_trajectory_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not a folder"):
        load_run(tmp_path / "nope")
    with pytest.raises(InputError, match="no trajectory.csv"):
        load_run(tmp_path)
    (tmp_path / "trajectory.csv").write_text("t [s],p [rad/s]\n0,0\n")
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(InputError, match="summary.json: not valid JSON"):
        load_run(tmp_path)


# ---------------------------------------------------------------------------------- vehicle data
def test_parameter_sources_come_from_the_preset_comments():
    sources, notes = param_sources()
    assert set(sources) == set(P.to_dict())
    assert sources["m"] == "RotorS hummingbird: mass"
    assert sources["b"].startswith("RotorS hummingbird: moment_constant")  # the unit is stripped
    assert sources["JM"].startswith("T. Luukkonen")
    assert any("RotorS = ETH ASL rotors_simulator" in n for n in notes)


def test_parameter_rows_mark_values_that_differ_from_the_preset():
    rows, _ = parameter_rows(P.replace(m=1.0))
    by = {r.name: r for r in rows}
    assert by["m"].source.startswith("user value") and by["l"].source == "RotorS hummingbird: arm_length"
    rows, _ = parameter_rows(P, toml_text="m = 0.68  # kg  weighed on the lab scale\n")
    assert {r.name: r for r in rows}["m"].source == "weighed on the lab scale"


def test_maximum_tilted_hover_attitude_of_the_default_vehicle():
    for axis in ("pitch", "roll"):
        angle, reason = max_tilted_hover(P, axis)
        assert math.degrees(angle) == pytest.approx(79.34, abs=0.005)
        assert "must tilt more than 90 deg" in reason
    # docs/model.md: tan(theta) = l / (2 b / kp) where one rotor's vertical thrust reaches zero
    assert math.degrees(max_tilted_hover(P)[0]) == pytest.approx(math.degrees(math.atan(P.l * P.kp / (2 * P.b))), abs=1e-6)


def test_errata_data_equals_the_table_in_docs():
    doc = ROOT / "docs" / "model.md"
    if not doc.is_file():
        pytest.skip("docs/model.md is not beside the package")
    sec = doc.read_text("utf-8").split("## 3. Errata", 1)[1].split("\n### ", 1)[0]
    lines = [ln for ln in sec.splitlines() if ln.startswith("|")][2:]
    table = [tuple(c.strip() for c in ln.strip().strip("|").split(" | ")) for ln in lines]
    assert table == [tuple(e) for e in errata_rows()], (
        "docs/model.md section 3 and tiltquad/report/_errata.py disagree: update the data")
    assert len(ERRATA) >= 13


# ---------------------------------------------------------------------------------- geometry
def test_viewer_geometry_follows_the_model_conventions():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 12)) * 0.4
    u = np.column_stack([rng.uniform(300, 600, (5, 4)) * (1, -1, 1, -1), rng.uniform(-1, 1, (5, 4))])
    g = vehicle_pose(x, u, P, scale=1.5)
    R = tq.rotation_matrix(x[:, 3:6])
    from tiltquad.model import rotor_axes, rotor_positions

    np.testing.assert_allclose(g.axes, np.einsum("nij,nrj->nri", R, rotor_axes(u[:, 4:8])), atol=1e-14)
    np.testing.assert_allclose(g.hubs, x[:, None, 9:12] + 1.5 * np.einsum("nij,rj->nri", R, rotor_positions(P)),
                               atol=1e-14)
    np.testing.assert_allclose(g.thrust, P.kp * u[:, :4] ** 2)
    arrows = g.tips - g.hubs
    np.testing.assert_allclose(np.linalg.norm(arrows, axis=-1), 1.5 * P.l * g.thrust / (P.m * P.g / 4))
    np.testing.assert_allclose(np.einsum("nrk,nrk->nr", arrows, g.axes), np.linalg.norm(arrows, axis=-1))
    rims = g.discs - g.hubs[:, :, None, :]
    assert np.abs(np.einsum("nrkj,nrj->nrk", rims, g.axes)).max() < 1e-12   # discs are normal to the axes
    # Yaw 90 deg: arm 1 points along +y_I; its rotor tilted by +0.3 rad leans outwards, along +y_I.
    x1 = np.zeros(12)
    x1[5] = math.pi / 2
    g1 = vehicle_pose(x1, [440, -440, 440, -440, 0.3, 0, 0, 0], P)
    np.testing.assert_allclose(g1.hubs[0, 0], [0, P.l, 0], atol=1e-15)
    np.testing.assert_allclose(g1.axes[0, 0], [0, math.sin(0.3), math.cos(0.3)], atol=1e-15)


def test_frames_are_decimated_evenly_in_time():
    t = np.linspace(0, 10, 5001)
    idx = frame_indices(t, 200)
    assert len(idx) <= 200 and idx[0] == 0 and idx[-1] == 5000 and np.all(np.diff(idx) > 0)
    assert np.ptp(np.diff(t[idx])) < 0.01
    np.testing.assert_array_equal(frame_indices(t[:50], 200), np.arange(50))


# ---------------------------------------------------------------------------------- the page
class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        d = dict(attrs)
        self.tags.append((tag, d))
        if "id" in d:
            self.ids.add(d["id"])


def _parse(text: str) -> _Tags:
    p = _Tags()
    p.feed(text)
    return p


def test_report_is_one_self_contained_file(report):
    path, text = report
    assert path.name == "report.html" and path.stat().st_size < 12_000_000
    tags = _parse(text).tags
    for tag, attrs in tags:
        for key in ("src", "href", "data", "poster", "srcset", "action"):
            value = (attrs.get(key) or "").strip().lower()
            assert not value.startswith(("http:", "https:", "//", "ftp:")), (tag, key, value)
        if tag == "script":
            assert "src" not in attrs, "every script is embedded"
        if tag == "link":
            assert attrs.get("rel") not in ("stylesheet", "preload", "modulepreload", "import"), attrs
    assert not any(tag in ("iframe", "object", "embed") for tag, _ in tags)
    # Outside the scripts (plotly.js holds map-tile URLs in strings it never uses here), no markup
    # or style points off the page.
    markup = re.sub(r"<script\b[^>]*>.*?</script>", "", text, flags=re.S | re.I)
    assert not re.search(r"""(?:src|href)\s*=\s*["']?\s*(?:https?:)?//""", markup, re.IGNORECASE)
    assert not re.search(r"@import|url\(\s*['\"]?\s*(?:https?:)?//", markup, re.IGNORECASE)
    # The browser itself refuses any network access from this page.
    csp = next(a for t, a in tags if t == "meta" and a.get("http-equiv") == "Content-Security-Policy")["content"]
    directives = {d.split()[0]: d.split()[1:] for d in csp.split(";") if d.strip()}
    for d in ("default-src", "connect-src", "object-src", "base-uri", "form-action", "frame-src"):
        assert directives[d] == ["'none'"], d
    assert directives["img-src"] == ["data:", "blob:"]
    # Scripts only by hash: the page's one inline script and plotly.js, which it inflates from the
    # octet-stream block and inserts (so no injected script, inline event handler or javascript:
    # URL could run, and the browser checks the inflated text against the hash).
    inline = re.findall(r"<script>(.*?)</script>", text, flags=re.S)
    assert len(inline) == 1 == sum(1 for t, a in tags if t == "script" and not a.get("type"))
    packed = re.search(r'<script type="application/octet-stream" id="tq-plotly-js">(.*?)</script>', text, re.S)
    plotly_js = inflate_b64(packed.group(1)).decode("utf-8")
    from plotly.offline import get_plotlyjs

    assert plotly_js == get_plotlyjs()
    hashes = sorted("'sha256-" + base64.b64encode(hashlib.sha256(js.encode()).digest()).decode() + "'"
                    for js in inline + [plotly_js])
    assert sorted(directives["script-src"]) == hashes


def test_report_has_every_section(report):
    _, text = report
    ids = _parse(text).ids
    for sid in ("vehicle", "derived", "model", "errata", "linear-model", "operating-point", "matrix-a", "matrix-b",
                "eigenvalues", "controllability", "controller", "gains", "closed-loop-poles", "flights",
                "flight-1-sideways", "flight-2-bare", "flight-3-short-hop", "viewer-0", "viewer-1", "viewer-2"):
        assert sid in ids, sid
    for number in ("1", "2", "3", "4", "5", "6", "7", "8", "9-11", "12", "13", "14", "15", "16", "17", "18"):
        assert f"eq-{number}" in ids
    assert text.count("<math") > 30 and 'display="block"' in text           # MathML, no script
    assert "79.34" in text                                                     # max tilted hover
    assert "441.68" in text and "RotorS hummingbird: mass" in text             # hover speed, sources
    assert text.count("<tr><td class=\"num\">") >= len(ERRATA)                 # the errata rows
    assert "test_eq16_printed_kinematics_contradict_rotation" in text
    assert 'class="matrix" aria-label="A"' in text and 'class="matrix" aria-label="B"' in text
    assert "rms_error_yE_m" in text and "alpha2 command clipped (fixture)" in text
    assert "Not recorded (no <code>linear_vs_nonlinear.csv</code>)" in text   # the folders without it
    assert "not recorded</dt><dd>linear.json, analysis.json, lqr.json, linear_vs_nonlinear.csv, summary.json" in text


def _figures(text: str) -> dict[str, dict]:
    """The page's figures by id, read from its compressed payload (arrays as numpy arrays)."""
    return figures_of(text)


def figures_of(text: str) -> dict[str, dict]:
    m = re.search(r'<script type="application/octet-stream" id="tq-figures" data-count="(\d+)">(.*?)</script>',
                  text, re.S)
    figs = unpack_figures(m.group(2))
    assert len(figs) == int(m.group(1))
    return {f"fig{k}": f for k, f in enumerate(figs)}


def test_viewer_frames_draw_the_vehicle(report):
    _, text = report
    figs = _figures(text)
    viewers = [f for f in figs.values() if "frames" in f]
    assert len(viewers) == 3
    v = viewers[0]
    assert 1 < len(v["frames"]) <= 200 and len(v["frames"]) == len(v["times"])
    assert v["times"][0] == 0.0 and v["times"][-1] == pytest.approx(5.0) and np.all(np.diff(v["times"]) > 0)
    names = [d.get("name") for d in v["data"]]
    assert {"ground grid", "reference path", "path flown", "body", "arms 2, 3, 4"} <= set(names)
    assert any(n and n.startswith("rotors") for n in names) and any(n and n.startswith("thrust k") for n in names)
    moving = v["frames"][0]["traces"]
    assert len(moving) == 8 and all(len(fr["data"]) == 8 for fr in v["frames"])
    assert v["layout"]["scene"]["xaxis"]["autorange"] is False  # fixed axes: the camera never jumps
    assert "reference path" not in [d.get("name") for d in viewers[1]["data"]]  # the bare run has none


def test_untrusted_text_is_escaped(tmp_path, flights):
    import shutil

    d = tmp_path / "evil"
    shutil.copytree(flights["summary"], d)
    s = json.loads((d / "summary.json").read_text())
    s.update(scenario="<script>alert(1)</script>", message="</script><b>x", status="diverged",
             metrics={"a<b": float("nan"), "n": None, "big": 1e300}, events=[{"time": 1, "kind": "ground"}],
             params={"m": "heavy"}, nested={"k": [1, 2, {"z": None}]})
    (d / "summary.json").write_text(json.dumps(s))
    text = build_report([d], out=tmp_path / "out").read_text()
    assert "<script>alert(1)</script>" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "</script><b>x" not in text and 'class="badge bad"' in text
    assert "NaN" in text and "nested" in text


def test_report_of_no_flights_shows_the_design(tmp_path):
    text = build_report([], out=tmp_path / "r.html").read_text()
    assert (tmp_path / "r.html").is_file()
    assert "computed for this report: level hover" in text and "No simulation folders were given." in text
    assert "No controller design recorded" in text and 'aria-label="A"' in text


def test_vehicle_from_a_params_file_with_its_sources(tmp_path, flights):
    toml = P.replace(m=0.9).to_toml().replace("m = 0.9", "m = 0.9  # kg  with the camera payload")
    (tmp_path / "v.toml").write_text(toml)
    text = build_report([flights["summary"]], params=tmp_path / "v.toml", out=tmp_path).read_text()
    assert "with the camera payload" in text and f"file {tmp_path / 'v.toml'}" in text
    assert "this flight&#39;s vehicle differs from the one above: m = 0.68 kg" in text


def test_partial_and_diverged_trajectories(tmp_path):
    part = tmp_path / "part"
    part.mkdir()
    _write_csv(part / "trajectory.csv", ["t [s]", "xE [m]", "yE [m]", "zE [m]"],
               np.column_stack([np.linspace(0, 1, 11), np.zeros(11), np.linspace(0, 1, 11), np.zeros(11)]))
    div = make_flight(tmp_path / "div", files="summary", t_final=1.0)
    lines = (div / "trajectory.csv").read_text().splitlines()
    cells = lines[60].split(",")
    lines[60:] = [",".join(["nan" if k else c for k, c in enumerate(cells)])] * (len(lines) - 60)
    (div / "trajectory.csv").write_text("\n".join(lines) + "\n")
    text = build_report([part, div], out=tmp_path / "out").read_text()
    assert "The trajectory has no full state and input columns to animate." in text
    v = [f for f in _figures(text).values() if "frames" in f]
    assert len(v) == 1 and v[0]["times"][-1] == pytest.approx(0.58)  # drawn up to the last finite sample


# ---------------------------------------------------------------------------------- static figures
def test_static_figures_png_and_svg(tmp_path, flights):
    files = build_static([flights["all"]], tmp_path / "fig", dpi=40)
    files += build_static([flights["minimal"]], tmp_path / "fig", formats=("svg",))
    names = {(p.parent.name, p.name) for p in files}
    for stem in ("states", "inputs", "path3d", "linear_vs_nonlinear", "gains"):
        assert ("sideways", f"{stem}.png") in names and ("sideways", f"{stem}.svg") in names
    assert ("bare", "states.svg") in names and ("bare", "path3d.svg") in names
    assert ("bare", "gains.svg") not in names and ("bare", "linear_vs_nonlinear.svg") not in names
    for p in files:
        head = p.read_bytes()[:200]
        assert head.startswith(b"\x89PNG") if p.suffix == ".png" else b"<svg" in head
    flat = build_static([flights["minimal"]], tmp_path / "flat", formats=("svg",), subfolders=False)
    assert sorted(p.name for p in flat) == ["inputs.svg", "path3d.svg", "states.svg"]
    assert all(p.parent == tmp_path / "flat" for p in flat)
    with pytest.raises(ValueError, match="unknown figure format"):
        build_static([flights["minimal"]], tmp_path / "x", formats=("gif",))


# ---------------------------------------------------------------------------------- Monte Carlo folders
@pytest.fixture(scope="module")
def mc_dir(tmp_path_factory):
    pytest.importorskip("pyarrow", reason="Monte Carlo folders need pyarrow")
    from tiltquad.montecarlo import montecarlo

    out = tmp_path_factory.mktemp("mc") / "mc"
    montecarlo("hover-recovery", n=16, uncertainty=None, seed=1, controller="lqi", out_dir=out, t_final=1.0,
               plots=False)
    return out


def _pct(v: float) -> str:
    return f"{100 * v:.4g}"


def test_montecarlo_folder_is_recognised(mc_dir, flights, tmp_path):
    from tiltquad.report import MonteCarloRun, Run, is_montecarlo_dir, load_folder

    assert is_montecarlo_dir(mc_dir) and not is_montecarlo_dir(flights["all"]) and not is_montecarlo_dir(tmp_path)
    mc = load_folder(mc_dir)
    assert isinstance(mc, MonteCarloRun) and isinstance(load_folder(flights["all"]), Run)
    assert mc.format.startswith("tiltquad.MonteCarlo/") and mc.name == "hover-recovery"
    assert mc.results is not None and len(mc.results["sample"]) == 16 and "param_m" in mc.results
    # A campaign that has not finished (no summary.json) is a one-line input error.
    import shutil

    bad = tmp_path / "unfinished"
    bad.mkdir()
    shutil.copy(mc_dir / "manifest.json", bad / "manifest.json")
    with pytest.raises(InputError, match="has not finished"):
        build_report([bad], out=tmp_path / "out")
    # Another program's manifest.json is not a Monte Carlo folder (and, without a trajectory, an error).
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text('{"format": "something/1"}')
    assert not is_montecarlo_dir(other)
    with pytest.raises(InputError, match="trajectory.csv"):
        build_report([other], out=tmp_path / "out")


def test_montecarlo_section_shows_the_summary(mc_dir, flights, tmp_path, monkeypatch):
    import tiltquad.montecarlo as _pkg_attr  # noqa: F401 - (the package exports the function too)
    import sys

    mcmod = sys.modules["tiltquad.montecarlo"]
    s = json.loads((mc_dir / "summary.json").read_text())

    def no(*a, **k):
        raise AssertionError("the report must only read the Monte Carlo files")

    for name in ("montecarlo", "summarize", "wilson_interval", "success_mask"):
        monkeypatch.setattr(mcmod, name, no)
    path = build_report([flights["all"], mc_dir], out=tmp_path / "out")
    text = path.read_text("utf-8")
    ids = _parse(text).ids
    for sid in ("flights", "flight-1-sideways", "viewer-0", "montecarlo", "montecarlo-1-hover-recovery",
                "montecarlo-1-hover-recovery-status", "montecarlo-1-hover-recovery-percentiles",
                "montecarlo-1-hover-recovery-worst"):
        assert sid in ids, sid
    assert "6. Monte Carlo" in text and 'href="#montecarlo-1-hover-recovery"' in text
    succ = s["success"]
    lo, hi = succ["ci95"]
    assert (f"Success rate <b>{_pct(succ['rate'])} %</b> ({succ['k']} of {s['n']} flights), "
            f"95 % interval [{_pct(lo)} %, {_pct(hi)} %] (Wilson score)") in text
    assert succ["criterion"].replace("<", "&lt;") in text
    for status, count in s["status"].items():
        assert f'<span class="badge {"ok" if status == "completed" else "bad"}">{status}</span></td>' \
               f'<td class="num">{count}</td>' in text
    p = s["percentiles"]["final_position_error_m"]
    assert (f"<td><code>final_position_error_m</code></td><td>m</td><td class=\"num\">{p['p5']:.5g}</td>"
            f"<td class=\"num\">{p['p50']:.5g}</td><td class=\"num\">{p['p95']:.5g}</td>") in text
    q = s["inputs"]["param_m"]
    assert f"<td><code>param_m</code></td><td>kg</td><td class=\"num\">{q['p5']:.5g}</td>" in text
    w = s["worst"][0]
    assert (f"<tr><td class=\"num\">{w['sample']}</td><td class=\"num\">{w['status']}</td>"
            f"<td class=\"num\">{w['final_position_error_m']:.5g}</td>") in text
    assert s["run"]["uncertainty"]["description"] in text and "<dt>controller</dt><dd>lqi</dd>" in text
    # the fidelity flown, and what drives the failures (the summary's ranking, strongest first)
    assert f"<dt>fidelity</dt><dd>{s['run']['fidelity']}</dd>" in text
    top = s["drivers"]["ranking"][0]
    assert "What drives the failures" in text and f"<td><code>{top['variable']}</code>" in text
    assert f"{top['rho']:.3g}" in text
    # Plotly: the histogram with the tolerance line, error vs mass and vs wind speed.
    figs = [f for f in _figures(text).values() if "final position error" in str(f["layout"].get("title"))]
    titles = [f["layout"]["title"]["text"] for f in figs]
    assert titles == ["final position error, 16 flights", "final position error vs m [kg]",
                      "final position error vs horizontal wind speed [m/s]"]
    assert any(sh.get("x0") == succ["tol_m"] for sh in figs[0]["layout"]["shapes"])
    assert all(any(sh.get("y0") == succ["tol_m"] for sh in f["layout"]["shapes"]) for f in figs[1:])
    assert {d["name"] for d in figs[1]["data"]} <= {"success", "failure"}
    # Still one self-contained page: plotly once (packed), the page's script once.
    tags = _parse(text).tags
    assert sum(1 for t, a in tags if t == "script" and not a.get("type")) == 1
    assert sum(1 for t, a in tags if t == "script" and a.get("id") == "tq-plotly-js") == 1
    assert not any(t == "script" and "src" in a for t, a in tags)


def test_montecarlo_warnings_reach_the_report_escaped(mc_dir, tmp_path):
    """The campaign's warnings (e.g. no integral action under steady wind) are in its section,
    escaped like every string read from a file."""
    import shutil

    mc = tmp_path / "mc"
    shutil.copytree(mc_dir, mc)
    s = json.loads((mc / "summary.json").read_text())
    s["warnings"] = ["controller 'lqr' has no integral action <script>alert(1)</script>"]
    (mc / "summary.json").write_text(json.dumps(s))
    text = build_report([mc], out=tmp_path / "out").read_text("utf-8")
    assert "<b>Warning:</b> controller &#39;lqr&#39; has no integral action &lt;script&gt;" in text
    assert "<script>alert(1)" not in text


def test_flight_only_report_has_no_montecarlo_section(report):
    _, text = report
    assert 'id="montecarlo"' not in text and "Monte Carlo" not in text


def test_static_figures_skip_montecarlo_folders(mc_dir, flights, tmp_path):
    files = build_static([mc_dir, flights["minimal"]], tmp_path / "fig", dpi=40, formats=("png",))
    assert files and all("hover-recovery" not in str(f) for f in files)


# ---------------------------------------------------------------------------------- polish (issue 11)
def test_payload_round_trip_shares_identical_arrays_and_prefixes():
    from tiltquad.report._pack import pack_figures

    t = np.linspace(0.0, 1.0, 500, dtype=np.float32)
    path = np.cumsum(np.ones(300, dtype=np.float32))
    figs = [{"data": [{"x": t, "y": np.sin(t)}, {"x": t.copy(), "y": np.arange(7, dtype=np.int32)}],
             "frames": [{"x": path[: k + 1]} for k in range(300)], "layout": {"title": "<b>&"}}]
    back = unpack_figures(pack_figures(figs))[0]
    assert back["layout"]["title"] == "<b>&"
    np.testing.assert_array_equal(back["data"][0]["y"], np.sin(t))
    assert back["data"][1]["y"].dtype == np.int32 and back["data"][1]["y"].tolist() == list(range(7))
    assert [len(f["x"]) for f in back["frames"]] == list(range(1, 301))
    np.testing.assert_array_equal(back["frames"][-1]["x"], path)
    # The copies of t and the 300 prefixes of the path are stored once: the payload is far smaller
    # than 300 separate paths (45 150 floats) would be.
    alone = len(pack_figures([{"frames": [{"x": path[: k + 1].copy()} for k in range(300)]}]))
    assert len(pack_figures([{"frames": figs[0]["frames"]}])) < alone / 3


def test_modes_sorted_slowest_first_with_damping_and_time_constant():
    from tiltquad.report.sections import mode_rows as _modes, sorted_complex as _sorted_complex

    z = _sorted_complex([-5.0, [-1.0, -2.0], [-1.0, 2.0], -0.5])
    assert z == [-0.5, complex(-1, 2), complex(-1, -2), -5.0]
    rows = _modes(z)
    assert len(rows) == 3  # a conjugate pair is one mode
    assert rows[1]["zeta"] == pytest.approx(1 / math.sqrt(5)) and rows[1]["wn"] == pytest.approx(math.sqrt(5))
    assert rows[0]["tau"] == pytest.approx(2.0) and rows[1]["tau"] == pytest.approx(1.0)
    assert _modes([complex(0.5, 0)])[0]["tau"] is None  # unstable: no time constant


def test_criteria_check_the_scenario_targets():
    from tiltquad.report.criteria import check

    ok = {"final_position_error_m": 0.005, "max_abs_phi_deg": 0.2, "max_abs_theta_deg": 0.0, "max_abs_alpha_deg": 9.7}
    rows = check("translate-level", ok, "completed")
    assert [r["ok"] for r in rows] == [True] * 5
    bad = check("translate-level", ok | {"final_position_error_m": 0.03, "max_abs_alpha_deg": float("nan")}, "diverged")
    assert [r["ok"] for r in bad] == [False, False, True, True, None]
    assert check("no-such-scenario", ok, "completed") == []
    # square's 2 cm is the allocation controller's target (its test); the LQR (11 cm) is not judged
    sq = {"final_position_error_m": 0.1136, "max_abs_phi_deg": 0.3}
    rows = check("square", sq, "completed", controller="lqr")
    assert [r["ok"] for r in rows] == [True, None, None] and not any(r["judged"] for r in rows[1:])
    assert "target of the allocation controller" in rows[1]["why"] and "flew lqr: not judged" in rows[1]["why"]
    assert [r["ok"] for r in check("square", sq, "completed", controller="allocation")] == [True, False, True]
    assert [r["ok"] for r in check("gust", {"final_position_error_m": 0.01}, "completed",
                                   controller="lqi + reconfiguration")] == [True, True]
    # a blank controller name (a hand-edited summary.json) raised IndexError
    assert [r["ok"] for r in check("gust", {"final_position_error_m": 0.01}, "completed", controller=" ")] == [True, True]


def test_the_viewer_cuts_positions_beyond_drawing_like_non_finite_ones(tmp_path):
    """xE = 1e300 (or a flight from -1.7e308 to +1.7e308) overflowed the scene's grid (OverflowError)."""
    from tiltquad.report import load_run
    from tiltquad.report.viewer import DRAWN_M, viewer_figure

    src = make_flight(tmp_path / "f", files="summary")
    lines = (src / "trajectory.csv").read_text().splitlines()
    col = lines[0].split(",").index("xE [m]")

    def with_x(values):
        rows = [line.split(",") for line in lines[1:]]
        for r, v in zip(rows, values):
            r[col] = repr(v)
        (src / "trajectory.csv").write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
        return viewer_figure(load_run(src), P)

    n = len(lines) - 1
    # a flight 8 m or more across: the grid step was an int, its NaN separators cast to int garbage
    v = with_x(np.linspace(0.0, 100.0, n).tolist())
    grid = next(tr for tr in v.figure.data if tr.name == "ground grid")
    x = np.asarray(grid.x, dtype=float)
    assert np.isnan(x).any() and 100.0 <= np.nanmax(x) < 1e3
    assert with_x([1e300] * n) is None                                 # nothing drawable
    v = with_x([0.0] * (n // 2) + [1.7e308] * (n - n // 2))            # drawn up to the divergence
    assert v is not None and max(abs(x) for x in v.figure["layout"]["scene"]["xaxis"]["range"]) < DRAWN_M


def test_report_polish_sections(report):
    _, text = report
    assert 'id="closed-loop-modes"' in text and "damping ζ" in text
    assert "Other summary entries" not in text and "<pre>{" not in text
    assert 'class="lvn-caption"' in text or "Not recorded (no <code>linear_vs_nonlinear.csv</code>)" in text
    figs = _figures(text)
    titles = [a["text"] for f in figs.values() for a in f["layout"].get("annotations", []) if "text" in a]
    assert "φ [deg]" in titles and "α<sub>1</sub> [deg]" in titles and "φ [rad]" not in titles
    # the legend sits above the subplot titles
    states = next(f for f in figs.values() if "φ [deg]" in [a.get("text") for a in f["layout"].get("annotations", [])])
    assert states["layout"]["legend"]["y"] > 1.0

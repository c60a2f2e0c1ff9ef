"""Results read well in Python and notebooks: short reprs and HTML tables, pandas/MATLAB/matplotlib
exports of a Trajectory, python-control systems of the linear and the nonlinear model."""

from __future__ import annotations

import re
import sys

import matplotlib
import numpy as np
import pytest
import scipy.io
import scipy.linalg

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.control import riccati
from tiltquad.linearize import to_nlsys
from tiltquad.sim.batch import simulate_batch

matplotlib.use("Agg")

P = tq.VehicleParams.default()
OP = tq.trim(P, attitude=(0.05, 0.17, 0.3), velocity=(1.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def flight():
    return tq.run_scenario("hover-recovery", P, controller="lqr")


@pytest.fixture(scope="module")
def results(flight):
    hv = tq.hover(P)
    lin = tq.linearize(P, hv, states="reduced")
    design = tq.design_default(P, hv, states="reduced", integral=("xE", "yE", "zE"), dt=2e-3)
    ctrl = tq.LQRController(design, P)
    x0 = np.zeros((3, 12))
    x0[:, tq.state.POSITION] = [[0.1, 0, 0], [0, 0.2, 0], [0, 0, -0.1]]
    batch = simulate_batch(P, ctrl, x0=x0, t_final=0.05, dt=1e-3, controller_dt=2e-3, backend="numpy", record_every=10)
    mc = tq.montecarlo("hover-recovery", n=2, uncertainty=None, seed=7, t_final=0.2, plots=False,
                       controller="lqi", engine="loop")
    return {"OperatingPoint": OP, "LinearModel": lin, "Analysis": tq.analyze(lin), "LQRDesign": design,
            "LQRController": ctrl, "Trajectory": flight.trajectory, "ScenarioResult": flight,
            "BatchResult": batch, "MonteCarloResult": mc,
            "Allocation": tq.allocate([1.0, -0.5, 8.0], [0.03, -0.02, 0.01], P, u_now=hv.u, dt=0.02)}


NAMES = ["OperatingPoint", "LinearModel", "Analysis", "LQRDesign", "LQRController", "Trajectory",
         "ScenarioResult", "BatchResult", "MonteCarloResult", "Allocation"]


def test_scenario_spec_repr_has_no_function_address(flight):
    """It printed the reference function's <... at 0x7f...> and the state arrays (649 characters)."""
    text = repr(flight.spec)
    assert text.startswith("ScenarioSpec(name=hover-recovery, t_final=6 s") and len(text) < 400
    assert "0x" not in text and "<function" not in text and "array(" not in text


@pytest.mark.parametrize("name", NAMES)
def test_repr_is_short_and_plain(results, name):
    obj = results[name]
    text = repr(obj)
    assert type(obj).__name__ == name and text.startswith(name + "(") and text.endswith(")")
    assert len(text) < 400 and "0x" not in text
    assert "array(" not in text and "<function" not in text and "\n" not in text
    html = obj._repr_html_()
    assert html.startswith("<table>") and html.endswith("</table>") and f"<b>{name}</b>" in html
    assert "0x" not in html and html.count("<tr>") >= 3


def test_repr_values(results, flight):
    assert "status=converged" in repr(OP) and "attitude=(2.865, 9.74, 17.19) deg" in repr(OP)
    assert "states=reduced (10: p q phi theta u v w xE yE zE)" in repr(results["LinearModel"])
    assert "controllability rank=all 10/10, speeds 10/10, tilts 8/10" in repr(results["Analysis"])
    assert "integral=xE yE zE" in repr(results["LQRDesign"]) and "dt=0.002 s" in repr(results["LQRDesign"])
    assert "LQI digital" in repr(results["LQRController"]) and "k_psi" in repr(results["LQRController"])
    err = flight.metrics["final_position_error_m"]
    assert f"final position error={err:.4g} m" in repr(flight.trajectory)
    assert f"scenario=hover-recovery, controller=lqr, status=completed, final position error [m]={err:.4g}" \
        in repr(flight)
    assert "n=3, t_final=0.05 s" in repr(results["BatchResult"]) and "completed 3" in repr(results["BatchResult"])
    mc = results["MonteCarloResult"]
    assert f"n=2, seed=7, success={100 * mc.success_rate:.1f} %" in repr(mc)


def test_repr_html_escapes():
    from tiltquad._display import summary_html, summary_repr

    class Odd:
        def _summary(self):
            return [("a<b", "x & <y>"), ("long", "z" * 1000)]

    assert "<th style='text-align:left'>a&lt;b</th>" in summary_html(Odd())
    assert "x &amp; &lt;y&gt;" in summary_html(Odd())
    text = summary_repr(Odd())
    assert len(text) == 399 and text.endswith("...)")


# ------------------------------------------------------------------------------ Trajectory exports
def test_to_pandas_has_the_csv_columns_without_units(flight, monkeypatch):
    pytest.importorskip("pandas")
    tr = flight.trajectory
    df = tr.to_pandas()
    cols = list(df.columns)
    assert cols[:4] == ["t", "p", "q", "r"] and cols[12] == "zE" and cols[13] == "Omega1_cmd"
    assert cols[21] == "Omega1" and cols[-1] == "zE_ref" and len(cols) == 41
    assert [c.split(" [")[0] for c in tr.columns()] == cols
    np.testing.assert_array_equal(df.to_numpy(), tr.table())
    assert df.attrs["units"]["t"] == "s" and df.attrs["units"]["Omega1_cmd"] == "rad/s"
    assert df.attrs["units"]["theta_ref"] == "rad" and df.attrs["units"]["zE"] == "m"
    assert df.attrs["status"] == "completed"
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if not installed
    with pytest.raises(tq.InputError, match=r"^Trajectory.to_pandas needs pandas: pip install pandas$"):
        tr.to_pandas()


def test_plot_draws_on_the_given_axis_or_a_new_figure(flight):
    import matplotlib.pyplot as plt

    tr = flight.trajectory
    fig, ax = plt.subplots()
    try:
        assert tr.plot(("theta", "Omega1"), ax=ax) is fig
        labels = [ln.get_label() for ln in ax.lines]
        assert labels == ["theta [deg]", "theta_ref", "Omega1 [rad/s]"]
        np.testing.assert_array_equal(ax.lines[0].get_ydata(), np.degrees(tr.x[:, tq.state.THETA]))
        assert ax.get_xlabel() == "t [s]"
    finally:
        plt.close(fig)
    fig2 = tr.plot()
    try:
        assert len(fig2.axes) == 1 and len(fig2.axes[0].lines) == 6  # xE yE zE and their references
    finally:
        plt.close(fig2)
    with pytest.raises(tq.InputError, match="unknown trajectory column 'Omega9'"):
        tr.plot("Omega9")


def test_save_mat_round_trips(flight, tmp_path):
    tr = flight.trajectory
    path = tr.save_mat(tmp_path / "flight.mat")
    assert path == tmp_path / "flight.mat" and sorted(p.name for p in tmp_path.iterdir()) == ["flight.mat"]
    m = scipy.io.loadmat(path)
    np.testing.assert_array_equal(m["t"].ravel(), tr.t)
    for k in ("x", "u", "u_cmd", "reference"):
        np.testing.assert_array_equal(m[k], getattr(tr, k))
    np.testing.assert_array_equal(m["saturation_time"].ravel(), tr.saturation_time)
    assert [str(s[0]) for s in m["columns"].ravel()] == tr.column_names()
    assert [str(s[0]) for s in m["state_names"].ravel()] == list(tq.STATE_NAMES)
    assert str(m["status"][0]) == "completed"


def test_save_to_a_folder_is_one_line_and_writes_nothing(flight, tmp_path):
    """A folder given for a file: an InputError naming it (the rename failed with a bare
    IsADirectoryError), and no temporary file left in it."""
    lin = tq.linearize(P, tq.hover(P))
    for save in (flight.trajectory.save_mat, lin.save_mat, lin.save_json):
        with pytest.raises(InputError, match="is a folder; give a file name"):
            save(tmp_path)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ python-control
def test_to_statespace_names_the_system():
    lin = tq.linearize(P, tq.hover(P), states="reduced")
    ss = lin.to_statespace(name="hover")
    assert ss.name == "hover" and ss.state_labels == list(lin.state_names)
    assert ss.input_labels == list(tq.INPUT_NAMES) and ss.output_labels == list(lin.output_names)
    np.testing.assert_array_equal(ss.A, lin.A)
    with pytest.raises(tq.InputError, match="name must be a string"):
        lin.to_statespace(name=3)


def test_to_nlsys_is_the_model():
    import control

    sys_ = to_nlsys(P, name="tiltquad")
    assert sys_.name == "tiltquad" and sys_.state_labels == list(tq.STATE_NAMES)
    assert sys_.input_labels == list(tq.INPUT_NAMES) and sys_.output_labels == list(tq.STATE_NAMES)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(size=12) * 0.3
        u = np.r_[rng.uniform(300, 600, 4) * [1, -1, 1, -1], rng.uniform(-0.4, 0.4, 4)]
        np.testing.assert_allclose(sys_.dynamics(0.0, x, u), tq.dynamics(x, u, P), rtol=1e-12, atol=0)
        np.testing.assert_array_equal(sys_.output(0.0, x, u), x)
    # Its (finite-difference) linearization is tiltquad's exact one.
    exact = tq.linearize(P, OP, states="full")
    fd = control.linearize(sys_, OP.x, OP.u, eps=1e-7)
    assert np.abs(fd.A - exact.A).max() <= 1e-6 * np.abs(exact.A).max()
    assert np.abs(fd.B - exact.B).max() <= 1e-6 * np.abs(exact.B).max()
    wind = to_nlsys(P, wind=(1.0, -2.0, 0.5))
    x, u = OP.x, OP.u
    np.testing.assert_array_equal(wind.dynamics(0.0, x, u), tq.dynamics(x, u, P, wind=np.array([1.0, -2.0, 0.5])))
    with pytest.raises(tq.InputError):
        to_nlsys("not params")


def test_riccati_solutions_are_scipys():
    """control/riccati.py solves with scipy (not python-control): same S as scipy to 1e-12."""
    lin = tq.linearize(P, tq.hover(P), states="reduced")
    Q, R = np.eye(10), np.eye(8)
    K, S, _ = riccati.solve(lin.A, lin.B, Q, R, False, "hover")
    S_ref = scipy.linalg.solve_continuous_are(lin.A, lin.B, Q, R)
    np.testing.assert_allclose(S, 0.5 * (S_ref + S_ref.T), rtol=1e-12, atol=1e-12 * np.abs(S_ref).max())
    Ad, Bd = riccati.zoh(lin.A, lin.B, 0.01)
    Kd, Sd, _ = riccati.solve(Ad, Bd, Q, R, True, "hover")
    Sd_ref = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    np.testing.assert_allclose(Sd, 0.5 * (Sd_ref + Sd_ref.T), rtol=1e-12, atol=1e-12 * np.abs(Sd_ref).max())
    with open(riccati.__file__, encoding="utf-8") as f:
        src = f.read()
    assert not re.search(r"^\s*(import|from)\s+control\b", src, re.M)

"""Exact linearization: Jacobians vs finite differences, layouts, exports."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import scipy.io
import sympy as sp

import tiltquad as tq
from tiltquad import symbolic

P = tq.VehicleParams.default()
DEG = math.pi / 180

POINTS = {
    "level hover": dict(),
    "10 deg pitched hover": dict(attitude=(0.0, 10 * DEG, 0.0)),
    "20 deg rolled hover": dict(attitude=(20 * DEG, 0.0, 0.0)),
    "3 m/s forward": dict(velocity=(3.0, 0.0, 0.0)),
}


def central_jacobian(f, z, h):
    return np.array([(f(z + h[j] * e) - f(z - h[j] * e)) / (2 * h[j]) for j, e in enumerate(np.eye(len(z)))]).T


def assert_jacobian_matches_fd(J, f, z):
    """Every column agrees with a central difference for some step of the sweep (truncation error
    falls as h², rounding grows as 1/h), to rtol 1e-6 of the column's scale."""
    for j in range(len(z)):
        scale = max(1.0, np.abs(J[:, j]).max())
        best = np.inf
        for h in 10.0 ** -np.arange(2, 8):
            step = np.zeros(len(z))
            step[j] = h * (1 + abs(z[j]))
            col = (f(z + step) - f(z - step)) / (2 * step[j])
            best = min(best, np.abs(col - J[:, j]).max() / scale)
        assert best < 1e-6, (j, best)


@pytest.mark.parametrize("name", list(POINTS))
def test_exact_jacobians_match_finite_differences(name):
    op = tq.trim(P, **POINTS[name])
    lin = tq.linearize(P, op, states="full")
    assert_jacobian_matches_fd(lin.A, lambda x: tq.dynamics(x, op.u, P), op.x.copy())
    assert_jacobian_matches_fd(lin.B, lambda u: tq.dynamics(op.x, u, P), op.u.copy())
    assert lin.state_names == tq.STATE_NAMES and lin.input_names == tq.INPUT_NAMES
    np.testing.assert_array_equal(lin.x0, op.x)


def test_reduced_is_the_subblock_at_level_hover():
    op = tq.hover(P)
    full, red = tq.linearize(P, op, states="full"), tq.linearize(P, op, states="reduced")
    idx = [tq.STATE_NAMES.index(n) for n in tq.state.REDUCED_STATE_NAMES]
    assert red.state_names == tq.state.REDUCED_STATE_NAMES == ("p", "q", "phi", "theta", "u", "v", "w", "xE", "yE", "zE")
    np.testing.assert_array_equal(red.A, full.A[np.ix_(idx, idx)])
    np.testing.assert_array_equal(red.B, full.B[idx])
    np.testing.assert_array_equal(red.x0, op.x[idx])
    # the dropped rows/columns are a decoupled block: r, psi feed nothing else
    assert np.all(full.A[np.ix_(idx, [2, 5])] == 0.0)


@pytest.mark.parametrize("name, fragment", [
    ("10 deg pitched hover", "d(phi_dot)/d(r)"),
    ("20 deg rolled hover", "d(theta_dot)/d(r)"),
    ("3 m/s forward", "d(yE_dot)/d(psi)"),
])
def test_reduced_layout_refused_where_r_psi_couple(name, fragment):
    op = tq.trim(P, **POINTS[name])
    with pytest.raises(tq.LinearizationError, match="states='full'") as err:
        tq.linearize(P, op, states="reduced")
    assert fragment in str(err.value)


def test_symbolic_hover_model_evaluates_to_numeric():
    hv = symbolic.hover_linear_model()
    S = symbolic.symbols()
    vals = S.param_values(P)
    red = tq.linearize(P, tq.hover(P), states="reduced")
    np.testing.assert_allclose(np.array(hv.A_reduced.subs(vals), dtype=float), red.A, rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.array(hv.B_reduced.subs(vals), dtype=float), red.B, rtol=1e-12, atol=0)


def test_linear_system_returns_its_own_matrices():
    """The differentiate-and-compile machinery on a hand-built linear system ẋ = A x + B u + c."""
    rng = np.random.default_rng(20)
    A0, B0, c0 = rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), rng.normal(size=3)
    x, u = sp.symbols("x0:3"), sp.symbols("u0:2")
    f = sp.Matrix(A0.tolist()) * sp.Matrix(x) + sp.Matrix(B0.tolist()) * sp.Matrix(u) + sp.Matrix(c0.tolist())
    jac = symbolic.compile_jacobians(f, x, u)
    for _ in range(3):
        A, B = jac(rng.normal(size=3).tolist(), rng.normal(size=2).tolist())
        np.testing.assert_allclose(A, A0, rtol=1e-14)
        np.testing.assert_allclose(B, B0, rtol=1e-14)


def test_exports_round_trip(tmp_path):
    lin = tq.linearize(P, tq.trim(P, attitude=(0.1, -0.05, 0.3)), states="full")
    # python-control
    ss = lin.to_statespace()
    np.testing.assert_array_equal(ss.A, lin.A)
    np.testing.assert_array_equal(ss.B, lin.B)
    assert ss.state_labels == list(tq.STATE_NAMES) and ss.input_labels == list(tq.INPUT_NAMES)
    assert ss.output_labels == list(tq.STATE_NAMES)
    # MATLAB / scipy
    path = lin.save_mat(tmp_path / "lin.mat")
    m = scipy.io.loadmat(path)
    for k in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(m[k], getattr(lin, k))
    np.testing.assert_array_equal(m["x0"].ravel(), lin.x0)
    np.testing.assert_array_equal(m["u0"].ravel(), lin.u0)
    assert [str(s[0]) for s in m["state_names"].ravel()] == list(tq.STATE_NAMES)
    assert [str(s[0]) for s in m["input_names"].ravel()] == list(tq.INPUT_NAMES)
    assert json.loads(str(m["metadata_json"][0])) == dict(lin.metadata)  # residual and status kept
    full = tq.linearize(P, tq.hover(P), states="full", fidelity="full")
    m = scipy.io.loadmat(full.save_mat(tmp_path / "full.mat"))
    meta = json.loads(str(m["metadata_json"][0]))
    assert meta == pytest.approx(dict(full.metadata)) and meta["fidelity"] == "full"
    # JSON
    back = tq.LinearModel.from_json(lin.to_json())
    for k in ("A", "B", "C", "D", "x0", "u0"):
        np.testing.assert_array_equal(getattr(back, k), getattr(lin, k))
    assert back.state_names == lin.state_names and back.states is tq.Layout.FULL
    d = json.loads(lin.to_json())
    assert len(d["A"]) == 12 and len(d["A"][0]) == 12 and d["state_names"][5] == "psi"
    # LaTeX
    tex = lin.to_latex()
    assert tex.count("\\begin{bmatrix}") == 2 and "\\Omega_{1}" in tex


def test_frozen_and_validated():
    lin = tq.linearize(P, tq.hover(P))
    with pytest.raises(ValueError):
        lin.A[0, 0] = 1.0
    with pytest.raises(ValueError, match="shape"):
        tq.LinearModel(A=np.zeros((2, 2)), B=np.zeros((2, 1)), C=np.eye(2), D=np.zeros((2, 1)),
                       state_names=("a", "b", "c"), input_names=("u",), output_names=("a", "b"),
                       x0=np.zeros(2), u0=np.zeros(1))
    with pytest.raises(tq.LinearizationError, match="'half'"):
        tq.linearize(P, tq.hover(P), states="half")
    # the reduced layout's operating point is read-only too (it was a writable copy)
    with pytest.raises(ValueError):
        lin.x0[0] = 99.0


def test_models_compare_and_hash_by_value():
    """== raised "truth value of an array is ambiguous" and hash() "unhashable ndarray"."""
    lin = tq.linearize(P, tq.hover(P))
    back = tq.LinearModel.from_json(lin.to_json())
    assert back == lin and hash(back) == hash(lin) and lin in [back] and len({lin, back}) == 1
    other = tq.linearize(dataclasses.replace(P, m=1.1 * P.m), tq.hover(P))
    assert other != lin and lin != "model"
    assert tq.linearize(P, tq.hover(P), states="full") != lin


@pytest.mark.parametrize("edit, text", [
    (dict(state_names="pqrabcdefghi"), "'state_names' = 'pqrabcdefghi': must be a list of strings"),
    (dict(state_names=5), "'state_names' = 5: must be a list of strings"),
    (dict(input_names=None), "'input_names' = None: must be a list of strings"),
    (dict(state_names=["p"] * 12), "LinearModel.state_names: 'p' appears twice"),
    (dict(states="reduced"), "LinearModel.states = 'reduced' needs the states p q phi theta"),
])
def test_malformed_model_json_is_refused_in_one_line(edit, text):
    """A string of names was split into characters, None or a number gave a TypeError, 12 states
    labelled 'reduced' failed later inside the LQR controller."""
    d = json.loads(tq.linearize(P, tq.hover(P), states="full").to_json())
    with pytest.raises(tq.InputError) as e:
        tq.LinearModel.from_json(json.dumps({**d, **edit}))
    assert text in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(tq.InputError, match="must be an object"):
        tq.LinearModel.from_json("null")


def test_exports_refuse_bad_arguments_in_one_line(tmp_path):
    lin = tq.linearize(P, tq.hover(P))
    cases = [(lambda: lin.save_mat(5), "path = 5: must be a file name"),
             (lambda: lin.save_json(""), "path = '': must be a file name"),
             (lambda: lin.to_latex(digits=-1), "digits = -1: must be an integer >= 1"),
             (lambda: dataclasses.replace(lin, metadata={"a": float("nan")}).to_json(),
              "LinearModel.metadata cannot be written as JSON"),
             (lambda: dataclasses.replace(lin, metadata={"a": object()}).to_json(),
              "LinearModel.metadata cannot be written as JSON")]
    for call, text in cases:
        with pytest.raises(tq.InputError, match=text):
            call()


def test_generated_jacobian_cache(tmp_path):
    """A cold cache generates the code (with SymPy); a warm one loads it without importing SymPy;
    a corrupt entry is regenerated. All three give the same A and B."""
    import os
    import subprocess
    import sys

    code = ("import sys, json, tiltquad as tq; P = tq.VehicleParams.default();"
            "lin = tq.linearize(P, tq.trim(P, attitude=(0.1, 0.2, 0.0)), states='full');"
            "print(json.dumps({'sympy': 'sympy' in sys.modules, 'A': lin.A.tolist(), 'B': lin.B.tolist()}))")
    env = dict(os.environ, TILTQUAD_CACHE=str(tmp_path))
    runs = []
    for step in ("cold", "warm", "corrupt"):
        if step == "corrupt":
            (entry,) = tmp_path.glob("jacobian-*.py")
            entry.write_text("# tiltquad generated Jacobian code: {not json\n")
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout))
    assert [r["sympy"] for r in runs] == [True, False, True]
    for r in runs[1:]:
        assert r["A"] == runs[0]["A"] and r["B"] == runs[0]["B"]
    ref = tq.linearize(P, tq.trim(P, attitude=(0.1, 0.2, 0.0)), states="full")
    np.testing.assert_array_equal(np.array(runs[0]["A"]), ref.A)


def test_seed_is_a_deprecated_alias_of_reduced():
    """DESIGN §4: the old name of the 10-state layout still works, with one DeprecationWarning per call."""
    op = tq.hover(P)
    red = tq.linearize(P, op, states="reduced")
    with pytest.warns(DeprecationWarning, match="states='reduced'") as rec:
        old = tq.linearize(P, op, states="seed")
    assert len(rec) == 1 and rec[0].filename == __file__  # attributed to the caller, not to tiltquad
    assert old.states is tq.Layout.REDUCED and old.state_names == red.state_names
    np.testing.assert_array_equal(old.A, red.A)
    np.testing.assert_array_equal(old.B, red.B)
    with pytest.warns(DeprecationWarning) as rec:
        d = tq.design_default(P, op, states="seed")
    assert len(rec) == 1 and d.states is tq.Layout.REDUCED
    from tiltquad import state
    for old_name, new_name in [("SEED_STATE_NAMES", "REDUCED_STATE_NAMES"), ("SEED_INDEX", "REDUCED_INDEX"),
                               ("N_SEED_STATES", "N_REDUCED_STATES"), ("seed_to_full", "reduced_to_full")]:
        with pytest.warns(DeprecationWarning, match=new_name):
            assert getattr(state, old_name) is getattr(state, new_name)
    with pytest.raises(AttributeError):
        state.NO_SUCH_NAME
    with pytest.raises(tq.InputError, match=r"^unknown state layout 'bad'; choices: 'reduced', 'full'$"):
        tq.Layout("bad")  # the deprecated alias is accepted, not advertised


def test_cli_states_seed_still_reads_as_reduced(capsys):
    from tiltquad.cli import main

    assert main(["linearize", "--states", "reduced", "--format", "json"]) == 0
    new = capsys.readouterr()
    assert main(["linearize", "--states", "seed", "--format", "json"]) == 0
    old = capsys.readouterr()
    assert old.out == new.out and json.loads(old.out)["states"] == "reduced"
    assert old.err.strip() == "tiltquad: warning: --states seed is deprecated; use --states reduced (the same 10 states)"
    assert main(["linearize", "--help"]) == 0
    assert "seed" not in capsys.readouterr().out


def test_metadata_residual_is_measured_on_the_model_linearized():
    """The residual is max |x_dot - x_dot_required| of these params at this point (it was copied from
    the operating point: 0.0 for a hover trimmed for a 3x heavier vehicle, where it is 3.14)."""
    import dataclasses

    P = tq.VehicleParams.default()
    op = tq.hover(P)
    light = dataclasses.replace(P, m=1.0)
    expect = float(np.abs(tq.dynamics(op.x, op.u, light)).max())
    assert expect > 1.0
    for states in ("reduced", "full"):
        assert tq.linearize(light, op, states=states).metadata["residual"] == expect
    moving = tq.trim(P, attitude=(0.0, 0.2, 0.0), velocity=(1.0, 0.0, 0.0))
    assert tq.linearize(P, moving, states="full").metadata["residual"] <= 1e-12  # position rates = velocity

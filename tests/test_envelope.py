"""Envelope: wrench-set support vs brute force on model.body_wrench, containment, margin, hover
envelope (closed-form largest pitch, agreement with trim), hover after failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltquad import model
from tiltquad.envelope import failed_hover, hover_envelope, wrench_set
from tiltquad.errors import InputError, TrimError
from tiltquad.params import VehicleParams
from tiltquad.state import SPIN_SIGNS
from tiltquad.trim import trim

P = VehicleParams.default()
P0 = P.replace(g=0.0)  # body_wrench at rest with g = 0 is the rotor wrench alone
CASES = [((), None), ((1,), None), ((2, 4), None), ((), {1: 0.3}), ((3,), {2: -P.alpha_max})]


def _rotor_wrench(u):
    F, M = model.body_wrench(np.zeros(12), u, P0)
    return np.concatenate([F, M], axis=-1)


def _rotor_values(D, i, z, a):
    """d·w of rotor i alone at speed fraction z and tilt a (arrays (n,)), via model.body_wrench."""
    u = np.zeros((len(z), 8))
    u[:, i] = SPIN_SIGNS[i] * z * P.omega_max
    u[:, 4 + i] = a
    return np.einsum("nj,nj->n", D, _rotor_wrench(u))


def _golden(fun, lo, hi, iters=48):
    """Vectorised golden-section maximisation of fun (n,) -> (n,) on [lo, hi] (n,); the argmax."""
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.copy(), hi.copy()
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iters):
        left = fc >= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        d_new = np.where(left, c, a + r * (b - a))
        c_new = np.where(left, b - r * (b - a), d)
        fd_new = np.where(left, fc, np.nan)
        fc_new = np.where(left, np.nan, fd)
        c, d = c_new, d_new
        fc = np.where(left, fun(c), fc_new)
        fd = np.where(left, fd_new, fun(d))
    return 0.5 * (a + b)


def _brute_support(D, failed, stuck):
    """max d·w over the inputs, for directions D (n, 6), without the closed form: the wrench is a
    sum over rotors, so each rotor's (speed fraction, tilt) is maximised separately — a dense
    grid on model.body_wrench, then two rounds of golden-section refinement of each coordinate
    around the best grid point, keeping the best of the refined point, the grid point, the box
    corners and zero."""
    n = D.shape[0]
    total = np.zeros(n)
    for i in range(4):
        if i + 1 in failed:
            continue
        a_lo, a_hi = (-P.alpha_max, P.alpha_max)
        if i + 1 in stuck:
            a_lo = a_hi = stuck[i + 1]
        zs = np.linspace(0.0, 1.0, 9)
        al = np.linspace(a_lo, a_hi, 361 if a_hi > a_lo else 1)
        Z, A = (g.ravel() for g in np.meshgrid(zs, al, indexing="ij"))
        u = np.zeros((len(Z), 8))
        u[:, i] = SPIN_SIGNS[i] * Z * P.omega_max
        u[:, 4 + i] = A
        vals = D @ _rotor_wrench(u).T                          # (n, grid)
        k = np.argmax(vals, axis=1)
        z, a = Z[k], A[k]
        best = vals[np.arange(n), k]
        da = (al[1] - al[0]) if len(al) > 1 else 0.0
        for _ in range(2):
            if da > 0:
                a = _golden(lambda x: _rotor_values(D, i, z, x), np.maximum(a - da, a_lo), np.minimum(a + da, a_hi))
            z = _golden(lambda x: _rotor_values(D, i, x, a), np.maximum(z - 0.125, 0.0), np.minimum(z + 0.125, 1.0))
        cands = [_rotor_values(D, i, z, a), best] + [_rotor_values(D, i, np.full(n, zc), np.full(n, ac))
                                                     for zc in (0.0, 1.0) for ac in (a_lo, a_hi)]
        cands += [_rotor_values(D, i, np.ones(n), a), _rotor_values(D, i, z, np.clip(a, a_lo, a_hi))]
        total += np.max(cands, axis=0)
    return total


@pytest.mark.parametrize("failed,stuck", CASES)
def test_support_matches_brute_force(failed, stuck):
    ws = wrench_set(P, failed_rotors=failed, stuck_tilts=stuck)
    rng = np.random.default_rng(11)
    D = rng.standard_normal((1000, 6)) / ws.scale
    h = ws.support(D)
    assert h.shape == (1000,)
    brute = _brute_support(D, failed, stuck or {})
    np.testing.assert_allclose(h, brute, rtol=1e-9, atol=1e-12 * np.abs(h).max())


def test_support_is_vectorised():
    ws = wrench_set(P, failed_rotors=(2,))
    D = np.random.default_rng(1).standard_normal((3, 5, 6))
    h = ws.support(D)
    assert h.shape == (3, 5)
    assert np.array_equal(h[1, 2], ws.support(D[1, 2]))


@pytest.mark.parametrize("failed,stuck", CASES)
def test_random_admissible_inputs_are_inside(failed, stuck):
    rng = np.random.default_rng(5)
    n = 100_000 if not failed and not stuck else 20_000
    Om = rng.uniform(0.0, 1.0, (n, 4)) * P.omega_max * np.array(SPIN_SIGNS)
    al = rng.uniform(-1.0, 1.0, (n, 4)) * P.alpha_max
    for k in failed:
        Om[:, k - 1] = 0.0
    for k, a in (stuck or {}).items():
        al[:, k - 1] = a
    W = _rotor_wrench(np.concatenate([Om, al], axis=1))
    ws = wrench_set(P, failed_rotors=failed, stuck_tilts=stuck)
    assert ws.contains(W).all()
    # and each lies below every supporting hyperplane
    D = rng.standard_normal((200, 6)) / ws.scale
    assert np.all(W @ D.T <= ws.support(D)[None, :] * (1 + 1e-12) + 1e-12)


@pytest.mark.parametrize("failed,att", [((), (0.0, 0.0)), ((), (0.3, 0.5)), ((), (0.0, -1.37)),
                                        ((), (1.36, 0.49)), ((1,), None)])
def test_margin_is_the_inscribed_ball(failed, att):
    ws = wrench_set(P, failed_rotors=failed)
    if att is None:
        att = failed_hover(P, failed).strict.attitude[:2]
    w = ws.hover_wrench(*att)
    m, d = ws.nearest_normal(w)
    assert m > 0 and math.isclose(float(ws.margin(w)), m, rel_tol=2e-2)
    rng = np.random.default_rng(2)
    Q = ws._Q
    u = rng.standard_normal((20000, Q.shape[1])) @ Q.T
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert ws.contains(w + 0.999 * m * u * ws.scale).all()
    assert not ws.contains(w + 1.001 * m * d * ws.scale)
    far = w + 2.0 * ws.scale * d
    assert ws.margin(far) < 0


def test_nominal_largest_hover_pitch_and_roll_closed_form():
    env = hover_envelope(P, step_deg=3.0)   # the edges are bisected (1e-12 rad) on any grid
    expected = math.atan(P.l * P.kp / (2.0 * P.b))
    assert math.degrees(expected) == pytest.approx(79.34, abs=0.005)
    assert abs(env.max_pitch - expected) <= 1e-9
    assert abs(env.max_roll - expected) <= 1e-9
    assert env.pitch_range[0] == pytest.approx(-expected, abs=1e-9)
    assert env.phi[30] == 0.0 and env.feasible[30, 30] and env.margin[30, 30] > 0
    assert env.hover_dim == 2
    assert env.best_attitude == (0.0, 0.0)


def test_hover_envelope_agrees_with_trim():
    env = hover_envelope(P, step_deg=5.0)
    for i in range(0, len(env.phi), 3):
        for j in range(0, len(env.theta), 3):
            phi, theta = env.phi[i], env.theta[j]
            if abs(theta) >= math.pi / 2:
                continue
            try:
                trim(P, attitude=(phi, theta, 0.0))
                ok = True
            except TrimError:
                ok = False
            assert env.feasible[i, j] == ok, (math.degrees(phi), math.degrees(theta))


@pytest.mark.parametrize("failed,stuck", [((1,), None), ((3,), None), ((1, 2), None), ((), {2: 0.0}),
                                          ((), {4: P.alpha_max})])
def test_failed_hover_residual_and_limits(failed, stuck):
    case = failed_hover(P, failed, stuck)
    assert case.strict is not None or case.relaxed is not None
    for op in [p for p in (case.strict, case.relaxed) if p is not None]:
        assert op.residual <= 1e-9
        assert np.all(np.abs(op.u[:4]) <= P.omega_max * (1 + 1e-12))
        assert np.all(np.abs(op.u[4:]) <= P.alpha_max * (1 + 1e-12))
        assert np.all(op.u[:4] * np.array(SPIN_SIGNS) >= 0.0)
        for k in failed:
            assert op.u[k - 1] == 0.0 and op.u[3 + k] == 0.0
        for k, a in (stuck or {}).items():
            assert op.u[3 + k] == a
    if case.strict is not None:
        xd = model.dynamics(case.strict.x, case.strict.u, P)
        assert np.abs(xd).max() <= 1e-9
        assert case.strict_margin > 0


def test_relaxed_hover_spins_about_the_vertical_thrust():
    case = failed_hover(P, (1,))
    r = case.relaxed
    assert r is not None and abs(r.spin_rate) > 1.0
    xd = model.dynamics(r.x, r.u, P)
    assert np.abs(xd[0:3]).max() <= 1e-9 and np.abs(xd[6:12]).max() <= 1e-9
    F = model.thrust_force(r.u[:4], r.u[4:], P)
    np.testing.assert_allclose(F, P.m * P.g * r.axis, atol=1e-9)
    np.testing.assert_allclose(r.x[0:3], r.spin_rate * r.axis, rtol=1e-12)


def test_opposite_double_failure_has_no_hover_and_says_why():
    case = failed_hover(P, (1, 3))
    assert case.kind == "none"
    assert "same way" in case.message and "damping" in case.message


@pytest.mark.parametrize("kwargs,text", [
    (dict(failed_rotors=(5,)), "rotor number 5"),
    (dict(failed_rotors=(0,)), "rotor number 0"),
    (dict(stuck_tilts={1: 2.0}), "stuck tilt of rotor 1 = 2.0"),
    (dict(stuck_tilts={1: "x"}), "stuck tilt of rotor 1 = 'x'"),
    (dict(stuck_tilts=[1]), "stuck_tilts = [1]"),
])
def test_bad_input_one_line(kwargs, text):
    with pytest.raises(InputError) as e:
        wrench_set(P, **kwargs)
    assert text in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("method", ["margin", "contains", "support"])
@pytest.mark.parametrize("w,text", [
    ([0, 0, np.nan, 0, 0, 0], "[2] = nan: must be finite"),
    ([[0, 0, 1, 0, 0, 0], [np.inf, 0, 0, 0, 0, 0]], "[1, 0] = inf: must be finite"),
    ("abc", "= 'abc': must be real numbers, not str"),
    ([[True] * 6], "must be real numbers, not bool"),
    ([1.0, 2.0], "has shape (2,): must be (..., 6)"),
])
def test_wrench_queries_refuse_bad_wrenches_in_one_line(method, w, text):
    """A NaN gave an IndexError from the margin's sample table, an inf a margin of -inf."""
    with pytest.raises(InputError) as e:
        getattr(wrench_set(P), method)(w)
    assert text in str(e.value) and "\n" not in str(e.value)


def test_slices_are_on_the_boundary():
    ws = wrench_set(P)
    F = ws.force_slice(40, n_arc=64)
    assert F.shape == (40, 3)
    W = np.concatenate([F, np.zeros_like(F)], axis=1)
    assert ws.contains(W, tol=1e-7).all()
    assert not ws.contains(np.concatenate([1.01 * F, np.zeros_like(F)], axis=1)).any()
    M = ws.moment_slice(20, n_arc=64)
    assert M.shape == (20, 3)
    assert ws.contains(np.concatenate([np.tile([0, 0, P.m * P.g], (20, 1)), M], axis=1), tol=1e-7).all()


def test_symmetry_maps_the_four_single_failures_consistently():
    """Rotor 1's failure solved once; the mirror/rotation images are valid hovers of rotors 2-4
    (residual recomputed on the model) with the margins recomputed in their own wrench sets equal."""
    cases = [failed_hover(P, (k,)) for k in range(1, 5)]
    assert [c.symmetry.split(" by ")[-1] if c.symmetry else "" for c in cases] == ["", "sigma", "C2", "sigma'"]
    for c in cases:
        assert c.strict is not None and c.relaxed is not None
        assert c.strict.residual <= 1e-9 and c.relaxed.residual <= 1e-9
        assert math.isclose(c.strict_margin, cases[0].strict_margin, rel_tol=1e-9)
        assert math.isclose(c.relaxed_margin, cases[0].relaxed_margin, rel_tol=1e-9)
        k = c.failed_rotors[0]
        assert c.strict.u[k - 1] == 0.0 and c.relaxed.u[k - 1] == 0.0
        assert abs(c.relaxed.spin_rate) <= math.radians(2000.0) * (1 + 1e-12)
    # the mirrors reverse the spin, the half-turn keeps it
    assert cases[2].relaxed.spin_rate == pytest.approx(cases[0].relaxed.spin_rate, rel=1e-12)
    assert cases[1].relaxed.spin_rate == pytest.approx(-cases[0].relaxed.spin_rate, rel=1e-12)
    # the two adjacent double-failure orbits are different cases, the opposite pairs one
    assert failed_hover(P, (3, 4)).symmetry.startswith("mapped from rotors 1 and 2 failed")
    assert failed_hover(P, (2, 3)).symmetry.startswith("mapped from rotors 1 and 4 failed")


def test_relaxed_family_is_reported_over_the_spin_rate():
    r = failed_hover(P, (1,)).relaxed
    fam = r.family
    assert fam.shape[1] == 2 and len(fam) >= 6 and np.all(np.diff(fam[:, 0]) > 0)
    assert np.abs(fam[:, 0]).max() == pytest.approx(200.0)        # scanned beyond the gyro range
    inside = fam[np.abs(fam[:, 0]) <= r.max_rate * (1 + 1e-9)]
    assert r.margin >= inside[:, 1].max() - 1e-12                  # the best within the bound
    assert r.max_rate == pytest.approx(math.radians(2000.0))


def test_cli_envelope_table_json_and_maps(tmp_path, capsys):
    import json

    from tiltquad.cli import main

    assert main(["envelope", "--stuck-tilt", "2=0", "--format", "json", "-o", str(tmp_path),
                 "--step-deg", "6"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 1 and rows[0]["stuck_tilts"] == {"2": 0.0} and rows[0]["kind"].startswith("strict")
    assert rows[0]["strict_margin"] > 0.09
    data = np.load(tmp_path / "margin_nominal.npz")
    assert data["margin"].shape == (31, 31) and data["feasible"][15, 15]
    assert (tmp_path / "margin_case.png").read_bytes()[:4] == b"\x89PNG"
    header = (tmp_path / "margin_case.csv").read_text().splitlines()[0]
    assert header == "phi_deg,theta_deg,feasible,margin"
    assert main(["envelope", "--stuck-tilt", "9=1"]) == 2
    err = capsys.readouterr().err
    assert "--stuck-tilt '9=1'" in err and err.count("\n") == 1


def test_largest_margin_strict_hover_of_the_symmetric_vehicle_is_level():
    """By the vehicle's symmetry the nominal optimum is the level hover: found to 1e-5 deg, its margin
    that of the exactly level hover's wrench to 1e-9 (the sample grids alone stopped at
    (-0.058, -0.122) deg with 0.092049 against the level 0.092086); a servo stuck at 0 the same."""
    ws = wrench_set(P)
    level = float(ws.margin([0.0, 0.0, P.m * P.g, 0.0, 0.0, 0.0]))
    for case in (failed_hover(P), failed_hover(P, (), {1: 0.0}, relaxed=False)):
        assert np.abs(case.strict.attitude[:2]).max() <= np.radians(1e-5)
        assert case.strict_margin == pytest.approx(level, abs=1e-9) and level == pytest.approx(0.0920863, abs=1e-7)


def test_hovers_need_a_weight():
    """g = 0: every hover is the zero wrench and a margin in units of m g means nothing (the table
    printed 'strict+relaxed 0.0000'); the hover functions refuse in one line."""
    P0 = P.replace(g=0.0)
    for call in (lambda: failed_hover(P0, (1,)), lambda: hover_envelope(P0, step_deg=30.0)):
        with pytest.raises(InputError, match=r"g = 0.0 m/s\^2: a hover .* needs g > 0") as e:
            call()
        assert "\n" not in str(e.value)
    assert wrench_set(P0).margin([0, 0, 1.0, 0, 0, 0]) > 0  # the wrench set itself is defined


def test_cli_envelope_folder_is_a_run_replaced_whole(tmp_path, capsys):
    """-o is a run folder: a folder of someone else's files is refused before anything is computed
    (it overwrote margin_nominal.csv), a rerun replaces the whole run (a case map of an earlier run
    does not survive), and --step-deg without -o is refused (it was ignored)."""
    from tiltquad.cli import main

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "margin_nominal.csv").write_text("my data\n")
    assert main(["envelope", "--failed-rotor", "1", "--step-deg", "30", "-o", str(mine)]) == 2
    assert "is not empty and is not a tiltquad envelope run" in capsys.readouterr().err
    assert (mine / "margin_nominal.csv").read_text() == "my data\n" and len(list(mine.iterdir())) == 1
    run = tmp_path / "run"
    assert main(["envelope", "--failed-rotor", "2", "--step-deg", "30", "-o", str(run)]) == 0
    assert (run / "margin_case.npz").is_file()
    assert main(["envelope", "--step-deg", "30", "-o", str(run)]) == 0
    assert sorted(p.name for p in run.iterdir()) == ["envelope.json", "margin_nominal.csv", "margin_nominal.npz",
                                                       "margin_nominal.png", "tiltquad-run.json"]
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no staging folder left
    capsys.readouterr()
    assert main(["envelope", "--failed-rotor", "1", "--step-deg", "5"]) == 2
    err = capsys.readouterr().err
    assert "--step-deg applies to the margin maps: give -o DIR too" in err and err.count("\n") == 1


def test_report_has_the_envelope_section(tmp_path):
    from tiltquad.envelope.export import cases_for, write_maps
    from tiltquad.report.envelope_section import load_envelope
    from tiltquad.report.html import build_report

    cases = cases_for(P, (), {2: 0.0})
    write_maps(tmp_path / "env", P, (), {2: 0.0}, step_deg=10.0, cases=cases)
    run = load_envelope(tmp_path / "env")
    assert len(run.doc["force_body"]) == 300 and set(run.doc["maps"]) == {"margin_nominal", "margin_case"}
    page = build_report([tmp_path / "env"], out=tmp_path / "report.html").read_text()
    assert "8. Envelope and failures" in page and "servo 2 stuck at 0.0 deg: strict hover" in page
    from tiltquad.report.envelope_section import _case_row
    row = _case_row(run.doc["cases"][0])  # the attitude is {"phi", "theta", "psi"}: the columns were empty
    att = run.doc["cases"][0]["strict"]["attitude"]
    assert row["phi_deg"] == pytest.approx(np.degrees(att["phi"])) and row["theta_deg"] == pytest.approx(
        np.degrees(att["theta"]))
    assert _case_row({"strict": {"attitude": [0.1, -0.2, 0.0]}})["theta_deg"] == pytest.approx(np.degrees(-0.2))
    # static figures are of flights: an envelope folder (a JSON document) has none and is skipped
    # (it read as a simulate folder without trajectory.csv and failed after the page was written)
    from tiltquad.report.static import build_static
    assert build_static([tmp_path / "env"], tmp_path / "figures") == []
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "envelope.json").write_text('{"kind": "x"}')
    with pytest.raises(InputError, match="kind 'tiltquad envelope'"):
        load_envelope(tmp_path / "bad")


def test_natural_spin_direction_and_the_relaxed_hover_that_spins_that_way():
    """The drag torques of the working rotors lifting equally at zero tilt, -b sum(s_i), set the
    direction the vehicle spins up by itself: + after rotor 1 or 3 (two - rotors left against one
    +), - after 2 or 4, none where a + and a - pair is left. failed_hover(spin="natural") returns
    the hover spinning that way; "any" keeps the larger margin (the same hover, +34.9 rad/s, for the
    default vehicle: margin 0.2913 against 0.2899 at -20 rad/s)."""
    from tiltquad.envelope.relaxed import natural_spin_sign
    from tiltquad.model import rotor_drag_moment
    from tiltquad.state import SPIN_SIGNS

    for failed in ((1,), (2,), (3,), (4,), (1, 2), ()):
        u = np.array([0.0 if k + 1 in failed else SPIN_SIGNS[k] * 500.0 for k in range(4)])
        mz = float(rotor_drag_moment(u, np.zeros(4), P)[2])
        assert natural_spin_sign(wrench_set(P, failed_rotors=failed)) == (np.sign(mz) if abs(mz) > 1e-12 else 0.0)
    for k, sign in ((1, 1.0), (2, -1.0)):
        nat = failed_hover(P, (k,), spin="natural").relaxed
        assert np.sign(nat.spin_rate) == sign and nat.margin > 0.29
        assert failed_hover(P, (k,)).relaxed.margin >= nat.margin - 1e-12


@pytest.mark.parametrize("spin", ["sideways", np.array(["natural"]), ["any"], None])
def test_failed_hover_bad_spin_one_line(spin):
    with pytest.raises(InputError) as e:
        failed_hover(P, (1,), spin=spin)
    assert "spin = " in str(e.value) and "\n" not in str(e.value)


def test_relaxed_point_bad_spin_sign_one_line():
    from tiltquad.envelope.relaxed import relaxed_point

    for bad in (0.5, True, "+"):
        with pytest.raises(InputError, match="spin_sign"):
            relaxed_point(wrench_set(P, failed_rotors=(1,)), spin_sign=bad)


def test_the_grid_stays_within_90_degrees_and_its_size_is_bounded():
    """A hostile review: a 60° step gave rows at ±120° (round(90/60) = 2; (-120°, -120°) marked
    feasible, an aliased attitude), 0.7° ended at ±90.3°, and step_deg = 1e-3 asked numpy for
    241 GiB (a raw MemoryError)."""
    import math

    from tiltquad.envelope.hover import MIN_STEP_DEG

    for step in (60.0, 0.7 * 50, 90.0, 45.0):
        g = np.degrees(hover_envelope(P, step_deg=step).phi)
        assert g.max() <= 90.0 + 1e-9 and g.min() >= -90.0 - 1e-9 and np.any(np.isclose(g, 0.0)), (step, g)
    assert np.isclose(np.degrees(hover_envelope(P, step_deg=45.0).theta).max(), 90.0)
    for bad in (1e-3, MIN_STEP_DEG / 2, 0.0, 91.0, math.nan):
        with pytest.raises(InputError, match=r"step_deg = .*: must be in \[0.25, 90\]"):
            hover_envelope(P, step_deg=bad)

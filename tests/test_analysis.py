"""Controllability and observability at the level hover, against a derivation."""

from __future__ import annotations

import control
import numpy as np
import pytest

import tiltquad as tq

P = tq.VehicleParams.default()


def hover_model(params=P, states="reduced"):
    return tq.linearize(params, tq.hover(params), states=states)


def test_hover_controllability_by_input_group():
    """Derivation at the level hover (Ω_i = ±Ω_h, α = 0, at rest).

    * Tilts: ∂cos α_i/∂α_i = 0, so a tilt changes neither the vertical thrust (w, zE) nor the yaw
      drag torque -b Σ s_i Ω_i² cos α_i (r, ψ); the gyroscopic moment vanishes at rest. The tilts
      act only through δ13 = α1 - α3, on u̇ (kp Ω_h²/m) and ṗ (-b Ω_h²/Jxx, the tilted rotor drag
      torque), and δ24 = α2 - α4 on v̇ and q̇. The chains δ13 → p → φ → v → yE, δ13 → u → xE,
      δ24 → q → θ → u, δ24 → v → yE reach p q φ θ u v xE yE: rank 8 of 10 (seed), w and zE out
      of reach (modes 0 and -kdz/m); in the full model r and ψ too (rank 8 of 12).
    * Speeds alone: the ordinary quadrotor, every state reachable (thrust, roll, pitch, yaw torque).
    * All inputs: rank 10 (12 in full).
    """
    an = tq.analyze(hover_model())
    c = an.controllability
    assert (c["all"].rank, c["speeds"].rank, c["tilts"].rank) == (10, 10, 8)
    assert c["all"].controllable and c["speeds"].controllable and not c["tilts"].controllable
    assert c["tilts"].uncontrollable_states == {"w": 1.0, "zE": 1.0}
    modes = sorted(z.real for z in c["tilts"].uncontrollable_modes)
    np.testing.assert_allclose(modes, [-P.kdz / P.m, 0.0], atol=1e-12)
    assert c["all"].uncontrollable_modes == () and c["speeds"].uncontrollable_modes == ()
    assert np.isfinite(c["all"].condition_number) and c["tilts"].condition_number == np.inf

    full = tq.analyze(hover_model(states="full")).controllability
    assert (full["all"].rank, full["speeds"].rank, full["tilts"].rank) == (12, 12, 8)
    assert set(full["tilts"].uncontrollable_states) == {"r", "psi", "w", "zE"}


def test_without_rotor_drag_torque_tilts_cannot_reach_attitude():
    """With b = 0 the tilts lose their only moment at hover: δ13 → u → xE and δ24 → v → yE remain
    (rank 4); p, q, φ, θ join w, zE out of reach."""
    c = tq.analyze(hover_model(P.replace(b=0.0))).controllability["tilts"]
    assert c.rank == 4
    assert set(c.uncontrollable_states) == {"p", "q", "phi", "theta", "w", "zE"}


def test_rank_agrees_with_python_control():
    for params in (P, P.replace(b=0.0)):
        lin = hover_model(params)
        for group, inputs in tq.analysis.INPUT_GROUPS.items():
            B = lin.B[:, [lin.input_names.index(i) for i in inputs]]
            assert np.linalg.matrix_rank(control.ctrb(lin.A, B)) == tq.analyze(lin).controllability[group].rank


def test_observability():
    lin = hover_model()
    o = tq.analyze(lin).observability
    assert o.outputs == ("phi", "theta", "xE", "yE", "zE") and o.observable
    # Altitude alone sees only the vertical channel (w, zE).
    o = tq.analyze(lin, outputs=("zE",)).observability
    assert o.rank == 2 and set(o.unobservable_states) == {"p", "q", "phi", "theta", "u", "v", "xE", "yE"}
    with pytest.raises(ValueError, match="'r' is not a state"):
        tq.analyze(lin, outputs=("r",))


def test_tilted_hover_is_fully_controllable_by_all_inputs():
    lin = tq.linearize(P, tq.trim(P, attitude=(0.0, 0.17, 0.0)), states="full")
    an = tq.analyze(lin)
    assert an.controllability["all"].controllable
    assert an.to_dict()["controllability"]["all"]["rank"] == 12


def test_the_full_model_is_analysed_by_its_own_inputs_and_its_rank_agrees_with_pbh():
    """fidelity="full" (22 states, inputs Omega1_cmd ...): the default groups named Omega1 and
    failed; the unscaled Kalman matrix gave rank 12 of 22 while the PBH test finds no
    unreachable mode. The speeds cannot move the 8 tilt states (alpha, alpha_dot): 14."""
    full = tq.linearize(P, tq.hover(P), fidelity="full")
    a = tq.analyze(full)
    assert a.controllability["all"].inputs == full.input_names
    assert {g: c.rank for g, c in a.controllability.items()} == {"all": 22, "speeds": 14, "tilts": 16}
    assert a.controllability["all"].uncontrollable_modes == ()
    speeds = a.controllability["speeds"].uncontrollable_states
    assert set(speeds) == {f"alpha{i}" for i in range(1, 5)} | {f"alpha_dot{i}" for i in range(1, 5)}


@pytest.mark.parametrize("kw, text", [
    (dict(lin="x"), "lin = 'x': must be a LinearModel"),
    (dict(outputs=5), "outputs = 5: must be a name or a sequence of names"),
    (dict(groups=[("a",)]), "groups = [('a',)]: must be a dict"),
    (dict(groups={"g": 3}), "groups['g'] = 3: must be a name or a sequence"),
])
def test_bad_analyze_arguments_are_one_line(kw, text):
    lin = kw.pop("lin", tq.linearize(P, tq.hover(P), states="full"))
    with pytest.raises(tq.InputError) as e:
        tq.analyze(lin, **kw)
    assert text in str(e.value) and "\n" not in str(e.value)
    # one name is a group or an output of one (it was iterated letter by letter)
    ok = tq.analyze(tq.linearize(P, tq.hover(P), states="full"), outputs="xE", groups={"g": "Omega1"})
    assert ok.observability.outputs == ("xE",) and ok.controllability["g"].inputs == ("Omega1",)


def test_default_groups_follow_the_input_names_not_their_order():
    """An 8-input model with the tilts listed first got its groups by position (speeds = alpha1..4)."""
    lin = tq.linearize(P, tq.hover(P), states="full")
    order = [4, 5, 6, 7, 0, 1, 2, 3]
    swapped = tq.LinearModel(A=lin.A, B=lin.B[:, order], C=lin.C, D=lin.D[:, order], state_names=lin.state_names,
                             input_names=tuple(lin.input_names[k] for k in order), output_names=lin.output_names,
                             x0=lin.x0, u0=lin.u0[order])
    a, b = tq.analyze(lin), tq.analyze(swapped)
    for g in ("all", "speeds", "tilts"):
        assert set(a.controllability[g].inputs) == set(b.controllability[g].inputs)
        assert a.controllability[g].rank == b.controllability[g].rank
    assert b.controllability["speeds"].inputs == ("Omega1", "Omega2", "Omega3", "Omega4")
    other = tq.LinearModel(A=lin.A, B=lin.B, C=lin.C, D=lin.D, state_names=lin.state_names,
                           input_names=tuple(f"u{k}" for k in range(8)), output_names=lin.output_names,
                           x0=lin.x0, u0=lin.u0)
    assert list(tq.analyze(other).controllability) == ["all"]


def test_a_zero_block_stays_zero_in_the_rank():
    """A nilpotent chain e3 -> e2 -> e1 and a lone zero mode, in random coordinates: A^3 B is zero
    but for round-off; scaling each Kalman block to unit norm counted it (rank 4). Rank 3, as the
    PBH test and the exact Kalman rank say."""
    rng = np.random.default_rng(0)
    N = np.zeros((4, 4))
    N[0, 1] = N[1, 2] = 1.0
    T = rng.normal(size=(4, 4))
    A, B = T @ N @ np.linalg.inv(T), T[:, [2]]
    names = tuple(f"s{i}" for i in range(4))
    lin = tq.LinearModel(A=A, B=np.hstack([B, np.zeros((4, 7))]), C=np.eye(4), D=np.zeros((4, 8)), state_names=names,
                         input_names=tuple(f"u{i}" for i in range(8)), output_names=names, x0=np.zeros(4),
                         u0=np.zeros(8))
    c = tq.analyze(lin, groups={"u0": ("u0",)}, outputs=names).controllability["u0"]
    assert c.rank == 3 and len(c.uncontrollable_modes) == 1
    assert np.linalg.matrix_rank(control.ctrb(A, B)) == 3

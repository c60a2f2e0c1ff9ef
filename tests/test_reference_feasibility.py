"""Feasibility of pose trajectories against the attainable wrench set (reference.feasibility):
closed forms for a vertical climb (level, zero rates: the needed wrench is pure Fz, attainable
iff 0 <= Fz <= 4 kp omega_max², and the distance outside is known) and for the locked-tilt
quadcopter holding a pitch (the lateral force it cannot make is the distance to its set)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.errors import InputError
from tiltquad.reference import PoseTrajectory, min_snap, wrench_feasibility
from tiltquad.reference.scenarios import pose_inspect

P = tq.VehicleParams.default()
MG = P.m * P.g
TM4 = 4 * P.kp * P.omega_max**2


def test_feasible_trajectory_and_its_hover_start():
    tr, _ = pose_inspect()
    r = wrench_feasibility(P, tr, step=0.25)
    assert r.feasible and r.outside == () and r.least_margin > 0.02
    # every 0.25 s, and 8 times inside each segment of its splines (reference.feasibility)
    assert np.all(np.isin(np.arange(41) * 0.25, r.times)) and r.times[-1] == 10.0 and np.all(np.diff(r.times) > 0)
    # At rest level at t = 0: the rotors carry the weight, nothing else; its margin is the set's own.
    assert np.allclose(r.wrench[0], [0, 0, MG, 0, 0, 0], atol=1e-12)
    assert r.margin[0] == pytest.approx(float(tq.wrench_set(P).margin(np.array([0, 0, MG, 0, 0, 0]))), abs=1e-12)
    assert "stays inside the attainable set" in r.summary()
    assert r.to_dict()["feasible"] is True


def test_locked_tilts_cannot_hold_the_pitch():
    """Hovering pitched 30 deg (2.5-3 s, at rest) needs F = m g (-sin 30, 0, cos 30) and no moment;
    with every tilt at 0 the rotors make no Fx, so the distance to the set is m g sin 30 (0.5 scaled)."""
    tr, _ = pose_inspect()
    r = wrench_feasibility(P, tr, step=0.25, locked_tilts=True)
    hold = (r.times >= 2.5) & (r.times <= 3.0)
    assert hold.sum() == 3
    assert np.allclose(r.margin[hold], -math.sin(math.radians(30.0)), atol=1e-9)
    assert np.allclose(r.wrench[hold][:, 0], -MG * math.sin(math.radians(30.0)), atol=1e-9)
    assert not r.feasible and not r.inside[hold].any() and r.inside[0]
    assert r.worst_direction == "Fx"


def test_climb_beyond_the_thrust_leaves_the_set_where_the_closed_form_says():
    """Up 1 m in 0.5 s (minimum snap, level): peak acceleration ~30 m/s² > 4 Tm/m - g = 25.5."""
    pos = min_snap([0.0, 0.5], [[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    tr = PoseTrajectory(pos, min_snap([0.0, 0.5], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), duration=0.5)
    r = wrench_feasibility(P, tr, step=0.005)
    d = np.array([pos.derivatives(float(t), order=2)[:, 2] for t in r.times])   # z, ż, z̈
    Fz = P.m * (P.g + d[:, 2]) + P.kdz * d[:, 1]                                  # the rotors' share
    assert np.allclose(r.wrench[:, 2], Fz, rtol=1e-10, atol=1e-10)
    assert np.abs(r.wrench[:, [0, 1, 3, 4, 5]]).max() < 1e-10
    clear = np.minimum(np.abs(Fz - TM4), np.abs(Fz)) > 1e-6                      # not on the boundary
    assert np.array_equal(r.inside[clear], ((Fz >= 0) & (Fz <= TM4))[clear])
    out = ~r.inside
    assert out.sum() > 20 and (Fz[out] > TM4).any() and (Fz[out] < 0).any()       # too much, then negative
    # Outside, the nearest attainable wrench is full thrust (or none): margin = -excess / (m g).
    assert np.allclose(r.margin[out], -np.maximum(Fz - TM4, -Fz)[out] / MG, rtol=1e-9, atol=1e-12)
    first = r.times[np.flatnonzero(Fz > TM4)[0]]
    assert r.outside[0][0] == first and len(r.outside) == 2
    assert r.least_margin == pytest.approx(-np.maximum(Fz - TM4, -Fz).max() / MG, rel=1e-9)
    assert "leaves the attainable set during" in r.summary() and r.worst_direction == "Fz"


def test_bad_arguments():
    tr, _ = pose_inspect()
    with pytest.raises(InputError, match="step"):
        wrench_feasibility(P, tr, step=0.0)
    with pytest.raises(InputError, match=r"more than 100000"):
        wrench_feasibility(P, tr, step=1e-5)
    with pytest.raises(InputError, match="rotor number 7"):
        wrench_feasibility(P, tr, failed_rotors=(7,))


def test_fly_prints_where_the_trajectory_leaves_the_set_before_flying(tmp_path, capsys):
    from helpers import run_cli

    f = tmp_path / "climb.toml"
    f.write_text("[[waypoint]]\nt = 0.0\nposition = [0.0, 0.0, 1.0]\n\n"
                 "[[waypoint]]\nt = 0.5\nposition = [0.0, 0.0, 2.0]\n")
    code, out, err = run_cli(capsys, "fly", str(f), "-o", str(tmp_path / "out"), "--no-plots")
    assert code in (0, 1), err
    first = out.splitlines()[0]
    assert first.startswith("feasibility (wrench set") and "leaves the attainable set during" in first
    assert "along Fz" in first and "warning: the trajectory needs more than the actuators give" in err


def test_a_segment_shorter_than_the_step_is_sampled_inside():
    """1 m in 10 ms (75,000 m/s² at its middle) was sampled every 10 ms, at its two ends, at rest:
    "stays inside the attainable set" (a hostile review). Each spline segment is now sampled
    inside too."""
    from tiltquad.reference.trajectory_file import parse_trajectory

    tr = parse_trajectory({"waypoint": [{"t": 0.0, "position": [0, 0, 1]}, {"t": 0.01, "position": [1.0, 0, 1]}]})
    r = wrench_feasibility(P, tr)
    assert not r.feasible and r.least_margin < -100.0 and 0.0 < r.outside[0][0] < r.outside[0][1] < 0.01
    assert "leaves the attainable set" in r.summary()

"""The floor under a pose campaign's RMS position error (montecarlo.special.pose_rms_floor).

Fuller's constant against the discretised convex problem and the bang-bang closed form; the
floor's scaling law; and the floor below every flown RMS error from the same start offsets
(compiled batch, stiff hover LQR, ideal actuators: the most favourable flights at hand).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

import tiltquad as tq
from tiltquad.montecarlo.special import FULLER_COST, pose_rms_floor
from tiltquad.sim.scenarios import make_controller


def _fuller_discretised(n: int = 800, horizon: float = 6.0) -> float:
    """min ∫ e² (trapezoid rule on the grid) over ë = a (zero-order hold), |a| <= 1, e(0) = 1,
    ė(0) = 0: a convex QP (the horizon is long enough for e to stay at 0 at its end)."""
    h = horizon / n
    k, j = np.arange(1, n + 1)[:, None], np.arange(n)[None, :]
    G = np.where(j < k, h * h * (k - j - 0.5), 0.0)  # e_k = 1 + Σ_j G_kj a_j, exact for the ZOH

    def f(a):
        e = 1.0 + G @ a
        return h * (e @ e + 0.5), 2.0 * h * (G.T @ e)

    res = minimize(f, -0.5 * np.ones(n), jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * n,
                   options={"maxiter": 5000, "ftol": 1e-14, "gtol": 1e-10})
    return float(res.fun)


def test_fuller_constant_between_the_convex_optimum_and_bang_bang():
    bang_bang = 1 - 1 / 3 + 1 / 20 + 1 / 20  # full push for 1, full brake for 1: ∫(1 - t²/2)² + ∫(s²/2)²
    got = _fuller_discretised()
    assert FULLER_COST <= got <= bang_bang + 1e-9, got
    assert got == pytest.approx(0.764, abs=1e-3)


def test_floor_scales_as_offset_to_the_five_fourths_without_drag():
    P = dataclasses.replace(tq.VehicleParams.default(), kdx=0.0, kdy=0.0, kdz=0.0)
    off = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.4]])
    f = pose_rms_floor(off, [P] * 3, np.zeros((3, 3)), duration=5.0, max_reference_speed=0.0,
                       max_reference_acceleration=0.0)
    A = 4 * P.kp * P.omega_max ** 2 / P.m + P.g
    assert np.allclose(f, np.sqrt(FULLER_COST * np.array([0.1, 0.2, 0.4]) ** 2.5 / (math.sqrt(A) * 5.0)), rtol=1e-14)
    assert f[1] / f[0] == pytest.approx(2 ** 1.25, rel=1e-12)


def test_no_flight_beats_the_floor():
    P = tq.VehicleParams.default()
    ctrl = make_controller("lqr", P, dt=2e-3, max_deviation={"xE": 0.03, "yE": 0.03, "zE": 0.03})
    rng = np.random.default_rng(3)
    n = 16
    d = rng.normal(size=(n, 3))
    off = d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.05, 0.35, n)[:, None]
    hover = np.array(tq.hover(P).x)
    x0 = np.repeat(hover[None, :], n, axis=0)
    x0[:, 9:12] += off
    res = tq.simulate_batch(P, ctrl, x0=x0, t_final=3.0, dt=1e-3, controller_dt=2e-3, actuators="ideal")
    assert all(str(s) == "completed" for s in res.status)
    floor = pose_rms_floor(off, [P] * n, np.zeros((n, 3)), duration=3.0, max_reference_speed=0.0,
                           max_reference_acceleration=0.0)
    flown = np.asarray(res.rms_position_error)
    assert np.all(floor < flown), (floor, flown)
    assert np.all(flown < 3 * floor)  # a real bound, not a vacuous one: these flights fly at 1.7-2.3x it

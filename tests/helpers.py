"""Small helpers shared by the tests: numerics kept independent of the library's integrators, and
the command line run in-process."""

from __future__ import annotations

import numpy as np


def rk4(f, y0, dt: float, n: int) -> np.ndarray:
    """Classical fixed-step RK4 of ``y' = f(y)``; returns the n+1 states, shape (n+1, len(y0))."""
    y = np.array(y0, dtype=np.float64)
    out = np.empty((n + 1,) + y.shape)
    out[0] = y
    for k in range(n):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[k + 1] = y
    return out


def hat(w: np.ndarray) -> np.ndarray:
    """Skew matrix [w]x with [w]x v = w × v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def loglog_slope(steps, errors) -> float:
    """Least-squares slope of log(error) against log(step)."""
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


def run_cli(capsys, *args) -> tuple[int, str, str]:
    """``tiltquad ARGS`` in this process: (exit code, stdout, stderr)."""
    from tiltquad.cli import main

    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_lane_metrics(got: dict, i: int, want: dict, *, rel: float, abs: float) -> None:
    """Vehicle ``i`` of a batch's metrics ``got`` (name -> array over vehicles) equals one flight's
    ``want`` (name -> value): the status exactly, a missing value (None) as NaN, the rest to
    ``rel``/``abs``."""
    import pytest

    assert got.keys() >= want.keys()
    for key, value in want.items():
        if key == "status":
            assert got[key][i] == value
        elif value is None:
            assert np.isnan(got[key][i]), key
        else:
            assert got[key][i] == pytest.approx(value, rel=rel, abs=abs), key

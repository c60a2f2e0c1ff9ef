"""Smooth vector curves of time with exact derivatives: minimum-snap splines and harmonics.

A *curve* is any object with ``dim`` and ``derivatives(t, order) -> (order + 1, dim)`` (the value
and its first ``order`` time derivatives at ``t``, s) and a time span ``t0``, ``t1``. Two kinds:

:class:`PiecewisePolynomial`
    Degree-7 polynomials between knots. :func:`min_snap` builds the one through waypoints at
    given times that minimises ``∫ |p⁗|² dt`` with the boundary velocity, acceleration and jerk
    given (default rest). Its Euler-Lagrange equation is ``p⁽⁸⁾ = 0``, so each segment is a
    degree-7 polynomial, and the optimum is continuous up to the 6th derivative at the interior
    waypoints (continuous *to snap* and beyond): per segment 8 unknowns, met exactly by
    2 position conditions per segment, 3 + 3 boundary conditions and 6 continuity conditions
    per interior waypoint. The square linear system is solved per axis (all axes at once) with
    :func:`scipy.linalg.solve` in the normalised time ``s = (t - t_k) / h_k`` of each segment.
    Rest to rest over one segment it is ``p0 + (p1 - p0)(35 s⁴ - 84 s⁵ + 70 s⁶ - 20 s⁷)``.
    Outside ``[t0, t1]`` the curve holds the end value (with zero derivatives) when it ends at
    rest, else it extends the end polynomial.

:class:`Harmonic`
    ``c + r t + a sin(w t + φ)`` per component, derivatives in closed form: constant values,
    ramps, sinusoids, and through :func:`circle` and :func:`lemniscate` closed planar paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import factorial

import numpy as np
import scipy.linalg

from .._check import real_array, real_number
from ..errors import InputError

__all__ = ["PiecewisePolynomial", "Harmonic", "min_snap", "circle", "lemniscate", "MAX_ORDER", "DEGREE"]

#: Highest derivative order a curve returns (snap is 4; the Euler kinematics need 2).
MAX_ORDER = 6
#: Degree of the minimum-snap polynomials.
DEGREE = 7
_N = DEGREE + 1
#: Most waypoints a minimum-snap spline may have (the dense system is 8(n-1) square).
MAX_WAYPOINTS = 200


def _order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 0 <= order <= MAX_ORDER:
        raise InputError(f"order = {order!r}: must be an integer in [0, {MAX_ORDER}]")
    return int(order)


def _time(t) -> float:
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t):
        raise InputError(f"t = {t!r}: must be a finite number of seconds")
    return float(t)


# Row d of _DER holds the coefficients of the d-th derivative of s^k: k!/(k-d)! (0 for k < d).
_DER = np.array([[factorial(k) / factorial(k - d) if k >= d else 0.0 for k in range(_N)] for d in range(_N)])


def _basis(s: float, d: int) -> np.ndarray:
    """d-th derivative (w.r.t. s) of the monomials ``1, s, ..., s^7`` at ``s``, shape (8,)."""
    out = np.zeros(_N)
    for k in range(d, _N):
        out[k] = _DER[d, k] * s ** (k - d)
    return out


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """Degree-7 polynomials in the normalised time of each segment.

    Attributes
    ----------
    knots : (n + 1,) array, s — strictly increasing segment boundaries
    coeffs : (n, 8, dim) array — segment k is ``Σ_j coeffs[k, j] s^j``, ``s = (t - knots[k]) / h_k``
    hold : bool — hold the end values outside the knots (the spline starts and ends at rest)
    """

    knots: np.ndarray
    coeffs: np.ndarray
    hold: bool = False

    @property
    def dim(self) -> int:
        return self.coeffs.shape[2]

    @property
    def t0(self) -> float:
        return float(self.knots[0])

    @property
    def t1(self) -> float:
        return float(self.knots[-1])

    def derivatives(self, t, order: int = 4) -> np.ndarray:
        """Value and time derivatives up to ``order`` at ``t`` (s), shape (order + 1, dim), SI."""
        t, order = _time(t), _order(order)
        kn = self.knots
        if self.hold and (t < kn[0] or t > kn[-1]):
            out = np.zeros((order + 1, self.dim))
            k, s = (0, 0.0) if t < kn[0] else (len(kn) - 2, 1.0)
            out[0] = _basis(s, 0) @ self.coeffs[k]
            return out
        k = int(np.clip(np.searchsorted(kn, t, side="right") - 1, 0, len(kn) - 2))
        h = kn[k + 1] - kn[k]
        s = (t - kn[k]) / h
        return np.stack([(_basis(s, d) @ self.coeffs[k]) / h**d for d in range(order + 1)])


def min_snap(times, waypoints, *, start=None, end=None) -> PiecewisePolynomial:
    """Minimum-snap spline through ``waypoints`` at ``times`` (module docstring).

    Parameters
    ----------
    times : (n,) array, s — strictly increasing, n >= 2
    waypoints : (n, dim) array — values at the times (m for positions, rad for angles)
    start, end : (3, dim) array, optional
        Velocity, acceleration and jerk at the first / last waypoint; default zeros (rest).

    Returns
    -------
    PiecewisePolynomial
        Continuous up to the 6th derivative at interior waypoints; holds its end values outside
        ``[times[0], times[-1]]`` when both ends are at rest.

    Raises
    ------
    InputError
        Times not strictly increasing, shapes that do not match, non-finite values.
    """
    t = real_array(times, "times")
    if t.ndim != 1 or not 2 <= t.size <= MAX_WAYPOINTS:
        raise InputError(f"times must be 2 to {MAX_WAYPOINTS} numbers, got shape {t.shape}")
    if not np.all(np.diff(t) > 0.0):
        raise InputError(f"times = {t.tolist()!r:.80}: must be strictly increasing")
    w = real_array(waypoints, "waypoints")
    if w.ndim == 1:
        w = w[:, None]
    if w.ndim != 2 or w.shape[0] != t.size or not 1 <= w.shape[1] <= 16:
        raise InputError(f"waypoints must have shape ({t.size}, dim) for {t.size} times, got {w.shape}")
    dim = w.shape[1]
    ends = []
    for name, v in (("start", start), ("end", end)):
        v = np.zeros((3, dim)) if v is None else real_array(v, name)
        if v.shape != (3, dim):
            raise InputError(f"{name} must have shape (3, {dim}) (velocity, acceleration, jerk), got {v.shape}")
        ends.append(v)
    n = t.size - 1
    h = np.diff(t)
    A = np.zeros((_N * n, _N * n))
    b = np.zeros((_N * n, dim))
    row = 0

    def put(k, s, d, scale):
        A[row, _N * k:_N * (k + 1)] += scale * _basis(s, d) / h[k] ** d

    for k in range(n):  # positions at both ends of every segment
        put(k, 0.0, 0, 1.0)
        b[row] = w[k]
        row += 1
        put(k, 1.0, 0, 1.0)
        b[row] = w[k + 1]
        row += 1
    for d in (1, 2, 3):  # boundary derivatives
        put(0, 0.0, d, 1.0)
        b[row] = ends[0][d - 1]
        row += 1
        put(n - 1, 1.0, d, 1.0)
        b[row] = ends[1][d - 1]
        row += 1
    for k in range(n - 1):  # continuity of derivatives 1..6 at interior waypoints
        for d in range(1, 7):
            put(k, 1.0, d, 1.0)
            put(k + 1, 0.0, d, -1.0)
            row += 1
    coeffs = scipy.linalg.solve(A, b).reshape(n, _N, dim)
    coeffs.setflags(write=False)
    t.setflags(write=False)
    rest = not (np.any(ends[0]) or np.any(ends[1]))
    return PiecewisePolynomial(knots=t, coeffs=coeffs, hold=rest)


@dataclass(frozen=True, eq=False)
class Harmonic:
    """``c + r t + a sin(w t + φ)`` per component (all arrays (dim,), SI), for all t.

    Attributes
    ----------
    offset, rate, amplitude, omega, phase : (dim,) arrays — ``c``, ``r`` (per s), ``a``, ``w``
        (rad/s), ``φ`` (rad)
    """

    offset: np.ndarray
    rate: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    t0: float = 0.0
    t1: float = math.inf

    def __post_init__(self) -> None:
        arrays = [np.atleast_1d(real_array(getattr(self, f), f"Harmonic.{f}")).astype(np.float64)
                  for f in ("offset", "rate", "amplitude", "omega", "phase")]
        dim = max(a.size for a in arrays)
        for f, a in zip(("offset", "rate", "amplitude", "omega", "phase"), arrays):
            if a.ndim != 1 or a.size not in (1, dim):
                raise InputError(f"Harmonic.{f} must have 1 or {dim} entries, got shape {a.shape}")
            a = np.broadcast_to(a, (dim,)).copy()
            a.setflags(write=False)
            object.__setattr__(self, f, a)

    @property
    def dim(self) -> int:
        return self.offset.size

    def derivatives(self, t, order: int = 4) -> np.ndarray:
        """Value and time derivatives up to ``order`` at ``t`` (s), shape (order + 1, dim)."""
        t, order = _time(t), _order(order)
        arg = self.omega * t + self.phase
        out = np.empty((order + 1, self.dim))
        for d in range(order + 1):
            # d-th derivative of sin is sin(x + d π/2); written with sin/cos to keep it exact.
            trig = (np.sin(arg), np.cos(arg), -np.sin(arg), -np.cos(arg))[d % 4]
            out[d] = self.amplitude * self.omega**d * trig
        out[0] += self.offset + self.rate * t
        if order >= 1:
            out[1] += self.rate
        return out


def circle(*, center=(0.0, 0.0, 1.0), radius: float = 1.0, speed: float = 1.0, phase: float = 0.0) -> Harmonic:
    """Horizontal circle ``center + radius (cos(w t + phase), sin(w t + phase), 0)``, ``w = speed / radius``.

    ``center`` m (3,), ``radius`` m (> 0), ``speed`` m/s (signed: > 0 counter-clockwise seen
    from above), ``phase`` rad. The speed is constant, the acceleration ``speed² / radius``
    points to the centre.
    """
    c = real_array(center, "center", 3)
    r, v, ph = (real_number(a, n) for a, n in ((radius, "radius"), (speed, "speed"), (phase, "phase")))
    if not r > 0.0:
        raise InputError(f"radius = {r!r}: must be > 0 m")
    w = v / r
    return Harmonic(offset=c, rate=0.0, amplitude=(r, r, 0.0), omega=(w, w, 0.0),
                    phase=(ph + 0.5 * math.pi, ph, 0.0))


def lemniscate(*, center=(0.0, 0.0, 1.0), size: float = 1.0, period: float = 10.0) -> Harmonic:
    """Lemniscate of Gerono ``center + (a sin(w t), (a/2) sin(2 w t), 0)``, ``w = 2π / period``.

    ``size`` ``a`` m (> 0) is the half-width along x; ``period`` s (> 0) one full figure eight.
    """
    c = real_array(center, "center", 3)
    a, T = (real_number(v, n) for v, n in ((size, "size"), (period, "period")))
    if not (a > 0.0 and T > 0.0):
        raise InputError(f"size = {a!r} m and period = {T!r} s: both must be > 0")
    w = 2.0 * math.pi / T
    return Harmonic(offset=c, rate=0.0, amplitude=(a, 0.5 * a, 0.0), omega=(w, 2.0 * w, 0.0), phase=0.0)

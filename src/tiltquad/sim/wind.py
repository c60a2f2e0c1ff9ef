"""Wind disturbances: callables ``t (s) -> inertial air velocity (3,) m/s``.

The simulator passes the value to :func:`tiltquad.model.dynamics` as ``wind=``, where the drag of
eq. 4 acts on the air-relative velocity. Any callable with that signature is accepted; the classes
here are frozen (comparable, hashable) and add with ``+`` (a :class:`WindSum`).

* :class:`ConstantWind` — a steady wind.
* :class:`Gust1Cosine` — the "1-cosine" discrete gust of the airworthiness codes.
* :class:`DrydenTurbulence` — seeded Dryden turbulence, reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._check import integer, positive, real_array, real_number
from ..errors import InputError, shown

__all__ = ["Wind", "ConstantWind", "Gust1Cosine", "DrydenTurbulence", "WindSum"]


def _vec3(value, name: str) -> tuple[float, float, float]:
    """3 finite floats, or one broadcast to three."""
    try:
        a = real_array(value, name, finite=False)
    except InputError:
        raise InputError(f"{name} must be 3 finite numbers, got {shown(value)}") from None
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be 3 finite numbers (or one), got {shown(a.tolist())}")
    return (float(a[0]), float(a[1]), float(a[2]))


class Wind:
    """Base of the wind models: ``wind(t) -> ndarray (3,)``, inertial frame, m/s; ``a + b`` sums."""

    def __call__(self, t: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __add__(self, other) -> "WindSum":
        if not callable(other):
            return NotImplemented
        return WindSum(_terms(self) + _terms(other))

    def __radd__(self, other) -> "WindSum":
        if isinstance(other, (int, float)) and other == 0:  # sum([...]) starts from 0
            return WindSum(_terms(self))
        if not callable(other):
            return NotImplemented
        return WindSum(_terms(other) + _terms(self))


def _terms(w) -> tuple:
    return w.terms if isinstance(w, WindSum) else (w,)


@dataclass(frozen=True)
class ConstantWind(Wind):
    """A steady wind ``velocity`` (3,), m/s, inertial frame (z up)."""

    velocity: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", _vec3(self.velocity, "ConstantWind.velocity"))

    def __call__(self, t: float) -> np.ndarray:
        return np.array(self.velocity)


@dataclass(frozen=True)
class Gust1Cosine(Wind):
    """Discrete "1-cosine" gust.

    ``v(t) = A/2 (1 - cos(2π (t - start)/duration))`` for ``start <= t <= start + duration``, zero
    otherwise: it rises smoothly from 0, peaks at ``A`` at mid-window, and returns to 0 (continuous
    with a continuous first derivative).

    Parameters
    ----------
    amplitude : 3 floats, m/s
        Peak inertial air velocity ``A``.
    start : float, s
    duration : float, s (> 0)
    """

    amplitude: tuple[float, float, float]
    start: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _vec3(self.amplitude, "Gust1Cosine.amplitude"))
        object.__setattr__(self, "start", real_number(self.start, "Gust1Cosine.start"))
        object.__setattr__(self, "duration", positive(self.duration, "Gust1Cosine.duration"))

    def __call__(self, t: float) -> np.ndarray:
        s = t - self.start
        if not 0.0 <= s <= self.duration:
            return np.zeros(3)
        k = 0.5 * (1.0 - math.cos(2.0 * math.pi * s / self.duration))
        return np.array([k * a for a in self.amplitude])


@dataclass(frozen=True)
class WindSum(Wind):
    """The sum of several wind callables, evaluated in order."""

    terms: tuple

    def __post_init__(self) -> None:
        terms = tuple(self.terms)
        for w in terms:
            if not callable(w):
                raise InputError(f"WindSum term {w!r} is not callable")
        object.__setattr__(self, "terms", terms)

    def __call__(self, t: float) -> np.ndarray:
        out = np.zeros(3)
        for w in self.terms:
            out = out + np.asarray(w(t), dtype=np.float64)
        return out


class _Grid:
    """The generated samples of one DrydenTurbulence, extended on demand (mutable cache)."""

    def __init__(self) -> None:
        self.values = np.empty((0, 3))
        self.rng: np.random.Generator | None = None
        self.states: list[np.ndarray] = []


@dataclass(frozen=True)
class DrydenTurbulence(Wind):
    """Seeded Dryden turbulence (MIL-F-8785C shapes), reproducible.

    Frozen-turbulence model: a field convected past the vehicle at ``airspeed`` (for a hovering
    vehicle, the mean wind speed). Components along the inertial axes: ``x_I`` gets the
    longitudinal spectrum, ``y_I`` and ``z_I`` the lateral/vertical one, with ``T = L/V``::

        H_x(s) = K_x / (1 + T_x s)
        H_y(s) = K_y (1 + √3 T_y s) / (1 + T_y s)²      (H_z alike)

    Generation: each filter is discretized exactly (zero-order hold of the state equation, Van
    Loan's method for the process-noise covariance) on the grid ``t_k = k dt``, driven by
    standard normal numbers from ``numpy.random.default_rng(seed)``; its state starts from the
    stationary distribution and the gains ``K`` are set so that each component's stationary
    standard deviation is exactly ``sigma`` (so the PSD convention does not matter). Between grid
    points the wind is interpolated linearly; before t = 0 it is the t = 0 value. The grid is
    generated lazily in blocks of :attr:`BLOCK` samples, always in order from the same stream, so
    the value at any ``t`` depends only on the parameters (not on which times were asked first).

    Parameters
    ----------
    seed : int (>= 0)
    sigma : float or 3 floats, m/s (>= 0)
        Standard deviation of each component.
    length_scale : float or 3 floats, m (> 0)
        Turbulence scale lengths ``L_x, L_y, L_z``.
    airspeed : float, m/s (> 0)
        Convection speed ``V``.
    dt : float, s (> 0)
        Grid step (default 0.01 s). A multiple of the simulation step keeps the wind piecewise
        linear over whole steps.
    """

    seed: int
    sigma: tuple[float, float, float]
    length_scale: tuple[float, float, float]
    airspeed: float
    dt: float = 0.01
    _grid: _Grid = field(init=False, repr=False, compare=False, hash=False)
    _filters: tuple = field(init=False, repr=False, compare=False, hash=False)

    BLOCK = 4096

    def __post_init__(self) -> None:
        object.__setattr__(self, "seed", integer(self.seed, "DrydenTurbulence.seed", minimum=0))
        sigma = _vec3(self.sigma, "DrydenTurbulence.sigma")
        if min(sigma) < 0.0:
            raise InputError(f"DrydenTurbulence.sigma = {sigma!r}: must be >= 0")
        L = _vec3(self.length_scale, "DrydenTurbulence.length_scale")
        if not min(L) > 0.0:
            raise InputError(f"DrydenTurbulence.length_scale = {L!r}: must be > 0")
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "length_scale", L)
        object.__setattr__(self, "airspeed", positive(self.airspeed, "DrydenTurbulence.airspeed"))
        object.__setattr__(self, "dt", positive(self.dt, "DrydenTurbulence.dt"))
        object.__setattr__(self, "_grid", _Grid())
        object.__setattr__(self, "_filters", tuple(self._filter(i) for i in range(3)))

    def _filter(self, i: int):
        """(Φ, S, C) of component i: x+ = Φ x + S n, y = C x, n ~ N(0, I), unit stationary output."""
        import scipy.linalg  # lazily, like scipy.integrate

        T = self.length_scale[i] / self.airspeed
        if i == 0:
            A, B, C = np.array([[-1.0 / T]]), np.array([[1.0]]), np.array([1.0])
        else:
            a = 1.0 / T
            A = np.array([[0.0, 1.0], [-a * a, -2.0 * a]])
            B = np.array([[0.0], [1.0]])
            C = np.array([1.0, math.sqrt(3.0) * T])
        n = A.shape[0]
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -A
        M[:n, n:] = B @ B.T
        M[n:, n:] = A.T
        E = scipy.linalg.expm(M * self.dt)
        Phi = E[n:, n:].T
        Q = Phi @ E[:n, n:]
        Q = 0.5 * (Q + Q.T)
        P = scipy.linalg.solve_discrete_lyapunov(Phi, Q)
        C = C / math.sqrt(float(C @ P @ C))
        return Phi, _sqrt_psd(Q), C, _sqrt_psd(P)

    def _extend(self, n_needed: int) -> None:
        g = self._grid
        if g.rng is None:
            g.rng = np.random.default_rng(self.seed)
            # Initial states from the stationary distributions (1 + 2 + 2 normals).
            n0 = g.rng.standard_normal(5)
            g.states = [self._filters[0][3] @ n0[0:1], self._filters[1][3] @ n0[1:3], self._filters[2][3] @ n0[3:5]]
        blocks = []
        have = g.values.shape[0]
        while have < n_needed:
            noise = g.rng.standard_normal((self.BLOCK, 5))
            out = np.empty((self.BLOCK, 3))
            for i, cols in enumerate((slice(0, 1), slice(1, 3), slice(3, 5))):
                Phi, S, C, _ = self._filters[i]
                x = g.states[i]
                Ni = noise[:, cols] @ S.T
                for k in range(self.BLOCK):
                    out[k, i] = C @ x
                    x = Phi @ x + Ni[k]
                g.states[i] = x
            blocks.append(out * np.array(self.sigma))
            have += self.BLOCK
        if blocks:
            g.values = np.concatenate([g.values] + blocks)

    def samples(self, n: int) -> np.ndarray:
        """The first ``n`` grid values, shape (n, 3), m/s (``t_k = k dt``)."""
        self._extend(n)
        return self._grid.values[:n].copy()

    def __call__(self, t: float) -> np.ndarray:
        s = max(float(t), 0.0) / self.dt
        k = int(math.floor(s))
        self._extend(k + 2)
        v = self._grid.values
        f = s - k
        return v[k] + f * (v[k + 1] - v[k])


def _sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """A square root S with S Sᵀ = Q for a symmetric positive semi-definite Q (eigen-based,
    robust to the near-singular covariances of short steps)."""
    w, V = np.linalg.eigh(Q)
    return V * np.sqrt(np.clip(w, 0.0, None))

"""Reproducible samples of an uncertainty (:mod:`tiltquad.montecarlo.uncertainty`): the distributions
(``scipy.stats``: ``uniform``, ``norm``, ``truncnorm``; a log-normal is ``median * exp(sigma * z)``
of a normal ``z``) and the draws.

Reproducibility
    Sample ``i`` depends only on the seed, the uncertainty file and ``i``: never on ``n``,
    the chunk size, the number of workers or the scheduler. Its uniforms are row ``i % 1024`` of
    the block ``b = i // 1024`` drawn by ``Generator(PCG64(SeedSequence(seed, spawn_key=(0, b))))``,
    which is ``SeedSequence(seed).spawn(1)[0].spawn(b + 1)[b]``: one spawned child per fixed block
    of :data:`BLOCK` samples rather than per chunk, so chunking cannot change them. A redraw
    ``a`` of sample ``i`` uses ``spawn_key=(1, i, a)`` (the second child's subtree). See
    :mod:`tiltquad.montecarlo` for why the flights, too, do not depend on the chunking.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._choice import Choice
from ..errors import TiltquadError, UncertaintyError
from ..params import VehicleParams
from ..state import STATE_NAMES

if TYPE_CHECKING:
    from .uncertainty import Uncertainty

__all__ = ["DistKind", "Resolved", "Samples", "draw_samples", "BLOCK"]

#: Samples per random block (fixed: changing it changes every sample).
BLOCK = 1024
_MAX_REDRAWS = 100


class DistKind(Choice):
    __label__ = "distribution"
    __error__ = UncertaintyError

    NORMAL = "normal"
    UNIFORM = "uniform"
    LOGNORMAL = "lognormal"


@dataclass(frozen=True)
class Resolved:
    """An absolute distribution, truncated to ``[lo, hi]`` (infinite: not truncated)."""

    kind: DistKind
    a: float   # mean / low / median
    b: float   # std / high / sigma
    lo: float
    hi: float

    def problem(self) -> str:
        """Why this distribution cannot be sampled ('' if it can)."""
        if self.kind is DistKind.NORMAL and not self.b > 0.0:
            return f"std = {self.b!r} must be > 0 (a relative std of a zero mean is zero)"
        if self.kind is DistKind.UNIFORM and not self.b > self.a:
            return f"empty range [{self.a!r}, {self.b!r}] (a relative width of a zero nominal is zero)"
        if self.kind is DistKind.LOGNORMAL and not self.a > 0.0:
            return f"median = {self.a!r} must be > 0"
        if not self.lo < self.hi:
            return f"bounds [{self.lo!r}, {self.hi!r}] must have low < high"
        if self.kind is DistKind.UNIFORM:
            from scipy.stats import uniform

            p0, p1 = uniform(loc=self.a, scale=self.b - self.a).cdf([self.lo, self.hi])
        else:
            from scipy.stats import norm

            p0, p1 = norm.cdf(self._standard_bounds())
        if not p1 - p0 > 1e-12:
            return f"bounds [{self.lo!r}, {self.hi!r}] hold no probability of the distribution"
        return ""

    def _standard_bounds(self) -> tuple[float, float]:
        """The bounds of the standard normal variable ``z`` (normal: ``x = a + b z``; lognormal:
        ``x = a exp(b z)``)."""
        if self.kind is DistKind.NORMAL:
            return (self.lo - self.a) / self.b, (self.hi - self.a) / self.b
        m = math.log(self.a)
        return tuple((math.log(v) - m) / self.b if v > 0 else -math.inf for v in (self.lo, self.hi))

    @functools.cached_property
    def _standard(self):
        """``scipy.stats`` distribution of ``z`` (normal and lognormal) or of ``x`` (uniform),
        with the truncation: ``truncnorm`` on the standardised bounds, ``norm`` without bounds."""
        from scipy import stats

        if self.kind is DistKind.UNIFORM:
            lo, hi = max(self.a, self.lo), min(self.b, self.hi)
            return stats.uniform(loc=lo, scale=hi - lo)
        alpha, beta = self._standard_bounds()
        return stats.norm() if (alpha, beta) == (-math.inf, math.inf) else stats.truncnorm(alpha, beta)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Samples of the truncated distribution from uniforms ``u`` in (0, 1), shape (m,) -> (m,)."""
        if self.kind is DistKind.UNIFORM:
            return self._standard.ppf(u)
        z = self._standard.ppf(u)
        x = self.a + self.b * z if self.kind is DistKind.NORMAL else self.a * np.exp(self.b * z)
        return np.clip(x, self.lo, self.hi)  # rounding only: the truncation keeps x inside

@dataclass(frozen=True, kw_only=True, eq=False)
class Samples:
    """The inputs of samples ``start .. stop - 1``.

    ``params`` (n,) VehicleParams; ``inputs`` column name -> (n,) float64 (the sampled values, SI:
    parameters, initial-state offsets, wind); ``dx0`` (n, 12) offsets; ``wind`` (n, 3) m/s;
    ``redraws`` (n,) int.
    """

    start: int
    stop: int
    params: tuple[VehicleParams, ...]
    inputs: dict[str, np.ndarray]
    dx0: np.ndarray
    wind: np.ndarray
    redraws: np.ndarray


def _uniforms(rng: np.random.Generator, shape) -> np.ndarray:
    # k / 2^53 in [0, 1) shifted by half a step: in (0, 1), so the inverse CDFs stay finite
    return rng.random(shape) + 2.0**-54


def _block_uniforms(seed: int, block: int, d: int) -> np.ndarray:
    ss = np.random.SeedSequence(seed, spawn_key=(0, block))
    return _uniforms(np.random.Generator(np.random.PCG64(ss)), (BLOCK, d))


def draw_samples(uncertainty: Uncertainty, nominal: VehicleParams, x0: np.ndarray, *, seed: int,
                 start: int, stop: int) -> Samples:
    """Draw samples ``start .. stop - 1`` (reproducible from ``seed`` alone, see the module docstring).

    ``x0`` is the scenario's initial state (used only to reject offsets at the Euler singularity).
    """
    from ..sim.events import COS_THETA_MIN

    dists = uncertainty.resolve(nominal)
    d = uncertainty.n_uniforms
    n = stop - start
    U = np.empty((n, d))
    if d:
        for b in range(start // BLOCK, (stop - 1) // BLOCK + 1):
            lo, hi = max(start, b * BLOCK), min(stop, (b + 1) * BLOCK)
            U[lo - start:hi - start] = _block_uniforms(seed, b, d)[lo - b * BLOCK:hi - b * BLOCK]
    names_p = [k for k, _ in uncertainty.params]
    names_x = [k for k, _ in uncertainty.initial]
    np_, nx = len(names_p), len(names_x)
    nominal_d = nominal.to_dict()

    def transform(u: np.ndarray) -> np.ndarray:
        """(m, d) uniforms -> (m, np_ + nx + 3) values: parameters, offsets, wind x y z."""
        out = np.zeros((u.shape[0], np_ + nx + 3))
        for j, dist in enumerate(dists):
            col = j if j < np_ + nx else np_ + nx + "xyz".index(uncertainty.wind[j - np_ - nx][0])
            out[:, col] = dist.ppf(u[:, j])
        if uncertainty.wind_disc is not None:
            r = uncertainty.wind_disc * np.sqrt(u[:, -2])
            a = 2.0 * math.pi * u[:, -1]
            out[:, np_ + nx] = r * np.cos(a)
            out[:, np_ + nx + 1] = r * np.sin(a)
        return out

    def check(row: np.ndarray) -> tuple[VehicleParams | None, str]:
        values = dict(nominal_d)
        values.update(zip(names_p, row[:np_].tolist()))
        try:
            P = VehicleParams(**values)
        except TiltquadError as exc:
            return None, str(exc)
        if "theta" in names_x:
            theta = x0[4] + row[np_ + names_x.index("theta")]
            if abs(math.cos(theta)) < COS_THETA_MIN:
                return None, f"initial theta = {theta!r} rad is at the Euler-angle singularity"
        return P, ""

    V = transform(U)
    checked = [check(row) for row in V]
    redraws = np.zeros(n, dtype=np.int64)
    bad = [i for i, (P, _) in enumerate(checked) if P is None]
    for a in range(_MAX_REDRAWS + 1):  # redraw a of every sample still invalid, in one transform
        if not bad:
            break
        if a == _MAX_REDRAWS:
            raise UncertaintyError(f"{uncertainty.source}: sample {start + bad[0]}: {_MAX_REDRAWS} draws in a row give "
                                   f"no valid vehicle or initial state (last: {checked[bad[0]][1]})")
        u = [_uniforms(np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(1, start + i, a)))),
                       (1, d)) for i in bad]
        V[bad] = transform(np.concatenate(u))
        for i in bad:
            checked[i] = check(V[i])
        redraws[bad] = a + 1
        bad = [i for i in bad if checked[i][0] is None]
    params = [P for P, _ in checked]
    dx0 = np.zeros((n, 12))
    for j, k in enumerate(names_x):
        dx0[:, STATE_NAMES.index(k)] = V[:, np_ + j]
    wind = V[:, np_ + nx:].copy()
    inputs = {f"param_{k}": V[:, j].copy() for j, k in enumerate(names_p)}
    inputs.update({f"dx0_{k}": V[:, np_ + j].copy() for j, k in enumerate(names_x)})
    if uncertainty.has_wind:
        inputs.update({"wind_x": wind[:, 0].copy(), "wind_y": wind[:, 1].copy(), "wind_z": wind[:, 2].copy()})
    return Samples(start=start, stop=stop, params=tuple(params), inputs=inputs, dx0=dx0, wind=wind, redraws=redraws)

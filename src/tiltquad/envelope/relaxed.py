"""Relaxed hovers (Mueller & D'Andrea, ICRA 2014): constant body rates about the vertical thrust.

Unknowns: the working rotors' speeds and free tilts, the attitude (φ, θ) of the thrust axis and
the spin rate ``r``; equations: the rate and velocity derivatives of :func:`tiltquad.model.dynamics`
vanish (6). After one failure that leaves a family of dimension 2 at every spin rate. The search:

1. **scan the spin rate** over ``±RATE_GRID`` by continuation (each rate's SLSQP starts from the
   previous rate's solution and from fresh random starts; the minimum-thrust member of the
   fixed-rate family is kept), giving the family's margin as a function of the rate;
2. **maximise the margin** from the best scanned member over all the unknowns, rate included, with
   ``|r| <= max_rate`` (SLSQP on ``-margin`` of the rotor wrench, equality constraints on the model).

This is a local search: its result is a valid relaxed hover (residual <= ``RESIDUAL_TOL``, inputs
within their limits) with the best margin *it finds*, not a certified maximum. The margin over the
2-dimensional family at each rate is multimodal: rotor 1 lost, the search returns +34.9 rad/s,
margin 0.2913, while a margin maximisation held at +20 rad/s from that hover finds 0.3174 (attitude
2.0°, 29.0°; docs/failures.md). The recovery flights are tuned on the hover returned here.

The default ``max_rate`` is the full scale of a typical MEMS rate gyroscope, 2000 °/s
(34.9 rad/s): a controller cannot stabilise a motion its rate sensor saturates on. It replaces the
artificial ±200 rad/s box of the first version; the scan goes beyond it (to 200 rad/s) so the
report can show how the margin continues.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..model import dynamics
from ..state import SPIN_SIGNS
from ..trim import RESIDUAL_TOL
from ._common import FAILED, FREE, STUCK

__all__ = ["RelaxedHover", "GYRO_RANGE", "RATE_GRID", "natural_spin_sign"]

GYRO_RANGE = math.radians(2000.0)
RATE_GRID = (1.0, 3.0, 7.0, 12.0, 20.0, 34.9, 60.0, 100.0, 200.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class RelaxedHover:
    """A relaxed hover: constant body rates about the vertical thrust axis (Mueller & D'Andrea).

    Attributes
    ----------
    x : ndarray (12,)
        State at ψ = 0: rates ``ω = spin_rate * axis``, attitude, zero velocity and position.
    u : ndarray (8,)
        Inputs; failed rotors 0, stuck tilts at their value.
    spin_rate : float
        Rate about the axis, rad/s (signed).
    axis : ndarray (3,)
        Unit spin axis in the body frame (equal to the thrust direction; vertical in the
        inertial frame).
    residual : float
        ``max |ẋ|`` over the rates, velocity and position derivatives (the Euler angles turn).
    margin : float
        Wrench margin of the rotor wrench in the same metric as :meth:`WrenchSet.margin`.
    family : ndarray (k, 2)
        The scan: ``(spin rate rad/s, margin)`` of the family member found at each scanned rate
        (minimum thrust at that rate, not margin-maximised), sorted by rate.
    max_rate : float
        The bound on ``|spin_rate|`` used for this solution, rad/s.
    """

    x: np.ndarray
    u: np.ndarray
    spin_rate: float
    axis: np.ndarray
    residual: float
    margin: float
    family: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    max_rate: float = GYRO_RANGE

    def __post_init__(self) -> None:
        for name in ("x", "u", "axis", "family"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


class _Problem:
    """The relaxed-hover equations for one wrench set: z = [speed fractions, free tilts, φ, θ, r]."""

    def __init__(self, ws):
        P = self.P = ws.params
        self.ws = ws
        self.work = [i for i in range(4) if ws._kinds[i] != FAILED]
        self.free = [i for i in self.work if ws._kinds[i] == FREE]
        self.nW, self.nF = len(self.work), len(self.free)
        g = 1.0 / P.g if P.g else 1.0
        self.sc = np.array([1.0 / P.Jxx, 1.0 / P.Jyy, 1.0 / P.Jzz, g, g, g])

    def unpack(self, z):
        ws, P, nW, nF = self.ws, self.P, self.nW, self.nF
        u = np.zeros(8)
        for k, i in enumerate(self.work):
            u[i] = SPIN_SIGNS[i] * z[k] * P.omega_max
            if ws._kinds[i] == STUCK:
                u[4 + i] = ws._tilt0[i]
        for k, i in enumerate(self.free):
            u[4 + i] = z[nW + k]
        phi, theta, rate = z[nW + nF], z[nW + nF + 1], z[nW + nF + 2]
        axis = np.array([-math.sin(theta), math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi)])
        x = np.zeros(12)
        x[0:3] = rate * axis
        x[3], x[4] = phi, theta
        return x, u, rate, axis

    def eqs(self, z):
        x, u, _, _ = self.unpack(z)
        xd = dynamics(x, u, self.P)
        return np.concatenate([xd[0:3], xd[6:9]]) / self.sc

    def bounds(self, rate_lo, rate_hi):
        A = self.P.alpha_max
        return ([(0.0, 1.0)] * self.nW + [(-A, A)] * self.nF
                + [(-math.pi, math.pi), (-0.5 * math.pi, 0.5 * math.pi), (rate_lo, rate_hi)])

    def wrench(self, u):
        P, ws = self.P, self.ws
        T = P.kp * u[:4] ** 2
        f = np.stack([T * np.sin(u[4:]), T * np.cos(u[4:])], -1)
        return sum(ws._G[i] @ f[i] for i in self.work)

    def margin(self, z):
        return float(self.ws.margin(self.wrench(self.unpack(z)[1])))

    def accept(self, z, lo, hi):
        """A RelaxedHover-ready tuple (x, u, rate, axis, residual, margin) if z is a valid solution."""
        z = _newton_polish(self.eqs, z, self.bounds(lo, hi))
        x, u, rate, axis = self.unpack(z)
        xd = dynamics(x, u, self.P)
        residual = float(max(np.abs(xd[0:3]).max(), np.abs(xd[6:12]).max()))
        P = self.P
        if residual > RESIDUAL_TOL or abs(rate) < 1e-3:
            return None
        if np.any(np.abs(u[:4]) > P.omega_max * (1 + 1e-12)) or np.any(np.abs(u[4:]) > P.alpha_max * (1 + 1e-12)):
            return None
        return z, (x, u, rate, axis, residual, self.margin(z))


def _solve(pb: _Problem, z0s, lo, hi, objective, maxiter=200):
    from scipy.optimize import minimize

    best = None
    for z0 in z0s:
        res = minimize(objective, z0, method="SLSQP", bounds=pb.bounds(lo, hi),
                       constraints=[{"type": "eq", "fun": pb.eqs}], options={"maxiter": maxiter, "ftol": 1e-12})
        if not np.all(np.isfinite(res.x)) or np.max(np.abs(pb.eqs(res.x))) > 1e-6:
            continue
        got = pb.accept(res.x, lo, hi)
        if got is not None and (best is None or got[1][5] > best[1][5]):
            best = got
    return best


def natural_spin_sign(ws) -> float:
    """The sign (+1 / -1) of the yaw the working rotors' drag torques give the body when they lift
    equally at zero tilt, ``-b Σ s_i`` (``s_i`` the spin signs), or 0.0 where they balance
    (no rotor lost, or a pair of opposite spins left): the direction the vehicle spins up by
    itself after a failure."""
    s = -sum(SPIN_SIGNS[i] for i in range(4) if ws._kinds[i] != FAILED)
    return float(np.sign(s))


def relaxed_point(ws, *, max_rate: float = GYRO_RANGE, n_starts: int = 2, refine_iters: int = 30,
                  spin_sign: float | None = None):
    """The best-margin relaxed hover this local search finds with ``|spin rate| <= max_rate``
    (module docstring: not a certified maximum), or ``(None, why)``.

    ``spin_sign`` (+1 or -1) keeps only hovers spinning that way (None: either). The margin is
    refined from the best scanned member of each allowed sign and the better result kept.
    Returns ``(RelaxedHover | None, why)``; see the module docstring for the method."""
    if spin_sign is not None and (isinstance(spin_sign, bool) or not isinstance(spin_sign, (int, float, np.number))
                                  or float(spin_sign) not in (1.0, -1.0)):
        raise InputError(f"spin_sign = {spin_sign!r:.40}: must be None, +1 or -1")
    work = [i for i in range(4) if ws._kinds[i] != FAILED]
    if not work:
        return None, "no rotor left"
    if len(work) == 2 and abs(work[0] - work[1]) == 2:
        return None, (f"rotors {work[0] + 1} and {work[1] + 1} spin the same way: their drag torque along "
                      "the thrust is -(b/kp) s |F|^2 != 0 and the model has no aerodynamic damping of "
                      "body rotation to balance it")
    pb = _Problem(ws)
    P = ws.params
    rng = np.random.default_rng(7)
    thrust = lambda z: float(np.sum(z[:pb.nW] ** 4))  # noqa: E731
    signs = (1.0, -1.0) if spin_sign is None else (float(spin_sign),)

    def fresh(rate):
        return [np.concatenate([rng.uniform(0.3, 0.9, pb.nW), rng.uniform(-1, 1, pb.nF) * min(P.alpha_max, 1.2),
                                [rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2), rate]])
                for _ in range(n_starts)]

    family, members = [], []
    for sign in (1.0, -1.0):
        prev = None
        for r in RATE_GRID:
            rate = sign * r
            starts = fresh(rate) + ([] if prev is None else [np.concatenate([prev[:-1], [rate]])])
            got = _solve(pb, starts, rate, rate, thrust)
            if got is None:
                continue
            prev = got[0]
            family.append((rate, got[1][5]))
            members.append(got)
    family.sort()
    inside = [m for m in members if abs(m[1][2]) <= max_rate * (1 + 1e-12) and math.copysign(1.0, m[1][2]) in signs]
    if not inside:
        why = "no constant-rate equilibrium found" + (f" with |spin| <= {max_rate:.1f} rad/s" if family else "")
        if spin_sign is not None:
            why += f" spinning {'+' if signs[0] > 0 else '-'}"
        if family:
            r_best, m_best = max(family, key=lambda rm: rm[1])
            rates = sorted(abs(r) for r, _ in family)
            why += (f"; the family exists at |spin| {rates[0]:g}..{rates[-1]:g} rad/s, best margin {m_best:.4f} "
                    f"at {r_best:g} rad/s")
        return None, why + f" (SLSQP on the model, rates +-{RATE_GRID[0]:g}..{RATE_GRID[-1]:g} rad/s scanned)"
    best = None
    for sign in signs:
        mine = [m for m in inside if math.copysign(1.0, m[1][2]) == sign]
        if not mine:
            continue
        z0, cand = max(mine, key=lambda m: m[1][5])
        if refine_iters:
            lo, hi = (1e-3, max_rate) if sign > 0 else (-max_rate, -1e-3)
            got = _solve(pb, [z0], lo, hi, lambda z: -pb.margin(z), maxiter=refine_iters)
            if got is not None and got[1][5] > cand[5]:
                cand = got[1]
        if best is None or cand[5] > best[5]:
            best = cand
    x, u, rate, axis, residual, m = best
    return RelaxedHover(x=x, u=u, spin_rate=rate, axis=axis, residual=residual, margin=m,
                        family=np.array(family).reshape(-1, 2), max_rate=max_rate), ""


def _newton_polish(eqs, z, bounds, steps: int = 8):
    """Least-norm Gauss-Newton steps on the equality residual (finite-difference Jacobian)."""
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    for _ in range(steps):
        r = eqs(z)
        if np.max(np.abs(r)) < 1e-13:
            break
        J = np.empty((r.size, z.size))
        for k in range(z.size):
            h = 1e-7 * max(1.0, abs(z[k]))
            zp, zm = z.copy(), z.copy()
            zp[k] += h
            zm[k] -= h
            J[:, k] = (eqs(zp) - eqs(zm)) / (2 * h)
        z = np.clip(z - np.linalg.lstsq(J, r, rcond=None)[0], lo, hi)
    return z

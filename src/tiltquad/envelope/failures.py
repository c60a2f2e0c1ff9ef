"""Hover after a failure: strict and relaxed (spinning) hovers (issue 12, item 3)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..model import dynamics
from ..params import VehicleParams
from ..state import SPIN_SIGNS
from ..trim import RESIDUAL_TOL, Objective, OperatingPoint, TrimStatus
from ._common import _FAILED, _FREE, _STUCK
from .hover import _best_strict, _hover_basis
from .wrench import WrenchSet, wrench_set

__all__ = ["RelaxedHover", "FailureCase", "failed_hover", "failure_table"]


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
    """

    x: np.ndarray
    u: np.ndarray
    spin_rate: float
    axis: np.ndarray
    residual: float
    margin: float

    def __post_init__(self) -> None:
        for name in ("x", "u", "axis"):
            a = np.array(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)


@dataclass(frozen=True, kw_only=True, eq=False)
class FailureCase:
    """Hover after a failure: the best strict hover and a relaxed (spinning) hover, if any.

    Attributes
    ----------
    failed_rotors : tuple of int
    stuck_tilts : tuple of (int, float)
    strict : OperatingPoint or None
        Largest-margin strict hover (residual <= 1e-9, failed rotors' inputs zero).
    strict_margin : float
        Its margin (NaN if none).
    relaxed : RelaxedHover or None
    relaxed_margin : float
    message : str
        One line: what was found, or why nothing was.
    """

    failed_rotors: tuple[int, ...]
    stuck_tilts: tuple[tuple[int, float], ...]
    strict: OperatingPoint | None
    strict_margin: float
    relaxed: RelaxedHover | None
    relaxed_margin: float
    message: str

    @property
    def kind(self) -> str:
        """``"strict"``, ``"relaxed"``, ``"strict+relaxed"`` or ``"none"``."""
        parts = [n for n, v in (("strict", self.strict), ("relaxed", self.relaxed)) if v is not None]
        return "+".join(parts) or "none"

    def to_dict(self) -> dict:
        """JSON-ready summary (SI units)."""
        d = {"failed_rotors": list(self.failed_rotors), "stuck_tilts": dict(self.stuck_tilts),
             "kind": self.kind, "message": self.message,
             "strict_margin": None if self.strict is None else self.strict_margin,
             "relaxed_margin": None if self.relaxed is None else self.relaxed_margin}
        if self.strict is not None:
            d["strict"] = self.strict.to_dict()
        if self.relaxed is not None:
            d["relaxed"] = {"spin_rate": self.relaxed.spin_rate, "axis": self.relaxed.axis.tolist(),
                            "u": self.relaxed.u.tolist(), "x": self.relaxed.x.tolist(),
                            "residual": self.relaxed.residual}
        return d


def _u_from_forces(ws: WrenchSet, f: np.ndarray) -> np.ndarray:
    """Inputs ``[Ω, α]`` from rotor forces ``(X_i, Z_i)`` (4, 2), clamped to the limits (ulps)."""
    P = ws.params
    u = np.zeros(8)
    for i in range(4):
        if ws._kinds[i] == _FAILED:
            continue
        T = math.hypot(f[i, 0], f[i, 1])
        u[i] = SPIN_SIGNS[i] * min(math.sqrt(T / P.kp), P.omega_max)
        if ws._kinds[i] == _STUCK:
            u[4 + i] = ws._tilt0[i]
        else:
            a = math.atan2(f[i, 0], f[i, 1]) if T > 0.0 else 0.0
            u[4 + i] = max(-P.alpha_max, min(a, P.alpha_max))
    return u


def _strict_point(ws: WrenchSet):
    s = _best_strict(ws)
    if s is None:
        return None, math.nan
    (phi, theta), m = s
    w = ws.hover_wrench(phi, theta)
    f = ws._inputs_for(w)
    if f is None:
        return None, math.nan
    u = _u_from_forces(ws, f)
    x = np.zeros(12)
    x[3], x[4] = phi, theta
    residual = float(np.max(np.abs(dynamics(x, u, ws.params))))
    if residual > RESIDUAL_TOL:
        return None, math.nan
    P = ws.params
    value = float(sum((P.kp * w_ * w_) ** 2 for w_ in u[:4]))
    active = [f"alpha{k + 1}" for k in range(4) if ws._kinds[k] == _FREE and abs(u[4 + k]) >= P.alpha_max * (1 - 1e-9)]
    active += [f"Omega{k + 1}" for k in range(4) if abs(u[k]) >= P.omega_max * (1 - 1e-9)]
    desc = _case_label(ws)
    op = OperatingPoint(
        x=x, u=u, residual=residual, objective=Objective.MIN_THRUST, objective_value=value,
        status=TrimStatus.AT_LIMIT if active else TrimStatus.CONVERGED,
        message=f"largest-margin strict hover with {desc}" + (f"; active limits: {', '.join(active)}" if active else ""),
        attitude=(phi, theta, 0.0), velocity=(0.0, 0.0, 0.0),
    )
    return op, m


def _case_label(ws: WrenchSet) -> str:
    parts = []
    if ws.failed_rotors:
        parts.append("rotor" + ("s " if len(ws.failed_rotors) > 1 else " ")
                     + " and ".join(map(str, ws.failed_rotors)) + " failed")
    for k, a in ws.stuck_tilts:
        parts.append(f"servo {k} stuck at {math.degrees(a):.1f} deg")
    return ", ".join(parts) or "no failure"


def _relaxed_point(ws: WrenchSet, *, n_starts: int = 8):
    """A relaxed hover by SLSQP on :func:`tiltquad.model.dynamics` (multi-start), or (None, why)."""
    from scipy.optimize import minimize

    P = ws.params
    work = [i for i in range(4) if ws._kinds[i] != _FAILED]
    free = [i for i in work if ws._kinds[i] == _FREE]
    if not work:
        return None, "no rotor left"
    spins = {SPIN_SIGNS[i] for i in work}
    if len(work) == 2 and abs(work[0] - work[1]) == 2 and len(spins) == 1:
        return None, (f"rotors {work[0] + 1} and {work[1] + 1} spin the same way: their drag torque along "
                      "the thrust is -(b/kp) s |F|^2 != 0 and the model has no aerodynamic damping of "
                      "body rotation to balance it")
    nW, nF = len(work), len(free)

    def unpack(z):
        u = np.zeros(8)
        for k, i in enumerate(work):
            u[i] = SPIN_SIGNS[i] * z[k] * P.omega_max
        for k, i in enumerate(free):
            u[4 + i] = z[nW + k]
        for i in work:
            if ws._kinds[i] == _STUCK:
                u[4 + i] = ws._tilt0[i]
        phi, theta, rate = z[nW + nF], z[nW + nF + 1], z[nW + nF + 2]
        axis = np.array([-math.sin(theta), math.cos(theta) * math.sin(phi), math.cos(theta) * math.cos(phi)])
        x = np.zeros(12)
        x[0:3] = rate * axis
        x[3], x[4] = phi, theta
        return x, u, rate, axis

    sc = np.array([1.0 / P.Jxx, 1.0 / P.Jyy, 1.0 / P.Jzz, 1 / P.g if P.g else 1, 1 / P.g if P.g else 1, 1 / P.g if P.g else 1])

    def eqs(z):
        x, u, _, _ = unpack(z)
        xd = dynamics(x, u, P)
        return np.concatenate([xd[0:3], xd[6:9]]) / sc

    bounds = [(0.0, 1.0)] * nW + [(-P.alpha_max, P.alpha_max)] * nF + [(-math.pi, math.pi), (-0.5 * math.pi, 0.5 * math.pi), (-200.0, 200.0)]
    rng = np.random.default_rng(7)
    best = None
    for s in range(n_starts):
        z0 = np.concatenate([rng.uniform(0.3, 0.9, nW), rng.uniform(-1, 1, nF) * min(P.alpha_max, 1.2),
                             [rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2),
                              (1 if s % 2 else -1) * rng.uniform(2.0, 60.0)]])
        res = minimize(lambda z: float(np.sum(z[:nW] ** 4)), z0, method="SLSQP", bounds=bounds,
                       constraints=[{"type": "eq", "fun": eqs}], options={"maxiter": 300, "ftol": 1e-14})
        z = res.x
        if np.max(np.abs(eqs(z))) > 1e-7:
            continue
        z = _newton_polish(eqs, z, bounds)
        x, u, rate, axis = unpack(z)
        xd = dynamics(x, u, P)
        residual = float(max(np.abs(xd[0:3]).max(), np.abs(xd[6:12]).max()))
        if residual > RESIDUAL_TOL or abs(rate) < 1e-3:
            continue
        if np.any(np.abs(u[:4]) > P.omega_max * (1 + 1e-12)) or np.any(np.abs(u[4:]) > P.alpha_max * (1 + 1e-12)):
            continue
        T = P.kp * u[:4] ** 2
        f = np.stack([T * np.sin(u[4:]), T * np.cos(u[4:])], -1)
        w = sum(ws._G[i] @ f[i] for i in work)
        m = float(ws.margin(w))
        if best is None or m > best[1]:
            best = (RelaxedHover(x=x, u=u, spin_rate=rate, axis=axis, residual=residual, margin=m), m)
    if best is None:
        return None, f"no constant-rate equilibrium found from {n_starts} starts (SLSQP on the model)"
    return best[0], ""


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


def failed_hover(params: VehicleParams, failed_rotors: Iterable[int] = (), stuck_tilts=None) -> FailureCase:
    """Hover after rotor failures or stuck servos: the largest-margin strict hover, and a relaxed
    (spinning) hover, each where one exists.

    Parameters
    ----------
    params : VehicleParams
    failed_rotors : iterable of int
        Stopped rotors, numbers 1..4 (their inputs are zero).
    stuck_tilts : mapping int -> float, optional
        Frozen servos: rotor number -> tilt, rad.

    Returns
    -------
    FailureCase
        ``strict`` is an :class:`~tiltquad.trim.OperatingPoint` (model residual <= 1e-9, every
        input within its limits), ``relaxed`` a :class:`RelaxedHover`; ``message`` says which
        exist and, if neither, why.
    """
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    strict, sm = _strict_point(ws)
    relaxed, why = _relaxed_point(ws)
    label = _case_label(ws)
    parts = []
    if strict is not None:
        phi, theta = strict.attitude[0], strict.attitude[1]
        parts.append(f"strict hover at roll {math.degrees(phi):.2f} deg, pitch {math.degrees(theta):.2f} deg, "
                     f"margin {sm:.4f}")
    else:
        dim = _hover_basis(ws).shape[1]
        parts.append("no strict hover" + (": at zero moment the rotors can produce no net force direction"
                                           if dim == 0 else " within the limits"))
    if relaxed is not None:
        parts.append(f"relaxed hover spinning at {relaxed.spin_rate:.2f} rad/s, margin {relaxed.margin:.4f}")
    else:
        parts.append(f"no relaxed hover ({why})")
    return FailureCase(failed_rotors=ws.failed_rotors, stuck_tilts=ws.stuck_tilts, strict=strict,
                       strict_margin=sm, relaxed=relaxed,
                       relaxed_margin=math.nan if relaxed is None else relaxed.margin,
                       message=f"{label}: " + "; ".join(parts))


def failure_table(params: VehicleParams) -> list[FailureCase]:
    """All single-rotor failures (4), double failures (6) and each servo stuck at 0 and at
    ``±alpha_max`` (12): 22 :class:`FailureCase` rows, in that order."""
    rows = [failed_hover(params, (k,)) for k in range(1, 5)]
    rows += [failed_hover(params, (a, b)) for a in range(1, 5) for b in range(a + 1, 5)]
    A = params.alpha_max
    rows += [failed_hover(params, (), {k: t}) for k in range(1, 5) for t in (0.0, A, -A)]
    return rows


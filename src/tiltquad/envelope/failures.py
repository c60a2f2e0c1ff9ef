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
from ..errors import InputError
from ._common import FAILED, FREE, STUCK, require_weight
from .hover import best_strict, hover_basis
from .relaxed import GYRO_RANGE, RelaxedHover, natural_spin_sign, relaxed_point
from .symmetry import map_inputs, map_state, representative
from .wrench import WrenchSet, wrench_set

__all__ = ["RelaxedHover", "FailureCase", "failed_hover", "failure_table"]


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
    relaxed_note : str
        Why no relaxed hover was found ("" if one was).
    symmetry : str
        "" if solved directly, else which case it was mapped from and by which group element.
    """

    failed_rotors: tuple[int, ...]
    stuck_tilts: tuple[tuple[int, float], ...]
    strict: OperatingPoint | None
    strict_margin: float
    relaxed: RelaxedHover | None
    relaxed_margin: float
    message: str
    relaxed_note: str = ""
    symmetry: str = ""

    @property
    def kind(self) -> str:
        """``"strict"``, ``"relaxed"``, ``"strict+relaxed"`` or ``"none"``."""
        parts = [n for n, v in (("strict", self.strict), ("relaxed", self.relaxed)) if v is not None]
        return "+".join(parts) or "none"

    def to_dict(self) -> dict:
        """JSON-ready summary (SI units)."""
        d = {"failed_rotors": list(self.failed_rotors), "stuck_tilts": dict(self.stuck_tilts),
             "kind": self.kind, "message": self.message, "symmetry": self.symmetry,
             "strict_margin": None if self.strict is None else self.strict_margin,
             "relaxed_margin": None if self.relaxed is None else self.relaxed_margin}
        if self.strict is not None:
            d["strict"] = self.strict.to_dict()
        if self.relaxed is not None:
            d["relaxed"] = {"spin_rate": self.relaxed.spin_rate, "axis": self.relaxed.axis.tolist(),
                            "max_rate": self.relaxed.max_rate, "family": self.relaxed.family.tolist(),
                            "u": self.relaxed.u.tolist(), "x": self.relaxed.x.tolist(),
                            "residual": self.relaxed.residual}
        return d


def _u_from_forces(ws: WrenchSet, f: np.ndarray) -> np.ndarray:
    """Inputs ``[Ω, α]`` from rotor forces ``(X_i, Z_i)`` (4, 2), clamped to the limits (ulps)."""
    P = ws.params
    u = np.zeros(8)
    for i in range(4):
        if ws._kinds[i] == FAILED:
            continue
        T = math.hypot(f[i, 0], f[i, 1])
        u[i] = SPIN_SIGNS[i] * min(math.sqrt(T / P.kp), P.omega_max)
        if ws._kinds[i] == STUCK:
            u[4 + i] = ws._tilt0[i]
        else:
            a = math.atan2(f[i, 0], f[i, 1]) if T > 0.0 else 0.0
            u[4 + i] = max(-P.alpha_max, min(a, P.alpha_max))
    return u


def _strict_point(ws: WrenchSet):
    s = best_strict(ws)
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
    active = [f"alpha{k + 1}" for k in range(4) if ws._kinds[k] == FREE and abs(u[4 + k]) >= P.alpha_max * (1 - 1e-9)]
    active += [f"Omega{k + 1}" for k in range(4) if abs(u[k]) >= P.omega_max * (1 - 1e-9)]
    desc = case_label(ws)
    op = OperatingPoint(
        x=x, u=u, residual=residual, objective=Objective.MIN_THRUST, objective_value=value,
        status=TrimStatus.AT_LIMIT if active else TrimStatus.CONVERGED,
        message=f"largest-margin strict hover with {desc}" + (f"; active limits: {', '.join(active)}" if active else ""),
        attitude=(phi, theta, 0.0), velocity=(0.0, 0.0, 0.0),
    )
    return op, m


def case_label(ws: WrenchSet) -> str:
    parts = []
    if ws.failed_rotors:
        parts.append("rotor" + ("s " if len(ws.failed_rotors) > 1 else " ")
                     + " and ".join(map(str, ws.failed_rotors)) + " failed")
    for k, a in ws.stuck_tilts:
        parts.append(f"servo {k} stuck at {math.degrees(a):.1f} deg")
    return ", ".join(parts) or "no failure"


_CACHE: dict = {}
_CACHE_SIZE = 64


def _message(ws: WrenchSet, strict, sm, relaxed, why: str) -> str:
    parts = []
    if strict is not None:
        phi, theta = strict.attitude[0], strict.attitude[1]
        parts.append(f"strict hover at roll {math.degrees(phi):.2f} deg, pitch {math.degrees(theta):.2f} deg, "
                     f"margin {sm:.4f}")
    else:
        dim = hover_basis(ws).shape[1]
        parts.append("no strict hover" + (": at zero moment the rotors can produce no net force direction"
                                           if dim == 0 else " within the limits"))
    if relaxed is not None:
        parts.append(f"relaxed hover spinning at {relaxed.spin_rate:.2f} rad/s, margin {relaxed.margin:.4f}")
    else:
        parts.append(f"no relaxed hover ({why})")
    return f"{case_label(ws)}: " + "; ".join(parts)


def _solve_case(ws: WrenchSet, max_rate: float, search_relaxed: bool = True, spin: str = "any") -> FailureCase:
    strict, sm = _strict_point(ws)
    sign = natural_spin_sign(ws) if spin == "natural" else 0.0
    relaxed, why = (relaxed_point(ws, max_rate=max_rate, spin_sign=sign or None) if search_relaxed
                    else (None, "not searched"))
    return FailureCase(failed_rotors=ws.failed_rotors, stuck_tilts=ws.stuck_tilts, strict=strict,
                       strict_margin=sm, relaxed=relaxed,
                       relaxed_margin=math.nan if relaxed is None else relaxed.margin,
                       message=_message(ws, strict, sm, relaxed, why), relaxed_note=why)


def _mapped(rep: FailureCase, ws: WrenchSet, g: int) -> FailureCase:
    """The representative's solutions mapped by group element g onto the case of ``ws``; the
    residuals and margins are recomputed in the mapped case (a check of the symmetry)."""
    from dataclasses import replace

    from .symmetry import GROUP

    P = ws.params
    strict, sm = None, math.nan
    if rep.strict is not None:
        x, u = map_state(rep.strict.x, g), map_inputs(rep.strict.u, g)
        residual = float(np.max(np.abs(dynamics(x, u, P))))
        if residual <= RESIDUAL_TOL:
            sm = float(ws.margin(ws.hover_wrench(x[3], x[4])))
            strict = replace(rep.strict, x=x, u=u, residual=residual, attitude=(float(x[3]), float(x[4]), 0.0),
                             message=rep.strict.message.replace(case_label(wrench_set(
                                 P, failed_rotors=rep.failed_rotors, stuck_tilts=dict(rep.stuck_tilts))),
                                 case_label(ws)))
    relaxed = None
    r = rep.relaxed
    if r is not None:
        S = GROUP[g][1]
        det = round(float(np.linalg.det(S)))
        x, u = map_state(r.x, g), map_inputs(r.u, g)
        xd = dynamics(x, u, P)
        residual = float(max(np.abs(xd[0:3]).max(), np.abs(xd[6:12]).max()))
        if residual <= RESIDUAL_TOL:
            T = P.kp * u[:4] ** 2
            f = np.stack([T * np.sin(u[4:]), T * np.cos(u[4:])], -1)
            w = sum(ws._G[i] @ f[i] for i in range(4) if ws._kinds[i] != FAILED)
            fam = np.array(r.family) * np.array([det, 1.0])
            relaxed = replace(r, x=x, u=u, spin_rate=det * r.spin_rate, axis=S @ r.axis, residual=residual,
                              margin=float(ws.margin(w)), family=fam[np.argsort(fam[:, 0])])
    why = rep.relaxed_note if relaxed is None else ""
    return FailureCase(failed_rotors=ws.failed_rotors, stuck_tilts=ws.stuck_tilts, strict=strict,
                       strict_margin=sm, relaxed=relaxed,
                       relaxed_margin=math.nan if relaxed is None else relaxed.margin,
                       message=_message(ws, strict, sm, relaxed, why), relaxed_note=why,
                       symmetry=f"mapped from {case_label(wrench_set(P, failed_rotors=rep.failed_rotors, stuck_tilts=dict(rep.stuck_tilts)))} by {GROUP[g][0]}")


def failed_hover(params: VehicleParams, failed_rotors: Iterable[int] = (), stuck_tilts=None, *,
                 max_spin_rate: float = GYRO_RANGE, relaxed: bool = True, spin: str = "any") -> FailureCase:
    """Hover after rotor failures or stuck servos: the largest-margin strict hover, and a relaxed
    (spinning) hover (the best margin a local search finds, :mod:`tiltquad.envelope.relaxed`),
    each where one exists.

    The case is solved once per symmetry orbit (:mod:`tiltquad.envelope.symmetry`: rotor 1's
    failure stands for all four) and mapped; results are cached per (params, orbit, rate bound).

    Parameters
    ----------
    params : VehicleParams
    failed_rotors : iterable of int
        Stopped rotors, numbers 1..4 (their inputs are zero).
    stuck_tilts : mapping int -> float, optional
        Frozen servos: rotor number -> tilt, rad.
    max_spin_rate : float
        Bound on the relaxed hover's spin rate, rad/s (default 2000 °/s, a MEMS gyroscope's
        full scale; see :mod:`tiltquad.envelope.relaxed`).
    relaxed : bool
        Search for a relaxed hover (the slow part); False leaves ``relaxed`` None, "not searched".
    spin : {"any", "natural"}
        The relaxed hover's spin direction: the larger margin of either (default), or the
        direction in which the working rotors' drag torque spins the vehicle up by itself
        (:func:`~tiltquad.envelope.relaxed.natural_spin_sign`; "any" where they balance), the
        only one a recovery from level hover reaches without a tumble (docs/failures.md).

    Returns
    -------
    FailureCase
        ``strict`` is an :class:`~tiltquad.trim.OperatingPoint` (model residual <= 1e-9, every
        input within its limits), ``relaxed`` a :class:`RelaxedHover`; ``message`` says which
        exist and, if neither, why.
    """
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    require_weight(params)
    try:
        rate = float(max_spin_rate)
    except (TypeError, ValueError):
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0.0):
        raise InputError(f"max_spin_rate = {max_spin_rate!r:.80}: must be a positive number (rad/s)")
    if not isinstance(spin, str) or spin not in ("any", "natural"):
        raise InputError(f"spin = {spin!r:.40}: must be 'any' or 'natural'")
    g, f_rep, s_rep = representative(ws.failed_rotors, ws.stuck_tilts)
    key = (params, f_rep, s_rep, rate, bool(relaxed), spin)
    rep = _CACHE.get(key)
    if rep is None:
        rep = _solve_case(wrench_set(params, failed_rotors=f_rep, stuck_tilts=dict(s_rep)), rate, bool(relaxed), spin)
        while len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = rep
    return rep if g == 0 else _mapped(rep, ws, g)


def failure_table(params: VehicleParams) -> list[FailureCase]:
    """All single-rotor failures (4), double failures (6) and each servo stuck at 0 and at
    ``±alpha_max`` (12): 22 :class:`FailureCase` rows, in that order."""
    rows = [failed_hover(params, (k,)) for k in range(1, 5)]
    rows += [failed_hover(params, (a, b)) for a in range(1, 5) for b in range(a + 1, 5)]
    A = params.alpha_max
    rows += [failed_hover(params, (), {k: t}) for k in range(1, 5) for t in (0.0, A, -A)]
    return rows


"""The four allocators side by side on the scenarios where the actuator limits bind (issue 14).

:func:`compare_allocators` flies ``dash`` and ``pitch-step`` (:data:`~tiltquad.sim.scenarios.
ALLOCATION_SCENARIOS`) with the :class:`~tiltquad.control.allocation.AllocationController` and
each allocator (``exact`` + the simulator's clip, ``wls``, ``pinv-clip``,
``sequential-desaturation``), under the quasi-static model (realistic actuators, first-order
servo) and the full one (``fidelity="full"``: second-order servo, tilt accelerations in the moment
balance; the allocators still plan with the first-order reach, and command the allocated rotor
speeds without inverting the motor lag: the controller's "Motor lag under the full model"). Per flight: peak and RMS position
and attitude error, the fraction of the flight with a command clipped and with a servo at its
rate limit, whether every command and every actual input stayed within its limits (the full
model's second-order servo can overshoot a command at ``alpha_max``: ``tilt_overshoot_mrad``).
Each wls row gets a verdict against ``exact`` and ``sequential-desaturation`` (:func:`_verdict`:
met, missed, tie or impossible). A *floor* row per scenario
flies ``exact`` with ideal actuators: the attitude error the position/attitude loops leave with
no actuator limit at all (a target below it is physically impossible for any allocator).

Under ``"full"`` the dash is not level for any allocator (peak attitude error 20.1° exact,
16.6° wls, 16.6° sequential-desaturation, against 0.34 / 0.00 / 0.00° quasi-static): tilting
spinning rotors turns their angular momentum, and the body feels ``-ḣ = -J_M Ω α̇ ∂n/∂α`` (0.15 N m
per rotor at hover speed and the servo's 10 rad/s), which the controller's moment balance (it compensates
``-ω × h`` only) does not know. With ``J_M = 0`` the same flights stay within 0.50° (exact) and
0.28° (wls); ``J_M,t`` (the assemblies' own inertia) changes nothing
(``tests/test_alloc_compare.py``). Compensating ``ḣ`` needs the servo rates: a one-period-lagged
difference of the controller's first-order estimates made every allocator diverge (measured,
not merged); ``reaction_compensation=True`` estimates the second-order servo's rate instead
(exactly: the controller integrates the planning actuators under its own commands) and adds
the tilt part of ``ḣ``: peak attitude error under ``"full"`` (exact / wls /
sequential-desaturation) dash 7.30 / 5.80 / 7.19°, pitch-step 12.09 / 11.85 / 13.22° (against
10.41° with ideal actuators: the loops' own lag). Every allocator gains, so wls's margin over
the others shrinks: 20 % and 19 % on the dash, 2 % and 10 % on the pitch-step, where even the
ideal-actuator floor is not 30 % below exact's 12.09°. ``reaction_compensation="planned"``
lets ``wls`` plan the reaction of its own tilt step instead (the others keep ``True``), and so
use it as a moment source (faster tilts, at the rate limit 16 % and 23 % of the time against 4 %
and 3 %): dash 5.80 -> 5.14° (30 % and 28 % below exact and sequential-desaturation, the target
missed by 0.03° and 0.11°) with its peak position error 0.54 -> 0.42 m; pitch-step 11.85 ->
11.69°, but its peak position error 0.054 -> 0.58 m; and the second-order servo overshoots
alpha_max by 2.0 and 7.0 mrad (``within_limits`` false; the commands stay within).

The document (:data:`FORMAT`) is what :func:`write_comparison` stores as
:data:`COMPARISON_FILE` and the report's allocation section reads.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .._io import atomic_write_text
from ..actuators import Actuators, ServoModel
from ..control.allocation import AllocationController
from ..errors import InputError, shown
from ..model import rotation_matrix
from ..params import VehicleParams
from ..state import ALPHA, EULER, OMEGA, POSITION
from .scenarios import ALLOCATION_SCENARIOS, allocation_scenario, metrics
from .simulate import simulate

__all__ = ["ALLOCATORS", "FIDELITIES", "FORMAT", "COMPARISON_FILE", "TARGET_REDUCTION", "RESOLUTION_DEG", "fly_allocation",
           "compare_allocators", "write_comparison"]

ALLOCATORS = ("exact", "wls", "pinv-clip", "sequential-desaturation")
FIDELITIES = ("quasi-static", "full")
FORMAT = "tiltquad.AllocationComparison/1"
COMPARISON_FILE = "allocation_comparison.json"
#: Issue 14's target: ``wls``'s peak attitude error at least 30 % below ``exact`` and below
#: ``sequential-desaturation``.
TARGET_REDUCTION = 0.30


def _attitude_error_deg(traj) -> np.ndarray:
    R, Rd = rotation_matrix(traj.x[:, EULER]), rotation_matrix(traj.reference[:, EULER])
    c = (np.einsum("nji,nji->n", Rd, R) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def fly_allocation(name: str, allocator: str, params: VehicleParams, *, fidelity: str = "quasi-static",
                   actuators: str = "realistic", dt: float = 1e-3, controller_dt: float = 2e-3,
                   reaction_compensation: bool | str = False, priority: str = "weighted") -> dict:
    """One flight of scenario ``name`` with ``allocator``; a row of the comparison (SI, degrees).

    ``actuators``: ``"realistic"`` (the servo the fidelity needs) or ``"ideal"`` (the floor).
    ``reaction_compensation``: the controller's tilt-gyroscopic compensation on the ``"full"``
    flights (:class:`~tiltquad.control.allocation.AllocationController`; ignored on the others):
    ``False``, ``True`` (the estimated current reaction added to the moment) or ``"planned"``
    (``wls`` plans the reaction of its own tilt step; the other allocators, which cannot, get
    ``True``). ``priority``: the ``wls`` priority (the other allocators ignore it).
    """
    reaction_compensation, priority = _options(reaction_compensation, priority)
    spec = allocation_scenario(name, params)
    if actuators == "ideal":
        if fidelity != "quasi-static":
            raise InputError("ideal actuators fly the quasi-static model only")
        act = Actuators.ideal(params)
    elif actuators == "realistic":
        servo = ServoModel.SECOND_ORDER if fidelity == "full" else ServoModel.FIRST_ORDER
        act = Actuators.realistic(params, servo=servo)
    else:
        raise InputError(f"actuators = {shown(actuators)}: must be 'realistic' or 'ideal'")
    comp: bool | str = reaction_compensation is not False and fidelity == "full" and actuators == "realistic"
    if comp and reaction_compensation == "planned" and allocator == "wls":
        comp = "planned"
    prio = priority if allocator == "wls" else "weighted"
    ctrl = AllocationController(params, allocator=allocator, actuators=act, reaction_compensation=comp,
                                priority=prio)
    traj = simulate(params, ctrl, x0=spec.x0, t_final=spec.t_final, dt=dt, reference=spec.reference,
                    actuators=act, integrator="rk4", controller_dt=controller_dt, fidelity=fidelity)
    m = metrics(traj, spec, params)
    pos = np.linalg.norm(traj.x[:, POSITION] - traj.reference[:, POSITION], axis=1)
    att = _attitude_error_deg(traj)
    rate = np.abs(np.diff(traj.u[:, ALPHA], axis=0)) / np.diff(traj.t)[:, None]
    limited = float(np.mean(np.any(rate >= 0.99 * params.tilt_rate_max, axis=1))) if len(rate) else 0.0
    ok = bool(np.all(np.abs(traj.u[:, ALPHA]) <= params.alpha_max + 1e-12)
              and np.all(np.abs(traj.u[:, OMEGA]) <= params.omega_max + 1e-9))
    cmd_ok = bool(np.all(np.abs(traj.u_cmd[:, ALPHA]) <= params.alpha_max + 1e-12)
                  and np.all(np.abs(traj.u_cmd[:, OMEGA]) <= params.omega_max + 1e-9))
    over = float(max(np.max(np.abs(traj.u[:, ALPHA])) - params.alpha_max, 0.0))
    return {"scenario": name, "fidelity": fidelity, "allocator": allocator, "actuators": actuators,
            "status": m["status"], "peak_pos_m": float(pos.max()), "rms_pos_m": float(np.sqrt(np.mean(pos ** 2))),
            "peak_att_deg": float(att.max()), "rms_att_deg": float(np.sqrt(np.mean(att ** 2))),
            "clipped_frac": float(m["saturated_fraction"]), "rate_limited_frac": limited,
            "within_limits": ok, "commands_within_limits": cmd_ok, "tilt_overshoot_mrad": 1e3 * over,
            "reaction_compensation": comp, "priority": ctrl.priority.value}


def _options(reaction_compensation, priority) -> tuple[bool | str, str]:
    """``reaction_compensation`` as ``False``, ``True`` or ``"planned"`` (``"rate"`` is ``True``) and
    the ``priority`` checked, before anything flies."""
    from ..control.allocation.controller import reaction_mode
    from ..control.allocators import Priority

    comp = {"": False, "rate": True, "planned": "planned"}[reaction_mode(reaction_compensation)]
    return comp, Priority(priority).value


def _targets(rows: list[dict]) -> list[dict]:
    """Per scenario and fidelity: wls's peak attitude error against exact and sequential-desaturation."""
    out = []
    key = {(r["scenario"], r["fidelity"], r["allocator"], r["actuators"]): r for r in rows}
    for (s, f, a, act), r in key.items():
        if a != "wls" or act != "realistic":
            continue
        floor = key.get((s, "quasi-static", "exact", "ideal"))
        entry = {"scenario": s, "fidelity": f, "wls_peak_att_deg": r["peak_att_deg"],
                 "floor_peak_att_deg": floor["peak_att_deg"] if floor else None}
        for other in ("exact", "sequential-desaturation"):
            o = key.get((s, f, other, "realistic"))
            red = 1.0 - r["peak_att_deg"] / o["peak_att_deg"] if o and o["peak_att_deg"] > 0 else None
            entry[f"reduction_vs_{other}"] = red
            # the best any allocator could reach: down to the floor
            entry[f"possible_vs_{other}"] = (1.0 - floor["peak_att_deg"] / o["peak_att_deg"]
                                             if floor and o and o["peak_att_deg"] > 0 else None)
            entry[f"verdict_vs_{other}"] = _verdict(r, o, floor)
        out.append(entry)
    return out


#: Peak attitude errors below this (deg) are not told apart (a level dash: both ~0).
RESOLUTION_DEG = 0.1


def _verdict(wls: dict, other: dict | None, floor: dict | None) -> str:
    """``met``, ``missed``, ``tie`` (both peaks below :data:`RESOLUTION_DEG`) or ``impossible``
    (even an allocator reaching the ideal-actuator floor would not be 30 % below ``other``)."""
    if other is None:
        return "missed"
    a, b = wls["peak_att_deg"], other["peak_att_deg"]
    if max(a, b) < RESOLUTION_DEG:
        return "tie"
    if a <= (1.0 - TARGET_REDUCTION) * b:
        return "met"
    if floor is not None and floor["peak_att_deg"] > (1.0 - TARGET_REDUCTION) * b:
        return "impossible"
    return "missed"


def compare_allocators(params: VehicleParams, *, scenarios=ALLOCATION_SCENARIOS, allocators=ALLOCATORS,
                       fidelities=FIDELITIES, floor: bool = True, dt: float = 1e-3,
                       controller_dt: float = 2e-3, reaction_compensation: bool | str = False,
                       priority: str = "weighted") -> dict:
    """Fly every scenario × fidelity × allocator (module docstring); the JSON-ready document
    ``{"format", "rows", "targets", "target_reduction"}`` (rows as :func:`fly_allocation`;
    ``reaction_compensation`` on its ``"full"`` flights, ``priority`` on its ``wls`` ones)."""
    for what, given, allowed in (("scenario", scenarios, ALLOCATION_SCENARIOS), ("allocator", allocators, ALLOCATORS),
                                 ("fidelity", fidelities, FIDELITIES)):
        ok = isinstance(given, (list, tuple)) and given and all(isinstance(g, str) and g in allowed for g in given)
        if not ok:
            raise InputError(f"{what}s = {shown(given)}: must be a non-empty list of {list(allowed)}")
    reaction_compensation, priority = _options(reaction_compensation, priority)
    rows = []
    for s in scenarios:
        if floor:
            rows.append(fly_allocation(s, "exact", params, actuators="ideal", dt=dt, controller_dt=controller_dt))
        for f in fidelities:
            for a in allocators:
                rows.append(fly_allocation(s, a, params, fidelity=f, dt=dt, controller_dt=controller_dt,
                                           reaction_compensation=reaction_compensation, priority=priority))
    return {"format": FORMAT, "target_reduction": TARGET_REDUCTION, "rows": rows, "targets": _targets(rows)}


def write_comparison(doc: dict, folder: str | os.PathLike) -> Path:
    """Write ``doc`` as ``folder/``:data:`COMPARISON_FILE` (atomically); returns the path."""
    path = Path(folder) / COMPARISON_FILE
    atomic_write_text(path, json.dumps(doc, indent=1))
    return path

"""Actuator faults and reconfiguration in :func:`tiltquad.simulate_batch` (issue 12, item 4).

Faults
------
``faults`` is one list of :class:`~tiltquad.sim.faults.RotorFailure` /
:class:`~tiltquad.sim.faults.ServoStuck` shared by all vehicles, or a sequence of N entries (a
list, one fault or None each), e.g. :func:`vehicle_faults` for a Monte Carlo over the failure
time and the failed rotor in one call. Each vehicle's faults become its *fault step* per actuator
(8 floats, +inf for none; the earliest fault of an actuator wins, as
:func:`~tiltquad.sim.faults.apply_faults` freezes at the first); the loop applies them to the held
saturated command at every update from that step on, exactly as ``tq.simulate``.

Reconfiguration
---------------
With ``recovery`` (:class:`Recovery`), every faulted vehicle flies what
:func:`~tiltquad.sim.faults.recovery_controller` returns for its faults: the nominal LQR until
``t_switch`` = its first fault time + the detection delay, then the recovery LQI (the lost
actuator's command forced) along the recovery reference. Both laws are affine, so a vehicle
carries two law rows (:mod:`~tiltquad.sim.batch.laws`; integrators ``nominal.*`` on before the
switch, ``recovery.*`` after) and a switch step (the first controller update with
``t_k >= t_switch - 1e-12``, as :class:`~tiltquad.sim.faults.ReconfiguringController` decides).
The recovery reference depends on time only through ``t - t_switch``, so one table per failure
case (failed rotors and stuck servos), sampled for the case's faults moved to start at one
controller period, serves all its vehicles, each reading it at its own row offset (so a
vehicle's flight does not depend on the others'). Only ``hover_kind="strict"``: the
relaxed-hover recovery (:class:`~tiltquad.sim.faults.RelaxedHoverController`) is a nonlinear law
with a bounded least-squares allocation, flown by :func:`tiltquad.simulate`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ...control.base import Setpoint
from ...control.lqr import LQRController
from ...errors import InputError
from ...params import VehicleParams
from ..faults import DETECTION_DELAY, RotorFailure, ServoStuck, check_faults
from . import c_loop
from .laws import law_length, law_row

__all__ = ["Recovery", "vehicle_faults", "fault_lists", "pack_faults", "recovery_reference"]

_FAULTS = (RotorFailure, ServoStuck)


@dataclass(frozen=True)
class Recovery:
    """How :func:`tiltquad.simulate_batch` reconfigures after faults (module docstring); the
    arguments of :func:`tiltquad.sim.faults.recovery_controller` that do not depend on the vehicle.

    Attributes
    ----------
    params : VehicleParams
        The model the recovery controllers are designed on (a Monte Carlo: the nominal vehicle).
    level : Setpoint
        The reference before the switch (and the batch's ``reference``).
    position : (3,) floats, m, optional
        The hover point to hold after the failure; default ``level``'s position.
    detection_delay : float, s
    hover_kind : "strict"
        The only affine recovery (module docstring).
    transition : float, s
        Minimum-jerk attitude move to the post-failure hover.
    """

    params: VehicleParams
    level: Setpoint
    position: tuple | None = None
    detection_delay: float = DETECTION_DELAY
    hover_kind: str = "strict"
    transition: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.params, VehicleParams):
            raise InputError(f"Recovery.params must be VehicleParams, got {type(self.params).__name__}")
        if not isinstance(self.level, Setpoint):
            raise InputError(f"Recovery.level must be a Setpoint, got {type(self.level).__name__}")
        if self.hover_kind != "strict":
            raise InputError(f"Recovery hover_kind = {str(self.hover_kind)!r:.40}: simulate_batch flies only 'strict' "
                             "(the relaxed hover's RelaxedHoverController is nonlinear; fly it with tq.simulate)")
        pos = self.level.x[9:12] if self.position is None else np.asarray(self.position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise InputError(f"Recovery.position = {self.position!r:.80}: must be 3 finite numbers, m")
        object.__setattr__(self, "position", tuple(float(v) for v in pos))


def vehicle_faults(kind, rotor, time) -> list[list]:
    """One fault per vehicle for ``simulate_batch(faults=...)``: ``kind`` "rotor" (RotorFailure)
    or "servo" (ServoStuck), or a sequence of N of them; ``rotor`` (N,) ints 1..4; ``time`` (N,) s
    (broadcast against each other)."""
    rotor, time = np.broadcast_arrays(np.asarray(rotor), np.asarray(time, dtype=np.float64))
    kinds = np.broadcast_to(np.asarray(kind, dtype=object), rotor.shape)
    cls = {"rotor": RotorFailure, "servo": ServoStuck}
    out, memo = [], {}
    for k, r, t in zip(kinds.ravel().tolist(), rotor.ravel().tolist(), time.ravel().tolist()):
        if k not in cls:
            raise InputError(f"fault kind {str(k)!r:.40}: must be 'rotor' or 'servo'")
        key = (k, r, t)
        if key not in memo:
            memo[key] = [cls[k](r, t)]
        out.append(memo[key])
    return out


def fault_lists(faults) -> list[tuple]:
    """Tuples of faults: one (shared by all vehicles) or one per vehicle (``len`` is N)."""
    if faults is None:
        return [()]
    if isinstance(faults, _FAULTS):
        return [(faults,)]
    try:
        items = list(faults)
    except TypeError:
        raise InputError(f"faults = {repr(faults)[:80]}: must be a list of RotorFailure / ServoStuck, or one per vehicle") from None
    if all(isinstance(f, _FAULTS) for f in items):
        return [tuple(items)]
    out = []
    for i, it in enumerate(items):
        entry = () if it is None else (it,) if isinstance(it, _FAULTS) else tuple(it) if isinstance(it, (list, tuple)) else None
        if entry is None or not all(isinstance(f, _FAULTS) for f in entry):
            raise InputError(f"faults[{i}] = {repr(it)[:80]}: must be None, a fault or a list of RotorFailure / ServoStuck")
        out.append(entry)
    return out


def recovery_reference(recovery: Recovery | None, reference):
    """The batch's reference with ``recovery``: ``recovery.level`` (``reference`` must be None or it)."""
    if recovery is None:
        return reference
    if not isinstance(recovery, Recovery):
        raise InputError(f"recovery must be a tiltquad.sim.batch.Recovery, got {type(recovery).__name__}")
    if reference is not None and reference is not recovery.level:
        raise InputError("with recovery, the reference is recovery.level until each vehicle's switch: leave reference None")
    return recovery.level


def _switch_step(t_switch: float, dt: float, M: int) -> int:
    """The first controller update ``k`` (k % M == 0) with ``k * dt >= t_switch - 1e-12``."""
    thr = t_switch - 1e-12
    k = max(0, math.ceil(thr / dt))
    while k > 0 and (k - 1) * dt >= thr:
        k -= 1
    while k * dt < thr:
        k += 1
    return -(-k // M) * M


def pack_faults(P, lists: list[tuple], recovery: Recovery | None, clist: list):
    """``P`` (a :class:`~tiltquad.sim.batch.problem.Problem`) with the fault steps of ``lists``
    (:func:`fault_lists`: 1 or N) and, with ``recovery``, the second law, switch steps and
    per-vehicle reference tables."""
    from .problem import _per_vehicle_rows, _sample_reference

    uniq, idx = _unique_keys(lists)
    if P.full and any(uniq):  # as tq.simulate (sim.plan)
        raise InputError("faults need the first-order tilt servo (a stuck second-order servo would keep its rate)")
    steps = []
    for key in uniq:
        row = np.full(8, np.inf)
        for f, k in check_faults(key, P.dt, P.m, P.n_steps):
            j = f.rotor - 1 + (4 if isinstance(f, ServoStuck) else 0)
            row[j] = min(row[j], float(k))
        steps.append(row)
    P = dataclasses.replace(P, fs=_per_vehicle_rows(np.array(steps), idx, P.n))
    if recovery is None:
        return P
    if P.gt is not None:
        raise InputError("recovery in simulate_batch needs LQRController nominal controllers")
    n1 = P.nz
    cases: dict = {}           # failure case -> its faults, moved to start at the canonical time t_c
    kf = np.zeros(len(uniq))
    t_c = P.m * P.dt           # one controller period: the table's row 0 is the level reference
    for u, key in enumerate(uniq):
        if not key:
            continue
        tmin = min(f.time for f in key)
        kf[u] = float(round(tmin / P.dt))
        case = frozenset((type(f).__name__, f.rotor) for f in key)
        cases.setdefault(case, [type(f)(f.rotor, f.time - tmin + t_c) for f in key])
    laws, tables, rows2, ksw, rsel = {}, [], [], [], []
    t_grid = np.arange(P.n_steps + P.m + 1, dtype=np.float64) * P.dt
    tables.append(np.broadcast_to(P.ref[0, 0], (t_grid.size, 20)))
    for ci, (case, canon) in enumerate(cases.items()):
        # the recovery depends on the faults' times only through t - t_switch: one table per case,
        # sampled for the canonical faults, each vehicle reading it at row k - kf + m (independent of
        # the other vehicles, so bitwise the same alone or in any batch)
        row2, ref_fn, ints2, names2 = _recovery_law(recovery, clist[0], tuple(canon), P.cdt, n1)
        laws[case] = (ci + 1, row2)
        tables.append(_sample_reference(ref_fn, t_grid))
    delay = float(recovery.detection_delay)
    for u, key in enumerate(uniq):
        if not key:
            rows2.append(np.zeros(law_length(n1 + len(ints2) if cases else n1)))
            ksw.append(np.inf)
            rsel.append((0.0, 0.0))
            continue
        ci, row2 = laws[frozenset((type(f).__name__, f.rotor) for f in key)]
        rows2.append(row2)
        ksw.append(float(_switch_step(min(f.time for f in key) + delay, P.dt, P.m)))
        rsel.append((float(ci), P.m - kf[u]))
    if not cases:
        return P
    n2 = len(ints2)
    if n1 + n2 > c_loop.MAXZ:
        raise InputError(f"at most {c_loop.MAXZ} integrators, got {n1 + n2} (nominal and recovery)")
    gain1 = np.array([_widen(r, n1, n2) for r in P.gain])
    return dataclasses.replace(
        P, gain=gain1, nlaw=gain1.shape[1], gain2=_per_vehicle_rows(np.array(rows2), idx, P.n),
        ksw=_per_vehicle_rows(np.array(ksw)[:, None], idx, P.n), reft=np.ascontiguousarray(np.array(tables)),
        rsel=_per_vehicle_rows(np.array(rsel), idx, P.n), int_idx=np.concatenate([P.int_idx, ints2]),
        z_names=tuple("nominal." + s for s in P.z_names) + tuple("recovery." + s for s in names2))


def _unique_keys(lists: list[tuple]):
    first: dict = {}
    uniq, idx = [], np.empty(len(lists), dtype=np.int64)
    for i, key in enumerate(lists):
        j = first.setdefault(key, len(uniq))
        if j == len(uniq):
            uniq.append(key)
        idx[i] = j
    return uniq, idx


def _widen(row: np.ndarray, n1: int, n2: int) -> np.ndarray:
    """A nominal law row (n1 integrators) on the combined integrators ``[nominal, recovery]``:
    zero gains and integrators off for the recovery's ``n2``."""
    K = row[:8 * (12 + n1)].reshape(8, 12 + n1)
    Kw = np.concatenate([K, np.zeros((8, n2))], axis=1)
    base = 8 * (12 + n1)
    return law_row(Kw, row[base:base + 8], row[base + 8:base + 16], np.r_[row[base + 16:], np.zeros(n2)])


def _recovery_law(rec: Recovery, nominal, key: tuple, cdt: float, n1: int):
    """(law row on the combined integrators, reference callable, int_index, names) of the recovery
    :func:`~tiltquad.sim.faults.recovery_controller` builds for the faults ``key``."""
    from ..faults import recovery_controller

    ctrl, ref_fn, _ = recovery_controller(rec.params, nominal, list(key), position=rec.position,
                                          detection_delay=rec.detection_delay, dt=cdt, level=rec.level,
                                          transition=rec.transition, hover_kind=rec.hover_kind)
    if not isinstance(ctrl.recovery, LQRController):
        raise InputError(f"recovery controller {type(ctrl.recovery).__name__} is not an affine law simulate_batch flies")
    K2, idx2 = ctrl.recovery.gain_matrix()
    n2 = idx2.size
    K = np.concatenate([K2[:, :12], np.zeros((8, n1)), K2[:, 12:]], axis=1)
    mask, offset = np.ones(8), np.zeros(8)
    for i, v in ctrl.forced.items():   # ReconfiguringController: u[i] = v after the recovery's law
        K[i] = 0.0
        mask[i], offset[i] = 0.0, v
    return law_row(K, mask, offset, np.r_[np.zeros(n1), np.ones(n2)]), ref_fn, idx2, ctrl.recovery.state_names

"""Controllers of :func:`tiltquad.simulate_batch` as affine laws: rows of gains the loop indexes.

Every controller the batch flies is affine in the error and the integrators,

    u = (ref.u ∘ mask + offset) - K [e; z]        z_next = z + dt_c e[int_index]   (integrators on)

with ``e = x - ref.x`` (Euler angles wrapped), so it is packed as *law rows* of length
``8 (12 + n_z) + 16 + n_z``: ``K`` row-major ``(8, 12 + n_z)``, the feedforward mask (8; 1 keeps
``ref.u``, 0 drops it), the offset (8) and which integrators advance (n_z; 1 or 0):

* :class:`~tiltquad.control.lqr.LQRController`: one constant row per vehicle
  (:meth:`~tiltquad.control.lqr.LQRController.gain_matrix`, mask 1, offset 0);
* :class:`~tiltquad.control.schedule.TrackingController`: one row per controller update, shared
  by all vehicles (the gains depend only on the shared reference): ``K(φ_ref, θ_ref)`` with the
  position and integrator columns multiplied by ``Rz(ψ_ref)ᵀ`` (the controller rotates the error
  into the reference's yaw frame; ``K Rz ᵀ e`` equals ``K (Rzᵀ e)`` to rounding), and for a
  locked-tilt schedule the tilt rows zero with mask 0 (the controller sets the tilts to 0);
* :class:`~tiltquad.control.schedule.TimeVaryingLQR`: one row per controller update,
  ``K_k`` with ``k = round(t / dt)`` clamped to the horizon.

A table of rows per controller update is computed once per (controller, reference, grid) and
memoised (the last 4) when the reference is a :class:`~tiltquad.reference.TrajectoryReference`
(pure by construction); a constant-gain batch keeps one row per vehicle, as fast as before.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from ...control.lqr import LQRController
from ...control.schedule import TimeVaryingLQR, TrackingController
from ...errors import InputError
from . import c_loop

__all__ = ["law_row", "law_length", "constant_laws", "table_law", "TABLE_CONTROLLERS"]

#: Controllers whose gains vary along the shared reference (one law row per controller update).
TABLE_CONTROLLERS = (TrackingController, TimeVaryingLQR)
_MEMO: OrderedDict = OrderedDict()
_MEMO_SIZE = 4


def law_length(nz: int) -> int:
    """Length of a law row with ``nz`` integrators: ``8 (12 + nz) + 16 + nz``."""
    return 8 * (12 + nz) + 16 + nz


def law_row(K: np.ndarray, mask=None, offset=None, z_on=None) -> np.ndarray:
    """(law_length(nz),) from ``K`` (8, 12 + nz), the feedforward ``mask`` (8,; default ones),
    ``offset`` (8,; rad/s or rad, default zeros) and ``z_on`` (nz,; default ones)."""
    nz = K.shape[1] - 12
    return np.concatenate([K.ravel(), np.ones(8) if mask is None else mask, np.zeros(8) if offset is None else offset,
                           np.ones(nz) if z_on is None else z_on]).astype(np.float64)


def _check_dt(dtd, cdt: float, what: str) -> None:
    if dtd is not None and not math.isclose(cdt, dtd, rel_tol=1e-9, abs_tol=0.0):
        raise InputError(f"controller period dt={cdt!r} differs from the {what}'s dt={dtd!r}")


def constant_laws(cuniq: list[LQRController], cdt: float):
    """(rows (len(cuniq), L), int_index (nz,), z_names) of LQR controllers (all alike)."""
    rows, ints, z_names = [], None, ()
    for c in cuniq:
        if not isinstance(c, LQRController):
            raise InputError(f"simulate_batch needs LQRController controllers (an affine law), got {type(c).__name__}")
        _check_dt(c.design.dt, cdt, "discrete design")
        K, idx = c.gain_matrix()
        if ints is None:
            ints, z_names = idx, c.state_names
        elif not np.array_equal(idx, ints):
            raise InputError("all controllers of a batch must integrate the same states "
                             f"({', '.join(z_names) or 'none'} vs {', '.join(c.state_names) or 'none'})")
        rows.append(law_row(K))
    if ints.size > c_loop.MAXZ:
        raise InputError(f"at most {c_loop.MAXZ} integrators, got {ints.size}")
    return np.array(rows), ints, tuple(z_names)


def _yaw_fold(K: np.ndarray, psi: np.ndarray, cols: slice) -> None:
    """``K[..., cols] <- K[..., cols] Rz(ψ)ᵀ`` in place (K (S, 8, n), ψ (S,) rad; 3 columns x, y, z)."""
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    kx, ky = K[:, :, cols.start].copy(), K[:, :, cols.start + 1].copy()
    # (K Rzᵀ)[:, 0] = c Kx - s Ky, (K Rzᵀ)[:, 1] = s Kx + c Ky  with Rzᵀ = [[c, s, 0], [-s, c, 0], [0, 0, 1]]
    K[:, :, cols.start] = c * kx - s * ky
    K[:, :, cols.start + 1] = s * kx + c * ky


def _tracking_rows(ctrl: TrackingController, ref_rows: np.ndarray) -> np.ndarray:
    """(S, L) for the reference rows (S, 20) at the controller updates."""
    sch = ctrl.schedule
    nz = len(ctrl.state_names)
    K = sch.gains_at(ref_rows[:, 3], ref_rows[:, 4])          # (S, 8, 12 + nz)
    psi = ref_rows[:, 5]
    _yaw_fold(K, psi, slice(9, 12))
    if nz:
        _yaw_fold(K, psi, slice(12, 15))
    mask = np.ones(8)
    if sch.locked_tilts:
        K[:, 4:8, :] = 0.0
        mask[4:] = 0.0
    S = K.shape[0]
    return np.concatenate([K.reshape(S, -1), np.tile(mask, (S, 1)), np.zeros((S, 8)), np.ones((S, nz))], axis=1)


def _tvlqr_rows(ctrl: TimeVaryingLQR, t_upd: np.ndarray) -> np.ndarray:
    """(S, L) of ``K_k``, ``k = round(t / dt)`` clamped (as :meth:`TimeVaryingLQR.__call__`)."""
    idx = np.array([min(max(int(round(t / ctrl.dt)), 0), ctrl.K.shape[0] - 1) for t in t_upd.tolist()])
    K = ctrl.K[idx]
    S = K.shape[0]
    return np.concatenate([K.reshape(S, -1), np.ones((S, 8)), np.zeros((S, 8))], axis=1)


def table_law(clist: list, reference, ref_table: np.ndarray, *, dt: float, cdt: float, M: int, n_steps: int):
    """(table (S, L), int_index, z_names) of one TrackingController / TimeVaryingLQR for all
    vehicles; ``ref_table`` (R, 1, 20) is the shared reference at the samples (R = 1 or n_steps + 1).
    S is the number of controller updates, ``ceil(n_steps / M)``."""
    ids = {id(c) for c in clist}
    ctrl = clist[0]
    if len(ids) > 1:
        scheds = {id(getattr(c, "schedule", c)) for c in clist}
        if len(scheds) > 1 or not all(isinstance(c, TrackingController) for c in clist):
            raise InputError(f"simulate_batch flies one {type(ctrl).__name__} for all vehicles (its gains follow "
                             f"the shared reference); got {len(ids)} different ones")
    if ref_table.shape[1] != 1:
        raise InputError(f"{type(ctrl).__name__} in simulate_batch needs a shared reference (a Setpoint or a "
                         "callable t -> Setpoint, e.g. a TrajectoryReference)")
    if isinstance(ctrl, TrackingController):
        _check_dt(ctrl.schedule.dt, cdt, "schedule")
    else:
        _check_dt(ctrl.dt, cdt, "design")
    key = (id(ctrl if len(ids) == 1 else ctrl.schedule), id(reference), n_steps, dt, M)
    hit = _MEMO.get(key)
    if hit is not None and hit[0] is (ctrl if len(ids) == 1 else ctrl.schedule) and hit[1] is reference:
        _MEMO.move_to_end(key)
        table = hit[2]
    else:
        ks = np.arange(0, n_steps, M)
        rows = ref_table[ks if ref_table.shape[0] > 1 else np.zeros(ks.size, dtype=np.int64), 0]
        table = _tracking_rows(ctrl, rows) if isinstance(ctrl, TrackingController) else _tvlqr_rows(ctrl, ks * dt)
        table.setflags(write=False)
        if _memoisable(reference):
            _MEMO[key] = (ctrl if len(ids) == 1 else ctrl.schedule, reference, table)
            while len(_MEMO) > _MEMO_SIZE:
                _MEMO.popitem(last=False)
    nz = len(ctrl.state_names)
    ints = np.array([9, 10, 11][:nz], dtype=np.int64)  # TrackingController integrates p - p_ref
    return table, ints, tuple(ctrl.state_names)


def _memoisable(reference) -> bool:
    from ...reference.feedforward import TrajectoryReference

    return isinstance(reference, TrajectoryReference)

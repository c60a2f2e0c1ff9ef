"""Joining a trajectory from where the vehicle is: :class:`JoinedReference`.

A flight that starts ``d = p0 - p_ref(0)`` away from its trajectory (a Monte Carlo start offset, a
hand-placed vehicle) is commanded, as a trajectory planner would command it, along the joined
reference

    p_j(t) = p_ref(t) + d s(t / T),   s(τ) = 1 - (35 τ⁴ - 84 τ⁵ + 70 τ⁶ - 20 τ⁷) for 0 <= τ < 1,
                                      s = 0 from τ = 1 on,

so it starts where the vehicle is and is the trajectory itself from ``t = T`` on. ``s(0) = 1``,
``s(1) = 0`` and the first three derivatives of ``s`` vanish at both ends: the join is continuous
to snap. Its velocity is the base reference's plus ``d ṡ(t/T) / T``, rotated into the body frame of
the base reference's attitude (``x[6:9] = R(φ, θ, ψ)ᵀ v``, eq. 18); the attitude, body rates and
feedforward input are the base reference's. The join's own acceleration ``d s̈ / T²`` (at most
``7.5 |d| / T²``: 0.66 m/s² for a 0.35 m offset over 2 s) is left to the feedback.

One offset ``(3,)``: a callable ``t -> Setpoint`` for :func:`tiltquad.simulate`. ``N`` offsets
``(N, 3)``: one joined reference per vehicle of :func:`tiltquad.simulate_batch` (the tracking
gains follow the base reference, whose attitude the join does not change), sampled by
:meth:`JoinedReference.rows` from the base reference's table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._check import positive, real_array
from ..control.base import Setpoint, constant_reference
from ..errors import InputError

__all__ = ["JoinedReference", "join_blend", "join_table", "apply_join", "MAX_JOIN_OFFSETS"]

#: Most offsets one JoinedReference carries (a batch of vehicles), a bound on its tables.
MAX_JOIN_OFFSETS = 1_000_000


def join_blend(t, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """``(s(t/T), ṡ(t/T) / T)`` of the join (module docstring), same shape as ``t`` (s), 1 and 1/s."""
    tau = np.clip(np.asarray(t, dtype=np.float64) / duration, 0.0, 1.0)
    t2 = tau * tau
    s = 1.0 - t2 * t2 * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    ds = -t2 * tau * (140.0 + tau * (-420.0 + tau * (420.0 - 140.0 * tau))) / duration
    return s, ds


@dataclass(frozen=True)
class JoinedReference:
    """The reference ``base`` joined from ``offset`` over ``duration`` (module docstring).

    Attributes
    ----------
    base : callable t -> Setpoint, or Setpoint
        The trajectory's reference (e.g. a :class:`~tiltquad.reference.TrajectoryReference`); a
        Setpoint is taken as the constant reference.
    offset : ndarray (3,) or (N, 3), m
        Start position minus the base reference's position at t = 0 (inertial frame), per vehicle.
    duration : float, s
        The join's length ``T`` (> 0).
    """

    base: object
    offset: np.ndarray
    duration: float

    def __post_init__(self) -> None:
        if isinstance(self.base, Setpoint):  # a constant reference
            object.__setattr__(self, "base", constant_reference(self.base))
        if not callable(self.base):
            raise InputError(f"base = {type(self.base).__name__}: must be a Setpoint or a reference, a callable "
                             "t -> Setpoint")
        d = real_array(self.offset, "offset")
        if d.shape[-1:] != (3,) or d.ndim > 2 or (d.ndim == 2 and not 1 <= d.shape[0] <= MAX_JOIN_OFFSETS):
            raise InputError(f"offset must have shape (3,) or (N, 3) with 1 <= N <= {MAX_JOIN_OFFSETS}, got {d.shape}")
        d = d.copy()
        d.setflags(write=False)
        object.__setattr__(self, "offset", d)
        object.__setattr__(self, "duration", positive(self.duration, "duration"))

    def __repr__(self) -> str:
        d = self.offset.reshape(-1, 3)
        return f"JoinedReference(base={type(self.base).__name__}, offsets={d.shape[0]}, duration={self.duration:g} s)"

    def __call__(self, t: float) -> Setpoint:
        """The joined set-point at ``t`` (s), for one offset ``(3,)``."""
        if self.offset.ndim != 1:
            raise InputError(f"a JoinedReference with {self.offset.shape[0]} offsets is a batch reference: "
                             "call it through simulate_batch, or give one offset (3,)")
        sp = self.base(t)
        row = self.rows(np.concatenate([sp.x, sp.u])[None, :], np.array([float(t)]))[0, 0]
        return Setpoint(x=row[:12], u=row[12:])

    def rows(self, base_rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``(T, N, 20)`` joined ``[x, u]`` from the base reference's ``(T, 20)`` rows at the times ``t`` (T,) s."""
        base_rows = np.asarray(base_rows, dtype=np.float64)
        d = self.offset.reshape(-1, 3)
        out = np.repeat(base_rows[:, None, :], d.shape[0], axis=1)
        apply_join(out, join_table(base_rows, t, self.duration)[:, None, :], d[None])
        return out


def join_table(base_rows: np.ndarray, t: np.ndarray, duration: float) -> np.ndarray:
    """``(T, 10)``: per time ``t`` (T,) s, ``s`` and the 3 x 3 matrix ``ṡ R(φ, θ, ψ)ᵀ`` (row-major, 1/s)
    of the base reference's rows ``(T, 20)`` — what the join adds is ``s d`` to the position and
    ``(ṡ Rᵀ) d`` to the body velocity (:func:`apply_join`; the batch's C loop does the same)."""
    from ..model import _rotation

    s, ds = join_blend(t, duration)
    R = _rotation(np.asarray(base_rows, dtype=np.float64)[:, 3:6])   # (T, 3, 3) body -> inertial
    M = ds[:, None, None] * np.swapaxes(R, 1, 2)
    return np.concatenate([s[:, None], M.reshape(-1, 9)], axis=1)


def apply_join(rows: np.ndarray, table: np.ndarray, d: np.ndarray) -> None:
    """Add the join to reference rows ``(..., 20)`` in place: ``p += s d``, ``v += ((M0 d0 + M1 d1) + M2 d2)``
    row by row, with ``table`` ``(..., 10)`` from :func:`join_table` and offsets ``d`` ``(..., 3)``,
    broadcast together (the operation order is the C loop's)."""
    s = table[..., 0]
    for c in range(3):
        rows[..., 9 + c] += s * d[..., c]
    for r in range(3):
        m = table[..., 1 + 3 * r:4 + 3 * r]
        rows[..., 6 + r] += m[..., 0] * d[..., 0] + m[..., 1] * d[..., 1] + m[..., 2] * d[..., 2]

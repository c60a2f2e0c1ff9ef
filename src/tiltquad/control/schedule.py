"""Gains scheduled over the tilted-hover trim manifold, and a trajectory-tracking controller.

:class:`GainSchedule` holds full-state (12-state) LQR / LQI designs
(:func:`tiltquad.control.lqr.design_default`, Bryson weights) at the tilted hovers
``trim(attitude=(φ_i, θ_j, 0))`` of a rectangular grid, and interpolates every gain entry (and
the trim input) with a tensor-product cubic spline (:class:`scipy.interpolate.CubicSpline`,
not-a-knot; linear for a 2-point axis): twice continuously differentiable, and equal to the
point design at the nodes. Outside the grid the attitude is clamped to its edge.
A 1×1 grid is a single design (constant gains). Saved as ``.npz`` (no pickles), validated on
load (shapes, finiteness, increasing grid, version, names).

:class:`TrackingController` flies a :class:`~tiltquad.reference.TrajectoryReference`: the
reference's feedforward ``ref.u`` plus scheduled feedback on the error state,

    u = ref.u - K(φ_ref, θ_ref) [e; Rz(ψ_ref)ᵀ z]        e = x - ref.x  (angles wrapped)

where the position error entries of ``e`` are rotated into the reference's yaw frame,
``Rz(ψ_ref)ᵀ (p - p_ref)`` (the designs are at ψ = 0 and only the position kinematics depend on
ψ), and the integrators ``z`` (LQI) accumulate the *inertial* position error
``z ← z + dt (p - p_ref)``, rotated likewise when applied, so a constant inertial bias is held
while the yaw turns.

The *locked-tilt* schedule (:meth:`GainSchedule.locked_tilt`) is the same design method for a
standard quadcopter: the level-hover design model with the tilt inputs removed (LQR on the four
rotor speeds, the same Q and R), tilt gains zero.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np

from .._check import instance, real_array
from .._io import atomic_write_bytes, read_bytes
from ..errors import InputError
from ..params import VehicleParams
from ..state import ALPHA, EULER, N_INPUTS, N_STATES, OMEGA, POSITION
from ..trim import hover, trim
from .base import Setpoint, angle_error
from .lqr import design_default
from .riccati import solve

__all__ = ["GainSchedule", "TrackingController", "TimeVaryingLQR", "SCHEDULE_VERSION"]

SCHEDULE_VERSION = 1
_MAX_NODES = 64
_MAX_BYTES = 16 * 2**20
_INTEGRAL_CHOICES = ((), ("xE", "yE", "zE"))


def _cubic_spline(x, y, axis: int):
    """:class:`scipy.interpolate.CubicSpline` of ``y`` over ``x`` along ``axis``, imported on first
    use: scipy.interpolate costs ~0.2 s to import, which every command would pay (the package
    imports this module through the batch's law rows)."""
    from scipy.interpolate import CubicSpline

    return CubicSpline(x, y, axis=axis)


class GainSchedule:
    """LQR gains over a grid of tilted-hover attitudes (module docstring).

    Parameters
    ----------
    phi, theta : (n_φ,), (n_θ,) arrays, rad — strictly increasing grid axes (|θ| < 80°)
    K : (n_φ, n_θ, 8, 12 + n_int) array — gains ``u = u0 - K [x - x0; z]`` at the nodes
    u0 : (n_φ, n_θ, 8) array — trim inputs at the nodes
    integral : () or ("xE", "yE", "zE")
    dt : float or None — the designs' sample time (s), None for continuous designs
    locked_tilts : bool — designed with the tilts locked at 0
    """

    def __init__(self, *, phi, theta, K, u0, integral=(), dt=None, locked_tilts=False) -> None:
        phi, theta = real_array(phi, "phi"), real_array(theta, "theta")
        for name, ax in (("phi", phi), ("theta", theta)):
            if ax.ndim != 1 or not 1 <= ax.size <= _MAX_NODES or not np.all(np.diff(ax) > 0):
                raise InputError(f"schedule grid {name} must be 1 to {_MAX_NODES} increasing angles, got {ax.tolist()!r:.80}")
        if np.abs(theta).max() >= math.radians(80.0) or np.abs(phi).max() >= math.radians(80.0):
            raise InputError("schedule grid angles must stay below 80 deg")
        integral = tuple(integral)
        if integral not in _INTEGRAL_CHOICES:
            raise InputError(f"integral = {integral!r:.80}: must be () or ('xE', 'yE', 'zE')")
        n_d = N_STATES + len(integral)
        K, u0 = real_array(K, "K"), real_array(u0, "u0")
        if K.shape != (phi.size, theta.size, N_INPUTS, n_d):
            raise InputError(f"K must have shape {(phi.size, theta.size, N_INPUTS, n_d)}, got {K.shape}")
        if u0.shape != (phi.size, theta.size, N_INPUTS):
            raise InputError(f"u0 must have shape {(phi.size, theta.size, N_INPUTS)}, got {u0.shape}")
        if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InputError(f"dt = {dt!r:.80}: must be None or a positive number of seconds")
        self.phi, self.theta, self.K, self.u0 = phi.copy(), theta.copy(), K.copy(), u0.copy()
        for a in (self.phi, self.theta, self.K, self.u0):
            a.setflags(write=False)
        self.integral, self.dt, self.locked_tilts = integral, None if dt is None else float(dt), bool(locked_tilts)
        # Tensor-product spline: along θ once (precomputed), along φ per query.
        self._data = np.concatenate([self.K.reshape(phi.size, theta.size, -1), self.u0], axis=2)
        self._along_theta = _cubic_spline(theta, self._data, axis=1) if theta.size > 1 else None

    def __repr__(self) -> str:
        return (f"GainSchedule({self.phi.size}x{self.theta.size} nodes, phi {np.degrees(self.phi[[0, -1]]).round(3).tolist()} deg, "
                f"theta {np.degrees(self.theta[[0, -1]]).round(3).tolist()} deg, integral={self.integral!r})")

    @classmethod
    def build(cls, params: VehicleParams, phi, theta, *, integral=(), dt=None, max_deviation=None) -> "GainSchedule":
        """Design at every node ``trim(params, attitude=(φ_i, θ_j, 0))`` (full layout, Bryson)."""
        instance(params, VehicleParams, "params")
        phi, theta = np.atleast_1d(real_array(phi, "phi")), np.atleast_1d(real_array(theta, "theta"))
        integral = tuple(integral or ())
        K = np.empty((phi.size, theta.size, N_INPUTS, N_STATES + len(integral)))
        u0 = np.empty((phi.size, theta.size, N_INPUTS))
        for i, ph in enumerate(phi):
            for j, th in enumerate(theta):
                op = trim(params, attitude=(float(ph), float(th), 0.0))
                d = design_default(params, op, states="full", integral=integral or None, dt=dt,
                                   max_deviation=max_deviation)
                K[i, j], u0[i, j] = d.K, d.u0
        return cls(phi=phi, theta=theta, K=K, u0=u0, integral=integral, dt=dt)

    @classmethod
    def locked_tilt(cls, params: VehicleParams, *, integral=(), dt=None, max_deviation=None) -> "GainSchedule":
        """One level-hover design for the vehicle with its tilts locked at 0 (module docstring)."""
        instance(params, VehicleParams, "params")
        integral = tuple(integral or ())
        d = design_default(params, hover(params), states="full", integral=integral or None, dt=dt,
                           max_deviation=max_deviation)
        K4, _, _ = solve(d.A, d.B[:, OMEGA], d.Q, d.R[OMEGA, OMEGA], d.dt is not None,
                         "the locked-tilt (rotor speeds only) model")
        K = np.zeros((1, 1) + d.K.shape)
        K[0, 0][OMEGA] = K4
        return cls(phi=[0.0], theta=[0.0], K=K, u0=np.array(d.u0)[None, None], integral=integral, dt=dt,
                   locked_tilts=True)

    def _at(self, phi: float, theta: float) -> np.ndarray:
        th = min(max(theta, self.theta[0]), self.theta[-1])
        ph = min(max(phi, self.phi[0]), self.phi[-1])
        col = self._along_theta(th) if self._along_theta is not None else self._data[:, 0]
        return _cubic_spline(self.phi, col, axis=0)(ph) if self.phi.size > 1 else col[0]

    def gains(self, phi: float, theta: float) -> np.ndarray:
        """Interpolated gain ``K`` (8, 12 + n_int) at the attitude ``(φ, θ)`` (rad)."""
        return self._at(float(phi), float(theta))[: self.K[0, 0].size].reshape(self.K.shape[2:])

    def gains_at(self, phi, theta) -> np.ndarray:
        """Gains at many attitudes at once: ``phi``, ``theta`` (S,) rad -> (S, 8, 12 + n_int).

        The splines are linear in the node values, so the tensor-product interpolant is
        ``Σ_ij w_i(φ) v_j(θ) K_ij`` with the weights of each axis' spline of the unit vectors;
        equal to :meth:`gains` at each point to rounding (~1e-16 relative)."""
        phi = np.clip(np.asarray(phi, dtype=np.float64).reshape(-1), self.phi[0], self.phi[-1])
        theta = np.clip(np.asarray(theta, dtype=np.float64).reshape(-1), self.theta[0], self.theta[-1])
        wp = _cubic_spline(self.phi, np.eye(self.phi.size), axis=0)(phi) if self.phi.size > 1 else np.ones((phi.size, 1))
        wt = (_cubic_spline(self.theta, np.eye(self.theta.size), axis=0)(theta) if self.theta.size > 1
              else np.ones((theta.size, 1)))
        K = self.K.reshape(self.phi.size, self.theta.size, -1)
        return np.einsum("si,sj,ijd->sd", wp, wt, K).reshape((phi.size,) + self.K.shape[2:])

    def trim_input(self, phi: float, theta: float) -> np.ndarray:
        """Interpolated trim input ``u0`` (8,) at ``(φ, θ)`` (rad)."""
        return self._at(float(phi), float(theta))[self.K[0, 0].size:]

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` (atomic; no pickled objects)."""
        buf = io.BytesIO()
        np.savez(buf, version=np.array(SCHEDULE_VERSION), phi=self.phi, theta=self.theta, K=self.K, u0=self.u0,
                 integral=np.array(list(self.integral) or [""], dtype="U8"),
                 dt=np.array(np.nan if self.dt is None else self.dt), locked_tilts=np.array(self.locked_tilts))
        return atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GainSchedule":
        """Read a file written by :meth:`save`; anything else raises a one-line InputError."""
        data = read_bytes(path, "gain schedule", InputError, limit=_MAX_BYTES)
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                f = {k: z[k] for k in z.files}
        except Exception as e:  # noqa: BLE001 - any parse failure of an untrusted file
            raise InputError(f"{os.fspath(path)!s:.80}: not a gain schedule file ({type(e).__name__})") from None
        need = {"version", "phi", "theta", "K", "u0", "integral", "dt", "locked_tilts"}
        if set(f) != need:
            raise InputError(f"{os.fspath(path)!s:.80}: gain schedule keys {sorted(f)!r:.80} differ from {sorted(need)!r}")
        if f["version"].shape != () or int(f["version"]) != SCHEDULE_VERSION:
            raise InputError(f"{os.fspath(path)!s:.80}: gain schedule version {f['version']!r:.40} is not {SCHEDULE_VERSION}")
        if f["integral"].dtype.kind != "U" or f["dt"].shape != () or f["locked_tilts"].dtype != np.bool_:
            raise InputError(f"{os.fspath(path)!s:.80}: malformed gain schedule metadata")
        integral = tuple(s for s in f["integral"].tolist() if s)
        dt = float(f["dt"])
        for k in ("phi", "theta", "K", "u0"):
            if f[k].dtype != np.float64:
                raise InputError(f"{os.fspath(path)!s:.80}: gain schedule {k} must be float64, got {f[k].dtype}")
        try:
            return cls(phi=f["phi"], theta=f["theta"], K=f["K"], u0=f["u0"], integral=integral,
                       dt=None if math.isnan(dt) else dt, locked_tilts=bool(f["locked_tilts"]))
        except InputError as e:
            raise InputError(f"{os.fspath(path)!s:.80}: {e}") from None


def _yaw_frame(v: np.ndarray, psi: float) -> np.ndarray:
    """``Rz(ψ)ᵀ v`` for (..., 3) inertial vectors."""
    c, s = math.cos(psi), math.sin(psi)
    out = np.array(v, dtype=np.float64)
    out[..., 0] = c * v[..., 0] + s * v[..., 1]
    out[..., 1] = -s * v[..., 0] + c * v[..., 1]
    return out


class TrackingController:
    """Feedforward plus scheduled LQR feedback (module docstring); a :class:`~tiltquad.control.base.Controller`.

    Parameters
    ----------
    schedule : GainSchedule
        A discrete schedule must be run at its own ``dt``.
    """

    def __init__(self, schedule: GainSchedule) -> None:
        instance(schedule, GainSchedule, "schedule")
        self.schedule = schedule
        self.state_names: tuple[str, ...] = tuple("int_" + s for s in schedule.integral)
        self._z = len(self.state_names)

    def __repr__(self) -> str:
        return f"TrackingController({self.schedule!r})"

    def initial_state(self) -> np.ndarray:
        """Integrators at t = 0: zeros."""
        return np.zeros(self._z)

    def __call__(self, t: float, x, z, ref: Setpoint, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``u = ref.u - K(φ_ref, θ_ref) [e; Rz(ψ_ref)ᵀ z]`` (8,) and ``z + dt (p - p_ref)``."""
        x = real_array(x, "x", N_STATES, finite=False)
        z = real_array(z, "z", self._z, finite=False)
        instance(ref, Setpoint, "ref")
        sd = self.schedule.dt
        if sd is not None and not math.isclose(dt, sd, rel_tol=1e-9):
            raise InputError(f"controller period dt={dt!r} differs from the schedule's dt={sd!r}")
        phi, theta, psi = ref.x[EULER]
        e = x - ref.x
        e[EULER] = angle_error(x[EULER], ref.x[EULER])
        ep = e[POSITION].copy()
        e[POSITION] = _yaw_frame(ep, psi)
        K = self.schedule.gains(phi, theta)
        u = ref.u - K[:, :N_STATES] @ e
        if self._z:
            u = u - K[:, N_STATES:] @ _yaw_frame(z, psi)
        if self.schedule.locked_tilts:
            u[ALPHA] = 0.0
        return u, z + dt * ep if self._z else z.copy()




def _zoh(A, B, dt, exact):
    """Zero-order hold by the exponential series of ``[[A, B], [0, 0]] dt`` (12 terms) when its
    norm is at most 0.5 (truncation below 1e-16 relative), else ``exact`` (scipy's expm)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * dt, B * dt
    if np.linalg.norm(M, 1) > 0.5:
        return exact(A, B, dt)
    E, term = np.eye(n + m), np.eye(n + m)
    for j in range(1, 13):
        term = term @ M / j
        E = E + term
    return E[:n, :n], E[:n, n:]


class TimeVaryingLQR:
    """Finite-horizon discrete LQR along a trajectory: Riccati backward on its linearization.

    At every controller time ``t_k = k dt`` the model is linearized exactly
    (:func:`tiltquad._generated.model_jacobian`) about the reference state and the feedforward's
    actual input, ``A_k, B_k``, and discretized with a zero-order hold; from the terminal cost
    ``S_N`` (the infinite-horizon discrete design at the trim of the final attitude; ~1 ms per
    step to design) the
    recursion ``K_k = (R + B_kᵀ S_{k+1} B_k)⁻¹ B_kᵀ S_{k+1} A_k``,
    ``S_k = Q + A_kᵀ S_{k+1} (A_k - B_k K_k)`` runs backward, with the Bryson ``Q``, ``R`` of
    :func:`~tiltquad.control.lqr.design_default`. The controller is
    ``u = ref.u - K_k (x - ref.x)`` (Euler angles wrapped; ``k = round(t / dt)``, clamped to
    the horizon; no integrators). A :class:`~tiltquad.control.base.Controller`.

    Parameters
    ----------
    params : VehicleParams
    reference : TrajectoryReference
    t_final : float, s — the horizon
    dt : float, s — the controller period it must run at
    """

    def __init__(self, params: VehicleParams, reference, *, t_final: float, dt: float) -> None:
        from .._generated import model_jacobian
        from ..reference.feedforward import TrajectoryReference
        from .riccati import zoh

        instance(params, VehicleParams, "params")
        instance(reference, TrajectoryReference, "reference")
        if not (isinstance(dt, (int, float)) and dt > 0 and isinstance(t_final, (int, float)) and t_final > 0):
            raise InputError(f"t_final = {t_final!r:.40} and dt = {dt!r:.40}: must be positive numbers of seconds")
        n = int(round(t_final / dt))
        if not 1 <= n <= 10**6:
            raise InputError(f"t_final / dt = {t_final / dt:.4g}: must be between 1 and 10^6 steps")
        self.params, self.dt, self.state_names = params, float(dt), ()
        end = reference.trajectory.sample(n * dt).euler
        op = trim(params, attitude=(float(end[0]), float(end[1]), math.atan2(math.sin(end[2]), math.cos(end[2]))))
        d = design_default(params, op, states="full", dt=dt)
        Q, R, S = d.Q, d.R, np.array(d.S)
        jac = model_jacobian()
        K = np.empty((n + 1, N_INPUTS, N_STATES))
        for k in range(n, -1, -1):
            t = k * dt
            A, B = jac(reference.trajectory.sample(t).state(), reference.inputs(t), params)
            Ad, Bd = _zoh(A, B, dt, zoh)
            BS = Bd.T @ S
            K[k] = np.linalg.solve(R + BS @ Bd, BS @ Ad)
            S = Q + Ad.T @ S @ (Ad - Bd @ K[k])
            S = 0.5 * (S + S.T)
        K.setflags(write=False)
        self.K = K

    def __repr__(self) -> str:
        return f"TimeVaryingLQR({self.K.shape[0] - 1} steps of {self.dt!r} s)"

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def __call__(self, t: float, x, z, ref: Setpoint, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``u = ref.u - K_k (x - ref.x)`` (8,) and the empty internal state."""
        x = real_array(x, "x", N_STATES, finite=False)
        instance(ref, Setpoint, "ref")
        if not math.isclose(dt, self.dt, rel_tol=1e-9):
            raise InputError(f"controller period dt={dt!r} differs from the design's dt={self.dt!r}")
        k = min(max(int(round(t / self.dt)), 0), self.K.shape[0] - 1)
        e = x - ref.x
        e[EULER] = angle_error(x[EULER], ref.x[EULER])
        return ref.u - self.K[k] @ e, np.zeros(0)

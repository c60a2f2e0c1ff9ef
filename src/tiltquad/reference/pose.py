"""Pose trajectories: a position curve and, independently, an attitude curve in Euler angles.

:class:`PoseTrajectory` pairs a position curve ``p(t)`` (inertial, m, z up) with an attitude
curve ``η(t) = (φ, θ, ψ)(t)`` (Z-Y-X Euler angles, rad), each any curve of
:mod:`tiltquad.reference.curves` (minimum-snap splines through waypoints, circles, sinusoids,
...). :meth:`PoseTrajectory.sample` gives at ``t`` everything the feedforward and the feedback
need, with exact derivatives:

* ``p, ṗ, p̈, p⃛, p⁗`` from the position curve;
* ``η, η̇, η̈`` from the attitude curve; body rates ``ω = W(φ, θ) η̇`` (docs/model.md eq. 16) and
  body angular acceleration ``ω̇ = W η̈ + Ẇ η̇`` (``Ẇ`` the exact time derivative of ``W``);
* body velocity ``v_B = Rᵀ ṗ`` and its derivative ``v̇_B = Rᵀ p̈ - ω × v_B`` (``Ṙ = R [ω]×``).

Attitude limits
---------------
Each Euler angle is interpolated on its own (a smooth curve per angle), which is simple and exact
but not geodesic: large simultaneous roll and pitch paths are not the shortest rotation. The
Z-Y-X angles are singular at ``|θ| = 90°`` (``det W = cos θ``), so a trajectory whose pitch
reaches :data:`MAX_PITCH` (80°) anywhere on a check grid (every 10 ms over its span) is refused;
yaw is unbounded (a ramp turns any number of times) and roll is limited to ``|φ| < 180°``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._check import positive
from ..errors import InputError
from ..model import euler_rate_matrix, rotation_matrix
from ..state import EULER, N_STATES, POSITION, RATES, VELOCITY

__all__ = ["PoseTrajectory", "PoseSample", "MAX_PITCH", "FlatAttitude", "quadcopter_trajectory"]

#: Largest ``|θ|`` a pose trajectory may reach, rad (80°).
MAX_PITCH = math.radians(80.0)
_CHECK_STEP = 0.01


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _w_dot(phi, theta, dphi, dtheta) -> np.ndarray:
    """Time derivative of :func:`tiltquad.model.euler_rate_matrix` along ``(φ̇, θ̇)``, (3, 3)."""
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([
        [0.0, 0.0, -ct * dtheta],
        [0.0, -sp * dphi, cp * ct * dphi - sp * st * dtheta],
        [0.0, -cp * dphi, -sp * ct * dphi - cp * st * dtheta],
    ])


@dataclass(frozen=True, eq=False)
class PoseSample:
    """The reference pose at one time; every array (3,) unless stated, SI units, read-only.

    Attributes
    ----------
    t : float, s
    position, velocity, acceleration, jerk, snap : inertial, m, m/s, m/s², m/s³, m/s⁴
    euler, euler_rate, euler_acc : ``η, η̇, η̈``, rad, rad/s, rad/s²
    omega, omega_dot : body rates ``ω`` (rad/s) and body angular acceleration ``ω̇`` (rad/s²)
    rotation : (3, 3) body-to-inertial ``R(η)``
    velocity_body, velocity_body_dot : ``v_B = Rᵀ ṗ`` (m/s) and ``v̇_B`` (m/s², body frame)
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    euler: np.ndarray
    euler_rate: np.ndarray
    euler_acc: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray
    rotation: np.ndarray
    velocity_body: np.ndarray
    velocity_body_dot: np.ndarray

    def state(self) -> np.ndarray:
        """The full 12-state reference ``[ω, η, v_B, p]`` (:data:`tiltquad.STATE_NAMES`)."""
        x = np.empty(N_STATES)
        x[RATES], x[EULER], x[VELOCITY], x[POSITION] = self.omega, self.euler, self.velocity_body, self.position
        return x

    def state_derivative(self) -> np.ndarray:
        """Its exact time derivative ``[ω̇, η̇, v̇_B, ṗ]`` (what the model must produce)."""
        x = np.empty(N_STATES)
        x[RATES], x[EULER] = self.omega_dot, self.euler_rate
        x[VELOCITY], x[POSITION] = self.velocity_body_dot, self.velocity
        return x


class PoseTrajectory:
    """Position and attitude commanded independently (module docstring).

    Parameters
    ----------
    position : curve of dim 3
        Inertial position, m (e.g. :func:`~tiltquad.reference.curves.min_snap`,
        :func:`~tiltquad.reference.curves.circle`).
    attitude : curve of dim 3
        Euler angles ``(φ, θ, ψ)``, rad.
    duration : float, s, optional
        The time span to fly; default: the longer finite end of the two curves.

    Raises
    ------
    InputError
        A curve of the wrong dimension, no finite duration, or a pitch beyond :data:`MAX_PITCH`
        (the message gives where).
    """

    def __init__(self, position, attitude, *, duration: float | None = None) -> None:
        for name, c in (("position", position), ("attitude", attitude)):
            if not hasattr(c, "derivatives") or getattr(c, "dim", None) != 3:
                raise InputError(f"{name} must be a curve of dimension 3 (tiltquad.reference.curves)")
        self.position = position
        self.attitude = attitude
        if duration is None:
            ends = [c.t1 for c in (position, attitude) if math.isfinite(c.t1)]
            if not ends:
                raise InputError("duration is needed: neither curve ends")
            duration = max(ends)
        self.duration = positive(duration, "duration")
        n = int(math.ceil(self.duration / _CHECK_STEP))
        for t in np.linspace(0.0, self.duration, n + 1):
            eta = attitude.derivatives(float(t), 0)[0]
            if abs(eta[1]) >= MAX_PITCH or abs(eta[0]) >= math.pi:
                raise InputError(f"attitude at t = {t:.4g} s is (phi, theta) = ({math.degrees(eta[0]):.4g}, "
                                 f"{math.degrees(eta[1]):.4g}) deg: |theta| must stay below 80 deg "
                                 "and |phi| below 180 deg (Euler-angle singularity)")

    def __repr__(self) -> str:
        return f"PoseTrajectory(duration={self.duration!r} s)"

    def sample(self, t) -> PoseSample:
        """The reference at time ``t`` (s); see :class:`PoseSample`."""
        P = self.position.derivatives(t, 4)
        E = self.attitude.derivatives(t, 2)
        eta, deta, ddeta = E
        W = euler_rate_matrix(eta[0], eta[1])
        omega = W @ deta
        omega_dot = W @ ddeta + _w_dot(eta[0], eta[1], deta[0], deta[1]) @ deta
        R = rotation_matrix(eta)
        vb = R.T @ P[1]
        vb_dot = R.T @ P[2] - _cross(omega, vb)
        arrays = dict(position=P[0], velocity=P[1], acceleration=P[2], jerk=P[3], snap=P[4],
                      euler=eta, euler_rate=deta, euler_acc=ddeta, omega=omega, omega_dot=omega_dot,
                      rotation=R, velocity_body=vb, velocity_body_dot=vb_dot)
        for a in arrays.values():
            a.setflags(write=False)
        return PoseSample(t=float(t), **arrays)


class FlatAttitude:
    """The attitude a standard quadcopter (tilts locked at 0) must take to follow a position curve.

    Its thrust is along ``z_B``, so ``z_B ∥ m (p̈ + g e_z) - R F_D(Rᵀ ṗ)`` (weight and drag
    balanced; the drag depends on ``R``, so four fixed-point passes from ``R`` = the drag-free
    attitude), with the heading of ``yaw`` (a curve whose third component is ``ψ``):
    ``y_B ∝ z_B × (cos ψ, sin ψ, 0)``, ``x_B = y_B × z_B`` (differential flatness). The Euler
    angles follow; their first and second derivatives are central differences (step 1 ms), for
    the reference and feedforward of the locked-tilt comparison.
    """

    dim = 3

    def __init__(self, position, yaw, params) -> None:
        self.position, self.yaw, self.params = position, yaw, params
        self.t0, self.t1 = position.t0, position.t1

    def _euler(self, t: float) -> np.ndarray:
        P = self.params
        d = self.position.derivatives(t, 2)
        psi = self.yaw.derivatives(t, 0)[0][2]
        heading = np.array([math.cos(psi), math.sin(psi), 0.0])
        k = np.array([P.kdx, P.kdy, P.kdz])
        R = None
        for _ in range(5):
            f = P.m * (d[2] + np.array([0.0, 0.0, P.g]))
            if R is not None:
                f = f + R @ (k * (R.T @ d[1]))  # minus the drag force R F_D, F_D = -k v_B
            zb = f / np.linalg.norm(f)
            yb = _cross(zb, heading)
            yb = yb / np.linalg.norm(yb)
            R = np.column_stack([_cross(yb, zb), yb, zb])
        return np.array([math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0]))), psi])

    def derivatives(self, t, order: int = 2) -> np.ndarray:
        """``η`` and central-difference ``η̇``, ``η̈`` (order ≤ 2), shape (order + 1, 3)."""
        if order > 2:
            raise InputError(f"order = {order!r}: a flat attitude gives at most 2 derivatives")
        h = 1e-3
        e0, ep, em = self._euler(t), self._euler(t + h), self._euler(t - h)
        out = [e0, (ep - em) / (2 * h), (ep - 2 * e0 + em) / (h * h)]
        return np.array(out[: order + 1])


def quadcopter_trajectory(trajectory: PoseTrajectory, params) -> PoseTrajectory:
    """The same position and heading with the attitude of a standard quadcopter (:class:`FlatAttitude`)."""
    return PoseTrajectory(trajectory.position, FlatAttitude(trajectory.position, trajectory.attitude, params),
                          duration=trajectory.duration)

"""Where to draw the vehicle: inertial coordinates of its body, arms, tilted rotors and thrusts.

Pure geometry from recorded states and inputs (no dynamics). The rotor axes and the rotation come
from :mod:`tiltquad.model` itself (``rotor_axes``, ``rotation_matrix``, ``rotor_positions``), so
the picture shows exactly the convention the model uses: rotor i's axis in the body frame is
``n_i = [cos γi sin αi, sin γi sin αi, cos αi]`` and ``R = Rz(ψ) Ry(θ) Rx(φ)`` takes it to the
inertial frame (z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import COS_GAMMA, SIN_GAMMA, rotation_matrix, rotor_axes, rotor_positions
from ..params import VehicleParams

__all__ = ["VehiclePose", "vehicle_pose", "frame_indices", "ROTOR_RADIUS", "BODY_HALF"]

#: Drawn rotor disc radius and body half-sizes as fractions of the arm length l (a picture, not
#: parameters of the model).
ROTOR_RADIUS = 0.45
BODY_HALF = (0.22, 0.22, 0.09)


@dataclass(frozen=True, kw_only=True)
class VehiclePose:
    """Inertial drawing coordinates, m, for N samples (``scale`` magnifies the vehicle about its CG).

    Attributes
    ----------
    cg : (N, 3)
    hubs : (N, 4, 3)
        Rotor hubs.
    axes : (N, 4, 3)
        Unit rotor (thrust) axes, inertial.
    thrust : (N, 4)
        Thrust of each rotor, ``kp Ωi²``, N.
    tips : (N, 4, 3)
        Ends of the thrust vectors drawn from the hubs: ``hub + thrust_scale · scale · kp Ωi² · axis``.
    discs : (N, 4, K, 3)
        Rotor disc rims (K points, closed: the last equals the first), perpendicular to the axes.
    body : (N, 8, 3)
        Corners of the body box (the order of :data:`BOX_TRIANGLES`).
    """

    cg: np.ndarray
    hubs: np.ndarray
    axes: np.ndarray
    thrust: np.ndarray
    tips: np.ndarray
    discs: np.ndarray
    body: np.ndarray


#: Triangles (i, j, k) of the body box over the corners of :attr:`VehiclePose.body`.
BOX_CORNERS = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], dtype=float)
BOX_TRIANGLES = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # bottom, top
    [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # -y, +y
    [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # -x, +x
])


def vehicle_pose(x, u, params: VehicleParams, *, scale: float = 1.0, thrust_scale: float | None = None,
                 n_rim: int = 24) -> VehiclePose:
    """Drawing coordinates of the vehicle at N recorded samples.

    Parameters
    ----------
    x : array (N, 12)
        Full states ``p q r φ θ ψ u v w xE yE zE``.
    u : array (N, 8)
        Actual inputs ``Ω1..Ω4, α1..α4`` (the rotors are drawn at these tilts).
    params : VehicleParams
    scale : float
        Magnification of the vehicle about its CG (for long flights); positions are not scaled.
    thrust_scale : float, optional
        Drawn length per newton, m/N, before ``scale``; default ``l / (m g / 4)``, so a hover thrust
        is drawn as long as an arm.
    n_rim : int
        Points on each rotor rim.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    P = params
    if thrust_scale is None:
        thrust_scale = P.l / (P.m * P.g / 4.0) if P.m * P.g > 0 else 1.0
    R = rotation_matrix(x[:, 3:6])                             # (N, 3, 3)
    cg = x[:, 9:12]
    hubs_b = rotor_positions(P)                                # (4, 3)
    axes_b = rotor_axes(u[:, 4:8])                             # (N, 4, 3)
    rot = lambda v: np.einsum("nij,n...j->n...i", R, v)        # noqa: E731 body -> inertial
    hubs = cg[:, None, :] + scale * rot(np.broadcast_to(hubs_b, (len(x), 4, 3)))
    axes = rot(axes_b)
    thrust = P.kp * u[:, 0:4] ** 2
    tips = hubs + (thrust_scale * scale) * thrust[..., None] * axes
    # Disc plane: the arm direction tilted with the rotor, and the horizontal normal to the arm.
    a = u[:, 4:8]
    radial = np.stack([np.broadcast_to(COS_GAMMA, a.shape), np.broadcast_to(SIN_GAMMA, a.shape),
                       np.zeros_like(a)], -1)
    e1_b = np.cos(a)[..., None] * radial - np.sin(a)[..., None] * np.array([0.0, 0.0, 1.0])
    e2_b = np.stack([-radial[..., 1], radial[..., 0], np.zeros_like(a)], -1)
    e1, e2 = rot(e1_b), rot(e2_b)
    ang = np.linspace(0.0, 2 * np.pi, n_rim + 1)
    ang[-1] = 0.0  # closed exactly
    rr = scale * ROTOR_RADIUS * P.l
    discs = (hubs[:, :, None, :] + rr * (np.cos(ang)[None, None, :, None] * e1[:, :, None, :]
                                          + np.sin(ang)[None, None, :, None] * e2[:, :, None, :]))
    body_b = BOX_CORNERS * (np.asarray(BODY_HALF) * P.l * scale)
    body = cg[:, None, :] + rot(np.broadcast_to(body_b, (len(x), 8, 3)))
    return VehiclePose(cg=cg, hubs=hubs, axes=axes, thrust=thrust, tips=tips, discs=discs, body=body)


def frame_indices(t, max_frames: int = 200) -> np.ndarray:
    """Sample indices for at most ``max_frames`` animation frames, evenly spaced in time, always
    including the first and the last sample."""
    t = np.asarray(t, dtype=np.float64)
    n = len(t)
    if n <= max_frames:
        return np.arange(n)
    targets = np.linspace(t[0], t[-1], max_frames)
    idx = np.searchsorted(t, targets, side="left").clip(0, n - 1)
    idx[-1] = n - 1
    return np.unique(idx)

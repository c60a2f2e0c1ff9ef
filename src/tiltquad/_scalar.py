"""A scalar twin of :func:`tiltquad.model.dynamics` for the simulator's inner loop.

``model.dynamics`` is the source of truth; its numpy path is written for broadcasting arrays and
costs ~120 µs for one point (array overhead). The simulator evaluates one point at a time, four
times per RK4 step, and ``model.dynamics`` itself hands single points here, so this module writes
the same expressions out on Python floats with the :mod:`math` functions (~2.5 µs). The
operations are those of ``model.py``, in the same order and with the same association, so the two
agree bitwise wherever ``math`` and numpy's ``sin``/``cos`` round alike (they do on the machines
we test: ``tests/test_model.py`` asserts a batched numpy call equal to looped single calls), and
to rounding otherwise (``tests/test_sim.py`` proves equality to 1e-12).

Non-finite input gives non-finite output or, in the few places where :mod:`math` raises instead
of returning ``inf``/``nan`` (``sin(inf)``, division by an exact zero), :class:`ArithmeticError`
or :class:`ValueError`; the simulator treats both alike as divergence.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from math import cos, sin

from .params import VehicleParams

__all__ = ["body_rhs"]

BodyRhs = Callable[[Sequence[float], Sequence[float], float, float, float], list[float]]


def body_rhs(params: VehicleParams, *, still_air: bool = False) -> BodyRhs:
    """Compile ``f(x, u, wx, wy, wz) -> xdot`` (12 floats) for one vehicle.

    Parameters
    ----------
    params : VehicleParams
    still_air : bool
        Ignore ``wx, wy, wz`` and take the body velocity itself as the air-relative one, as
        ``model.dynamics`` does with ``wind=None`` (bitwise: ``v - Rᵀ 0`` can differ from ``v``
        in the sign of a zero).

    Returns
    -------
    callable
        ``x`` 12 floats (full state), ``u`` 8 floats (``Ω1..Ω4`` rad/s, ``α1..α4`` rad),
        ``wx, wy, wz`` the inertial air velocity, m/s; returns ``dynamics(x, u, params, wind=w)``
        as a list of 12 floats.
    """
    m, g, l = params.m, params.g, params.l
    kp, b, JM = params.kp, params.b, params.JM
    Jx, Jy, Jz = params.Jxx, params.Jyy, params.Jzz
    kdx, kdy, kdz = params.kdx, params.kdy, params.kdz
    mg = m * g
    nkdx, nkdy, nkdz = -kdx, -kdy, -kdz
    nmg = -mg
    Jzy, Jxz, Jyx = Jz - Jy, Jx - Jz, Jy - Jx

    def f(x: Sequence[float], u: Sequence[float], wx: float, wy: float, wz: float) -> list[float]:
        p, q, r, phi, th, psi, vu, vv, vw = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
        O1, O2, O3, O4, a1, a2, a3, a4 = u[0], u[1], u[2], u[3], u[4], u[5], u[6], u[7]
        sp, cp, st, ct, ss, cs = sin(phi), cos(phi), sin(th), cos(th), sin(psi), cos(psi)
        # R = Rz(ψ) Ry(θ) Rx(φ), entries as in model.rotation_matrix.
        R00, R01, R02 = cs * ct, cs * st * sp - ss * cp, cs * st * cp + ss * sp
        R10, R11, R12 = ss * ct, ss * st * sp + cs * cp, ss * st * cp - cs * sp
        R20, R21, R22 = -st, ct * sp, ct * cp
        # Air-relative body velocity v - Rᵀ w (model._matTvec).
        if still_air:
            ur, vr, wr = vu, vv, vw
        else:
            ur = vu - (R00 * wx + R10 * wy + R20 * wz)
            vr = vv - (R01 * wx + R11 * wy + R21 * wz)
            wr = vw - (R02 * wx + R12 * wy + R22 * wz)
        sa1, sa2, sa3, sa4 = sin(a1), sin(a2), sin(a3), sin(a4)
        ca1, ca2, ca3, ca4 = cos(a1), cos(a2), cos(a3), cos(a4)
        # Thrusts kp Ω² (eq. 3).
        T1, T2, T3, T4 = kp * O1 * O1, kp * O2 * O2, kp * O3 * O3, kp * O4 * O4
        Tc1, Tc2, Tc3, Tc4 = T1 * ca1, T2 * ca2, T3 * ca3, T4 * ca4
        FTx = T1 * sa1 - T3 * sa3
        FTy = T2 * sa2 - T4 * sa4
        FTz = ((Tc1 + Tc2) + Tc3) + Tc4
        # F = F_T + F_D + F_G (eqs. 3-5).
        Fx = (FTx + nkdx * ur) + mg * st
        Fy = (FTy + nkdy * vr) + nmg * sp * ct
        Fz = (FTz + nkdz * wr) + nmg * cp * ct
        # Thrust moment (eq. 7).
        MTx = l * (Tc2 - Tc4)
        MTy = l * (Tc3 - Tc1)
        # Gyroscopic moment -ω × h, h = Σ JM Ω n (eqs. 8-14).
        h1, h2, h3, h4 = JM * O1, JM * O2, JM * O3, JM * O4
        hx = h1 * sa1 - h3 * sa3
        hy = h2 * sa2 - h4 * sa4
        hz = ((h1 * ca1 + h2 * ca2) + h3 * ca3) + h4 * ca4
        MGx = -(q * hz - r * hy)
        MGy = -(r * hx - p * hz)
        MGz = -(p * hy - q * hx)
        # Rotor drag moment -Σ b Ω|Ω| n (eq. 15).
        Q1, Q2, Q3, Q4 = b * O1 * abs(O1), b * O2 * abs(O2), b * O3 * abs(O3), b * O4 * abs(O4)
        MFx = Q3 * sa3 - Q1 * sa1
        MFy = Q4 * sa4 - Q2 * sa2
        MFz = -(((Q1 * ca1 + Q2 * ca2) + Q3 * ca3) + Q4 * ca4)
        Mx = (MTx + MGx) + MFx
        My = (MTy + MGy) + MFy
        Mz = (0.0 + MGz) + MFz
        # Euler's equations, then eqs. 1-2, 16, 17.
        a = q * sp + r * cp
        return [
            (Mx - q * r * Jzy) / Jx,
            (My - p * r * Jxz) / Jy,
            (Mz - p * q * Jyx) / Jz,
            p + a * st / ct,
            q * cp - r * sp,
            a / ct,
            Fx / m - (q * vw - r * vv),
            Fy / m - (r * vu - p * vw),
            Fz / m - (p * vv - q * vu),
            R00 * vu + R01 * vv + R02 * vw,
            R10 * vu + R11 * vv + R12 * vw,
            R20 * vu + R21 * vv + R22 * vw,
        ]

    return f

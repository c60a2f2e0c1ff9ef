"""The allocation controller's step in C: the twin of ``AllocationController._step`` with ``wls``.

The C below follows :class:`~tiltquad.control.allocation.AllocationController` statement by
statement for ``allocator="wls"``, ``priority="weighted"`` and realistic planning actuators (the
combination whose allocator is in C, :mod:`tiltquad.compiled.c_alloc`): the position loop (the
force the rotors must produce, drag compensated, rotated with the current attitude), the SO(3)
attitude loop with Euler's equation inverted and the gyroscopic moment of ``u_prev``
compensated, the ``wls`` allocation around ``u_prev`` (``tqa_wls_one``), the actuator-command
inversion and the propagated actuator estimate (``tqa_commands``: the next ``u_prev``; with
second-order planning servos the allocated rotor speeds themselves, as the controller's "Motor
lag under the full model"), the
saturated flag of :func:`~tiltquad.control.allocation.allocate` and the conditional position
integrators. It is appended after :func:`tiltquad.compiled.c_alloc.source` (it calls its static
functions), in its own cached kernel here (:func:`load_ctrl_kernel`) and in the batched closed
loop of :func:`tiltquad.simulate_batch` (:mod:`tiltquad.sim.batch.c_loop`), which calls
``tqc_step`` per vehicle at each controller update.

A controller is packed as one row (:data:`CTRL`, :func:`controller_row`): the allocator's
:data:`~tiltquad.compiled.c_alloc.PRM` of the controller's own model and planning actuators,
then the drag, inertia and gains, then its ``initial_state()`` command ``u_prev`` (8).

Exported C::

    void tqc_step_batch(long n, const double *cr, long ci,   /* TQC_N per controller, row i * ci */
                        const double *x, const double *z, int nz, const double *rx, double dt,
                        double *u_out, double *z_out, int *iterations, int *saturated);
    int tqc_row_size(void);

``x`` (n, 12) measured states, ``z`` (n, nz) controller states (``nz`` 8, or 11 with the
integrators), ``rx`` (n, 12) the reference's ``x``; ``u_out`` (n, 8) commands, ``z_out`` (n, nz).
Same arithmetic as Python up to the compiler's contractions (``-ffp-contract=fast``: a few ulp
per step, ``tests/test_batch_alloc.py``).
"""

from __future__ import annotations

import ctypes
import dataclasses

import numpy as np

from ..errors import InputError, shown
from . import c_alloc
from .kernel import Backend, Kernel
from .loader import load_extra
from .toolchain import variants as build_variants

__all__ = ["CTRL", "source", "controller_row", "check_controller", "load_ctrl_kernel", "step_batch"]

#: The controller row: the allocator's PRM (11), then the laws' constants, then u_prev at t = 0 (8).
CTRL = c_alloc.PRM + ("kdx", "kdy", "kdz", "Jxx", "Jyy", "Jzz", "JM", "k_p", "k_d", "k_i", "attitude_omega",
                      "yaw_omega", "attitude_zeta", "yaw_zeta", "integral", "max_iterations",
                      "invert_motor_lag") + tuple(
    f"u0_{k}" for k in range(8))

_C = r"""
/* ---- tiltquad allocation controller step (tiltquad.compiled.c_alloc_ctrl): twin of
   AllocationController._step, allocator "wls", weighted priority, realistic actuators ---- */
enum { TQC_KDX = 11, TQC_KDY, TQC_KDZ, TQC_JXX, TQC_JYY, TQC_JZZ, TQC_JM, TQC_KP, TQC_KD, TQC_KI,
       TQC_WRP, TQC_WY, TQC_ZRP, TQC_ZY, TQC_INT, TQC_ITS, TQC_INV, TQC_Z0, TQC_N = TQC_Z0 + 8 };

/* model.rotation_rows: R (row-major) of the Z-Y-X Euler angles, with libm (as math.sin) */
static void tqc_rot(double phi, double theta, double psi, double R[3][3]) {
    const double sp = sin(phi), cp = cos(phi), st = sin(theta), ct = cos(theta), ss = sin(psi), cs = cos(psi);
    R[0][0] = cs * ct; R[0][1] = cs * st * sp - ss * cp; R[0][2] = cs * st * cp + ss * sp;
    R[1][0] = ss * ct; R[1][1] = ss * st * sp + cs * cp; R[1][2] = ss * st * cp - cs * sp;
    R[2][0] = -st;     R[2][1] = ct * sp;                R[2][2] = ct * cp;
}

/* One step: row cr (TQC_N), x (12), z (8 | 11), rx = ref.x (12), controller period dt;
   u (8) the command, zn (8 | 11) the next state; returns the wls linearisations, *sat the
   allocation's saturated flag (allocate: the wrench missed by more than 1e-9 of its scale) */
static int tqc_step(const double *restrict cr, const double *restrict x, const double *restrict z,
                    const double *restrict rx, double dt, double *restrict u, double *restrict zn, int *sat) {
    const double l = cr[2], m = cr[3], g = cr[4];
    const int integral = cr[TQC_INT] != 0.0;
    double R[3][3], Rd[3][3];
    tqc_rot(x[3], x[4], x[5], R);
    tqc_rot(rx[3], rx[4], rx[5], Rd);
    const double *om = x, *vb = x + 6;
    /* position loop, inertial frame -> thrust force in the body frame */
    const double kp = cr[TQC_KP], kd = cr[TQC_KD], ki = cr[TQC_KI];
    double vI[3], vrI[3], ep[3], ad[3], wd[6];
    for (int i = 0; i < 3; i++) {
        vI[i] = R[i][0] * vb[0] + R[i][1] * vb[1] + R[i][2] * vb[2];
        vrI[i] = Rd[i][0] * rx[6] + Rd[i][1] * rx[7] + Rd[i][2] * rx[8];
        ep[i] = x[9 + i] - rx[9 + i];
    }
    for (int i = 0; i < 3; i++) {
        const double zi = integral ? z[8 + i] : 0.0;
        ad[i] = -kp * ep[i] - kd * (vI[i] - vrI[i]) - ki * zi;
    }
    const double FI[3] = {m * ad[0], m * ad[1], m * (ad[2] + g)};
    const double FD[3] = {-cr[TQC_KDX] * vb[0], -cr[TQC_KDY] * vb[1], -cr[TQC_KDZ] * vb[2]};
    for (int i = 0; i < 3; i++) wd[i] = (R[0][i] * FI[0] + R[1][i] * FI[1] + R[2][i] * FI[2]) - FD[i];
    /* attitude loop on SO(3): e_R = vee(E - E^T)/2, E = Rd^T R */
    double E[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) E[i][j] = Rd[0][i] * R[0][j] + Rd[1][i] * R[1][j] + Rd[2][i] * R[2][j];
    const double eR[3] = {0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1])};
    const double wn[3] = {cr[TQC_WRP], cr[TQC_WRP], cr[TQC_WY]}, ze[3] = {cr[TQC_ZRP], cr[TQC_ZRP], cr[TQC_ZY]};
    const double J[3] = {cr[TQC_JXX], cr[TQC_JYY], cr[TQC_JZZ]};
    double acc[3], Jw[3];
    for (int i = 0; i < 3; i++) {
        const double wdi = E[0][i] * rx[0] + E[1][i] * rx[1] + E[2][i] * rx[2];  /* R^T Rd w_d */
        const double ew = om[i] - wdi;
        acc[i] = -wn[i] * wn[i] * eR[i] - 2.0 * ze[i] * wn[i] * ew;
        Jw[i] = J[i] * om[i];
    }
    /* gyroscopic moment of u_prev: -(w x h), h = sum JM Omega_i n_i (model.gyroscopic_moment) */
    double Om[4], sa[4], ca[4];
    for (int i = 0; i < 4; i++) { Om[i] = cr[TQC_JM] * z[i]; sa[i] = sin(z[4 + i]); ca[i] = cos(z[4 + i]); }
    const double h0 = Om[0] * sa[0] - Om[2] * sa[2], h1 = Om[1] * sa[1] - Om[3] * sa[3];
    const double h2 = ((Om[0] * ca[0] + Om[1] * ca[1]) + Om[2] * ca[2]) + Om[3] * ca[3];
    const double p = om[0], q = om[1], r = om[2];
    const double gy[3] = {-(q * h2 - r * h1), -(r * h0 - p * h2), -(p * h1 - q * h0)};
    const double wxJw[3] = {q * Jw[2] - r * Jw[1], r * Jw[0] - p * Jw[2], p * Jw[1] - q * Jw[0]};
    for (int i = 0; i < 3; i++) wd[3 + i] = J[i] * acc[i] + wxJw[i] - gy[i];
    /* wls around u_prev within the reach in dt, then the commands that reach it */
    double target[8], w[6];
    int conv;
    const int its = tqa_wls_one(cr, z, wd, dt, (int)cr[TQC_ITS], target, w, &conv, NULL);
    tqa_commands(cr, z, target, dt, u, zn);
    if (cr[TQC_INV] == 0.0) {  /* second-order planning servos: the allocated speeds, no lag inversion */
        static const double sg[4] = {1.0, -1.0, 1.0, -1.0};
        const double wmax = cr[5], up = cr[7], down = cr[8];
        for (int i = 0; i < 4; i++) {
            const double w0 = fmin(fabs(z[i]), wmax), c = fmin(fabs(target[i]), wmax);
            const double tau = c > w0 ? up : down;
            u[i] = sg[i] * c;
            zn[i] = sg[i] * (c + (w0 - c) * exp(-dt / tau));
        }
    }
    const double scale = 1e-9 * fmax(fmax(m * g, fabs(wd[0])), fmax(fabs(wd[1]), fabs(wd[2])));
    const double mf = fmax(fmax(fabs(wd[0] - w[0]), fabs(wd[1] - w[1])), fabs(wd[2] - w[2]));
    const double mm = fmax(fmax(fabs(wd[3] - w[3]), fabs(wd[4] - w[4])), fabs(wd[5] - w[5]));
    *sat = mf > scale || mm > scale * l;
    if (integral)
        for (int i = 0; i < 3; i++) zn[8 + i] = *sat ? z[8 + i] : z[8 + i] + dt * ep[i];
    return its;
}

void tqc_step_batch(long n, const double *cr, long ci, const double *x, const double *z, int nz, const double *rx,
                    double dt, double *u_out, double *z_out, int *iterations, int *saturated) {
    for (long v = 0; v < n; v++)
        iterations[v] = tqc_step(cr + v * ci, x + 12 * v, z + nz * v, rx + 12 * v, dt, u_out + 8 * v,
                                 z_out + nz * v, saturated + v);
}

int tqc_row_size(void) { return TQC_N; }
"""


def source() -> str:
    """The C of the controller step, preceded by the allocator it calls (:func:`c_alloc.source`)."""
    return c_alloc.source() + _C


def check_controller(ctrl) -> None:
    """One-line :class:`InputError` unless ``ctrl`` is an AllocationController this C flies:
    ``allocator="wls"``, ``priority="weighted"``, realistic planning actuators."""
    from ..actuators import ActuatorModel
    from ..control.allocation import AllocationController, Method, Priority

    if not isinstance(ctrl, AllocationController):
        raise InputError(f"controller = {shown(ctrl)}: must be an AllocationController")
    if ctrl.allocator is not Method.WLS:
        raise InputError(f"AllocationController allocator = {ctrl.allocator.value!r}: the compiled step flies "
                         "'wls' only")
    if ctrl.priority is not Priority.WEIGHTED:
        raise InputError(f"AllocationController priority = {ctrl.priority.value!r}: the compiled step flies "
                         "'weighted' only")
    if ctrl.actuators.kind is not ActuatorModel.REALISTIC:
        raise InputError(f"AllocationController actuators = {ctrl.actuators.kind.value!r}: the compiled step plans "
                         "with realistic actuators only")
    if ctrl.reaction_compensation:
        shown_mode = "True" if ctrl.reaction_mode == "rate" else repr(ctrl.reaction_mode)
        raise InputError(f"AllocationController reaction_compensation={shown_mode}: not in the compiled step "
                         "(tq.simulate flies it)")


def controller_row(ctrl) -> np.ndarray:
    """The :data:`CTRL` row (float64) of an AllocationController (:func:`check_controller`)."""
    check_controller(ctrl)
    from ..actuators import ServoModel

    P, G = ctrl.params, ctrl.gains
    kp, kd, ki = G.position_gains
    row = np.concatenate([
        c_alloc.pack_params(P, ctrl.actuators),
        [P.kdx, P.kdy, P.kdz, P.Jxx, P.Jyy, P.Jzz, P.JM, kp, kd, ki, G.attitude_omega, G.yaw_omega,
         G.attitude_zeta, G.yaw_zeta, 1.0 if ctrl.integral else 0.0, 8.0,
         0.0 if ctrl.actuators.servo is ServoModel.SECOND_ORDER else 1.0],
        ctrl.initial_state()[:8]]).astype(np.float64)
    return row


def _variants() -> list:
    return [dataclasses.replace(v, extra=source()) for v in build_variants(None, None)]


def _bind(lib) -> None:
    dp, L, I, D = ctypes.c_void_p, ctypes.c_long, ctypes.c_int, ctypes.c_double
    lib.tqc_step_batch.argtypes = [L, dp, L, dp, dp, I, dp, D, dp, dp, dp, dp]
    lib.tqc_step_batch.restype = None
    lib.tqc_row_size.argtypes = []
    lib.tqc_row_size.restype = I
    if lib.tqc_row_size() != len(CTRL):
        raise OSError("allocation controller kernel ABI mismatch (row layout)")


def bind(lib) -> None:
    """Declare ``tqc_step_batch`` / ``tqc_row_size`` of a library that holds this C (checks the row)."""
    _bind(lib)


def load_ctrl_kernel(*, backend: str | None = None, reload: bool = False) -> Kernel:
    """The model kernel with the allocator and this controller step appended (cache, SHA-256
    verified; compiled on first use), or the numpy backend (no C: :func:`step_batch` raises).
    ``backend`` as :func:`~tiltquad.compiled.loader.load_kernel`."""
    return load_extra("alloc_ctrl", _variants, backend=backend, reload=reload, bind=_bind, what="the C allocation controller",
                      origin="tiltquad.compiled.c_alloc_ctrl")


def step_batch(x, z, ref_x, rows, dt: float, *, kernel: Kernel | None = None):
    """One controller step of N allocation controllers in C.

    Parameters
    ----------
    x : array (N, 12)
        Measured full states (SI).
    z : array (N, 8) or (N, 11)
        Controller states (``u_prev``, then the position integrators, m s).
    ref_x : array (N, 12)
        The reference's ``x`` (position, attitude, body velocity and rates wanted).
    rows : array (L,) or (N, L)
        :func:`controller_row` rows (``L = len(CTRL)``).
    dt : float
        Controller period, s (> 0).

    Returns
    -------
    u_cmd (N, 8), z_next (N, nz), iterations (N,) int32, saturated (N,) bool
    """
    k = kernel if kernel is not None else load_ctrl_kernel()
    if k.backend is not Backend.C:
        raise RuntimeError(f"the C allocation controller is not available ({k.reason})")
    x, z, ref_x, rows = (np.ascontiguousarray(a, dtype=np.float64) for a in (x, z, ref_x, rows))
    n = x.shape[0] if x.ndim == 2 else -1
    L = len(CTRL)
    if (x.shape != (n, 12) or ref_x.shape != (n, 12) or z.ndim != 2 or z.shape[0] != n or z.shape[1] not in (8, 11)
            or rows.shape not in ((L,), (n, L))):
        raise InputError(f"x (N, 12), z (N, 8|11), ref_x (N, 12), rows ({L},) or (N, {L}); got {x.shape}, {z.shape}, "
                         f"{ref_x.shape}, {rows.shape}")
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0.0):
        raise InputError(f"dt = {dt!r}: must be a finite number > 0")
    nz = z.shape[1]
    u, zn = np.empty((n, 8)), np.empty((n, nz))
    its, sat = np.empty(n, dtype=np.int32), np.empty(n, dtype=np.int32)
    k.lib.tqc_step_batch(n, rows.ctypes.data, 0 if rows.ndim == 1 else L, x.ctypes.data, z.ctypes.data, nz,
                         ref_x.ctypes.data, float(dt), u.ctypes.data, zn.ctypes.data, its.ctypes.data, sat.ctypes.data)
    return u, zn, its, sat.astype(bool)

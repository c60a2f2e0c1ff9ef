"""The ``wls`` allocator in C: the same sequential QP as :mod:`tiltquad.control.allocators`, written once.

The C below is appended to the model kernel (:func:`~tiltquad.compiled.c_source.generate_c_source`,
``extra``) and built, cached (key hashed from the source, SHA-256 verified at every load) and
loaded by :func:`~tiltquad.compiled.loader.load_compiled`, like the batched closed loop. It is a
line-by-line twin of the Python ``wls`` with ``priority="weighted"`` (``reach_box``, the
least-norm reference, the primal active-set solver ``_bvls`` with a Householder QR in place of
LAPACK ``dgels``, the damping and stopping rules, the iteration bound): the same iterates up to
rounding, which a flat or degenerate problem can amplify (a stopped rotor, a long ``dt``: an optimum
along a flat face, or a stopping test decided the other way, iteration limit against saturated).
Measured by ``bench/bench_allocation.py --part c`` on 2,000 random demands: 99.6 % within 1e-12
in ``y``; the weighted wrench error within 4e-12 where the demand is met (both under the 1e-11
floor) and 4e-15 relative where it is not. The strict priorities and the baselines stay Python-only.

Exported C::

    void tqa_wls_batch(long n, const double *prm, long pi,   /* 11 per vehicle, see PRM */
                       const double *u_now, const double *w_des, double dt, int max_iterations,
                       double *u_out, double *w_out, int *iterations, int *converged,
                       double *ns /* per-allocation time, ns, or NULL */,
                       double *box_out /* (n, 16) reach box lo, hi, or NULL */);

    void tqa_commands(const double *prm, const double *u_now, const double *target, double dt,
                      double *cmd, double *est);           /* one vehicle, 8 each */
    void tqa_step_batch(long n, const double *prm, long pi, const double *u_now, const double *w_des,
                        double dt, int max_iterations, double *cmd_out, double *est_out,
                        double *w_out, int *iterations, int *converged);

``u_now`` (n, 8), ``w_des`` (n, 6), ``u_out`` (n, 8), ``w_out`` (n, 6) row-major; ``prm`` row
``i * pi`` (``pi = 0``: one vehicle for all). ``tqa_commands`` is the twin of the actuator-command
inversion of :class:`~tiltquad.control.allocation.AllocationController` (``rotor_command``,
``servo_command``, ``servo_response``): the commands that bring the actual inputs to the
allocation's ``u`` in ``dt`` and the actual inputs they give (the controller's next ``u_prev``).
``tqa_step_batch`` is both: one control step of the allocator per vehicle.
"""

from __future__ import annotations

import ctypes
import dataclasses
import threading

import numpy as np

from .._check import spin_signs
from ..errors import InputError
from .kernel import Backend, Kernel
from .loader import load_extra
from .toolchain import variants as build_variants

__all__ = ["PRM", "source", "load_alloc_kernel", "pack_params", "wls_batch", "wls_one", "step_batch"]

#: Per-vehicle row of ``prm``: vehicle, then actuator dynamics (:class:`~tiltquad.actuators.Actuators`).
PRM = ("kp", "b", "l", "m", "g", "omega_max", "alpha_max", "tau_up", "tau_down", "tau_servo", "tilt_rate_max")

_C = r"""
/* ---- tiltquad wls allocator (tiltquad.compiled.c_alloc): twin of control/allocators.py ---- */
#include <time.h>
#define TQA_REG 1e-10
#define TQA_MU0 1e-6
#define TQA_MUMIN 1e-10
#define TQA_MUMAX 1e6
#define TQA_FLOOR 1e-22

/* fmin / fmax without the libm call: C99's result, NaN arguments included (on a tie of +0 and -0
   either zero may come back, as C99 allows) */
static inline double tqa_fmin(double a, double b) { return (b < a || a != a) ? b : a; }
static inline double tqa_fmax(double a, double b) { return (b > a || a != a) ? b : a; }

/* es = exp(-dt / ts), computed once by the caller */
static double tqa_servo_response(double a, double c, double dt, double ts, double rmax, double es) {
    double e = c - a, band = rmax * ts;
    if (fabs(e) <= band) return c - e * es;
    double t1 = (fabs(e) - band) / rmax, s = e > 0.0 ? 1.0 : -1.0;
    if (t1 >= dt) return a + s * rmax * dt;
    return c - s * band * exp(-(dt - t1) / ts);
}

typedef struct { double VX[6][4], VZ[6][4], S[6], Tm, wmax; } tqa_consts;

/* w (6) at y; sin and cos of its tilts in sa, ca (4 each: tqa_wrench_jac at the same y reuses them) */
static void tqa_wrench(const double *y, const tqa_consts *k, double *w, double *sa, double *ca) {
    double ts[4], tc[4];
    for (int j = 0; j < 4; j++) { sa[j] = sin(y[4 + j]); ca[j] = cos(y[4 + j]); ts[j] = y[j] * sa[j]; tc[j] = y[j] * ca[j]; }
    for (int r = 0; r < 6; r++) {
        double a = 0.0, b = 0.0;
        for (int j = 0; j < 4; j++) { a += k->VX[r][j] * ts[j]; b += k->VZ[r][j] * tc[j]; }
        w[r] = a + b;
    }
}

/* w (6) and B (6x8, row-major) at y, from the sin and cos of its tilts (sa, ca) */
static void tqa_wrench_jac(const double *y, const double *sa, const double *ca, const tqa_consts *k, double *w,
                           double B[6][8]) {
    for (int r = 0; r < 6; r++) {
        double acc = 0.0;
        for (int j = 0; j < 4; j++) {
            B[r][j] = k->VX[r][j] * sa[j] + k->VZ[r][j] * ca[j];
            B[r][4 + j] = (k->VX[r][j] * ca[j] - k->VZ[r][j] * sa[j]) * y[j];
            acc += B[r][j] * y[j];
        }
        w[r] = acc;
    }
}

static void tqa_cost(const double *y, const double *w, const double *wd, const double *ref,
                     const tqa_consts *k, double *J) {
    double a = 0.0, b = 0.0;
    for (int r = 0; r < 6; r++) { double e = k->S[r] * (w[r] - wd[r]); a += e * e; }
    for (int i = 0; i < 8; i++) { double q = y[i] - ref[i]; b += q * q; }
    J[0] = a; J[1] = b;
}

/* a * b + c rounded once where the CPU fuses it (the same arithmetic whichever kernel inlines the
   QR), else as written: libm's fma without the instruction is a software emulation, 60x slower */
#ifdef __FMA__
#define TQA_FMA(a, b, c) fma(a, b, c)
#else
#define TQA_FMA(a, b, c) ((a) * (b) + (c))
#endif

/* min |M p - r| by Householder QR, for M (6 + nf) x nf (column-major, lda 14, overwritten) whose
   rows 6.. are diagonal (column q's at row 6 + q): the rows of A (tqa_bvls) of the free variables.
   The reflector of column j is non-zero on rows j..j + 6 only (those of the wrench, the diagonals
   of columns 0..j and their fill-in), so every loop runs over those 7 rows (the others hold exact
   zeros: skipping them changes no result); the Python twin's LAPACK dgels agrees to rounding;
   sol (nf) */
static void tqa_qr_ls(double *M, int nf, double *r, double *sol) {
    for (int j = 0; j < nf; j++) {
        double *c = M + 14 * j, nrm = 0.0;
        for (int i = j; i < j + 7; i++) nrm = TQA_FMA(c[i], c[i], nrm);
        /* the products of the column with the later ones (and r) meanwhile: v = c - alpha e_j */
        double dots[9];
        for (int q = j + 1; q < nf; q++) {
            const double *d = M + 14 * q;
            double s = 0.0;
            for (int i = j; i < j + 7; i++) s = TQA_FMA(c[i], d[i], s);
            dots[q - j] = s;
        }
        double sr = 0.0;
        for (int i = j; i < j + 7; i++) sr = TQA_FMA(c[i], r[i], sr);
        nrm = sqrt(nrm);
        const double cj = c[j], alpha = cj > 0.0 ? -nrm : nrm;
        /* |v|^2 = (|c_j| + nrm)^2 + nrm^2 - c_j^2 = 2 nrm (nrm + |c_j|): no cancellation */
        const double vnorm2 = 2.0 * nrm * (nrm + fabs(cj));
        c[j] = cj - alpha;    /* v stored in c[j..j+6] */
        if (vnorm2 > 0.0) {
            const double beta = 2.0 / vnorm2;
            for (int q = j + 1; q < nf; q++) {
                double *d = M + 14 * q;
                const double s = TQA_FMA(-alpha, d[j], dots[q - j]) * beta;
                for (int i = j; i < j + 7; i++) d[i] = TQA_FMA(-s, c[i], d[i]);
            }
            const double s = TQA_FMA(-alpha, r[j], sr) * beta;
            for (int i = j; i < j + 7; i++) r[i] = TQA_FMA(-s, c[i], r[i]);
        }
        c[j] = alpha;         /* R's diagonal; below it the reflector, no longer needed */
    }
    for (int j = nf - 1; j >= 0; j--) {
        double s = r[j];
        for (int q = j + 1; q < nf; q++) s = TQA_FMA(-M[14 * q + j], sol[q], s);
        sol[j] = s / M[14 * j + j];
    }
}

/* a * b as the one non-zero term of a sum (0.0 + a * b: the product rounded on its own even where
   the compiler contracts to fused multiply-adds, as in the row sums it stands for) */
static inline double tqa_dot1(double a, double b) { double s = 0.0; s += a * b; return s; }

/* twin of allocators._bvls: A (14 x 8, column-major; rows 6..13 diagonal, A[14 i + 6 + i], as
   tqa_sqp builds it: the products with those rows are the diagonal's), x (8) feasible in,
   solution out */
static int tqa_bvls(const double *A, const double *b, const double *lo, const double *hi, double *x, int max_iter) {
    const int n = 8;
    int state[8];
    for (int i = 0; i < n; i++) state[i] = x[i] <= lo[i] ? -1 : (x[i] >= hi[i] ? 1 : 0);
    for (int it = 1; it <= max_iter; it++) {
        int free_[8], nf = 0;
        for (int i = 0; i < n; i++) if (state[i] == 0) free_[nf++] = i;
        double p[8] = {0, 0, 0, 0, 0, 0, 0, 0};
        if (nf) {
            /* the free columns, their diagonal rows moved up to rows 6..5 + nf (tqa_qr_ls) */
            double M[14 * 8], r[14], sol[8];
            for (int row = 0; row < 6; row++) {
                double s = 0.0;
                for (int j = 0; j < n; j++) s += A[14 * j + row] * x[j];
                r[row] = b[row] - s;
            }
            memset(M, 0, sizeof M);
            for (int q = 0; q < nf; q++) {
                const int i = free_[q];
                memcpy(M + 14 * q, A + 14 * i, 6 * sizeof(double));
                M[14 * q + 6 + q] = A[14 * i + 6 + i];
                r[6 + q] = b[6 + i] - tqa_dot1(A[14 * i + 6 + i], x[i]);
            }
            tqa_qr_ls(M, nf, r, sol);
            for (int q = 0; q < nf; q++) p[free_[q]] = sol[q];
        }
        double t_min = 1.0; int k = -1;
        for (int q = 0; q < nf; q++) {
            int i = free_[q]; double pi = p[i], ti;
            if (pi > 0.0) ti = (hi[i] - x[i]) / pi;
            else if (pi < 0.0) ti = (lo[i] - x[i]) / pi;
            else continue;
            if (ti < t_min) { t_min = ti; k = i; }
        }
        if (k >= 0 && it == 1) {
            for (int i = 0; i < n; i++) x[i] = x[i] + p[i];
            for (int q = 0; q < nf; q++) {
                int i = free_[q];
                if (x[i] >= hi[i]) { x[i] = hi[i]; state[i] = 1; }
                else if (x[i] <= lo[i]) { x[i] = lo[i]; state[i] = -1; }
            }
            continue;
        }
        if (k >= 0) {
            for (int i = 0; i < n; i++) x[i] = tqa_fmin(tqa_fmax(x[i] + t_min * p[i], lo[i]), hi[i]);
            state[k] = p[k] > 0.0 ? 1 : -1;
            x[k] = p[k] > 0.0 ? hi[k] : lo[k];
            continue;
        }
        for (int i = 0; i < n; i++) x[i] = tqa_fmin(tqa_fmax(x[i] + p[i], lo[i]), hi[i]);
        if (nf == n) return it;
        double res[6], g[8], gmax = 0.0;
        for (int row = 0; row < 6; row++) {
            double s = 0.0;
            for (int j = 0; j < n; j++) s += A[14 * j + row] * x[j];
            res[row] = s - b[row];
        }
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int row = 0; row < 6; row++) s += A[14 * j + row] * res[row];
            s += A[14 * j + 6 + j] * (tqa_dot1(A[14 * j + 6 + j], x[j]) - b[6 + j]);
            g[j] = s; if (fabs(s) > gmax) gmax = fabs(s);
        }
        double lam_min = 0.0; k = -1;
        for (int i = 0; i < n; i++) {
            if (state[i] != 0 && lo[i] < hi[i]) {
                double lam = state[i] < 0 ? g[i] : -g[i];
                if (lam < lam_min) { lam_min = lam; k = i; }
            }
        }
        if (k < 0 || lam_min >= -1e-12 * (1.0 + gmax)) return it;
        state[k] = 0;
    }
    return max_iter;
}

/* twin of allocators._wls; y feasible in, solution out; returns iterations, *conv */
static int tqa_sqp(const double *wd, double *y, const double *lo, const double *hi, const double *ref,
                   const tqa_consts *K, int max_iterations, int *conv) {
    double B[6][8], w[6], J[2], A[14 * 8], b[14], sa[4], ca[4], sat[4], cat[4];
    for (int j = 0; j < 4; j++) { sa[j] = sin(y[4 + j]); ca[j] = cos(y[4 + j]); }
    tqa_wrench_jac(y, sa, ca, K, w, B);
    tqa_cost(y, w, wd, ref, K, J);
    memset(A, 0, sizeof A);
    double mu = TQA_MU0, J_pred = 0.0, J_damp = 0.0; int pull = 1;
    *conv = 1;
    for (int k = 1; k <= max_iterations; k++) {
        for (int r = 0; r < 6; r++) {
            double s = 0.0;
            for (int j = 0; j < 8; j++) { A[14 * j + r] = K->S[r] * B[r][j]; s += A[14 * j + r] * y[j]; }
            b[r] = K->S[r] * (wd[r] - w[r]) + s;
        }
        double gamma = pull ? TQA_REG : 0.0, sm = sqrt(gamma + mu);
        for (int i = 0; i < 8; i++) { A[14 * i + 6 + i] = sm; b[6 + i] = (gamma * ref[i] + mu * y[i]) / sm; }
        double yt[8], step[8], moved = 0.0;
        memcpy(yt, y, sizeof yt);
        tqa_bvls(A, b, lo, hi, yt, 40);
        for (int i = 0; i < 8; i++) { step[i] = yt[i] - y[i]; if (fabs(step[i]) > moved) moved = fabs(step[i]); }
        double wt[6], Jt[2];
        if (moved <= 1e-10) {
            tqa_wrench(yt, K, wt, sat, cat);
            tqa_cost(yt, wt, wd, ref, K, Jt);
            if (Jt[0] < J[0]) memcpy(y, yt, sizeof yt);
            return k;
        }
        double t = 1.0; int ok = 0;
        double yfull[8];
        memcpy(yfull, yt, sizeof yt);
        for (int s = 0; s < 3; s++) {
            t = s == 0 ? 1.0 : (s == 1 ? 0.5 : 0.25);
            if (t < 1.0) for (int i = 0; i < 8; i++) yt[i] = y[i] + t * step[i];
            tqa_wrench(yt, K, wt, sat, cat);
            tqa_cost(yt, wt, wd, ref, K, Jt);
            if (Jt[0] < J[0] || (Jt[0] <= tqa_fmax(J[0], TQA_FLOOR) && Jt[1] < J[1])) { ok = 1; break; }
        }
        if (!ok) {
            mu *= 10.0; pull = 0;
            if (mu > TQA_MUMAX) return k;
            continue;
        }
        if (t < 1.0) mu *= 10.0;
        else {
            double s2 = 0.0;
            for (int r = 0; r < 6; r++) {
                double s = 0.0;
                for (int j = 0; j < 8; j++) s += A[14 * j + r] * yfull[j];
                s -= b[r]; s2 += s * s;
            }
            J_pred = s2;
            double d2 = 0.0;
            for (int i = 0; i < 8; i++) { double d = sm * yfull[i] - b[6 + i]; d2 += d * d; }
            J_damp = d2;
        }
        double Jp0 = J[0];
        memcpy(y, yt, sizeof yt); memcpy(w, wt, sizeof wt); J[0] = Jt[0]; J[1] = Jt[1];
        memcpy(sa, sat, sizeof sat); memcpy(ca, cat, sizeof cat);
        pull = 0;
        if (t == 1.0) mu = tqa_fmax(0.1 * mu, TQA_MUMIN);
        if (J[0] <= TQA_FLOOR) return k;
        if (mu <= TQA_MU0 && Jp0 - J[0] <= 1e-9 * Jp0) return k;
        if (t == 1.0 && J[0] > 1e6 * TQA_FLOOR && fabs(J[0] - J_pred) <= 1e-7 * J[0] && J_damp <= 1e-3 * J[0]) return k;
        tqa_wrench_jac(y, sa, ca, K, w, B);
    }
    *conv = 0;
    return max_iterations;
}

/* one allocation: prm (11), u_now (8), wd (6) -> u (8), w (6); returns iterations */
static int tqa_wls_one(const double *p, const double *un, const double *wd, double dt, int max_iterations,
                       double *u, double *w, int *conv, double *box) {
    const double kp = p[0], bb = p[1], l = p[2], mass = p[3], g = p[4], wmax = p[5], A = p[6];
    const double tau_up = p[7], tau_down = p[8], ts = p[9], rmax = p[10];
    const double c = bb / kp, f = mass * g, mm = mass * g * l;
    tqa_consts K;
    const double V[6][8] = {
        {1, 0, -1, 0, 0, 0, 0, 0}, {0, 1, 0, -1, 0, 0, 0, 0}, {0, 0, 0, 0, 1, 1, 1, 1},
        {-c, 0, c, 0, 0, l, 0, -l}, {0, c, 0, -c, -l, 0, l, 0}, {0, 0, 0, 0, -c, c, -c, c}};
    K.Tm = kp * (wmax * wmax); K.wmax = wmax;
    for (int r = 0; r < 6; r++) for (int j = 0; j < 4; j++) { K.VX[r][j] = K.Tm * V[r][j]; K.VZ[r][j] = K.Tm * V[r][4 + j]; }
    K.S[0] = 1.0 / f; K.S[1] = 1.0 / f; K.S[2] = 10.0 / f; K.S[3] = 100.0 / mm; K.S[4] = 100.0 / mm; K.S[5] = 10.0 / mm;
    /* reach box */
    double lo[8], hi[8], y[8], ref[8];
    const double kd = exp(-dt / tau_down), ku = exp(-dt / tau_up), es = exp(-dt / ts);
    for (int i = 0; i < 4; i++) {
        double w0 = tqa_fmin(fabs(un[i]), wmax), q;
        q = w0 * kd / wmax; lo[i] = q * q;
        q = (wmax - (wmax - w0) * ku) / wmax; hi[i] = tqa_fmin(q * q, 1.0);
        const double a0 = un[4 + i];  /* the actual tilt, past alpha_max too (reach_box) */
        lo[4 + i] = tqa_fmin(tqa_fmax(-A, tqa_servo_response(a0, -A, dt, ts, rmax, es)), A);
        hi[4 + i] = tqa_fmax(tqa_fmin(A, tqa_servo_response(a0, A, dt, ts, rmax, es)), -A);
    }
    /* start: y_of(u_now) clipped */
    for (int i = 0; i < 4; i++) { double q = un[i] / wmax; y[i] = q * q; y[4 + i] = un[4 + i]; }
    for (int i = 0; i < 8; i++) y[i] = tqa_fmin(tqa_fmax(y[i], lo[i]), hi[i]);
    /* reference: least-norm virtual inputs (tiltquad._virtual.least_norm), clipped */
    {
        const double fx = wd[0], fy = wd[1], fz = wd[2], mx = wd[3], my = wd[4], mz = wd[5];
        const double X[4] = {0.5 * fx, 0.5 * fy, -0.5 * fx, -0.5 * fy};
        const double h24 = 0.5 * (mx + c * fx) / l, h31 = 0.5 * (my - c * fy) / l, q = 0.25 * fz;
        const double e = c > 0.0 ? -0.25 * mz / c : 0.0;
        const double Z[4] = {q + e - h31, q - e + h24, q + e + h31, q - e - h24};
        for (int i = 0; i < 4; i++) {
            ref[i] = tqa_fmin(tqa_fmax(hypot(X[i], Z[i]) / K.Tm, lo[i]), hi[i]);
            ref[4 + i] = tqa_fmin(tqa_fmax(atan2(X[i], Z[i]), lo[4 + i]), hi[4 + i]);
        }
    }
    if (box) { memcpy(box, lo, 8 * sizeof(double)); memcpy(box + 8, hi, 8 * sizeof(double)); }
    int its = tqa_sqp(wd, y, lo, hi, ref, &K, max_iterations, conv);
    static const double sg[4] = {1.0, -1.0, 1.0, -1.0};
    for (int i = 0; i < 4; i++) { u[i] = sg[i] * wmax * sqrt(tqa_fmin(tqa_fmax(y[i], 0.0), 1.0)); u[4 + i] = y[4 + i]; }
    double sa[4], ca[4];
    tqa_wrench(y, &K, w, sa, ca);
    return its;
}

void tqa_wls_batch(long n, const double *prm, long pi, const double *u_now, const double *w_des, double dt,
                   int max_iterations, double *u_out, double *w_out, int *iterations, int *converged, double *ns,
                   double *box_out) {
    for (long v = 0; v < n; v++) {
        struct timespec t0, t1;
        if (ns) clock_gettime(CLOCK_MONOTONIC, &t0);
        iterations[v] = tqa_wls_one(prm + v * pi, u_now + 8 * v, w_des + 6 * v, dt, max_iterations,
                                    u_out + 8 * v, w_out + 6 * v, converged + v, box_out ? box_out + 16 * v : NULL);
        if (ns) {
            clock_gettime(CLOCK_MONOTONIC, &t1);
            ns[v] = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
        }
    }
}

/* twins of allocators.servo_command / rotor_command and AllocationController._incremental's loop */
/* es = exp(-dt / ts), eu / ed = exp(-dt / tau_up / tau_down), computed once by the caller */
static double tqa_servo_command(double a, double target, double dt, double ts, double rmax, double amax, double es) {
    double d = target - a, c;
    if (d == 0.0) return a;
    double s = d > 0.0 ? 1.0 : -1.0, band = rmax * ts, k = 1.0 - es;
    if (fabs(d) <= band * k) c = a + d / k;
    else {  /* rate limited for dt + ts w, then first order: e^w - 1 - w = rho, by Newton */
        double rho = (rmax * dt - fabs(d)) / band, lo = -dt / ts, w = 0.0;
        if (rho > 0.0) {
            double p = sqrt(2.0 * rho);
            if (p < 2.0) w = -p * (1.0 + p * (1.0 / 6.0 + p * (1.0 / 36.0 + p * (1.0 / 270.0 + p / 4320.0))));
            else w = -1.0 - rho + exp(-1.0 - rho);
            w = tqa_fmax(w, lo);
            for (int it = 0; it < 8; it++) {
                double em = expm1(w), step = (em - w - rho) / em;
                w = tqa_fmax(w - step, lo);
                if (fabs(step) <= 1e-15 * (1.0 - w)) break;
            }
        }
        c = a + s * (band + rmax * dt + band * w);
    }
    return tqa_fmax(-amax, tqa_fmin(c, amax));
}

static double tqa_rotor_command(double w_now, double w_target, double eu, double ed, double wmax) {
    double c = w_now + (w_target - w_now) / (1.0 - (w_target > w_now ? eu : ed));
    return tqa_fmax(0.0, tqa_fmin(c, wmax));
}

/* commands (8) reaching target (8) from u_now in dt, and the actual inputs they give (est, 8) */
void tqa_commands(const double *p, const double *un, const double *target, double dt, double *cmd, double *est) {
    static const double sg[4] = {1.0, -1.0, 1.0, -1.0};
    const double wmax = p[5], A = p[6], up = p[7], down = p[8], ts = p[9], r = p[10];
    const double eu = exp(-dt / up), ed = exp(-dt / down), es = exp(-dt / ts);
    for (int i = 0; i < 4; i++) {
        double w0 = tqa_fmin(fabs(un[i]), wmax);
        double c = tqa_rotor_command(w0, fabs(target[i]), eu, ed, wmax);
        cmd[i] = sg[i] * c;
        est[i] = sg[i] * (c + (w0 - c) * (c > w0 ? eu : ed));
        double a0 = tqa_fmin(tqa_fmax(un[4 + i], -A), A);
        cmd[4 + i] = tqa_servo_command(a0, target[4 + i], dt, ts, r, A, es);
        est[4 + i] = tqa_servo_response(a0, cmd[4 + i], dt, ts, r, es);
    }
}

/* one control step of the allocator for n vehicles: wls, then the commands; what a compiled
   closed loop of the allocation controller calls after its position and attitude laws */
void tqa_step_batch(long n, const double *prm, long pi, const double *u_now, const double *w_des, double dt,
                    int max_iterations, double *cmd_out, double *est_out, double *w_out, int *iterations,
                    int *converged) {
    for (long v = 0; v < n; v++) {
        double u[8];
        iterations[v] = tqa_wls_one(prm + v * pi, u_now + 8 * v, w_des + 6 * v, dt, max_iterations, u,
                                    w_out + 6 * v, converged + v, NULL);
        tqa_commands(prm + v * pi, u_now + 8 * v, u, dt, cmd_out + 8 * v, est_out + 8 * v);
    }
}

int tqa_prm_size(void) { return 11; }
"""


def source() -> str:
    """The C appended to the model kernel (its ``extra``); the cache key is hashed from it."""
    return _C


def _variants() -> list:
    return [dataclasses.replace(v, extra=_C) for v in build_variants(None, None)]


def _bind(lib) -> None:
    dp, L, I, D = ctypes.c_void_p, ctypes.c_long, ctypes.c_int, ctypes.c_double
    lib.tqa_wls_batch.argtypes = [L, dp, L, dp, dp, D, I, dp, dp, dp, dp, dp, dp]
    lib.tqa_wls_batch.restype = None
    lib.tqa_step_batch.argtypes = [L, dp, L, dp, dp, D, I, dp, dp, dp, dp, dp]
    lib.tqa_step_batch.restype = None
    lib.tqa_commands.argtypes = [dp, dp, dp, D, dp, dp]
    lib.tqa_commands.restype = None
    lib.tqa_prm_size.argtypes = []
    lib.tqa_prm_size.restype = I
    if lib.tqa_prm_size() != len(PRM):
        raise OSError("allocator kernel ABI mismatch (prm layout)")


def load_alloc_kernel(*, backend: str | None = None, reload: bool = False) -> Kernel:
    """The model kernel with this allocator appended: from the cache (SHA-256 verified), compiled
    now (first use, ~8 s), or the numpy backend (no allocator: :func:`wls_batch` then raises).

    ``backend`` as :func:`~tiltquad.compiled.loader.load_kernel` (``"c"`` explicitly raises
    instead of falling back, with a :class:`RuntimeWarning` otherwise).
    """
    return load_extra("alloc", _variants, backend=backend, reload=reload, bind=_bind, what="the C allocator",
                      origin="tiltquad.compiled.c_alloc")


def pack_params(params, actuators) -> np.ndarray:
    """One ``prm`` row (11,) (:data:`PRM`) of a :class:`~tiltquad.params.VehicleParams` and a
    realistic :class:`~tiltquad.actuators.Actuators` (whose ``omega_max`` and ``alpha_max`` are the
    limits planned within: :func:`~tiltquad.control.allocators.planning_params`)."""
    v = [params.kp, params.b, params.l, params.m, params.g, actuators.omega_max, actuators.alpha_max,
         actuators.tau_up, actuators.tau_down, actuators.tau_servo, actuators.tilt_rate_max]
    return np.array(v, dtype=float)


def wls_batch(w_des, u_now, prm, dt: float, *, max_iterations: int = 8, timed: bool = False,
              kernel: Kernel | None = None):
    """``wls`` allocations of N demands in C (weighted priority).

    Parameters
    ----------
    w_des : array (N, 6)
        Requested ``(F, M)``, N and N m (:func:`~tiltquad.control.allocation.allocate`'s force, moment).
    u_now : array (N, 8)
        Actual inputs, rad/s and rad.
    prm : array (11,) or (N, 11)
        :func:`pack_params` rows.
    dt : float
        Reach time, s (> 0).
    max_iterations : int
        Linearisations bound (as ``allocate``).
    timed : bool
        Also return each allocation's time in C, ns (N,).

    Returns
    -------
    u (N, 8), wrench (N, 6), iterations (N,) int32, converged (N,) bool[, ns (N,)]
    """
    k, w_des, u_now, prm, dt, max_iterations = _checked(w_des, u_now, prm, dt, max_iterations, kernel)
    n = w_des.shape[0]
    u = np.empty((n, 8))
    w = np.empty((n, 6))
    its = np.empty(n, dtype=np.int32)
    conv = np.empty(n, dtype=np.int32)
    ns = np.empty(n) if timed else None
    ptr = lambda a: a.ctypes.data if a is not None else None
    k.lib.tqa_wls_batch(n, ptr(prm), 0 if prm.ndim == 1 else len(PRM), ptr(u_now), ptr(w_des), float(dt),
                        max_iterations, ptr(u), ptr(w), ptr(its), ptr(conv), ptr(ns), None)
    out = (u, w, its, conv.astype(bool))
    return out + (ns,) if timed else out


#: PRM entries that must be > 0 (``b`` may be 0: no rotor drag, no yaw authority).
_POSITIVE = ("kp", "l", "m", "g", "omega_max", "alpha_max", "tau_up", "tau_down", "tau_servo", "tilt_rate_max")


def _checked(w_des, u_now, prm, dt, max_iterations, kernel):
    """The arguments of :func:`wls_batch` and :func:`step_batch` as the C reads them, or a one-line
    InputError (ctypes would wrap an int past 2**31 and take any number for ``dt``)."""
    from .._check import integer, positive

    k = kernel if kernel is not None else load_alloc_kernel()
    if k.backend is not Backend.C:
        raise RuntimeError(f"the C allocator is not available ({k.reason})")
    w_des, u_now, prm = (np.ascontiguousarray(a, dtype=np.float64) for a in (w_des, u_now, prm))
    if w_des.ndim != 2 or w_des.shape[1] != 6 or u_now.shape != (w_des.shape[0], 8):
        raise InputError(f"w_des must be (N, 6) and u_now (N, 8), got {w_des.shape} and {u_now.shape}")
    n = w_des.shape[0]
    if prm.shape not in ((len(PRM),), (n, len(PRM))):
        raise InputError(f"prm must be ({len(PRM)},) or ({n}, {len(PRM)}), got {prm.shape}")
    if not (np.isfinite(w_des).all() and np.isfinite(u_now).all() and np.isfinite(prm).all()):
        raise InputError("w_des, u_now and prm must be finite")
    rows = prm.reshape(-1, len(PRM))
    for j, name in enumerate(PRM):
        bad = rows[:, j] <= 0.0 if name in _POSITIVE else rows[:, j] < 0.0
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"prm[{i}] {name} = {float(rows[i, j])!r}: must be {'> 0' if name in _POSITIVE else '>= 0'}")
    _check_spins(u_now, prm)
    dt = positive(dt, "dt")
    max_iterations = integer(max_iterations, "max_iterations", minimum=1, maximum=10_000)
    return k, w_des, u_now, prm, dt, max_iterations


def _check_spins(u_now: np.ndarray, prm: np.ndarray) -> None:
    """The Python ``allocate``'s refusal of actual speeds of the wrong spin sign, per vehicle."""
    wmax = np.reshape(prm[..., PRM.index("omega_max")], (-1, 1))
    spin_signs(u_now[:, :4], "u_now", tol=1e-9 * wmax, what="an actual speed of the other sign cannot be")


_buffers = threading.local()


def wls_one(w_des, u_now, prm: np.ndarray, dt: float, max_iterations: int, kernel: Kernel):
    """One allocation, arguments already checked (:func:`tiltquad.control.allocation.allocate`
    with ``backend="c"``; ``w_des`` 6 and ``u_now`` 8 floats): ``(u, iterations, converged, lo,
    hi, wrench)``: the inputs (8,), the reach box in ``y = (τ, α)`` (8,), (8,) and the allocated
    wrench (6,). Per-thread buffers: no array is allocated for the call."""
    b = getattr(_buffers, "b", None)
    if b is None:
        out, ic = np.empty(8 + 6 + 16), (ctypes.c_int * 2)()
        b = _buffers.b = (out, ic, out.ctypes.data, ctypes.addressof(ic), (ctypes.c_double * 8)(),
                          (ctypes.c_double * 6)())
    out, ic, base, icp, un, wd = b
    un[:] = u_now
    wd[:] = w_des
    kernel.lib.tqa_wls_batch(1, prm.ctypes.data, 0, ctypes.addressof(un), ctypes.addressof(wd), dt, max_iterations,
                             base, base + 64, icp, icp + 4, None, base + 112)
    out = out.copy()
    return out[:8], ic[0], bool(ic[1]), out[14:22], out[22:30], out[8:14]


def step_batch(w_des, u_now, prm, dt: float, *, max_iterations: int = 8, kernel: Kernel | None = None):
    """One allocator step of the allocation controller for N vehicles in C: ``(cmd (N, 8), est
    (N, 8), wrench (N, 6), iterations (N,), converged (N,))`` (``tqa_step_batch``; arguments as
    :func:`wls_batch`)."""
    k, w_des, u_now, prm, dt, max_iterations = _checked(w_des, u_now, prm, dt, max_iterations, kernel)
    n = w_des.shape[0]
    cmd, est, w = np.empty((n, 8)), np.empty((n, 8)), np.empty((n, 6))
    its, conv = np.empty(n, dtype=np.int32), np.empty(n, dtype=np.int32)
    k.lib.tqa_step_batch(n, prm.ctypes.data, 0 if prm.ndim == 1 else len(PRM), u_now.ctypes.data, w_des.ctypes.data,
                         float(dt), max_iterations, cmd.ctypes.data, est.ctypes.data, w.ctypes.data, its.ctypes.data,
                         conv.ctypes.data)
    return cmd, est, w, its, conv.astype(bool)

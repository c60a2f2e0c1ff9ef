"""The C of :func:`tiltquad.simulate_batch`: the closed loop, appended to the model kernel of
:mod:`tiltquad.compiled` (its ``tq_rhs_pre`` / ``tq_rhs_core``, ``tq_load`` / ``tq_store`` of
blocks, ``tq_team``).

The step logic is that of :mod:`tiltquad.sim.simulate`; :mod:`tiltquad.sim.batch.numpy_backend`
holds the numpy twin. The source is a pure function of this file (no SymPy), so a cached start
computes the cache key without deriving anything.

Layout: each thread takes blocks of ``TQ_BLOCK`` vehicles and keeps, for the whole run, every
per-vehicle quantity of the block in small arrays ``A[row * TQ_BLOCK + j]`` (lane ``j``). Each
phase of a step is its own loop over the lanes, written so gcc vectorises it across vehicles:

* the controller update: loops ``for row { for lane }`` (matrix-vector products per lane with
  the lane loop innermost), then one lane loop for the finite check and the saturation; with an
  :class:`~tiltquad.control.allocation.AllocationController` (``tqb_args.alloc``, gain rows
  :data:`tiltquad.compiled.c_alloc_ctrl.CTRL`) the law is ``tqc_step`` called lane by lane
  (scalar: its ``wls`` iterates), the controller state ``z`` its ``u_prev`` and integrators;
* the sample: one lane loop for the reduced metrics, one per active hold window;
* the RK4 step of the 20-state (realistic) or 12-state (ideal) system: one lane loop per stage
  with the model inlined, every copy written out statement by statement (as
  :mod:`tiltquad.compiled.c_source` does), the stage states and the running RK4 sum passed
  through block arrays.

Outputs are vehicle-major ``(n, k)`` arrays, so each block writes one contiguous chunk.

Lanes whose vehicle has stopped (diverged, singular, ground, or a padded lane past the last
vehicle) keep computing on their frozen state and are masked out by selects, so the vector code
has no per-lane branches; a block leaves the time loop when none of its lanes runs.
"""

from __future__ import annotations

from ..events import COS_THETA_MIN, DIVERGENCE_BOUND
from .c_bodies import NACT, NY, NY_FULL, pre_loop, rates, rates_full, sample, step_loops, update

__all__ = ["source", "NY", "NY_FULL", "MAXZ", "MAXH", "NACT", "NMET", "MET", "FULL_MARKER"]

MAXZ = 12      # largest number of controller integrators
MAXH = 8       # largest number of hold windows
#: Reciprocal time constants: a multiplication instead of 32 divisions per step (+15 %; a division
#: costs ~16 cycles per AVX-512 vector here); 1 ulp from ``tq.simulate``'s ``(c - a) / tau``.
ACT = ("omega_max", "alpha_max", "1/tau_up", "1/tau_down", "1/tau_servo", "tilt_rate_max", "saturate",
       "servo_kp", "servo_2zw", "JM_t")  # the last three: second-order servo omega_n/(2 zeta), 2 zeta omega_n; JM_t
#: Marker the C generator replaces by the "full" fidelity's model (tiltquad.compiled.c_source).
FULL_MARKER = "/*@TQ_FULL_RHS@*/"

#: Columns of the metrics output ``(n, NMET + 2 * n_holds)``, vehicle-major like every output.
MET: dict[str, int] = {}
_row = 0
for _name, _rows in (("status", 1), ("event_step", 1), ("last_step", 1), ("max_pos_err", 1),
                     ("last_outside", 1), ("max_abs_phi", 1), ("max_abs_theta", 1), ("max_abs_alpha", 4),
                     ("effort", 1), ("effort_c", 1), ("overshoot", 1), ("sat_steps", 8), ("sq_pos_err", 1),
                     ("n_sq", 1), ("neg_min_ze", 1), ("snapshot", 12), ("hold", 0)):
    MET[_name] = _row
    _row += _rows
#: Columns before the hold windows' (``n_holds`` of position error, then ``n_holds`` of attitude
#: error, rad, from ``MET["hold"]``).
NMET = _row

_TEMPLATE = r"""
__FULL_MARKER__
/* ======================= tiltquad.sim.batch: the closed loop (see sim/batch/c_loop.py) ======== */
#define TQB_NY 24
#define TQB_MAXZ __MAXZ__
#define TQB_MAXH __MAXH__
#define TQB_NACT __NACT__
#define TQB_NMET __NMET__
#define TQB_NG (8 * (12 + TQB_MAXZ) + 16 + TQB_MAXZ)  /* a law row: K, feedforward mask, offset, integrator on */
#define TQB_BOUND __BOUND__
#define TQB_COS_MIN __COS_MIN__
#define TQB_TWO_PI 6.283185307179586
#define TQB_PI 3.141592653589793
#define TQB_BIG 1.7976931348623157e308
enum { A_WMAX, A_AMAX, A_TUP, A_TDOWN, A_TSERVO, A_RMAX, A_SAT, A_SKP, A_S2ZW, A_JMT };  /* A_T*: reciprocals */

typedef struct {
    long n, n_steps, m, rec_every, n_rec;
    double dt, cdt, band;
    int realistic, ground, nz, n_holds, os_mode, nthreads;
    const long *int_idx;
    const double *x0; long x0k, x0i;  /* (N|1, 20): x0 and the initial actuator values */
    const double *prm; long pk, pi;
    const double *act; long ak, ai;
    const double *gain; long gk, gi;
    const double *wc; long wck, wci;
    const double *ref; long rs, rk, ri;
    const double *wt; long wts;
    const long *hold_k0, *hold_k1;
    const double *hold_sp;
    const double *os;
    double *y_out, *z_out, *u_out, *met;
    double *rec_x, *rec_uc, *rec_u, *rec_z;
    int nlaw;                               /* law row length: 8 (12 + nz) + 16 + nz */
    const double *gt; long gt_n;            /* (gt_n, nlaw) shared law per controller update, or NULL */
    const double *gain2; long g2k, g2i;     /* (N|1, nlaw) law after the switch, or NULL */
    const double *ksw; long kswi;           /* (N|1,) switch step (double) */
    const double *fs; long fsk, fsi;        /* (N|1, 8) fault step per actuator (+inf: none), or NULL */
    const double *reft; long rt_n;          /* (n_tables, rt_n, 20) reference tables, or NULL */
    const double *rsel; long rsk, rsi;      /* (N|1, 2) table and row offset per vehicle */
    const double *snap; long snapi;         /* (N|1,) sample whose state is kept (-1: none), or NULL */
    int alloc;                              /* 1: gain rows are AllocationController rows (c_alloc_ctrl.CTRL) */
    const double *jt;                       /* (n_steps + 1, 10) join: s, s' R^T per sample, or NULL */
    const double *jd; long jdk, jdi;        /* (N|1, 3) join offset per vehicle (reference/join.py) */
} tqb_args;

long tqb_args_size(void) { return (long)sizeof(tqb_args); }
int tqb_max_z(void) { return TQB_MAXZ; }
int tqb_max_holds(void) { return TQB_MAXH; }
int tqb_n_met(void) { return TQB_NMET; }

/* max that keeps a NaN once seen (numpy's max over the samples propagates NaN); written as two
   plain selects: gcc 12 does not vectorise an OR of the two comparisons' masks here */
static inline __attribute__((always_inline)) double tqb_max(double m, double v)
{
    const double t = (m >= v) ? m : v;
    return (m != m) ? m : t;
}

/* numpy's a % b for b > 0 (np.remainder): the exact fmod, then + b when negative (rounded).
   trunc(a / b) may be one off; fma(-q, b, a) is exact once q is right (fmod's result is
   representable). Selects only, so the hold-window loop vectorises. */
static inline __attribute__((always_inline)) double tqb_pymod(double a, double b)
{
    double q = trunc(a / b);
    double r = __builtin_fma(-q, b, a);
    const double pos = a >= 0.0 ? 1.0 : 0.0;
    const double up = pos != 0.0 ? (r >= b ? 1.0 : 0.0) : (r > 0.0 ? 1.0 : 0.0);
    const double dn = pos != 0.0 ? (r < 0.0 ? 1.0 : 0.0) : (r <= -b ? 1.0 : 0.0);
    q = (q + up) - dn;
    r = __builtin_fma(-q, b, a);
    const double rb = r + b;
    r = r < 0.0 ? rb : r;
    return r == 0.0 ? 0.0 : r;
}

/* One shared row into every lane: dst[k * B + j] = src[k] (a vector store per row; tq_load's
   per-lane index select keeps its loop scalar: 139 rows per update cost ~20 % of a pose flight) */
static inline __attribute__((always_inline))
void tqb_bcast(double *restrict dst, const double *restrict src, int rows)
{
    for (int k = 0; k < rows; k++) {
        const double v = src[k];
        #pragma GCC ivdep
        for (int j = 0; j < TQ_BLOCK; j++) dst[k * TQ_BLOCK + j] = v;
    }
}

/* Right-hand side of the 20-state system (realistic actuators): body + actuator rates. */
static inline __attribute__((always_inline))
void tqb_f_real(const double *restrict y, const double *restrict c, const double *restrict prm,
                const double *restrict act, const double *restrict w, double *restrict yd)
{
    double cp[TQ_NC];
    tq_rhs_pre(y + 12, prm, cp);
    tq_rhs_core(y, cp, prm, w, yd);
    const double iup = act[A_TUP], idown = act[A_TDOWN], its = act[A_TSERVO], rmax = act[A_RMAX];
__RATES__
}

#if TQ_NP != 12
#error "tqb_f_full copies 12 model parameters (tiltquad.state.MODEL_PARAM_NAMES)"
#endif
/* Right-hand side of the 24-state system (fidelity "full"): body + rotor rates + second-order
   servo (alpha_dot = y[20..23]); the model takes the rates (tq_rhs_full). */
static inline __attribute__((always_inline))
void tqb_f_full(const double *restrict y, const double *restrict c, const double *restrict prm,
                const double *restrict act, const double *restrict w, double *restrict yd)
{
    double r[12], pf[TQ_NPF];  /* copies written out: gcc does not unroll these loops before vectorising */
__PF_COPY__
    pf[TQ_NP] = act[A_JMT];
    const double iup = act[A_TUP], idown = act[A_TDOWN], rmax = act[A_RMAX];
    const double skp = act[A_SKP], s2zw = act[A_S2ZW];
__RATES_FULL__
    tq_rhs_full(y, y + 12, r, r + 8, pf, w, yd);
__YD_COPY__
}

/* The allocation controller's update (tiltquad.compiled.c_alloc_ctrl): tqc_step per running lane
   (scalar, its wls is an iterative solver), the command into UN, the next state into ZN and
   whether it is finite into OKZ; stopped lanes keep their command and state, padded lanes
   (j >= nb) copy the last vehicle's. */
static void __attribute__((noinline))
tqb_alloc_update(const tqb_args *restrict A, long k, int nb, const double *restrict Y, const double *restrict REF,
                 const double *restrict G, const double *restrict Z, const double *restrict UC, double *restrict UN,
                 double *restrict ZN, double *restrict OKZ, const double *restrict RUN)
{
    enum { B = TQ_BLOCK };
    const int nz = A->nz;
    (void)k;
    for (int j = 0; j < B; j++) {
        if (j >= nb) {
            for (int r = 0; r < 8; r++) UN[r * B + j] = UN[r * B + nb - 1];
            for (int m = 0; m < nz; m++) ZN[m * B + j] = ZN[m * B + nb - 1];
            OKZ[j] = OKZ[nb - 1];
            continue;
        }
        if (RUN[j] == 0.0) {
            for (int r = 0; r < 8; r++) UN[r * B + j] = UC[r * B + j];
            for (int m = 0; m < nz; m++) ZN[m * B + j] = Z[m * B + j];
            OKZ[j] = 1.0;
            continue;
        }
        double cr[TQC_N], x[12], rx[12], z[TQB_MAXZ], u[8], zn[TQB_MAXZ];
        for (int c = 0; c < TQC_N; c++) cr[c] = G[c * B + j];
        for (int c = 0; c < 12; c++) { x[c] = Y[c * B + j]; rx[c] = REF[c * B + j]; }
        for (int m = 0; m < nz; m++) z[m] = Z[m * B + j];
        int sat;
        tqc_step(cr, x, z, rx, A->cdt, u, zn, &sat);
        double ok = 1.0;
        for (int r = 0; r < 8; r++) UN[r * B + j] = u[r];
        for (int m = 0; m < nz; m++) { ZN[m * B + j] = zn[m]; ok = fabs(zn[m]) <= TQB_BIG ? ok : 0.0; }
        OKZ[j] = ok;
    }
}

static void tqb_block(const tqb_args *restrict A, long i0, int nb)
{
    enum { B = TQ_BLOCK };
    const int nz = A->nz, ncol = 12 + A->nz;
    /* flags as 64-bit integers: mixed with the lanes' 64-bit masks they keep the loops vectorisable */
    const long real = A->realistic != 0, ground = A->ground != 0, full = A->realistic == 2;
    const int ny_io = full ? 24 : 20;  /* columns of x0 and y_out */
    const long os_on = A->os_mode != 0, os_ref = A->os_mode == 2;
    const long M = A->m, n_steps = A->n_steps;
    const double dt = A->dt, hh = 0.5 * dt, h = dt, h6 = dt / 6.0, cdt = A->cdt, band = A->band;
    double Y[TQB_NY * B] TQ_ALIGN, C[8 * B] TQ_ALIGN, UC[8 * B] TQ_ALIGN, UN[8 * B] TQ_ALIGN;
    double CL[8 * B] TQ_ALIGN, CP[TQ_NC * B] TQ_ALIGN, PRM[TQ_NP * B] TQ_ALIGN, ACT[TQB_NACT * B] TQ_ALIGN;
    double G[TQB_NG * B] TQ_ALIGN, G2[TQB_NG * B] TQ_ALIGN, KSW[B] TQ_ALIGN, FS[8 * B] TQ_ALIGN, FV[4 * B] TQ_ALIGN;
    double SNAPK[B] TQ_ALIGN, SN[12 * B] TQ_ALIGN, MZN[B] TQ_ALIGN;
    double RSEL[2 * B] TQ_ALIGN, SQ[B] TQ_ALIGN, NSQ[B] TQ_ALIGN, WC[3 * B] TQ_ALIGN, REF[20 * B] TQ_ALIGN, E[12 * B] TQ_ALIGN;
    double Z[TQB_MAXZ * B] TQ_ALIGN, ZH[TQB_MAXZ * B] TQ_ALIGN, ZN[TQB_MAXZ * B] TQ_ALIGN;
    double OKZ[B] TQ_ALIGN, COMMIT[B] TQ_ALIGN, SUM[B] TQ_ALIGN;
    double YT[TQB_NY * B] TQ_ALIGN, ACC[TQB_NY * B] TQ_ALIGN;  /* RK4 stage state, running sum */
    double RUN[B] TQ_ALIGN, FIN[B] TQ_ALIGN, ST[B] TQ_ALIGN, EV[B] TQ_ALIGN, KL[B] TQ_ALIGN;
    double MPE[B] TQ_ALIGN, LOUT[B] TQ_ALIGN, MPHI[B] TQ_ALIGN, MTH[B] TQ_ALIGN, MAL[4 * B] TQ_ALIGN;
    double EFF[B] TQ_ALIGN, EFFC[B] TQ_ALIGN, OS[B] TQ_ALIGN, TPREV[4 * B] TQ_ALIGN, SAT[8 * B] TQ_ALIGN;
    double HP[TQB_MAXH * B] TQ_ALIGN, HA[TQB_MAXH * B] TQ_ALIGN, JD[3 * B] TQ_ALIGN;
    static const double zero9[9] = {0.0};

    for (int k = 0; k < TQB_NY * B; k++) Y[k] = 0.0;
    tq_load(Y, A->x0, ny_io, A->x0k, A->x0i, i0, nb);  /* x0 and the initial actuator values */
    tq_load(PRM, A->prm, TQ_NP, A->pk, A->pi, i0, nb);
    tq_load(ACT, A->act, TQB_NACT, A->ak, A->ai, i0, nb);
    const int nlaw = A->nlaw;
    tq_load(G, A->gain, nlaw, A->gk, A->gi, i0, nb);
    if (A->gain2) { tq_load(G2, A->gain2, nlaw, A->g2k, A->g2i, i0, nb); tq_load(KSW, A->ksw, 1, 1, A->kswi, i0, nb); }
    if (A->fs) tq_load(FS, A->fs, 8, A->fsk, A->fsi, i0, nb);
    else for (int k = 0; k < 8 * B; k++) FS[k] = INFINITY;
    if (A->reft) tq_load(RSEL, A->rsel, 2, A->rsk, A->rsi, i0, nb);
    if (A->jt) tq_load(JD, A->jd, 3, A->jdk, A->jdi, i0, nb);
    if (A->snap) tq_load(SNAPK, A->snap, 1, 1, A->snapi, i0, nb);
    else for (int j = 0; j < B; j++) SNAPK[j] = -1.0;
    for (int k = 0; k < 12 * B; k++) SN[k] = NAN;
    tq_load(WC, A->wc, 3, A->wck, A->wci, i0, nb);
    tq_load(REF, A->ref, 20, A->rk, A->ri, i0, nb);
    for (int k = 0; k < TQB_MAXZ * B; k++) { Z[k] = 0.0; ZH[k] = 0.0; ZN[k] = 0.0; }
    if (A->alloc)  /* the allocation controller starts from its initial_state(): u_prev, integrators 0 */
        for (int k = 0; k < 8 * B; k++) Z[k] = G[TQC_Z0 * B + k];
    for (int k = 0; k < 8 * B; k++) { C[k] = 0.0; UC[k] = 0.0; CL[k] = 0.0; SAT[k] = 0.0; }
    for (int k = 0; k < TQ_NC * B; k++) CP[k] = 0.0;
    for (int k = 0; k < 4 * B; k++) { MAL[k] = 0.0; TPREV[k] = 0.0; FV[k] = 0.0; }
    for (int k = 0; k < TQB_MAXH * B; k++) { HP[k] = -INFINITY; HA[k] = -INFINITY; }
    for (int j = 0; j < B; j++) {
        RUN[j] = 1.0; FIN[j] = 0.0; ST[j] = 0.0; EV[j] = -1.0; KL[j] = 0.0; COMMIT[j] = 0.0;
        MPE[j] = 0.0; LOUT[j] = -1.0; MPHI[j] = 0.0; MTH[j] = 0.0; EFF[j] = 0.0; EFFC[j] = 0.0;
        OS[j] = -INFINITY; SQ[j] = 0.0; NSQ[j] = 0.0; MZN[j] = -INFINITY;
    }
    /* invariants in locals: gcc does not vectorise a lane loop that reads them through a pointer */
    const double os0 = A->os[0], os1 = A->os[1], os2 = A->os[2], os3 = A->os[3], os4 = A->os[4], os5 = A->os[5];

    for (long k = 0;; k++) {
        const int last = (k == n_steps);
        if (A->reft) {  /* per-vehicle reference: table RSEL[j], row k + RSEL[B + j] (clamped) */
            for (int j = 0; j < B; j++) {
                long row = k + (long)RSEL[B + j];
                row = row < 0 ? 0 : (row >= A->rt_n ? A->rt_n - 1 : row);
                const double *src = A->reft + ((long)RSEL[j] * A->rt_n + row) * 20;
                for (int c = 0; c < 20; c++) REF[c * B + j] = src[c];
            }
        } else if (A->rs != 0) {
            if (A->ri == 0) tqb_bcast(REF, A->ref + k * A->rs, 20);
            else tq_load(REF, A->ref + k * A->rs, 20, A->rk, A->ri, i0, nb);
        }
        if (A->jt) {  /* the join (reference/join.py apply_join): p += s d, v += (s' R^T) d; ref reloaded each step */
            const double *jr = A->jt + k * 10;
            for (int c = 0; c < 3; c++) {
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) REF[(9 + c) * B + j] += jr[0] * JD[c * B + j];
            }
            for (int r = 0; r < 3; r++) {
                const double m0 = jr[1 + 3 * r], m1 = jr[2 + 3 * r], m2 = jr[3 + 3 * r];
                #pragma GCC ivdep
                for (int j = 0; j < B; j++)
                    REF[(6 + r) * B + j] += m0 * JD[j] + m1 * JD[B + j] + m2 * JD[2 * B + j];
            }
        }
        for (int j = 0; j < B; j++) COMMIT[j] = 0.0;

        /* ------------------------------------------------ controller update at k % M == 0 */
        if (!last && k % M == 0) {
            if (A->alloc) tqb_alloc_update(A, k, nb, Y, REF, G, Z, UC, UN, ZN, OKZ, RUN);
            else {  /* the affine law */
            if (A->gt) {  /* the law of this controller update, shared by all vehicles */
                const long s = k / M < A->gt_n ? k / M : A->gt_n - 1;
                tqb_bcast(G, A->gt + s * nlaw, nlaw);
            }
            if (A->gain2) {  /* lanes past their switch step fly the second law */
                const double kk = (double)k;
                for (int c = 0; c < nlaw; c++) {
                    #pragma GCC ivdep
                    for (int j = 0; j < B; j++) G[c * B + j] = kk >= KSW[j] ? G2[c * B + j] : G[c * B + j];
                }
            }
            for (int c = 0; c < 12; c++) {
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) E[c * B + j] = Y[c * B + j] - REF[c * B + j];
            }
            for (int c = 3; c < 6; c++) {  /* Euler-angle errors wrapped (control.base.angle_error) */
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) {
                    const double d = E[c * B + j];
                    E[c * B + j] = d - TQB_TWO_PI * rint(d / TQB_TWO_PI);
                }
            }
            /* u = (ref.u * mask + offset) - K_x e - K_z z */
            for (int r = 0; r < 8; r++) {
                const double *fm = G + (8 * ncol + r) * B, *uo = G + (8 * ncol + 8 + r) * B;
                for (int j = 0; j < B; j++) SUM[j] = 0.0;
                for (int c = 0; c < 12; c++) {
                    const double *g = G + (r * ncol + c) * B, *e = E + c * B;
                    #pragma GCC ivdep
                    for (int j = 0; j < B; j++) SUM[j] += g[j] * e[j];
                }
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) UN[r * B + j] = (REF[(12 + r) * B + j] * fm[j] + uo[j]) - SUM[j];
                if (nz) {
                    for (int j = 0; j < B; j++) SUM[j] = 0.0;
                    for (int m = 0; m < nz; m++) {
                        const double *g = G + (r * ncol + 12 + m) * B, *z = Z + m * B;
                        #pragma GCC ivdep
                        for (int j = 0; j < B; j++) SUM[j] += g[j] * z[j];
                    }
                    #pragma GCC ivdep
                    for (int j = 0; j < B; j++) UN[r * B + j] = UN[r * B + j] - SUM[j];
                }
            }
            for (int j = 0; j < B; j++) OKZ[j] = 1.0;
            for (int m = 0; m < nz; m++) {  /* z_next = z + dt_c e_I (integrators that are on) */
                const double *e = E + A->int_idx[m] * B, *on = G + (8 * ncol + 16 + m) * B;
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) {
                    const double zn = on[j] != 0.0 ? Z[m * B + j] + cdt * e[j] : Z[m * B + j];
                    ZN[m * B + j] = zn;
                    OKZ[j] = fabs(zn) <= TQB_BIG ? OKZ[j] : 0.0;
                }
            }
            }
            #pragma GCC ivdep
            for (int j = 0; j < B; j++) {
__UPDATE__
            }
            for (int m = 0; m < nz; m++) {
                #pragma GCC ivdep
                for (int j = 0; j < B; j++) {
                    const double zo = Z[m * B + j];
                    ZH[m * B + j] = COMMIT[j] != 0.0 ? zo : ZH[m * B + j];
                    Z[m * B + j] = COMMIT[j] != 0.0 ? ZN[m * B + j] : zo;
                }
            }
            if (!real) {
__PRE__
            }
        }

        /* ------------------------------------------------ sample k: metrics reduced on the fly */
        {
            const double dtk = (double)k * dt - (double)(k - 1) * dt;
            const long csamp = (k % M == 0) | last;
            #pragma GCC ivdep
            for (int j = 0; j < B; j++) {
__SAMPLE__
            }
        }
        for (int hd = 0; hd < A->n_holds; hd++) {
            if (k < A->hold_k0[hd] || k > A->hold_k1[hd]) continue;
            const double *sp = A->hold_sp + 6 * hd;
            const double s0 = sp[0], s1 = sp[1], s2 = sp[2], s3 = sp[3], s4 = sp[4], s5 = sp[5];
            #pragma GCC ivdep
            for (int j = 0; j < B; j++) {
                const long on = (RUN[j] != 0.0) | (FIN[j] != 0.0);
                const double dx = Y[9 * B + j] - s0, dy = Y[10 * B + j] - s1, dz = Y[11 * B + j] - s2;
                const double pe = sqrt(dx * dx + dy * dy + dz * dz);
                /* numpy: abs((x - sp + pi) % (2 pi) - pi), as sim.scenarios.metrics */
                const double a0 = fabs(tqb_pymod(Y[3 * B + j] - s3 + TQB_PI, TQB_TWO_PI) - TQB_PI);
                const double a1 = fabs(tqb_pymod(Y[4 * B + j] - s4 + TQB_PI, TQB_TWO_PI) - TQB_PI);
                const double a2 = fabs(tqb_pymod(Y[5 * B + j] - s5 + TQB_PI, TQB_TWO_PI) - TQB_PI);
                const double am = tqb_max(tqb_max(a0, a1), a2);
                HP[hd * B + j] = on ? tqb_max(HP[hd * B + j], pe) : HP[hd * B + j];
                HA[hd * B + j] = on ? tqb_max(HA[hd * B + j], am) : HA[hd * B + j];
            }
        }
        if (A->rec_x && (k % A->rec_every == 0 || last)) {
            const long row = last ? A->n_rec - 1 : k / A->rec_every;
            const int held = (k % M == 0);
            for (int j = 0; j < nb; j++) {
                if (RUN[j] == 0.0 && FIN[j] == 0.0) continue;
                const long base = (i0 + j) * A->n_rec + row;
                for (int c = 0; c < 12; c++) A->rec_x[base * 12 + c] = Y[c * B + j];
                for (int c = 0; c < 8; c++) {
                    A->rec_uc[base * 8 + c] = UC[c * B + j];
                    A->rec_u[base * 8 + c] = real ? Y[(12 + c) * B + j] : C[c * B + j];
                }
                for (int m = 0; m < nz; m++)
                    A->rec_z[base * nz + m] = (COMMIT[j] == 0.0 && held) ? Z[m * B + j] : ZH[m * B + j];
            }
        }
        for (int j = 0; j < B; j++) FIN[j] = 0.0;
        if (last) break;

        /* ------------------------------------------------ one RK4 step, t_k -> t_k+1 */
        {
            const double *wt = A->wt ? A->wt + k * A->wts : zero9;
            if (full) {
__STEP_FULL__
            } else if (real) {
__STEP_REAL__
            } else {
__STEP_IDEAL__
            }
        }
        double alive = 0.0;
        for (int j = 0; j < B; j++) alive += RUN[j] + FIN[j];
        if (alive == 0.0) break;
    }

    /* outputs vehicle-major, (n, rows): a block writes one contiguous chunk (structure-of-arrays
       outputs cost a cache-line miss per row and block: 6 us per block at N = 1e6) */
    if (!real)  /* the actual input of ideal actuators is the held saturated command */
        for (int k = 0; k < 8 * B; k++) Y[12 * B + k] = C[k];
    tq_store(A->y_out, Y, ny_io, 1, ny_io, i0, nb);
    if (nz) tq_store(A->z_out, Z, nz, 1, nz, i0, nb);
    tq_store(A->u_out, UC, 8, 1, 8, i0, nb);
    const long nm = TQB_NMET + 2 * A->n_holds;
    double *met = A->met;
    tq_store(met + __M_status__, ST, 1, 1, nm, i0, nb);
    tq_store(met + __M_event_step__, EV, 1, 1, nm, i0, nb);
    tq_store(met + __M_last_step__, KL, 1, 1, nm, i0, nb);
    tq_store(met + __M_max_pos_err__, MPE, 1, 1, nm, i0, nb);
    tq_store(met + __M_last_outside__, LOUT, 1, 1, nm, i0, nb);
    tq_store(met + __M_max_abs_phi__, MPHI, 1, 1, nm, i0, nb);
    tq_store(met + __M_max_abs_theta__, MTH, 1, 1, nm, i0, nb);
    tq_store(met + __M_max_abs_alpha__, MAL, 4, 1, nm, i0, nb);
    tq_store(met + __M_effort__, EFF, 1, 1, nm, i0, nb);
    tq_store(met + __M_effort_c__, EFFC, 1, 1, nm, i0, nb);
    tq_store(met + __M_overshoot__, OS, 1, 1, nm, i0, nb);
    tq_store(met + __M_sat_steps__, SAT, 8, 1, nm, i0, nb);
    tq_store(met + __M_sq_pos_err__, SQ, 1, 1, nm, i0, nb);
    tq_store(met + __M_n_sq__, NSQ, 1, 1, nm, i0, nb);
    tq_store(met + __M_neg_min_ze__, MZN, 1, 1, nm, i0, nb);
    tq_store(met + __M_snapshot__, SN, 12, 1, nm, i0, nb);
    if (A->n_holds) {
        tq_store(met + __M_hold__, HP, A->n_holds, 1, nm, i0, nb);
        tq_store(met + __M_hold__ + A->n_holds, HA, A->n_holds, 1, nm, i0, nb);
    }
}

/* The closed loop for A->n vehicles, OpenMP over blocks of TQ_BLOCK vehicles. */
void tqb_run(const tqb_args *A)
{
    const long nblk = (A->n + TQ_BLOCK - 1) / TQ_BLOCK;
    #pragma omp parallel for schedule(dynamic, 1) num_threads(tq_team(A->nthreads, nblk))
    for (long b = 0; b < nblk; b++) {
        const long i0 = b * TQ_BLOCK;
        tqb_block(A, i0, (int)(A->n - i0 < TQ_BLOCK ? A->n - i0 : TQ_BLOCK));
    }
}
"""

def source() -> str:
    """The C appended to :func:`tiltquad.compiled.c_source.generate_c_source` (its ``extra``)."""
    src = _TEMPLATE
    sub = {
        "__BOUND__": repr(DIVERGENCE_BOUND), "__COS_MIN__": repr(COS_THETA_MIN),
        "__MAXZ__": str(MAXZ), "__MAXH__": str(MAXH), "__NACT__": str(NACT), "__NMET__": str(NMET),
        "__RATES__": rates(), "__UPDATE__": update(), "__SAMPLE__": sample(),
        "__PRE__": pre_loop(), "__STEP_REAL__": step_loops(True), "__STEP_IDEAL__": step_loops(False),
        "__STEP_FULL__": step_loops(True, full=True), "__RATES_FULL__": rates_full(),
        "__PF_COPY__": "\n".join(f"    pf[{k}] = prm[{k}];" for k in range(12)),
        "__YD_COPY__": "\n".join(f"    yd[{12 + k}] = r[{k}];" for k in range(12)), "__FULL_MARKER__": FULL_MARKER,
    }
    for name, row in MET.items():
        sub[f"__M_{name}__"] = str(row)
    for k, v in sub.items():
        src = src.replace(k, v)
    return src

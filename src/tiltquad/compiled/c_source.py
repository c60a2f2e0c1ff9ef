"""The C translation unit of the batched kernels: :func:`generate_c_source`.

The fragments of :mod:`tiltquad.compiled.c_model` plus loops over blocks of vehicles:
``tq_dynamics`` (``xdot = f(x, u, prm, wind)``) and ``tq_rk4`` (``steps`` classical RK4 steps in
place, inputs held), each on arrays described by element strides (structure of arrays
``x[k*n + i]`` is state ``k`` of vehicle ``i``), float64, OpenMP over blocks, SIMD across the
vehicles of a block. :func:`lane_copy` prints the statement-by-statement copies between block and
lane arrays that other generated loops (the batch's closed loop) reuse. Measured reasons for this
shape: ``docs/performance.md``.
"""

from __future__ import annotations

from .c_model import NP, NP_FULL, NU, NW, NX, Trig, c_fragments, c_full_rhs

__all__ = ["BLOCK", "ABI_VERSION", "generate_c_source", "full_dynamics_source", "lane_copy"]

#: Vehicles per block: the SIMD loop's trip count (2 AVX-512 vectors of float64).
BLOCK = 16

#: Bump when the generated code's layout or calling convention changes (part of the cache key).
ABI_VERSION = "2"


def lane_copy(dst: str, src: str, rows: int, indent: str, *, to_block: bool = False) -> str:
    """Explicit per-row copies between a block array ``B[k*TQ_BLOCK + j]`` and a lane array
    ``a[k]`` (no inner loops: gcc would not unroll them before vectorising the lane loop)."""
    if to_block:
        return "\n".join(f"{indent}{dst}[{k} * TQ_BLOCK + j] = {src}[{k}];" for k in range(rows))
    return "\n".join(f"{indent}{dst}[{k}] = {src}[{k} * TQ_BLOCK + j];" for k in range(rows))


_HELPERS = r"""
#define TQ_ALIGN __attribute__((aligned(64)))

/* Arrays are described by element strides: component k of vehicle i is a[k*sk + i*si]. Structure
   of arrays (rows x n) is (sk, si) = (n, 1), an (n x rows) array of vehicles (rows, 1), one value
   shared by all vehicles (1, 0). */

/* Copy vehicles i0 .. i0+nb-1 into a block, padding the block with copies of its last vehicle
   so every lane computes on real, finite data. */
static void tq_load(double *restrict dst, const double *restrict src, int rows, long sk, long si,
                    long i0, int nb)
{
    for (int k = 0; k < rows; k++)
        for (int j = 0; j < TQ_BLOCK; j++)
            dst[k * TQ_BLOCK + j] = src[(long)k * sk + (i0 + (j < nb ? j : nb - 1)) * si];
}

static void tq_store(double *restrict dst, const double *restrict src, int rows, long sk, long si,
                     long i0, int nb)
{
    for (int k = 0; k < rows; k++)
        for (int j = 0; j < nb; j++)
            dst[(long)k * sk + (i0 + j) * si] = src[k * TQ_BLOCK + j];
}

/* Threads for a parallel loop over nblk blocks: nthreads (<= 0: the OpenMP default), never more
   than there are blocks (a single vehicle wakes no other thread). */
static int tq_team(int nthreads, long nblk)
{
#ifdef _OPENMP
    long t = nthreads > 0 ? nthreads : omp_get_max_threads();
    return (int)(t < nblk ? t : (nblk > 0 ? nblk : 1));
#else
    (void)nthreads; (void)nblk; return 1;
#endif
}

int tq_abi_version(void) { return __ABI__; }
int tq_block_size(void) { return TQ_BLOCK; }
int tq_n_pre(void) { return TQ_NC; }
int tq_max_threads(void)
{
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 1;
#endif
}

/* The generated tq_sin / tq_cos on an array (for tests of the trigonometry itself). */
void tq_sincos_array(long n, const double *restrict x, double *restrict s, double *restrict c)
{
    #pragma GCC ivdep
    for (long i = 0; i < n; i++) {
        s[i] = tq_sin(x[i]);
        c[i] = tq_cos(x[i]);
    }
}
"""

# The lane loops carry "GCC ivdep", not "omp simd": under omp simd gcc 12 turns the lane-private
# arrays (xj, k1, ...) into "simd arrays" it then fails to vectorise ("no vectype for stmt");
# without it, inlining + scalar replacement leaves plain scalars and the loop vectorises.
_DYNAMICS = r"""
/* xdot = f(x, u, prm, wind) for n vehicles; each array with its element strides (sk, si);
   wind NULL for still air. */
void tq_dynamics(long n, const double *x, long xk, long xi, const double *u, long uk, long ui,
                 const double *prm, long pk, long pi, const double *wind, long wk, long wi,
                 double *xdot, long dk, long di, int nthreads)
{
    const long nblk = (n + TQ_BLOCK - 1) / TQ_BLOCK;
    #pragma omp parallel for schedule(static) num_threads(tq_team(nthreads, nblk))
    for (long b = 0; b < nblk; b++) {
        const long i0 = b * TQ_BLOCK;
        const int nb = (int)(n - i0 < TQ_BLOCK ? n - i0 : TQ_BLOCK);
        double X[TQ_NX * TQ_BLOCK] TQ_ALIGN, U[TQ_NU * TQ_BLOCK] TQ_ALIGN, P[TQ_NP * TQ_BLOCK] TQ_ALIGN;
        double W[TQ_NW * TQ_BLOCK] TQ_ALIGN, D[TQ_NX * TQ_BLOCK] TQ_ALIGN;
        tq_load(X, x, TQ_NX, xk, xi, i0, nb);
        tq_load(U, u, TQ_NU, uk, ui, i0, nb);
        tq_load(P, prm, TQ_NP, pk, pi, i0, nb);
        if (wind) tq_load(W, wind, TQ_NW, wk, wi, i0, nb);
        else for (int k = 0; k < TQ_NW * TQ_BLOCK; k++) W[k] = 0.0;
        #pragma GCC ivdep
        for (int j = 0; j < TQ_BLOCK; j++) {
            double xj[TQ_NX], uj[TQ_NU], pj[TQ_NP], wj[TQ_NW], dj[TQ_NX];
__LOAD_X__
__LOAD_U__
__LOAD_P__
__LOAD_W__
            tq_rhs(xj, uj, pj, wj, dj);
__STORE_D__
        }
        tq_store(xdot, D, TQ_NX, dk, di, i0, nb);
    }
}

/* The same on structure of arrays: x[k*n + i] (12 x n), u (8 x n), prm (12 x n), wind (3 x n or
   NULL), xdot (12 x n). */
void tq_dynamics_soa(long n, const double *x, const double *u, const double *prm, const double *wind,
                     double *xdot, int nthreads)
{
    tq_dynamics(n, x, n, 1, u, n, 1, prm, n, 1, wind, n, 1, xdot, n, 1, nthreads);
}
"""

_RK4 = r"""
/* `steps` classical RK4 steps of size dt, in place on x, the inputs u, the parameters prm and
   the wind (NULL: still air) held constant; each array with its element strides (sk, si). Each
   block of TQ_BLOCK vehicles runs all its steps while it sits in L1. */
void tq_rk4(long n, long steps, double dt, double *x, long xk, long xi, const double *u, long uk, long ui,
            const double *prm, long pk, long pi, const double *wind, long wk, long wi, int nthreads)
{
    const long nblk = (n + TQ_BLOCK - 1) / TQ_BLOCK;
    #pragma omp parallel for schedule(static) num_threads(tq_team(nthreads, nblk))
    for (long b = 0; b < nblk; b++) {
        const long i0 = b * TQ_BLOCK;
        const int nb = (int)(n - i0 < TQ_BLOCK ? n - i0 : TQ_BLOCK);
        double X[TQ_NX * TQ_BLOCK] TQ_ALIGN, U[TQ_NU * TQ_BLOCK] TQ_ALIGN, P[TQ_NP * TQ_BLOCK] TQ_ALIGN;
        double W[TQ_NW * TQ_BLOCK] TQ_ALIGN;
        tq_load(X, x, TQ_NX, xk, xi, i0, nb);
        tq_load(U, u, TQ_NU, uk, ui, i0, nb);
        tq_load(P, prm, TQ_NP, pk, pi, i0, nb);
        if (wind) tq_load(W, wind, TQ_NW, wk, wi, i0, nb);
        else for (int k = 0; k < TQ_NW * TQ_BLOCK; k++) W[k] = 0.0;
__PRE_ONCE__
        for (long s = 0; s < steps; s++) {
            #pragma GCC ivdep
            for (int j = 0; j < TQ_BLOCK; j++) {
                double xj[TQ_NX], pj[TQ_NP], wj[TQ_NW], cj[TQ_NC];
__LOAD_P__
__PRE_STEP__
__LOAD_X__
__LOAD_W__
                tq_rk4_step(xj, cj, pj, wj, dt);
__STORE_X__
            }
        }
        tq_store(x, X, TQ_NX, xk, xi, i0, nb);
    }
}

/* The same on structure of arrays: x[k*n + i] (12 x n, in place), u (8 x n), prm (12 x n),
   wind (3 x n or NULL). */
void tq_rk4_soa(long n, long steps, double dt, double *x, const double *u, const double *prm,
                const double *wind, int nthreads)
{
    tq_rk4(n, steps, dt, x, n, 1, u, n, 1, prm, n, 1, wind, n, 1, nthreads);
}
"""

_DYNAMICS_FULL = r"""
/* The "full" fidelity for n vehicles, structure of arrays: x (12 x n), u (8 x n), ur (8 x n:
   Omega_dot, alpha_dot), aa (4 x n: alpha_ddot), prm (13 x n: the model parameters, then JM_t),
   wind (3 x n or NULL), xdot (12 x n). */
void tq_dynamics_full_soa(long n, const double *x, const double *u, const double *ur, const double *aa,
                          const double *prm, const double *wind, double *xdot, int nthreads)
{
    const long nblk = (n + TQ_BLOCK - 1) / TQ_BLOCK;
    #pragma omp parallel for schedule(static) num_threads(tq_team(nthreads, nblk))
    for (long b = 0; b < nblk; b++) {
        const long i0 = b * TQ_BLOCK;
        const int nb = (int)(n - i0 < TQ_BLOCK ? n - i0 : TQ_BLOCK);
        double X[TQ_NX * TQ_BLOCK] TQ_ALIGN, U[TQ_NU * TQ_BLOCK] TQ_ALIGN, R[8 * TQ_BLOCK] TQ_ALIGN;
        double A[4 * TQ_BLOCK] TQ_ALIGN, P[TQ_NPF * TQ_BLOCK] TQ_ALIGN, W[TQ_NW * TQ_BLOCK] TQ_ALIGN;
        double D[TQ_NX * TQ_BLOCK] TQ_ALIGN;
        tq_load(X, x, TQ_NX, n, 1, i0, nb);
        tq_load(U, u, TQ_NU, n, 1, i0, nb);
        tq_load(R, ur, 8, n, 1, i0, nb);
        tq_load(A, aa, 4, n, 1, i0, nb);
        tq_load(P, prm, TQ_NPF, n, 1, i0, nb);
        if (wind) tq_load(W, wind, TQ_NW, n, 1, i0, nb);
        else for (int k = 0; k < TQ_NW * TQ_BLOCK; k++) W[k] = 0.0;
        #pragma GCC ivdep
        for (int j = 0; j < TQ_BLOCK; j++) {
            double xj[TQ_NX], uj[TQ_NU], rj[8], aj[4], pj[TQ_NPF], wj[TQ_NW], dj[TQ_NX];
__LOAD__
            tq_rhs_full(xj, uj, rj, aj, pj, wj, dj);
__STORE_D__
        }
        tq_store(xdot, D, TQ_NX, n, 1, i0, nb);
    }
}
"""


def generate_c_source(*, block: int = BLOCK, trig: Trig | str = Trig.INLINE, pre_per_step: bool = False,
                      extra: str = "") -> str:
    """The whole C translation unit: :func:`c_fragments` plus the batched kernels.

    Exported functions (``nthreads <= 0`` means the OpenMP default, all cores). Structure of
    arrays, ``a[k*n + i]`` is component ``k`` of vehicle ``i``::

        void tq_dynamics_soa(long n, const double *x /* 12 n */, const double *u /* 8 n */,
                             const double *prm /* 12 n */, const double *wind /* 3 n or NULL */,
                             double *xdot /* 12 n */, int nthreads);
        void tq_rk4_soa(long n, long steps, double dt, double *x /* 12 n, in place */,
                        const double *u, const double *prm, const double *wind, int nthreads);

    and the same with element strides per array, ``a[k*sk + i*si]`` (SoA is ``(n, 1)``, an
    ``(n, rows)`` C array ``(rows, 1)``, a value shared by all vehicles ``(1, 0)``)::

        void tq_dynamics(long n, const double *x, long xk, long xi, const double *u, long uk, long ui,
                         const double *prm, long pk, long pi, const double *wind, long wk, long wi,
                         double *xdot, long dk, long di, int nthreads);
        void tq_rk4(long n, long steps, double dt, double *x, long xk, long xi, const double *u,
                    long uk, long ui, const double *prm, long pk, long pi, const double *wind,
                    long wk, long wi, int nthreads);

    Parameters
    ----------
    block : int
        Vehicles per SIMD block (a multiple of 8 fills AVX-512 vectors).
    trig : {"inline", "libmvec", "libm"}
        See :class:`Trig`.
    pre_per_step : bool
        Recompute ``tq_rhs_pre`` every RK4 step instead of once per call (what a closed loop
        whose inputs change every step pays; for benchmarks).
    extra : str
        C code appended at the end: further kernels built on the same pieces (``tq_rhs_pre``,
        ``tq_rhs_core``, ``tq_rk4_step``, ``tq_load``/``tq_store`` of blocks, ``tq_team``).
    """
    if isinstance(block, bool) or not isinstance(block, int) or not 1 <= block <= 256:
        raise ValueError(f"block must be an int in [1, 256], got {block!r}")
    fr = c_fragments(trig=Trig(trig))
    ind = " " * 12
    sub = {
        "__LOAD_X__": lane_copy("xj", "X", NX, ind), "__LOAD_U__": lane_copy("uj", "U", NU, ind),
        "__LOAD_P__": lane_copy("pj", "P", NP, ind), "__LOAD_W__": lane_copy("wj", "W", NW, ind),
        "__STORE_D__": lane_copy("D", "dj", NX, ind, to_block=True),
        "__STORE_X__": lane_copy("X", "xj", NX, ind, to_block=True),
    }
    if pre_per_step:
        sub["__PRE_ONCE__"] = ""
        sub["__PRE_STEP__"] = (ind + "double uj[TQ_NU];\n" + lane_copy("uj", "U", NU, ind) + "\n"
                               + ind + "tq_rhs_pre(uj, pj, cj);")
    else:
        sub["__PRE_ONCE__"] = ("        double C[TQ_NC * TQ_BLOCK] TQ_ALIGN;\n        #pragma GCC ivdep\n"
                               "        for (int j = 0; j < TQ_BLOCK; j++) {\n"
                               + ind + "double uj[TQ_NU], pj[TQ_NP], cj[TQ_NC];\n"
                               + lane_copy("uj", "U", NU, ind) + "\n" + lane_copy("pj", "P", NP, ind) + "\n"
                               + ind + "tq_rhs_pre(uj, pj, cj);\n"
                               + lane_copy("C", "cj", fr.n_pre, ind, to_block=True) + "\n        }")
        sub["__PRE_STEP__"] = lane_copy("cj", "C", fr.n_pre, ind)
    dyn, rk4 = _DYNAMICS, _RK4
    for k, v in sub.items():
        dyn, rk4 = dyn.replace(k, v), rk4.replace(k, v)
    helpers = _HELPERS.replace("__ABI__", ABI_VERSION)
    if _FULL_MARKER in extra:  # the batch loop's "full" fidelity: the model printed now (SymPy)
        extra = extra.replace(_FULL_MARKER, full_dynamics_source())
    return "\n".join([fr.prelude, f"#define TQ_BLOCK {block}\n", fr.rhs_pre, fr.rhs_core, fr.rhs,
                      fr.rk4_step, helpers, dyn, rk4, extra])


#: In ``extra``, replaced by :func:`full_dynamics_source` (so a cache key, computed from the
#: ``extra`` text, needs no SymPy); equal to :data:`tiltquad.sim.batch.c_loop.FULL_MARKER`.
_FULL_MARKER = "/*@TQ_FULL_RHS@*/"


def full_dynamics_source() -> str:
    """C to append to :func:`generate_c_source` (its ``extra``) for the ``"full"`` fidelity:
    ``tq_rhs_full`` (:func:`~tiltquad.compiled.c_model.c_full_rhs`, printed from
    :func:`tiltquad.symbolic.rhs_full`) and the exported batch evaluation::

        void tq_dynamics_full_soa(long n, const double *x /* 12 n */, const double *u /* 8 n */,
                                  const double *ur /* 8 n: Omega_dot, alpha_dot */,
                                  const double *aa /* 4 n: alpha_ddot */,
                                  const double *prm /* 13 n: MODEL_PARAM_NAMES, then JM_t */,
                                  const double *wind /* 3 n or NULL */, double *xdot /* 12 n */,
                                  int nthreads);
    """
    ind = " " * 12
    load = "\n".join(lane_copy(a, B, rows, ind) for a, B, rows in
                     (("xj", "X", NX), ("uj", "U", NU), ("rj", "R", 8), ("aj", "A", 4), ("pj", "P", NP_FULL),
                      ("wj", "W", NW)))
    kernel = (_DYNAMICS_FULL.replace("__LOAD__", load)
              .replace("__STORE_D__", lane_copy("D", "dj", NX, ind, to_block=True)))
    return f"#define TQ_NPF {NP_FULL}\n" + c_full_rhs() + kernel

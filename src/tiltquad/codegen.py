"""C code generated from the symbolic twin, compiled on first use: batched dynamics and RK4.

One source of physics: the C is printed from :func:`tiltquad.symbolic.rhs` (common
subexpressions by :func:`sympy.cse`, C99 by :func:`sympy.printing.c.ccode`), compiled with the
system C compiler into a shared library, cached on disk, and called through :mod:`ctypes` (no
build-time dependency) on structure-of-arrays data (``x[k*n + i]`` is state ``k`` of vehicle
``i``), float64, OpenMP over vehicles, SIMD across vehicles.

Public API: :func:`load_kernel` -> :class:`Kernel` (``dynamics``, ``rk4`` on (N, k) arrays;
``dynamics_soa``, ``rk4_soa`` on SoA arrays without copies), :func:`batch_dynamics`,
:func:`batch_rk4`, and the generator :func:`generate_c_source` / :func:`c_fragments` (the
right-hand side as reusable C functions, to splice into other per-step C code).

Design, with the numbers that chose it (one thread, vehicle-steps of open-loop RK4 per CPU-second,
2-core AVX-512 Xeon at 2.6 GHz, gcc 12, glibc 2.36; ``bench/bench_kernel.py`` gives the full table):

* **sin/cos is the whole game.** The model needs 3 sin/cos pairs per evaluation (φ, θ, ψ) and 4
  more per input change (the tilts). gcc merges ``sin(a)`` and ``cos(a)`` into a scalar
  ``sincos`` call, which it never vectorises — with or without ``-ffast-math`` — so a plain C
  port of the model stays scalar: **8.4 M/s**. Declaring ``sin``/``cos`` under other names with
  ``__attribute__((simd))`` makes gcc call glibc's libmvec (``_ZGVeN8v_sin``): **29–33 M/s**.
  The default, :attr:`Trig.INLINE`, prints branch-free inline ``tq_sin``/``tq_cos`` (Cody-Waite
  reduction with FMA, fdlibm's kernels; within 1 ulp, see :class:`Trig`) that the compiler
  vectorises together with the rest of the model, with no calls and no register spills around
  them: **44–46 M/s**, and **90 M/s on both cores** at N = 1e5 (about 60 % of the FP64 peak by
  the flop count of ``bench/bench_kernel.py``). It needs no libm and no ``-ffast-math`` (NaN and infinity keep their IEEE
  meaning, so a diverging vehicle stays visibly NaN). ``-ffast-math`` would add 4 % and break the
  compensated arithmetic of the kernels; ``-ffp-contract=off`` costs 25 %; gcc 12's default
  256-bit vectors on this CPU cost 30 % (hence ``-mprefer-vector-width=512``).
* **"GCC ivdep", not "omp simd", on the lane loops.** Under ``#pragma omp simd`` gcc 12 turns
  the lane-private arrays (the per-vehicle ``x``, ``k1`` ... handed to the inline functions)
  into "simd arrays" it then fails to vectorise ("no vectype for stmt"); without it, inlining and
  scalar replacement leave plain scalars and the loop vectorises. Every copy is written out
  statement by statement (gcc does not unroll 17-iteration inner loops before vectorising).
  ``-fopt-info-vec`` output is kept in ``meta.json``; the tests check the three lane loops.
* **Loop-invariant split.** The right-hand side is split into ``tq_rhs_pre`` (what depends only
  on the inputs and the parameters: tilt sines/cosines, thrusts, drag torques, gyroscopic
  coefficients, reciprocals of mass and inertia) and ``tq_rhs_core`` (what depends on the state
  and the wind); each sum is collected by its state-dependent factor, so ``J_yy q r - J_zz q r``
  becomes ``c q r`` with ``c = J_yy - J_zz``. One RK4 step costs ~1,140 flops (the plain cse of
  the whole right-hand side, 4 times, is ~2,180); recomputing the pre part every step, as a closed
  loop whose inputs change every step must, costs 22 % (**36 M/s**).
* **Blocks of vehicles in L1.** Each thread takes blocks of :data:`BLOCK` vehicles, copies their
  states, inputs, parameters and wind into small aligned arrays, runs *all* the requested steps
  on the block and writes the states back: memory traffic once per call, not once per stage
  (block sizes 8 to 64 perform alike). A partial last block is padded with copies of its last
  vehicle, so every vehicle runs the same vector code: N = 1 and N = 7 give bitwise the same
  per-vehicle results, and there is no scalar remainder loop.

Where no compiler works, :func:`load_kernel` warns and returns the numpy fallback
(``backend == "numpy"``): the same SymPy expressions through :func:`sympy.lambdify`, the same RK4
arithmetic; it agrees with the compiled kernel and :func:`tiltquad.model.dynamics` to rounding.

The cache is trusted only as far as it is private (DESIGN.md §7). :func:`_private_cache` accepts a
folder only if it is a real directory (not a symbolic link) owned by the user, not writable by group
or others, below folders that only the user or root can change (a world-writable parent must be
sticky, as ``/tmp`` is); it creates folders with mode 0700. A folder that fails (also one named by
an environment variable) is refused with a warning: the fallback ``$TMPDIR/tiltquad-cache-<uid>``
is used if it passes the same checks, else a fresh ``tempfile.mkdtemp`` folder. Every build records
the SHA-256 of its library and source in ``sha256.json`` before it is published; a library is
loaded only from bytes whose digest matches: they are read, hashed and written to a new file in the
private folder, which is then loaded (and unlinked), so the file loaded is the file hashed and the
checked bytes cannot be swapped between hash and load by anyone but the user. A mismatch discards
the entry (with a warning) and rebuilds it. The digest catches corrupt and altered files; the
privacy of the folder is what keeps other users from writing the digest as well.

Environment: ``TILTQUAD_CACHE`` (cache folder, default ``~/.cache/tiltquad``), ``CC`` (compiler,
default ``cc``, ``gcc``, ``clang``), ``TILTQUAD_BACKEND=numpy`` forces the fallback. OpenMP uses
``OMP_NUM_THREADS`` threads (default: all cores) unless a call passes ``n_threads``. The library
holds a libgomp thread pool: start worker processes with "spawn" or "forkserver", not "fork",
after using it.
"""

from __future__ import annotations

import ctypes
import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._io import atomic_write_text
from .params import VehicleParams
from .state import MODEL_PARAM_NAMES

__all__ = [
    "Backend", "Trig", "CFragments", "Kernel", "BLOCK", "COMPILE_FLAGS", "MODEL_PARAM_NAMES",
    "c_fragments", "generate_c_source", "load_kernel", "batch_dynamics", "batch_rk4",
    "cache_dir", "compile_count",
]

#: Vehicles per block: the SIMD loop's trip count (2 AVX-512 vectors of float64).
BLOCK = 16

#: Flags for gcc/clang on x86-64. ``-mprefer-vector-width=512``: gcc 12 defaults to 256-bit
#: vectors on this class of CPU (30 % slower here). No ``-ffast-math`` (see the module notes).
COMPILE_FLAGS: tuple[str, ...] = (
    "-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp", "-fno-math-errno",
    "-fno-trapping-math", "-fPIC", "-shared", "-std=gnu11",
)

# Bump when the generated code's layout or calling convention changes (part of the cache key).
_ABI_VERSION = "2"

NX, NU, NP, NW = 12, 8, 12, 3



class Backend(str, enum.Enum):
    """Where a :class:`Kernel` runs: ``"c"`` (compiled, OpenMP + SIMD) or ``"numpy"`` (fallback)."""

    C = "c"
    NUMPY = "numpy"


class Trig(str, enum.Enum):
    """How the generated C computes sin and cos.

    * ``"inline"`` — branch-free inline functions (Cody-Waite reduction with FMA, fdlibm
      kernels) that gcc vectorises with the rest of the model; within 1 ulp of glibc for
      ``|x| < 2^49``, NaN beyond (and for ±inf, NaN). Needs hardware FMA. No libm at all.
    * ``"libmvec"`` — glibc's vector math library through SIMD-clone declarations.
    * ``"libm"`` — plain ``sin``/``cos`` (gcc keeps them scalar): the portable last resort.
    """

    INLINE = "inline"
    LIBMVEC = "libmvec"
    LIBM = "libm"


_TRIG_INLINE = r"""#if !defined(__FMA__) && !defined(__ARM_FEATURE_FMA) && !defined(__FP_FAST_FMA)
#error "tiltquad inline trigonometry needs hardware FMA (-march=native or -mfma)"
#endif
/* sin and cos inline and branch-free, so the compiler vectorises them with the rest of the
   model: Cody-Waite reduction by pi/2 in three 53-bit parts with FMA (valid for |x| < 2^49,
   NaN beyond), then fdlibm's __kernel_sin / __kernel_cos on [-pi/4, pi/4]; within 1 ulp. */
#define TQ_TRIG_MAX 562949953421312.0  /* 2^49 */
static inline __attribute__((always_inline)) double tq_reduce(double x, uint64_t *q)
{
    const double magic = 6755399441055744.0;  /* 1.5 * 2^52: (a + magic) - magic rounds a */
    const double t = x * 0.63661977236758134308 + magic;
    const double j = t - magic;
    double r = __builtin_fma(-j, 1.5707963267948966, x);
    r = __builtin_fma(-j, 6.123233995736766e-17, r);
    r = __builtin_fma(-j, -1.4973849048591698e-33, r);
    uint64_t b;
    memcpy(&b, &t, sizeof b);
    *q = b;  /* its two low bits are j mod 4, for negative j too */
    return fabs(x) < TQ_TRIG_MAX ? r : NAN;
}
static inline __attribute__((always_inline)) double tq_ksin(double x, double z)
{
    const double S1 = -1.66666666666666324348e-01, S2 = 8.33333333332248946124e-03,
                 S3 = -1.98412698298579493134e-04, S4 = 2.75573137070700676789e-06,
                 S5 = -2.50507602534068634195e-08, S6 = 1.58969099521155010221e-10;
    const double r = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
    return x + (z * x) * (S1 + z * r);
}
static inline __attribute__((always_inline)) double tq_kcos(double z)
{
    const double C1 = 4.16666666666666019037e-02, C2 = -1.38888888888741095749e-03,
                 C3 = 2.48015872894767294178e-05, C4 = -2.75573143513906633035e-07,
                 C5 = 2.08757232129817482790e-09, C6 = -1.13596475577881948265e-11;
    const double hz = 0.5 * z;
    const double r = z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));
    const double w = 1.0 - hz;
    return w + (((1.0 - w) - hz) + z * r);
}
static inline __attribute__((always_inline)) double tq_flip(double v, uint64_t sign)
{
    uint64_t b;
    memcpy(&b, &v, sizeof b);
    b ^= sign;
    memcpy(&v, &b, sizeof v);
    return v;
}
static inline __attribute__((always_inline)) double tq_sin(double x)
{
    uint64_t q;
    const double r = tq_reduce(x, &q), z = r * r;
    const double v = (q & 1) ? tq_kcos(z) : tq_ksin(r, z);
    return tq_flip(v, (q & 2) << 62);
}
static inline __attribute__((always_inline)) double tq_cos(double x)
{
    uint64_t q;
    const double r = tq_reduce(x, &q), z = r * r;
    const double v = (q & 1) ? tq_ksin(r, z) : tq_kcos(z);
    return tq_flip(v, ((q + 1) & 2) << 62);
}
"""

_TRIG_LIBMVEC = r"""/* sin/cos under names gcc does not merge into a scalar sincos; their SIMD clones are glibc's
   libmvec _ZGV*_sin / _ZGV*_cos. */
extern double tq_sin(double) __asm__("sin") __attribute__((simd("notinbranch"), const, nothrow));
extern double tq_cos(double) __asm__("cos") __attribute__((simd("notinbranch"), const, nothrow));
"""

_TRIG_LIBM = "#define tq_sin sin\n#define tq_cos cos\n"

_TRIG_C = {Trig.INLINE: _TRIG_INLINE, Trig.LIBMVEC: _TRIG_LIBMVEC, Trig.LIBM: _TRIG_LIBM}


# ---------------------------------------------------------------------------- generation
@dataclass(frozen=True)
class CFragments:
    """Reusable pieces of generated C, so callers can splice their own per-step code.

    Attributes
    ----------
    prelude : str
        Includes, the definitions of ``tq_sin``/``tq_cos`` (:class:`Trig`) and the size macros
        ``TQ_NX TQ_NU TQ_NP TQ_NW TQ_NC``.
    rhs_pre : str
        ``static inline void tq_rhs_pre(const double u[TQ_NU], const double prm[TQ_NP],
        double c[TQ_NC])``: every input- and parameter-only subexpression.
    rhs_core : str
        ``static inline void tq_rhs_core(const double x[TQ_NX], const double c[TQ_NC],
        const double prm[TQ_NP], const double wind[TQ_NW], double xdot[TQ_NX])``.
    rhs : str
        ``static inline void tq_rhs(const double x[TQ_NX], const double u[TQ_NU],
        const double prm[TQ_NP], const double wind[TQ_NW], double xdot[TQ_NX])``: pre + core.
    rk4_step : str
        ``static inline void tq_rk4_step(double x[TQ_NX], const double c[TQ_NC],
        const double prm[TQ_NP], const double wind[TQ_NW], double dt)``: one classical RK4 step
        in place, 4 calls of ``tq_rhs_core``.
    n_pre : int
        ``TQ_NC``, the number of precomputed values.
    ops_pre, ops_core : dict
        :func:`sympy.count_ops` of the two parts, by operation (``ADD``, ``MUL``, ``SIN``, ...).
    """

    prelude: str
    rhs_pre: str
    rhs_core: str
    rhs: str
    rk4_step: str
    n_pre: int
    ops_pre: dict
    ops_core: dict


def _count_ops(exprs) -> dict:
    import sympy as sp

    total: dict[str, int] = {}
    for e in exprs:
        v = sp.count_ops(e, visual=True)
        for term in sp.Add.make_args(v):
            coeff, sym = term.as_coeff_Mul()
            if sym.is_Symbol:
                total[sym.name] = total.get(sym.name, 0) + int(coeff)
    return dict(sorted(total.items()))


def _split_invariant(exprs, varying):
    """Hoist the subexpressions free of ``varying`` symbols out of ``exprs``.

    Returns ``(core, pre)``: ``core`` the expressions with each maximal invariant subexpression
    replaced by a fresh symbol, ``pre`` the list of ``(symbol, expression)``. Add nodes are
    collected by their varying factor first, so the invariant coefficients of one varying
    monomial are summed into one precomputed value.
    """
    import sympy as sp

    varying = frozenset(varying)
    pre: dict = {}
    names = sp.numbered_symbols("c_", real=True)

    def invariant(e) -> bool:
        return not (e.free_symbols & varying)

    def hoist(e):
        if e.is_Atom:
            return e
        if e.could_extract_minus_sign():  # keep the sign outside, so -e and e share a value
            return -hoist(-e)
        if e not in pre:
            pre[e] = next(names)
        return pre[e]

    def factors(term):
        """(invariant factor, varying factor) of one term of a sum."""
        if term.is_Mul:
            inv = [a for a in term.args if invariant(a)]
            var = [a for a in term.args if not invariant(a)]
            return sp.Mul(*inv), sp.Mul(*var)
        return sp.Integer(1), term

    def walk(e):
        if e.is_Atom:
            return e
        if invariant(e):
            return hoist(e)
        if e.is_Add:
            groups: dict = {}
            for a in e.args:
                if invariant(a):
                    groups.setdefault(sp.Integer(1), []).append(a)
                    continue
                c, v = factors(a)
                groups.setdefault(v, []).append(c)
            terms = []
            for v, cs in groups.items():
                coeff = hoist(sp.Add(*cs))
                terms.append(coeff if v == 1 else coeff * walk(v))
            return sp.Add(*terms)
        if e.is_Mul:
            inv = [a for a in e.args if invariant(a)]
            var = [walk(a) for a in e.args if not invariant(a)]
            return hoist(sp.Mul(*inv)) * sp.Mul(*var)
        return e.func(*(walk(a) for a in e.args))

    core = [walk(e) for e in exprs]
    return core, [(s, e) for e, s in pre.items()]


class _Printer:
    """C99 printing with integer powers as products and sin/cos as ``tq_sin``/``tq_cos``."""

    def __init__(self):
        from sympy.printing.c import C99CodePrinter

        fn = {"sin": "tq_sin", "cos": "tq_cos"}

        class P(C99CodePrinter):
            def _print_Pow(self, expr):
                b, e = expr.base, expr.exp
                if e.is_Integer and 1 < abs(int(e)) <= 4:
                    s = "*".join([self.parenthesize(b, 60)] * abs(int(e)))
                    return f"({s})" if e > 0 else f"(1.0/({s}))"
                if e == -1:
                    return f"(1.0/{self.parenthesize(b, 60)})"
                return super()._print_Pow(expr)

        self._p = P({"user_functions": fn})

    def __call__(self, e) -> str:
        return self._p.doprint(e)


def _c_names():
    from .state import INPUT_NAMES, STATE_NAMES

    return (list(STATE_NAMES), list(INPUT_NAMES), ["P_" + n for n in MODEL_PARAM_NAMES], ["vw_x", "vw_y", "vw_z"])


@functools.lru_cache(maxsize=None)
def c_fragments(*, trig: Trig | str = Trig.INLINE) -> CFragments:
    """Generate the C right-hand side from :func:`tiltquad.symbolic.rhs` (see :class:`CFragments`).

    Parameters
    ----------
    trig : {"inline", "libmvec", "libm"}
        How ``tq_sin``/``tq_cos`` are defined (see :class:`Trig`).
    """
    import sympy as sp

    from . import symbolic

    S = symbolic.symbols()
    xs, us, ps, ws = _c_names()
    rename = {}
    for group, names in ((S.state, xs), (S.inputs, us), (S.params, ps), (S.wind, ws)):
        rename.update({s: sp.Symbol(n, real=True) for s, n in zip(group, names)})
    # tan θ = sin θ / cos θ, as in the numeric model; no tan in the generated code.
    tan = {sp.tan(S.state[4]): sp.sin(S.state[4]) / sp.cos(S.state[4])}
    f = [e.subs(tan).xreplace(rename) for e in symbolic.rhs()]
    varying = [rename[s] for s in S.state + S.wind]
    core, pre = _split_invariant(f, varying)

    trig = Trig(trig)
    pr = _Printer()
    # Precomputed part: one cse over all its values; out into c[k].
    pre_syms = [s for s, _ in pre]
    rep, red = sp.cse([e for _, e in pre], symbols=sp.numbered_symbols("a_"), optimizations="basic")
    body = []
    body += [f"    const double {n} = u[{k}];" for k, n in enumerate(us)]
    body += [f"    const double {n} = prm[{k}];" for k, n in enumerate(ps)]
    body += [f"    const double {s} = {pr(e)};" for s, e in rep]
    body += [f"    c[{k}] = {pr(e)};  /* {s} */" for k, (s, e) in enumerate(zip(pre_syms, red))]
    rhs_pre = ("static inline __attribute__((always_inline))\n"
               "void tq_rhs_pre(const double *restrict u, const double *restrict prm, double *restrict c)\n{\n"
               + "\n".join(_unused_ok(body)) + "\n}\n")
    ops_pre = _count_ops([e for _, e in rep] + list(red))

    rep2, red2 = sp.cse(core, symbols=sp.numbered_symbols("t_"), optimizations="basic")
    body = []
    body += [f"    const double {n} = x[{k}];" for k, n in enumerate(xs)]
    body += [f"    const double {n} = wind[{k}];" for k, n in enumerate(ws)]
    body += [f"    const double {n} = prm[{k}];" for k, n in enumerate(ps)]
    body += [f"    const double {s} = c[{k}];" for k, s in enumerate(pre_syms)]
    body += [f"    const double {s} = {pr(e)};" for s, e in rep2]
    body += [f"    xdot[{k}] = {pr(e)};" for k, e in enumerate(red2)]
    rhs_core = ("static inline __attribute__((always_inline))\n"
                "void tq_rhs_core(const double *restrict x, const double *restrict c, const double *restrict prm,\n"
                "                 const double *restrict wind, double *restrict xdot)\n{\n"
                + "\n".join(_unused_ok(body)) + "\n}\n")
    ops_core = _count_ops([e for _, e in rep2] + list(red2))

    rhs = ("static inline __attribute__((always_inline))\n"
           "void tq_rhs(const double *restrict x, const double *restrict u, const double *restrict prm,\n"
           "            const double *restrict wind, double *restrict xdot)\n{\n"
           "    double c[TQ_NC];\n    tq_rhs_pre(u, prm, c);\n    tq_rhs_core(x, c, prm, wind, xdot);\n}\n")
    prelude = ("/* Generated by tiltquad.codegen from tiltquad.symbolic.rhs(); do not edit. */\n"
               "#include <math.h>\n#include <stddef.h>\n#include <stdint.h>\n#include <string.h>\n"
               "#ifdef _OPENMP\n#include <omp.h>\n#endif\n\n"
               + _TRIG_C[trig] +
               f"\n#define TQ_NX {NX}\n#define TQ_NU {NU}\n#define TQ_NP {NP}\n#define TQ_NW {NW}\n"
               f"#define TQ_NC {len(pre)}\n")
    return CFragments(prelude=prelude, rhs_pre=rhs_pre, rhs_core=rhs_core, rhs=rhs, rk4_step=_rk4_step_c(),
                      n_pre=len(pre), ops_pre=ops_pre, ops_core=ops_core)


def _unused_ok(lines):
    """Mark the unpacked locals ``(void)`` so unused ones raise no warning."""
    out = []
    for ln in lines:
        out.append(ln)
        m = re.match(r"\s+const double (\w+) = (x|u|prm|wind|c)\[", ln)
        if m:
            out[-1] = ln + f" (void){m.group(1)};"
    return out


def _copy(dst: str, src: str, rows: int, indent: str, *, to_block: bool = False) -> str:
    """Explicit per-row copies between a block array ``B[k*TQ_BLOCK + j]`` and a lane array
    ``a[k]`` (no inner loops: gcc would not unroll them before vectorising the lane loop)."""
    if to_block:
        return "\n".join(f"{indent}{dst}[{k} * TQ_BLOCK + j] = {src}[{k}];" for k in range(rows))
    return "\n".join(f"{indent}{dst}[{k}] = {src}[{k} * TQ_BLOCK + j];" for k in range(rows))


def _rk4_step_c() -> str:
    def axpy(out, a, k, h):
        return "\n".join(f"    {out}[{i}] = {a}[{i}] + {h} * {k}[{i}];" for i in range(NX))

    fin = "\n".join(f"    x[{i}] = x[{i}] + h6 * (k1[{i}] + 2.0 * k2[{i}] + 2.0 * k3[{i}] + k4[{i}]);"
                    for i in range(NX))
    return f"""/* One classical RK4 step of size dt, in place, with the inputs (through c) held. */
static inline __attribute__((always_inline))
void tq_rk4_step(double *restrict x, const double *restrict c, const double *restrict prm,
                 const double *restrict wind, double dt)
{{
    double k1[TQ_NX], k2[TQ_NX], k3[TQ_NX], k4[TQ_NX], xt[TQ_NX];
    const double h2 = 0.5 * dt, h6 = dt / 6.0;
    tq_rhs_core(x, c, prm, wind, k1);
{axpy("xt", "x", "k1", "h2")}
    tq_rhs_core(xt, c, prm, wind, k2);
{axpy("xt", "x", "k2", "h2")}
    tq_rhs_core(xt, c, prm, wind, k3);
{axpy("xt", "x", "k3", "dt")}
    tq_rhs_core(xt, c, prm, wind, k4);
{fin}
}}
"""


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
        "__LOAD_X__": _copy("xj", "X", NX, ind), "__LOAD_U__": _copy("uj", "U", NU, ind),
        "__LOAD_P__": _copy("pj", "P", NP, ind), "__LOAD_W__": _copy("wj", "W", NW, ind),
        "__STORE_D__": _copy("D", "dj", NX, ind, to_block=True),
        "__STORE_X__": _copy("X", "xj", NX, ind, to_block=True),
    }
    if pre_per_step:
        sub["__PRE_ONCE__"] = ""
        sub["__PRE_STEP__"] = (ind + "double uj[TQ_NU];\n" + _copy("uj", "U", NU, ind) + "\n"
                               + ind + "tq_rhs_pre(uj, pj, cj);")
    else:
        sub["__PRE_ONCE__"] = ("        double C[TQ_NC * TQ_BLOCK] TQ_ALIGN;\n        #pragma GCC ivdep\n"
                               "        for (int j = 0; j < TQ_BLOCK; j++) {\n"
                               + ind + "double uj[TQ_NU], pj[TQ_NP], cj[TQ_NC];\n"
                               + _copy("uj", "U", NU, ind) + "\n" + _copy("pj", "P", NP, ind) + "\n"
                               + ind + "tq_rhs_pre(uj, pj, cj);\n"
                               + _copy("C", "cj", fr.n_pre, ind, to_block=True) + "\n        }")
        sub["__PRE_STEP__"] = _copy("cj", "C", fr.n_pre, ind)
    dyn, rk4 = _DYNAMICS, _RK4
    for k, v in sub.items():
        dyn, rk4 = dyn.replace(k, v), rk4.replace(k, v)
    helpers = _HELPERS.replace("__ABI__", _ABI_VERSION)
    return "\n".join([fr.prelude, f"#define TQ_BLOCK {block}\n", fr.rhs_pre, fr.rhs_core, fr.rhs,
                      fr.rk4_step, helpers, dyn, rk4, extra])


# ---------------------------------------------------------------------------- compilation + cache
_compile_count = 0
_lock = threading.Lock()


def compile_count() -> int:
    """How many times this process has run the C compiler for a kernel (for tests)."""
    return _compile_count


def cache_dir() -> Path:
    """Folder of compiled kernels: ``$TILTQUAD_CACHE``, else ``$XDG_CACHE_HOME/tiltquad``, else
    ``~/.cache/tiltquad``."""
    env = os.environ.get("TILTQUAD_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "tiltquad"


class CacheIntegrityError(OSError):
    """A cached artefact whose bytes do not match their recorded SHA-256 (or have none)."""


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def _unsafe_chain(folder: Path) -> str | None:
    """Why ``folder`` or one of its parents lets another user replace what lies below it (None if
    none does): each must be owned by root or the user and, if writable by group or others, sticky.
    Both the path as given and its resolved form are walked, so a symbolic link is judged by the
    folder that holds it and by the folders it leads to."""
    uid = _uid()
    if uid is None:  # pragma: no cover  (no POSIX ownership to check)
        return None
    given = Path(os.path.abspath(folder))
    real = Path(os.path.realpath(given))
    for p in dict.fromkeys([given, *given.parents, real, *real.parents]):
        try:
            st = os.stat(p)
        except OSError as exc:
            return f"{p} cannot be inspected ({exc.strerror or exc})"
        if st.st_uid not in (0, uid):
            return f"{p} is owned by uid {st.st_uid}"
        if st.st_mode & 0o022 and not st.st_mode & stat.S_ISVTX:
            return f"{p} is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _unsafe_folder(folder: Path) -> str | None:
    """Why ``folder`` is not a private cache folder, or None if it is one."""
    try:
        st = os.lstat(folder)
    except OSError as exc:
        return f"cannot be inspected ({exc.strerror or exc})"
    uid = _uid()
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if uid is not None and st.st_uid != uid:
        return f"is owned by uid {st.st_uid}, not {uid}"
    if uid is not None and st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    why = _unsafe_chain(folder.parent)
    if why:
        return f"lies below a folder others can change: {why}"
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable"
    return None


def _claim(folder: Path) -> str | None:
    """Create ``folder`` (mode 0700) if missing; None if it is then a private cache folder, else why not."""
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        try:
            folder.mkdir(mode=0o700)
            os.chmod(folder, 0o700)  # what mkdir made is 0700 minus the umask
        except FileExistsError:
            pass
    except OSError:
        return "is not writable"
    return _unsafe_folder(folder)


_private: dict = {}
_private_lock = threading.Lock()


def _private_cache(root: str | os.PathLike | None = None) -> Path:
    """The private cache folder to use for ``root`` (default :func:`cache_dir`).

    ``root`` itself where it is (or can be created as) a private folder (see the module notes),
    else ``$TMPDIR/tiltquad-cache-<uid>`` if that is private, else a new folder from
    :func:`tempfile.mkdtemp`; each fallback warns once per process. Raises OSError where the
    temporary folder itself is not safe (then nothing is cached).
    """
    root = Path(root).expanduser() if root is not None else cache_dir()
    tmpdir = Path(tempfile.gettempdir())
    memo = (str(root), str(tmpdir))
    with _private_lock:
        known = _private.get(memo)
        if known is not None and _unsafe_folder(known) is None:
            return known
        why = _claim(root)
        if why is None:
            _private[memo] = root
            return root
        why = why if why == "is not writable" else f"is refused: it {why}"
        unsafe_tmp = _unsafe_chain(tmpdir)
        if unsafe_tmp:
            raise OSError(f"no private cache folder: {root} {why}, and the temporary folder is not "
                          f"safe ({unsafe_tmp})")
        fixed = tmpdir / f"tiltquad-cache-{_uid() if _uid() is not None else 'user'}"
        fixed_why = _claim(fixed)
        if fixed_why is None:
            folder, note = fixed, ""
        else:
            folder = Path(tempfile.mkdtemp(prefix=f"{fixed.name}-", dir=tmpdir))
            note = f" ({fixed} is refused: it {fixed_why})"
        warnings.warn(f"tiltquad.codegen: cache folder {root} {why}; using {folder}{note}", RuntimeWarning,
                      stacklevel=4)
        _private[memo] = folder
        return folder


#: Largest cached file read (the kernel library is ~0.3 MB).
_MAX_CACHED_BYTES = 64 << 20


def _read_regular(path: Path, limit: int = _MAX_CACHED_BYTES) -> bytes:
    """The bytes of ``path`` if it is a regular file (not followed through a symbolic link) of at
    most ``limit`` bytes; OSError otherwise."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags)
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(f"{path} is not a regular file")
        if st.st_size > limit:
            raise OSError(f"{path} is larger than {limit} bytes")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OSError(f"{path} is larger than {limit} bytes")
    return data


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_HEX64 = re.compile(r"[0-9a-f]{64}")


def _read_verified(path: Path, digest: str | None) -> bytes:
    """The bytes of ``path`` if their SHA-256 is ``digest``; :class:`CacheIntegrityError` if not."""
    if not isinstance(digest, str) or not _HEX64.fullmatch(digest):
        raise CacheIntegrityError(f"{path} has no recorded SHA-256")
    data = _read_regular(path)
    if _sha256(data) != digest:
        raise CacheIntegrityError(f"{path} does not match its recorded SHA-256")
    return data


@functools.lru_cache(maxsize=None)
def _compiler(cc: str | None) -> tuple[tuple[str, ...], str] | None:
    """``(command, version text)`` of the C compiler, or None where none runs."""
    import shlex

    candidates = [shlex.split(cc)] if cc else [["cc"], ["gcc"], ["clang"]]
    for cmd in candidates:
        if not cmd or shutil.which(cmd[0]) is None:
            continue
        try:
            res = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if res.returncode == 0:
            return tuple(cmd), res.stdout.strip()
    return None


def _is_gcc(version: str) -> bool:
    return "clang" not in version.lower() and ("gcc" in version.lower() or "Free Software Foundation" in version)


def _file_digest(h, path: Path) -> None:
    h.update(path.name.encode())
    h.update(path.read_bytes())


@functools.lru_cache(maxsize=None)
def _generator_digest() -> str:
    """Digest of everything the generated source is a function of: this generator, the symbolic
    model and the SymPy version. Cheap (no SymPy import), so a cached start never derives."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in ("codegen.py", "symbolic.py", "state.py"):
        _file_digest(h, here / name)
    try:
        h.update(importlib.metadata.version("sympy").encode())
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        h.update(b"sympy-unknown")
    return h.hexdigest()


@dataclass(frozen=True)
class _Variant:
    """One way of building the library: generator options and compiler flags."""

    trig: Trig
    flags: tuple[str, ...]
    block: int = BLOCK
    pre_per_step: bool = False
    extra: str = ""


def _variants(flags: tuple[str, ...] | None, trig: Trig | None) -> list[_Variant]:
    """The builds to try, best first; the first that compiles and loads is used."""
    native_x86 = COMPILE_FLAGS
    native = tuple(f for f in COMPILE_FLAGS if not f.startswith("-mprefer"))
    portable = ("-O3", "-fPIC", "-shared", "-std=gnu11", "-fno-math-errno")
    if flags is not None:
        chain = [(t, tuple(flags)) for t in (Trig.INLINE, Trig.LIBM)]
    else:
        chain = [
            (Trig.INLINE, native_x86),              # x86-64 with FMA (AVX2 or AVX-512)
            (Trig.INLINE, native),                  # other CPUs with FMA (aarch64, ...)
            (Trig.LIBM, portable + ("-fopenmp",)),  # no FMA: libm sin/cos, scalar
            (Trig.LIBM, portable),                  # no OpenMP either
        ]
    if trig is not None:
        chain = [(trig, f) for f in dict.fromkeys(f for _, f in chain)]
    return [_Variant(t, f) for t, f in chain]


def _link_flags() -> list[str]:
    # -z defs: an unresolved symbol (no libmvec, no libgomp) fails the build, not the load.
    return ["-Wl,-z,defs", "-lm"] if sys.platform.startswith("linux") else ["-lm"]


@functools.lru_cache(maxsize=None)
def _cpu_id() -> str:
    """The CPU's model and feature flags: ``-march=native`` code must not be reused on another
    CPU sharing the cache folder (a network home, a container image)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            text = fh.read(1 << 16)
    except OSError:
        return platform.processor()
    keep = []
    for key in ("model name", "flags", "Features", "CPU implementer", "CPU part"):
        m = re.search(rf"^{key}\s*:\s*(.*)$", text, re.MULTILINE)
        if m:
            keep.append(m.group(1).strip())
    return "|".join(keep) or platform.processor()


def _build_key(variant: _Variant, compiler: tuple[tuple[str, ...], str]) -> str:
    h = hashlib.sha256()
    for part in (_ABI_VERSION, _generator_digest(), repr(variant), " ".join(compiler[0]), compiler[1],
                 " ".join(_link_flags()), sys.platform, platform.machine(), _cpu_id(),
                 platform.python_implementation()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


_LIB = "tiltquad_kernel.so"
_SRC = "tiltquad_kernel.c"
_META = "meta.json"
_FAILED = "failed.txt"
_DIGESTS = "sha256.json"  # {"sha256": {file name: hex digest}} of the library and its source


def _recorded_digest(folder: Path, name: str) -> str | None:
    """The SHA-256 that ``folder``'s ``sha256.json`` records for ``name`` (None if none)."""
    try:
        doc = json.loads(_read_regular(folder / _DIGESTS, 1 << 16))
    except (OSError, ValueError):
        return None
    table = doc.get("sha256") if isinstance(doc, dict) else None
    return table.get(name) if isinstance(table, dict) else None


def _dlopen_verified(folder: Path) -> ctypes.CDLL:
    """Load ``folder``'s library only if its bytes match the recorded SHA-256.

    The checked bytes are written to a new file (0600, unique name) in the private cache folder
    and that file is loaded, then unlinked: what ``dlopen`` maps is what was hashed (only the user
    can write there between the two), a later change of the cached file cannot alter a loaded
    library, and each load gets a fresh path (``dlopen`` would return an earlier library of the
    same path).
    """
    data = _read_verified(folder / _LIB, _recorded_digest(folder, _LIB))
    fd, tmp = tempfile.mkstemp(prefix=".load-", suffix=".so", dir=folder.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return ctypes.CDLL(tmp)
    finally:
        os.unlink(tmp)


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    dp, L, I, D = ctypes.c_void_p, ctypes.c_long, ctypes.c_int, ctypes.c_double
    lib.tq_dynamics_soa.argtypes = [L, dp, dp, dp, dp, dp, I]
    lib.tq_dynamics_soa.restype = None
    lib.tq_rk4_soa.argtypes = [L, L, D, dp, dp, dp, dp, I]
    lib.tq_rk4_soa.restype = None
    lib.tq_dynamics.argtypes = [L] + [dp, L, L] * 5 + [I]
    lib.tq_dynamics.restype = None
    lib.tq_rk4.argtypes = [L, L, D] + [dp, L, L] * 4 + [I]
    lib.tq_rk4.restype = None
    lib.tq_sincos_array.argtypes = [L, dp, dp, dp]
    lib.tq_sincos_array.restype = None
    for name in ("tq_abi_version", "tq_block_size", "tq_n_pre", "tq_max_threads"):
        getattr(lib, name).argtypes = []
        getattr(lib, name).restype = I
    if lib.tq_abi_version() != int(_ABI_VERSION):
        raise OSError(f"kernel ABI {lib.tq_abi_version()} != {_ABI_VERSION}")
    return lib


def _compile_into(folder: Path, variant: _Variant, compiler) -> tuple[float, str]:
    """Generate and compile into ``folder``; returns (seconds, vectorisation report)."""
    global _compile_count
    t0 = time.perf_counter()
    src = generate_c_source(block=variant.block, trig=variant.trig,
                            pre_per_step=variant.pre_per_step, extra=variant.extra)
    (folder / _SRC).write_text(src, encoding="utf-8")
    gen_seconds = time.perf_counter() - t0
    # gcc reports the loops it vectorised (kept in meta.json); clang has no -fopt-info.
    report_flag = ["-fopt-info-vec-optimized"] if _is_gcc(compiler[1]) else []
    cmd = [*compiler[0], *variant.flags, *report_flag, "-o", str(folder / _LIB), str(folder / _SRC), *_link_flags()]
    with _lock:
        _compile_count += 1
    t1 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    cc_seconds = time.perf_counter() - t1
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr.strip()[-3000:]}")
    report = "\n".join(ln.replace(str(folder / _SRC), _SRC) for ln in res.stderr.splitlines()
                       if "vectorized" in ln)
    meta = {
        "abi": _ABI_VERSION, "variant": dataclasses.asdict(variant), "command": cmd,
        "compiler": compiler[1].splitlines()[0] if compiler[1] else "", "generator": _generator_digest(),
        "source_sha256": hashlib.sha256(src.encode()).hexdigest(),
        "generate_seconds": gen_seconds, "compile_seconds": cc_seconds, "vectorization": report,
        "created": time.time(),
    }
    (folder / _META).write_text(json.dumps(meta, indent=1), encoding="utf-8")
    digests = {name: _sha256(_read_regular(folder / name)) for name in (_LIB, _SRC)}
    atomic_write_text(folder / _DIGESTS, json.dumps({"sha256": digests}, indent=1))
    return gen_seconds + cc_seconds, report


def _load_or_build(root: Path, variant: _Variant, compiler):
    """Load the cached library for ``variant`` or build it (atomically). Returns
    ``(lib, folder, compiled, seconds)``; raises RuntimeError/OSError when this variant fails."""
    key = _build_key(variant, compiler)
    final = root / key
    if (final / _FAILED).exists():
        raise RuntimeError((final / _FAILED).read_text(encoding="utf-8", errors="replace"))
    if (final / _LIB).exists() and (final / _META).exists():
        try:
            return _bind(_dlopen_verified(final)), final, False, 0.0
        except (OSError, AttributeError) as exc:
            # A broken entry (altered, truncated by a crash, foreign file): move it aside, rebuild.
            if isinstance(exc, CacheIntegrityError):
                warnings.warn(f"tiltquad.codegen: {exc}; not loaded, discarding the entry and rebuilding",
                              RuntimeWarning, stacklevel=4)
            trash = root / f".broken-{key}-{os.getpid()}-{time.monotonic_ns()}"
            try:
                os.rename(final, trash)
                shutil.rmtree(trash, ignore_errors=True)
            except OSError:
                pass
    tmp = Path(tempfile.mkdtemp(prefix=f".build-{key}-", dir=root))
    try:
        try:
            seconds, _ = _compile_into(tmp, variant, compiler)
        except (RuntimeError, subprocess.SubprocessError, OSError) as exc:
            # Remember the failure so later processes skip this variant at once.
            (tmp / _FAILED).write_text(str(exc), encoding="utf-8")
            try:
                os.rename(tmp, final)
            except OSError:
                pass
            raise RuntimeError(str(exc)) from None
        try:
            os.rename(tmp, final)        # atomic publish; fails if another process won
        except OSError:
            if not (final / _LIB).exists():
                raise
        lib = _bind(_dlopen_verified(final))
        return lib, final, True, seconds
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------- numpy fallback
@functools.lru_cache(maxsize=None)
def _numpy_rhs():
    """The same SymPy right-hand side through :func:`sympy.lambdify` (numpy, cse), on rows:
    ``f(x_rows (12, N), u_rows (8, N), p_rows (12, N), w_rows (3, N)) -> (12, N)``."""
    import sympy as sp

    from . import symbolic

    S = symbolic.symbols()
    f = sp.lambdify((S.state, S.inputs, S.params, S.wind), list(symbolic.rhs()), modules="numpy", cse=True)

    def rhs(x, u, p, w):
        out = np.empty_like(x)
        for k, row in enumerate(f(x, u, p, w)):
            out[k] = row
        return out

    return rhs


def _numpy_rk4(x, u, p, w, dt, steps):
    f = _numpy_rhs()
    h2, h6 = 0.5 * dt, dt / 6.0
    for _ in range(steps):
        k1 = f(x, u, p, w)
        k2 = f(x + h2 * k1, u, p, w)
        k3 = f(x + h2 * k2, u, p, w)
        k4 = f(x + dt * k3, u, p, w)
        x = x + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


# ---------------------------------------------------------------------------- the kernel object
def _usable(a: np.ndarray, in_place: str | None = None) -> np.ndarray:
    """``a`` itself if C can address it by element strides, else a contiguous copy (or, for an
    array named ``in_place`` that must be written in place, a ValueError)."""
    if a.flags.aligned and all(st % 8 == 0 for st in a.strides):
        return a
    if in_place:
        raise ValueError(f"{in_place} must be addressable in place (aligned float64 elements)")
    return np.ascontiguousarray(a)


def _vehicles(a, rows: int, name: str, n: int | None) -> np.ndarray:
    """A float64 view (N, rows) of ``a`` given as (N, rows), (1, rows) or (rows,): no copy where
    possible, one row broadcast to N vehicles with a zero stride."""
    from .errors import InputError

    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real float64 array, got {type(a).__name__}") from None
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != rows:
        raise InputError(f"{name} must have shape (N, {rows}) or ({rows},), got {a.shape}")
    if n is not None and a.shape[0] != n:
        if a.shape[0] != 1:
            raise InputError(f"{name} has {a.shape[0]} rows, expected 1 or N = {n}")
        a = np.broadcast_to(a, (n, rows))
    return _usable(a)


def _param_vehicles(params, n: int) -> np.ndarray:
    """Parameters as a (N, 12) view: a VehicleParams, a sequence of them, or an array (12,) or
    (N, 12) in :data:`MODEL_PARAM_NAMES` order."""
    if isinstance(params, VehicleParams):
        return _vehicles([getattr(params, k) for k in MODEL_PARAM_NAMES], NP, "params", n)
    if isinstance(params, (list, tuple)) and params and all(isinstance(p, VehicleParams) for p in params):
        return _vehicles([[getattr(p, k) for k in MODEL_PARAM_NAMES] for p in params], NP, "params", n)
    return _vehicles(params, NP, "params", n)


def _soa(a, rows: int, name: str, n: int | None, *, in_place: bool = False) -> np.ndarray:
    """The (N, rows) view of a structure-of-arrays ndarray (rows, N) (any float64 strides)."""
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 2 and a.shape[0] == rows
            and (n is None or a.shape[1] == n)):
        want = f"({rows}, {'N' if n is None else n})"
        raise ValueError(f"{name} must be a float64 array of shape {want}, got "
                         f"{getattr(a, 'dtype', type(a).__name__)} {getattr(a, 'shape', '')}")
    return _usable(a.T, name if in_place else None)


def _strides(v: np.ndarray) -> tuple[int, int, int]:
    """(address, component stride, vehicle stride) in elements of an (N, rows) view."""
    return v.ctypes.data, v.strides[1] // 8, v.strides[0] // 8


def _writable_target(v: np.ndarray, name: str, inputs) -> None:
    if not v.flags.writeable or (v.shape[0] > 1 and v.strides[0] == 0):
        raise ValueError(f"{name} must be a writable array with one row per vehicle")
    for other in inputs:
        if other is not None and np.may_share_memory(v, other):
            raise ValueError(f"{name} must not overlap the other arrays")


class Kernel:
    """Batched model evaluation for N vehicles, compiled C (``backend == "c"``) or numpy.

    Obtain one with :func:`load_kernel`. ``x`` is ``(N, 12)`` (:data:`tiltquad.state.STATE_NAMES`),
    ``u`` ``(N, 8)`` or ``(8,)``, ``params`` a :class:`~tiltquad.params.VehicleParams`, a
    sequence of N of them, or an array ``(12,)``/``(N, 12)`` in
    :data:`tiltquad.state.MODEL_PARAM_NAMES` order, ``wind`` ``(N, 3)``/``(3,)`` inertial air
    velocity (m/s) or None. float64 throughout.

    Attributes
    ----------
    backend : Backend
    reason : str or None
        Why the numpy fallback is used (None for the C backend).
    path : Path or None
        The cache folder of the compiled library (source, library, ``meta.json``).
    compiled : bool
        True if this load ran the compiler; False if it loaded the library from the cache.
    compile_seconds, load_seconds : float
        Generation + compilation time of this load (0 when cached) and the whole load time.
    block : int
        Vehicles per SIMD block.
    """

    def __init__(self, *, backend: Backend, lib=None, path=None, compiled=False, compile_seconds=0.0,
                 load_seconds=0.0, reason=None, variant: _Variant | None = None):
        self.backend = Backend(backend)
        self._lib = lib
        self.path = path
        self.compiled = compiled
        self.compile_seconds = compile_seconds
        self.load_seconds = load_seconds
        self.reason = reason
        self.variant = variant
        self.block = lib.tq_block_size() if lib is not None else 1

    def __repr__(self) -> str:
        where = f" at {self.path}" if self.path else f" ({self.reason})" if self.reason else ""
        return f"Kernel(backend={self.backend.value!r}{where})"

    @property
    def lib(self) -> ctypes.CDLL | None:
        """The loaded shared library (None for numpy), for functions added with ``extra`` C."""
        return self._lib

    @property
    def meta(self) -> dict:
        """``meta.json`` of the compiled library (command, compiler, vectorisation report)."""
        if self.path is None:
            return {}
        return json.loads((self.path / _META).read_text(encoding="utf-8"))

    @property
    def source(self) -> str | None:
        """The generated C source of the loaded library."""
        return None if self.path is None else (self.path / _SRC).read_text(encoding="utf-8")

    # -------------------------------------------------------------- the calls, on (N, rows) views
    @staticmethod
    def _threads(n_threads) -> int:
        from .errors import InputError

        if n_threads is None:
            return 0
        if isinstance(n_threads, bool) or not isinstance(n_threads, (int, np.integer)) or n_threads < 1:
            raise InputError(f"n_threads must be None or an int >= 1, got {n_threads!r}")
        return int(n_threads)

    def _dynamics(self, x, u, p, w, out, n_threads) -> np.ndarray:
        nt = self._threads(n_threads)
        _writable_target(out, "out", (x, u, p, w))
        n = x.shape[0]
        if n == 0:
            return out
        if self._lib is None:
            wr = np.zeros((NW, n)) if w is None else w.T
            out.T[...] = _numpy_rhs()(x.T, u.T, p.T, wr)
            return out
        wd = (None, 0, 0) if w is None else _strides(w)
        self._lib.tq_dynamics(n, *_strides(x), *_strides(u), *_strides(p), *wd, *_strides(out), nt)
        return out

    def _rk4(self, x, u, p, w, dt, steps, n_threads) -> np.ndarray:
        from .errors import InputError

        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise InputError(f"steps must be an int >= 0, got {steps!r}")
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise InputError(f"dt must be a real number, got {dt!r}") from None
        if not np.isfinite(dt):
            raise InputError(f"dt must be finite, got {dt!r}")
        nt = self._threads(n_threads)
        _writable_target(x, "x", (u, p, w))
        n = x.shape[0]
        if n == 0 or steps == 0:
            return x
        if self._lib is None:
            wr = np.zeros((NW, n)) if w is None else w.T
            x.T[...] = _numpy_rk4(np.array(x.T), u.T, p.T, wr, dt, int(steps))
            return x
        wd = (None, 0, 0) if w is None else _strides(w)
        self._lib.tq_rk4(n, int(steps), dt, *_strides(x), *_strides(u), *_strides(p), *wd, nt)
        return x

    # -------------------------------------------------------------- (N, k) entry points
    def dynamics(self, x, u, params, wind=None, *, n_threads=None) -> np.ndarray:
        """``xdot = f(x, u)`` for N vehicles, (N, 12); equal to :func:`tiltquad.model.dynamics`
        row by row to rounding (see the module notes). Reads the arrays in place (any strides;
        one row or ``(k,)`` broadcasts to all vehicles)."""
        xv = _vehicles(x, NX, "x", None)
        n = xv.shape[0]
        uv, pv = _vehicles(u, NU, "u", n), _param_vehicles(params, n)
        wv = None if wind is None else _vehicles(wind, NW, "wind", n)
        return self._dynamics(xv, uv, pv, wv, np.empty((n, NX)), n_threads)

    def rk4(self, x0, u, params, *, dt: float, steps: int, wind=None, n_threads=None) -> np.ndarray:
        """The state (N, 12) after ``steps`` classical RK4 steps of size ``dt`` (s) from ``x0``,
        with the inputs, parameters and wind of each vehicle held constant (``x0`` is copied,
        never modified)."""
        xv = np.array(_vehicles(x0, NX, "x0", None), order="C", copy=True)
        n = xv.shape[0]
        uv, pv = _vehicles(u, NU, "u", n), _param_vehicles(params, n)
        wv = None if wind is None else _vehicles(wind, NW, "wind", n)
        return self._rk4(xv, uv, pv, wv, dt, steps, n_threads)

    # -------------------------------------------------------------- structure-of-arrays entry points
    def dynamics_soa(self, x, u, prm, wind=None, *, out=None, n_threads=None) -> np.ndarray:
        """``xdot`` (12, N) from structure-of-arrays ndarrays ``x`` (12, N), ``u`` (8, N),
        ``prm`` (12, N), ``wind`` (3, N) or None (float64, any strides: a zero vehicle stride
        broadcasts), into ``out`` (12, N) if given. No copies."""
        xv = _soa(x, NX, "x", None)
        n = xv.shape[0]
        uv, pv = _soa(u, NU, "u", n), _soa(prm, NP, "prm", n)
        wv = None if wind is None else _soa(wind, NW, "wind", n)
        if out is None:
            out = np.empty((NX, n))
        ov = _soa(out, NX, "out", n, in_place=True)
        self._dynamics(xv, uv, pv, wv, ov, n_threads)
        return out

    def rk4_soa(self, x, u, prm, wind=None, *, dt: float, steps: int, n_threads=None) -> np.ndarray:
        """``steps`` RK4 steps of size ``dt`` **in place** on the structure-of-arrays state ``x``
        (12, N), with ``u`` (8, N), ``prm`` (12, N) and ``wind`` (3, N) or None held (float64, any
        strides). Returns ``x``."""
        xv = _soa(x, NX, "x", None, in_place=True)
        n = xv.shape[0]
        uv, pv = _soa(u, NU, "u", n), _soa(prm, NP, "prm", n)
        wv = None if wind is None else _soa(wind, NW, "wind", n)
        self._rk4(xv, uv, pv, wv, dt, steps, n_threads)
        return x

    def sincos(self, a) -> tuple[np.ndarray, np.ndarray]:
        """``(sin a, cos a)`` through the kernel's own ``tq_sin``/``tq_cos`` (numpy for the
        fallback): the trigonometry the compiled model uses, exposed for tests."""
        a = np.array(a, dtype=np.float64, order="C", copy=True).ravel()
        if self._lib is None:
            return np.sin(a), np.cos(a)
        s, c = np.empty_like(a), np.empty_like(a)
        self._lib.tq_sincos_array(a.size, a.ctypes.data, s.ctypes.data, c.ctypes.data)
        return s, c

    @property
    def max_threads(self) -> int:
        """Threads a call with ``n_threads=None`` uses (OpenMP default; 1 for numpy)."""
        return self._lib.tq_max_threads() if self._lib is not None else 1


_kernels: dict = {}
_load_lock = threading.RLock()


def load_kernel(*, backend: Backend | str | None = None, cache: str | os.PathLike | None = None,
                trig: Trig | str | None = None, flags: tuple[str, ...] | None = None,
                rebuild: bool = False, reload: bool = False) -> Kernel:
    """The batched kernel: compiled C from the cache, compiled now, or the numpy fallback.

    Parameters
    ----------
    backend : {"c", "numpy"}, optional
        Force a backend. Default: ``$TILTQUAD_BACKEND`` if set, else ``"c"`` with the numpy
        fallback (and a :class:`RuntimeWarning` naming the reason) where no compiler works.
        ``"c"`` given explicitly raises instead of falling back.
    cache : path, optional
        Cache folder (default :func:`cache_dir`); used only if private (see the module notes),
        else a private temporary folder, with a warning.
    trig : {"inline", "libmvec", "libm"}, optional
        Only builds with this sin/cos (:class:`Trig`); default: inline where the CPU has FMA,
        else libm.
    flags : tuple of str, optional
        Compiler flags instead of :data:`COMPILE_FLAGS` (must produce a shared library).
    rebuild : bool
        Compile again even if the cache holds the library (and forget recorded failures).
    reload : bool
        Look at the cache again instead of returning this process's kernel.

    Notes
    -----
    The cache key covers the generator and model sources, the SymPy version, the generator
    options, the flags, the compiler's ``--version`` and the platform; each entry is built in a
    temporary folder and renamed into place, so concurrent processes never see a partial one.
    """
    from .errors import InputError

    env = os.environ.get("TILTQUAD_BACKEND")
    explicit = backend is not None
    try:
        backend = Backend(backend if explicit else (env or "c"))
    except ValueError:
        got = backend if explicit else env
        raise InputError(f"backend must be one of {[b.value for b in Backend]}, got {got!r}") from None
    root = Path(cache).expanduser() if cache is not None else cache_dir()
    memo = (backend, str(root), None if trig is None else Trig(trig), None if flags is None else tuple(flags))
    with _load_lock:
        return _load(memo, backend, root, explicit, trig, flags, rebuild, reload)


def _first_error(exc: BaseException) -> str:
    """The informative line of a failed build: the compiler's first ``error`` line."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    for ln in lines:
        if "error" in ln.lower() and not ln.endswith(":"):
            return ln
    return lines[-1] if lines else repr(exc)


def _load(memo, backend, root, explicit, trig, flags, rebuild, reload) -> Kernel:
    if not (reload or rebuild) and memo in _kernels:
        return _kernels[memo]
    t0 = time.perf_counter()
    if backend is Backend.NUMPY:
        k = Kernel(backend=Backend.NUMPY, reason="numpy backend requested", load_seconds=0.0)
        _kernels[memo] = k
        return k
    compiler = _compiler(os.environ.get("CC"))
    errors = []
    if compiler is None:
        errors.append("no C compiler found (set CC, or install gcc)")
    else:
        variants = _variants(None if flags is None else tuple(flags), None if trig is None else Trig(trig))
        try:
            root = _private_cache(root)
        except OSError as exc:
            errors.append(str(exc))
            variants = []
        for variant in variants:
            if rebuild:
                shutil.rmtree(root / _build_key(variant, compiler), ignore_errors=True)
            try:
                lib, folder, compiled, seconds = _load_or_build(root, variant, compiler)
            except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
                errors.append(f"{variant.trig.value} build: {_first_error(exc)}")
                continue
            k = Kernel(backend=Backend.C, lib=lib, path=folder, compiled=compiled, compile_seconds=seconds,
                       load_seconds=time.perf_counter() - t0, variant=variant)
            _kernels[memo] = k
            return k
    reason = "; ".join(errors)
    if explicit:
        raise RuntimeError(f"cannot build the C kernel: {reason}")
    warnings.warn(f"tiltquad.codegen: using the numpy fallback ({reason})", RuntimeWarning, stacklevel=3)
    k = Kernel(backend=Backend.NUMPY, reason=reason, load_seconds=time.perf_counter() - t0)
    _kernels[memo] = k
    return k


def _load_variant(variant: _Variant, *, cache: str | os.PathLike | None = None) -> Kernel:
    """A kernel for one explicit build (benchmarks compare builds); raises if it fails."""
    compiler = _compiler(os.environ.get("CC"))
    if compiler is None:
        raise RuntimeError("no C compiler found (set CC, or install gcc)")
    t0 = time.perf_counter()
    lib, folder, compiled, seconds = _load_or_build(_private_cache(cache), variant, compiler)
    return Kernel(backend=Backend.C, lib=lib, path=folder, compiled=compiled, compile_seconds=seconds,
                  load_seconds=time.perf_counter() - t0, variant=variant)


def batch_dynamics(x, u, params, wind=None, *, n_threads=None) -> np.ndarray:
    """``xdot`` (N, 12) for N vehicles with :func:`load_kernel`'s kernel; see :meth:`Kernel.dynamics`."""
    return load_kernel().dynamics(x, u, params, wind, n_threads=n_threads)


def batch_rk4(x0, u, params, *, dt: float, steps: int, wind=None, n_threads=None) -> np.ndarray:
    """State (N, 12) after ``steps`` RK4 steps of ``dt`` with held inputs; see :meth:`Kernel.rk4`."""
    return load_kernel().rk4(x0, u, params, dt=dt, steps=steps, wind=wind, n_threads=n_threads)

"""C fragments printed from the symbolic twin: the right-hand side as inline C functions.

:func:`c_fragments` takes :func:`tiltquad.symbolic.rhs`, hoists what depends only on the inputs
and the parameters into ``tq_rhs_pre`` (:func:`split_invariant`), eliminates common
subexpressions (:func:`sympy.cse`) and prints C99 (:func:`sympy.printing.c.ccode`) with
``tq_sin``/``tq_cos`` as chosen by :class:`Trig`. Sizes: state ``TQ_NX = 12``, inputs
``TQ_NU = 8``, parameters ``TQ_NP = 12`` (:data:`tiltquad.state.MODEL_PARAM_NAMES`), wind
``TQ_NW = 3`` (inertial air velocity, m/s), float64 throughout. Why it is shaped so:
``docs/performance.md``.
"""

from __future__ import annotations

import enum
import functools
import re
from dataclasses import dataclass

from ..state import INPUT_NAMES, MODEL_PARAM_NAMES, STATE_NAMES

__all__ = ["Trig", "CFragments", "c_fragments", "c_full_rhs", "split_invariant", "NX", "NU", "NP", "NW", "NP_FULL"]

#: State, input, parameter and wind sizes of the generated functions.
NX, NU, NP, NW = 12, 8, 12, 3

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


def split_invariant(exprs, varying):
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

    from .. import symbolic

    S = symbolic.symbols()
    xs, us, ps, ws = _c_names()
    rename = {}
    for group, names in ((S.state, xs), (S.inputs, us), (S.params, ps), (S.wind, ws)):
        rename.update({s: sp.Symbol(n, real=True) for s, n in zip(group, names)})
    # tan θ = sin θ / cos θ, as in the numeric model; no tan in the generated code.
    tan = {sp.tan(S.state[4]): sp.sin(S.state[4]) / sp.cos(S.state[4])}
    f = [e.subs(tan).xreplace(rename) for e in symbolic.rhs()]
    varying = [rename[s] for s in S.state + S.wind]
    core, pre = split_invariant(f, varying)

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
    prelude = ("/* Generated by tiltquad.compiled from tiltquad.symbolic.rhs(); do not edit. */\n"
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



#: Parameters of the ``"full"`` fidelity: :data:`NP` model parameters, then ``JM_t``.
NP_FULL = NP + 1


@functools.lru_cache(maxsize=None)
def c_full_rhs() -> str:
    """The ``"full"`` fidelity's right-hand side printed from :func:`tiltquad.symbolic.rhs_full`:

    ``static inline void tq_rhs_full(const double x_[12], const double u_[8], const double ur_[8],
    const double aa_[4], const double prm_[13], const double wind_[3], double xdot[12])`` (the
    arrays' names end in ``_``: the state has a ``u``) with
    ``ur = Ω̇1..4, α̇1..4`` (rad/s², rad/s), ``aa = α̈1..4`` (rad/s²) and ``prm`` the
    :data:`~tiltquad.state.MODEL_PARAM_NAMES` then ``JM_t``. The body rates are printed as the
    moment balance of :func:`tiltquad.symbolic.full_terms` at ``ω̇ = 0`` (``τ``) and the entries of
    ``J(α)``, solved by the adjugate in C; the other nine rows are :func:`~tiltquad.symbolic.rhs_full`'s.
    One :func:`sympy.cse` over all of them (no invariant split: the inputs change at every RK4
    stage); uses ``tq_sin``/``tq_cos`` of the prelude.
    """
    import sympy as sp

    from .. import symbolic

    S = symbolic.symbols()
    xs, us, ps, ws = _c_names()
    urs = [f"Omegadot{i}" for i in range(1, 5)] + [f"alphadot{i}" for i in range(1, 5)]
    aas = [f"alphaddot{i}" for i in range(1, 5)]
    ps = ps + ["P_JM_t"]
    rename = {}
    for group, names in ((S.state, xs), (S.inputs, us), (S.u_rate, urs), (S.alpha_accel, aas),
                         (S.full_params, ps), (S.wind, ws)):
        rename.update({s: sp.Symbol(n, real=True) for s, n in zip(group, names)})
    tan = {sp.tan(S.state[4]): sp.sin(S.state[4]) / sp.cos(S.state[4])}
    # The body rates as J(α) ω̇ = τ, solved in C by the adjugate of J(α) = [[A, 0, E], [0, B, F],
    # [E, F, C]] (J_xy = 0 for every tilt): fewer operations than printing rhs_full's solution.
    T = symbolic.full_terms()
    J = T["J_alpha"]
    assert J[0, 1] == 0 and J[1, 0] == 0
    tau = -T["balance"].xreplace({d: 0 for d in S.state_dot[0:3]})
    f = list(tau) + [J[0, 0], J[1, 1], J[2, 2], J[0, 2], J[1, 2]] + list(symbolic.rhs_full()[3:, :])
    f = [e.subs(tan).xreplace(rename) for e in f]
    rep, red = sp.cse(f, symbols=sp.numbered_symbols("f_"), optimizations="basic")
    pr = _Printer()
    body = []
    for arr, names in (("x_", xs), ("u_", us), ("ur_", urs), ("aa_", aas), ("prm_", ps), ("wind_", ws)):
        body += [f"    const double {n} = {arr}[{k}];" for k, n in enumerate(names)]
    body += [f"    const double {s} = {pr(e)};" for s, e in rep]
    names = ["tau_x", "tau_y", "tau_z", "J_A", "J_B", "J_C", "J_E", "J_F"]
    body += [f"    const double {n} = {pr(e)};" for n, e in zip(names, red[:8])]
    body += ["    const double i00 = J_B * J_C - J_F * J_F, i11 = J_A * J_C - J_E * J_E, i22 = J_A * J_B;",
             "    const double i01 = J_E * J_F, i02 = -(J_B * J_E), i12 = -(J_A * J_F);",
             "    const double idet = 1.0 / (J_A * i00 + J_E * i02);",
             "    xdot[0] = (i00 * tau_x + i01 * tau_y + i02 * tau_z) * idet;",
             "    xdot[1] = (i01 * tau_x + i11 * tau_y + i12 * tau_z) * idet;",
             "    xdot[2] = (i02 * tau_x + i12 * tau_y + i22 * tau_z) * idet;"]
    body += [f"    xdot[{3 + k}] = {pr(e)};" for k, e in enumerate(red[8:])]
    lines = []
    for ln in body:  # unused unpacked locals raise no warning
        m = re.match(r"\s+const double (\w+) = (x_|u_|ur_|aa_|prm_|wind_)\[", ln)
        lines.append(ln + (f" (void){m.group(1)};" if m else ""))
    return ("/* The \"full\" fidelity, printed from tiltquad.symbolic.rhs_full(). */\n"
            "static inline __attribute__((always_inline))\n"
            "void tq_rhs_full(const double *restrict x_, const double *restrict u_, const double *restrict ur_,\n"
            "                 const double *restrict aa_, const double *restrict prm_, const double *restrict wind_,\n"
            "                 double *restrict xdot)\n{\n" + "\n".join(lines) + "\n}\n")

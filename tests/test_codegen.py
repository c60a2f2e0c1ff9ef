"""Generated C kernel (tiltquad.compiled) against the numeric model, the numpy fallback and itself.

Tolerances (DESIGN.md §6, compiled vs plain: rtol 1e-12). The C evaluates the same expressions as
``model.dynamics`` in a different order (common subexpressions, invariant parts hoisted, FMA
contraction, its own sin/cos within 1 ulp), so the two differ by a few ulp of the *terms* of each
sum, not of the result: where a component is a near-cancelling sum (thrust against weight,
gyroscopic terms against each other) its relative error is large although both results are
equally right. So each component is compared with ``rtol = 1e-12`` and an absolute tolerance of
``1e-12`` times its *term scale* — the same right-hand side evaluated with every term and factor
replaced by its magnitude (a running error bound: any evaluation order is within a few ulp of this
scale). Measured: differences below 1e-15 of that scale; plain relative differences up to 4e-12
where the scale exceeds the result 10^4-fold.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import model
from tiltquad.errors import BuildError, InputError, TiltquadError
from tiltquad.compiled import c_model, c_source, loader, toolchain
from tiltquad.compiled.c_model import Trig
from tiltquad.compiled.kernel import Backend
from tiltquad.state import MODEL_PARAM_NAMES
from helpers import rk4

P0 = tq.VehicleParams.default()
RTOL = 1e-12


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("tq-cache")


@pytest.fixture(scope="module")
def cold(cache):
    """The first load into an empty cache (compiles), with the compiler runs it took."""
    if toolchain.find_compiler(os.environ.get("CC")) is None:
        pytest.skip("no C compiler (cc, gcc or clang, or $CC) found: only the numpy fallback is tested")
    before = toolchain.compile_count()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        k = loader.load_kernel(cache=cache, reload=True)
    if k.backend is not Backend.C:
        pytest.skip(f"the C kernel could not be built here: {k.reason}")
    return k, toolchain.compile_count() - before


@pytest.fixture(scope="module")
def kern(cold):
    return cold[0]


@pytest.fixture(scope="module")
def fallback():
    return loader.load_kernel(backend="numpy")


@pytest.fixture(params=["c", "numpy"])
def any_kernel(request):
    """Each backend in turn (the numpy fallback is tested where no compiler exists too)."""
    if request.param == "numpy":
        return request.getfixturevalue("fallback")
    return request.getfixturevalue("kern")


def random_params(rng, n) -> np.ndarray:
    """(n, 12) per-vehicle parameters around the default, valid VehicleParams each."""
    base = np.array([getattr(P0, k) for k in MODEL_PARAM_NAMES])
    prm = base * rng.uniform(0.7, 1.3, (n, 12))
    prm[:, 7] = (prm[:, 5] + prm[:, 6]) * rng.uniform(0.55, 0.95, n)  # Jzz: inertia triangle
    return prm


def as_vehicle(row) -> tq.VehicleParams:
    return P0.replace(**dict(zip(MODEL_PARAM_NAMES, map(float, row))))


def random_case(rng, n):
    x = np.empty((n, 12))
    x[:, 0:3] = rng.uniform(-5, 5, (n, 3))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4] = rng.uniform(-1.3, 1.3, n)
    x[:, 5] = rng.uniform(-10, 10, n)
    x[:, 6:9] = rng.uniform(-10, 10, (n, 3))
    x[:, 9:12] = rng.uniform(-100, 100, (n, 3))
    u = np.concatenate([rng.uniform(-P0.omega_max, P0.omega_max, (n, 4)),
                        rng.uniform(-P0.alpha_max, P0.alpha_max, (n, 4))], axis=1)
    wind = rng.uniform(-8, 8, (n, 3))
    return x, u, random_params(rng, n), wind


@pytest.fixture(scope="module")
def term_scale():
    """Each component of the right-hand side with every term and factor by its magnitude."""
    import sympy as sp

    from tiltquad import symbolic

    def mag(e):
        if e.is_Add or e.is_Mul:
            return e.func(*[mag(a) for a in e.args])
        if e.is_Pow:
            return sp.Pow(mag(e.base), e.exp) if e.exp > 0 else sp.Pow(sp.Abs(e.base), e.exp)
        return sp.Abs(e)

    S = symbolic.symbols()
    f = sp.lambdify((S.state, S.inputs, S.params, S.wind), [mag(e) for e in symbolic.rhs()], "numpy")
    return lambda x, u, p, w: np.array(f(x.T, u.T, p.T, w.T)).T


def assert_close_to_scale(a, ref, scale):
    bad = np.abs(a - ref) > RTOL * np.abs(ref) + RTOL * scale
    assert not bad.any(), (f"{bad.sum()} entries differ; worst |a-ref|/scale = "
                           f"{np.max(np.abs(a - ref) / scale):.3g}")


# ---------------------------------------------------------------------------- generated source
def test_source_has_the_kernels_and_no_scalar_only_math():
    src = c_source.generate_c_source()
    for name in ("void tq_dynamics_soa(", "void tq_rk4_soa(", "tq_rhs_pre(", "tq_rhs_core(", "tq_rhs("):
        assert name in src
    assert "pow(" not in src and "tan(" not in src  # integer powers as products, tan as sin/cos
    assert "fabs(Omega1)" in src
    fr = c_model.c_fragments()
    assert f"#define TQ_NC {fr.n_pre}" in fr.prelude and fr.ops_core["SIN"] == 3


def test_extra_c_is_appended_after_the_pieces_it_may_use():
    extra = "int tq_probe(void) { return TQ_NC; }\n"
    src = c_source.generate_c_source(extra=extra)
    assert src.endswith(extra) and src.index("tq_rk4_step(") < src.index("tq_probe")


def test_bad_generator_options():
    with pytest.raises(ValueError, match="block"):
        c_source.generate_c_source(block=0)


# ---------------------------------------------------------------------------- equality with the model
def test_dynamics_equals_model_per_vehicle(any_kernel, term_scale):
    rng = np.random.default_rng(1)
    x, u, prm, wind = random_case(rng, 1000)
    ref = np.array([model.dynamics(x[i], u[i], as_vehicle(prm[i]), wind=wind[i]) for i in range(len(x))])
    assert_close_to_scale(any_kernel.dynamics(x, u, prm, wind), ref, term_scale(x, u, prm, wind))


def test_dynamics_shared_params_and_still_air(kern, term_scale):
    rng = np.random.default_rng(2)
    x, u, _, _ = random_case(rng, 333)  # not a multiple of the block: a padded last block
    ref = model.dynamics(x, u, P0)
    prm = np.broadcast_to([getattr(P0, k) for k in MODEL_PARAM_NAMES], (len(x), 12))
    scale = term_scale(x, u, prm, np.zeros((len(x), 3)))
    got = kern.dynamics(x, u, P0)
    assert_close_to_scale(got, ref, scale)
    np.testing.assert_array_equal(kern.dynamics(x, u, P0, np.zeros(3)), got)
    np.testing.assert_array_equal(kern.dynamics(x, u, [P0] * len(x)), got)


def test_hover_is_equilibrium(kern):
    w = P0.hover_speed
    xdot = kern.dynamics(np.zeros((3, 12)), [w, -w, w, -w, 0, 0, 0, 0], P0)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-13)


def test_rk4_equals_numpy_loop_of_model(any_kernel):
    rng = np.random.default_rng(3)
    n, dt, steps = 7, 1e-3, 100
    x, _, prm, wind = random_case(rng, n)
    x[:, 0:6] *= 0.3
    u = np.empty((n, 8))
    u[:, :4] = np.array([1, -1, 1, -1]) * P0.hover_speed * rng.uniform(0.8, 1.2, (n, 4))
    u[:, 4:] = rng.uniform(-0.5, 0.5, (n, 4))
    ref = np.array([rk4(lambda y, i=i: model.dynamics(y, u[i], as_vehicle(prm[i]), wind=wind[i]), x[i], dt, steps)[-1]
                    for i in range(n)])
    k = any_kernel
    got = k.rk4(x, u, prm, dt=dt, steps=steps, wind=wind)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=0)
    # C: N = 1 runs the very same code (a padded block), so bitwise equal per vehicle; and so do
    # splitting the steps over calls and changing the thread count (numpy: to rounding)
    same = np.testing.assert_array_equal if k.backend is Backend.C else (
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-14, atol=0))
    one = np.array([k.rk4(x[i], u[i], prm[i], dt=dt, steps=steps, wind=wind[i])[0] for i in range(n)])
    same(one, got)
    same(k.rk4(k.rk4(x, u, prm, dt=dt, steps=40, wind=wind), u, prm, dt=dt, steps=60, wind=wind), got)
    same(k.rk4(x, u, prm, dt=dt, steps=steps, wind=wind, n_threads=1), got)


def test_layouts_give_identical_results(kern, fallback):
    """SoA, (N, k) arrays, strided views and zero-stride broadcasts all read the same numbers."""
    rng = np.random.default_rng(4)
    x, u, prm, wind = random_case(rng, 20)
    np.testing.assert_array_equal(kern.rk4(x, u, prm, dt=1e-3, steps=0), x)
    ref = kern.rk4(x, u, prm, dt=1e-3, steps=5, wind=wind)
    for k in (kern, fallback):
        xs = np.ascontiguousarray(x.T)
        out = k.rk4_soa(xs, np.ascontiguousarray(u.T), np.ascontiguousarray(prm.T), np.ascontiguousarray(wind.T),
                        dt=1e-3, steps=5)
        assert out is xs
        np.testing.assert_allclose(xs.T, ref, rtol=RTOL, atol=0)
        big = np.zeros((40, 30))  # strided views into bigger arrays
        big[::2, 3:15] = x
        xv = big[::2, 3:15].T
        k.rk4_soa(xv, u.T, prm.T, wind.T, dt=1e-3, steps=5)
        np.testing.assert_allclose(big[::2, 3:15], ref, rtol=RTOL, atol=0)
        assert not big[1::2].any()
    d = kern.dynamics(x, u, P0, wind)
    np.testing.assert_array_equal(kern.dynamics_soa(np.asfortranarray(x.T), u.T, np.broadcast_to(
        np.array([getattr(P0, n) for n in MODEL_PARAM_NAMES])[:, None], (12, 20)), wind.T), d.T)
    np.testing.assert_array_equal(kern.dynamics(x, u[:1], P0), kern.dynamics(x, np.repeat(u[:1], 20, 0), P0))


def test_nan_propagates_to_its_vehicle_only(kern):
    x = np.zeros((20, 12))
    x[3, 6] = np.nan
    w = P0.hover_speed
    got = kern.rk4(x, [w, -w, w, -w, 0, 0, 0, 0], P0, dt=1e-3, steps=10)
    assert np.isnan(got[3]).any()
    assert np.isfinite(np.delete(got, 3, axis=0)).all()


def test_bad_inputs_raise(kern):
    with pytest.raises(tq.InputError, match="x must have shape"):
        kern.dynamics(np.zeros((4, 11)), np.zeros(8), P0)
    with pytest.raises(tq.InputError, match="u has 3 rows"):
        kern.dynamics(np.zeros((4, 12)), np.zeros((3, 8)), P0)
    with pytest.raises(tq.InputError, match="steps"):
        kern.rk4(np.zeros((4, 12)), np.zeros(8), P0, dt=1e-3, steps=-1)
    with pytest.raises(tq.InputError, match="n_threads"):
        kern.dynamics(np.zeros((4, 12)), np.zeros(8), P0, n_threads=0)
    with pytest.raises(ValueError, match=r"shape \(8, 4\)"):
        kern.dynamics_soa(np.zeros((12, 4)), np.zeros((8, 2)), np.zeros((12, 4)))
    with pytest.raises(ValueError, match="writable"):
        kern.rk4_soa(np.broadcast_to(np.zeros((12, 1)), (12, 4)), np.zeros((8, 4)), np.zeros((12, 4)),
                     dt=1e-3, steps=1)
    x = np.zeros((12, 4))
    with pytest.raises(ValueError, match="overlap"):
        kern.dynamics_soa(x, np.zeros((8, 4)), np.zeros((12, 4)), out=x)


# ---------------------------------------------------------------------------- backends and the cache
def test_fallback_forced_by_env(monkeypatch, cache):
    monkeypatch.setenv("TILTQUAD_BACKEND", "numpy")
    k = loader.load_kernel(cache=cache, reload=True)
    assert k.backend is Backend.NUMPY and k.reason
    monkeypatch.setenv("TILTQUAD_BACKEND", "fortran")
    with pytest.raises(tq.InputError, match="backend"):
        loader.load_kernel(cache=cache, reload=True)


def test_no_compiler_falls_back_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "/nonexistent/tq-cc")
    with pytest.warns(RuntimeWarning, match="numpy fallback.*the compiler CC = '/nonexistent/tq-cc' does not run"):
        k = loader.load_kernel(cache=tmp_path, reload=True)
    assert k.backend is Backend.NUMPY
    with pytest.raises(BuildError, match="CC = '/nonexistent/tq-cc' does not run") as e:
        loader.load_kernel(cache=tmp_path, backend="c", reload=True)
    assert isinstance(e.value, RuntimeError) and isinstance(e.value, TiltquadError)
    monkeypatch.delenv("CC")
    monkeypatch.setenv("TILTQUAD_BACKEND", "bogus")
    with pytest.raises(InputError, match=r"got 'bogus' \(from \$TILTQUAD_BACKEND\)"):
        loader.load_kernel(cache=tmp_path, reload=True)


def test_cold_load_compiles_and_reports_vectorisation(cold):
    k, runs = cold
    assert k.compiled and runs >= 1 and k.compile_seconds > 0
    meta = k.meta
    assert meta["source_sha256"] and k.source.startswith("/* Generated by tiltquad.compiled")
    if toolchain.is_gcc(toolchain.find_compiler(os.environ.get("CC"))[1]) and k.variant.trig is not Trig.LIBM:
        # the three lane loops (dynamics, pre, RK4 step) vectorised across vehicles
        lines = k.source.splitlines()
        lane_loops = [i + 2 for i, ln in enumerate(lines[:-1]) if ln.strip() == "#pragma GCC ivdep"
                      and "j < TQ_BLOCK" in lines[i + 1]]
        assert len(lane_loops) == 3
        for line in lane_loops:
            pattern = rf"tiltquad_kernel\.c:{line}:\d+: optimized: loop vectorized"
            assert re.search(pattern, meta["vectorization"]), (line, meta["vectorization"])


def test_second_load_uses_the_cache(cold, cache):
    k, _ = cold
    before = toolchain.compile_count()
    again = loader.load_kernel(cache=cache, reload=True)
    assert again.backend is Backend.C and not again.compiled and again.path == k.path
    assert toolchain.compile_count() == before
    # and so does another process
    code = ("from tiltquad.compiled import loader, toolchain; k = loader.load_kernel(); "
            "print(k.backend.value, k.compiled, toolchain.compile_count())")
    env = dict(os.environ, TILTQUAD_CACHE=str(cache))
    env.pop("TILTQUAD_BACKEND", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["c", "False", "0"], out.stderr


def test_broken_cache_entry_is_rebuilt(cold, cache, tmp_path):
    k, _ = cold
    import shutil

    copy = tmp_path / "cache"
    shutil.copytree(cache, copy)
    (copy / k.path.name / "tiltquad_kernel.so").write_bytes(b"not a library")
    before = toolchain.compile_count()
    with pytest.warns(RuntimeWarning, match="does not match its recorded SHA-256"):
        fresh = loader.load_kernel(cache=copy, reload=True)
    assert fresh.backend is Backend.C and fresh.compiled
    assert toolchain.compile_count() == before + 1
    x = np.zeros((2, 12))
    np.testing.assert_array_equal(fresh.dynamics(x, np.zeros(8), P0), k.dynamics(x, np.zeros(8), P0))


def test_trigonometry_of_the_kernel(kern):
    """The kernel's own sin/cos: within 2 ulp of numpy's up to |x| = 1e12 (both are within about
    1 ulp of the true value), NaN for NaN and ±inf; the inline version is NaN beyond 2^49."""
    rng = np.random.default_rng(5)
    a = np.concatenate([rng.uniform(-r, r, 20000) for r in (1.0, 10.0, 1e3, 1e6, 1e12)]
                       + [np.arange(-8, 9) * np.pi / 4, [0.0, 1e-300, 5e-324, -1e-20]])
    s, c = kern.sincos(a)
    for got, ref in ((s, np.sin(a)), (c, np.cos(a))):
        err = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), np.finfo(float).tiny))
        assert err.max() <= 2.0, a[np.argmax(err)]
    s, c = kern.sincos([np.nan, np.inf, -np.inf])
    assert np.isnan(s).all() and np.isnan(c).all()
    if kern.variant.trig is Trig.INLINE:
        s, c = kern.sincos([2.0**49, -1e300])
        assert np.isnan(s).all() and np.isnan(c).all()


def test_inputs_are_not_modified_and_empty_batches(kern):
    rng = np.random.default_rng(6)
    x, u, prm, wind = random_case(rng, 3)
    keep = [a.copy() for a in (x, u, prm, wind)]
    kern.rk4(x[0], u[0], prm[0], dt=1e-3, steps=3, wind=wind[0])  # (12,) views: copied, not aliased
    kern.rk4(x, u, prm, dt=1e-3, steps=3, wind=wind)
    for a, b in zip((x, u, prm, wind), keep):
        np.testing.assert_array_equal(a, b)
    assert kern.rk4(np.zeros((0, 12)), np.zeros(8), P0, dt=1e-3, steps=3).shape == (0, 12)
    assert kern.dynamics(np.zeros((0, 12)), np.zeros(8), P0).shape == (0, 12)


def test_unwritable_cache_falls_back_to_a_temporary_folder(cold, cache, tmp_path, monkeypatch):
    import shutil
    import tempfile

    k, _ = cold
    (tmp_path / "a-file").write_text("not a folder")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    shutil.copytree(cache, tmp_path / f"tiltquad-cache-{uid}")  # so the fallback folder is warm
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    with pytest.warns(RuntimeWarning, match="not writable"):
        again = loader.load_kernel(cache=tmp_path / "a-file" / "cache", reload=True)
    assert again.backend is Backend.C and again.path.parent == tmp_path / f"tiltquad-cache-{uid}"
    assert not again.compiled


@pytest.mark.parametrize("trig", ["libm", "libmvec"])
def test_other_trig_builds_agree(cold, cache, trig, term_scale):
    """The fallback builds (scalar libm sin/cos; glibc's libmvec) compute the same model."""
    k, _ = cold
    try:
        other = loader.load_kernel(cache=cache, trig=trig, backend="c", reload=True)
    except RuntimeError as exc:
        pytest.skip(f"{trig} build not available here: {exc}")
    assert other.variant.trig.value == trig and other.path != k.path
    rng = np.random.default_rng(7)
    x, u, prm, wind = random_case(rng, 100)
    assert_close_to_scale(other.dynamics(x, u, prm, wind), k.dynamics(x, u, prm, wind), term_scale(x, u, prm, wind))

"""Batched closed-loop simulator (tiltquad.sim.batch) against tq.simulate, itself and its fallback.

Tolerances (DESIGN.md §6, batched vs scalar: rtol 1e-12). The compiled loop evaluates the model
printed from the SymPy twin (another order of operations, FMA contraction, its own sin/cos within
1 ulp), the actuator rates with reciprocal time constants and the controller as one matrix
(:func:`full_gain_matrix`), so it agrees with ``tq.simulate`` to rounding, not bitwise: every
quantity is compared with ``rtol = atol = 1e-12`` relative to its scale over the flight (the largest
magnitude of that component). Measured: below 1e-14 of that scale. Within the compiled backend the
arithmetic is the same for every vehicle (padded SIMD blocks), so batches agree bitwise.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

import tiltquad as tq
from helpers import assert_lane_metrics
from tiltquad.compiled import toolchain
from tiltquad.compiled.c_model import Trig
from tiltquad.compiled.kernel import Backend
from tiltquad.control.base import Setpoint, angle_error
from tiltquad.control.lqr import LQRController, design_default
from tiltquad.errors import InputError
from tiltquad.sim import Actuators, Gust1Cosine
from tiltquad.sim import batch as B
from tiltquad.sim.scenarios import make_controller, metrics, scenario

P0 = tq.VehicleParams.default()
RTOL = 1e-12
FIELDS = ("m", "l", "kp", "b", "Jxx", "Jyy", "JM", "kdx", "kdy", "kdz", "tau_up", "tau_down")


@pytest.fixture(scope="module")
def kernel():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        k = B.load_batch_kernel()
    if k.backend is not Backend.C:
        pytest.skip(f"the batched C kernel could not be built here: {k.reason}")
    return k


def random_vehicles(rng, n):
    """n vehicles, each parameter within +-20 % of the default (a valid VehicleParams each)."""
    out = []
    for _ in range(n):
        d = {k: getattr(P0, k) * rng.uniform(0.8, 1.2) for k in FIELDS}
        d["Jzz"] = (d["Jxx"] + d["Jyy"]) * rng.uniform(0.55, 0.95)
        out.append(P0.replace(**d))
    return out


def random_x0(rng, n):
    x = np.zeros((n, 12))
    x[:, 0:3] = rng.uniform(-0.5, 0.5, (n, 3))
    x[:, 3:6] = rng.uniform(-0.25, 0.25, (n, 3))
    x[:, 6:9] = rng.uniform(-0.5, 0.5, (n, 3))
    x[:, 9:12] = rng.uniform(-0.5, 0.5, (n, 3))
    return x


def controller(p, kind, dt=None):
    integral = ("xE", "yE", "zE") if kind == "lqi" else None
    return LQRController(design_default(p, tq.hover(p), integral=integral, dt=dt), p)


def assert_close(a, ref, name="", over=None):
    """|a - ref| <= 1e-12 (|ref| + scale), scale the largest |ref| of each component (over the
    samples of ``over`` if given, e.g. the whole flight for a final state), at least 1e-3 (SI:
    a component that stays at rounding noise, e.g. the sideways motion of a vertical fall, is
    compared to 1e-15 absolute)."""
    a, ref = np.asarray(a), np.asarray(ref)
    assert a.shape == ref.shape, (name, a.shape, ref.shape)
    if ref.size == 0:
        return 0.0
    over = ref if over is None else np.asarray(over)
    scale = np.maximum(np.max(np.abs(over.reshape(-1, over.shape[-1])), axis=0), 1e-3)
    bad = np.abs(a - ref) > RTOL * (np.abs(ref) + scale)
    worst = np.max(np.abs(a - ref) / np.maximum(scale, 1e-300))
    assert not bad.any(), f"{name}: {bad.sum()} entries differ; worst |a-ref|/scale = {worst:.3g}"
    return worst


# ---------------------------------------------------------------------------------- K_full
@pytest.mark.parametrize("layout,integral", [("reduced", None), ("reduced", ("xE", "yE", "zE")), ("full", ("zE",))])
def test_full_gain_matrix_reproduces_the_controller(layout, integral):
    rng = np.random.default_rng(0)
    op = tq.hover(P0) if layout == "reduced" else tq.trim(P0, attitude=(0.05, -0.1, 0.2))
    ctrl = LQRController(design_default(P0, op, states=layout, integral=integral, dt=2e-3), P0)
    K, idx = B.full_gain_matrix(ctrl)
    assert K.shape == (8, 12 + len(ctrl.state_names)) and list(idx) == [tq.STATE_NAMES.index(s) for s in (integral or ())]
    for _ in range(20):
        x = op.x + rng.normal(0, 0.3, 12)
        x[3:6] += rng.choice([0.0, 2 * np.pi, -4 * np.pi], 3)  # wrapped like the controller
        z = rng.normal(0, 0.2, len(idx))
        ref = Setpoint(x=op.x + rng.normal(0, 0.1, 12), u=op.u)
        u, zn = ctrl(0.0, x, z, ref, 2e-3)
        e = x - ref.x
        e[3:6] = angle_error(x[3:6], ref.x[3:6])
        np.testing.assert_allclose(ref.u - K @ np.concatenate([e, z]), u, rtol=RTOL, atol=RTOL * np.abs(u).max())
        np.testing.assert_allclose(z + 2e-3 * e[idx], zn, rtol=RTOL, atol=0)


# ---------------------------------------------------------------------------------- == tq.simulate
CASES = [  # (controller, actuators, wind, reference)
    ("lqr", "realistic", "constant", "hover"),
    ("lqi", "realistic", "gust", "setpoint"),
    ("lqr", "ideal", "gust", "hover"),
    ("lqi", "ideal", "constant", "setpoint"),
    ("lqr", Actuators.realistic(P0, tau_servo=0.03), "gust", "setpoint"),  # one Actuators for all
]


@pytest.mark.parametrize("kind,act,wind,reference", CASES)
def test_equals_simulate_on_random_vehicles(kernel, kind, act, wind, reference):
    rng = np.random.default_rng(sum(map(ord, kind + str(act) + wind)))
    n, T, dt, cdt = 5, 1.0, 1e-3, 2e-3
    vehicles = random_vehicles(rng, n)
    ctrls = [controller(p, kind, cdt) for p in vehicles]
    x0 = random_x0(rng, n)
    gust = Gust1Cosine(amplitude=(1.0, 3.0, -0.5), start=0.2, duration=0.5)
    steady = rng.uniform(-3, 3, (n, 3))
    # "hover": each vehicle's own level hover (the default of both simulators)
    ref = None if reference == "hover" else Setpoint(x=np.r_[np.zeros(9), 0.3, -0.2, 0.1], u=tq.hover(P0).u)
    res = B.simulate_batch(vehicles, ctrls, x0=x0, t_final=T, dt=dt, controller_dt=cdt, actuators=act,
                           reference=ref, wind=gust if wind == "gust" else steady, record_every=1)
    assert res.backend == "c" and res.n == n and res.completed.all()
    worst = 0.0
    for i in range(n):
        tr = tq.simulate(vehicles[i], ctrls[i], x0=x0[i], t_final=T, dt=dt, controller_dt=cdt, actuators=act,
                         reference=ref, wind=gust if wind == "gust" else steady[i])
        assert tr.status.value == res.status[i]
        worst = max(worst, assert_close(res.final_state[i], tr.x[-1], "final state", tr.x))
        np.testing.assert_array_equal(res.t, tr.t)
        for name in ("x", "u", "u_cmd", "z"):
            worst = max(worst, assert_close(getattr(res, name)[i], getattr(tr, name), name))
        np.testing.assert_allclose(res.saturation_time[i], tr.saturation_time, rtol=0, atol=1e-15)
    print(f"max difference / scale: {worst:.2e}")


@pytest.mark.parametrize("backend", ["c", "numpy"])
def test_actuators_start_at_the_operating_point_or_u0_like_simulate(kernel, backend):
    """Default: each vehicle's actuators start at its reference input (hover), saturated; with u0
    ((8,) shared or (N, 8)), at u0 saturated; and lag from there, as tq.simulate."""
    rng = np.random.default_rng(11)
    n, T, dt = 3, 0.05, 1e-3
    vehicles = random_vehicles(rng, n)
    ctrls = [controller(p, "lqr") for p in vehicles]
    x0 = random_x0(rng, n)
    x0[:, 3:5] = 0.3  # a large first command: the actuators must lag towards it
    u0_rows = np.array([tq.hover(p).u for p in vehicles]) + rng.uniform(-30, 30, (n, 8)) * np.r_[[1.0] * 4, [0.01] * 4]
    u0_rows[0] = [2000.0, 100.0, 400.0, -400.0, 0.1, 0.0, 2.0, -0.3]  # saturated: Omega1, Omega2, alpha3
    for u0 in (None, u0_rows[1], u0_rows):
        res = B.simulate_batch(vehicles, ctrls, x0=x0, t_final=T, dt=dt, u0=u0, record_every=1, backend=backend)
        for i in range(n):
            tr = tq.simulate(vehicles[i], ctrls[i], x0=x0[i], t_final=T, dt=dt,
                             u0=None if u0 is None else np.atleast_2d(u0)[min(i, len(np.atleast_2d(u0)) - 1)])
            start = tq.hover(vehicles[i]).u if u0 is None else Actuators.realistic(vehicles[i]).saturate_command(
                np.atleast_2d(u0)[min(i, len(np.atleast_2d(u0)) - 1)])[0]
            np.testing.assert_array_equal(res.u[i, 0], start)
            np.testing.assert_array_equal(tr.u[0], start)
            assert not np.array_equal(res.u[i, 1], res.u_cmd[i, 0])  # lagging, not at the command
            for name in ("x", "u", "u_cmd"):
                assert_close(getattr(res, name)[i], getattr(tr, name), name)
    np.testing.assert_array_equal(
        B.simulate_batch(vehicles, ctrls, x0=x0, t_final=T, dt=dt, u0=u0_rows, backend=backend).final_state[0],
        res.final_state[0])


def test_trajectory_of_one_vehicle(kernel):
    ctrl = controller(P0, "lqi", 2e-3)
    x0 = random_x0(np.random.default_rng(7), 2)
    x0[1, 4], x0[1, 1] = math.radians(85.0), 8.0  # stops early (singular)
    res = B.simulate_batch(P0, ctrl, x0=x0, t_final=0.2, dt=1e-3, controller_dt=2e-3, record_every=1)
    tr = res.trajectory(1)
    assert tr.status.value == "singular" and tr.t[-1] == res.last_time[1] and tr.z_names == ctrl.state_names
    assert tr.events[-1].time == res.event_time[1] and np.isfinite(tr.x).all()
    np.testing.assert_array_equal(res.trajectory(-2).x, res.x[0])
    with pytest.raises(InputError, match="out of range"):
        res.trajectory(2)


def test_record_every_keeps_the_same_samples_as_simulate(kernel):
    ctrl = controller(P0, "lqr", 1e-3)
    x0 = random_x0(np.random.default_rng(1), 1)[0]
    res = B.simulate_batch(P0, ctrl, x0=x0, t_final=0.1, dt=1e-3, record_every=7)
    tr = tq.simulate(P0, ctrl, x0=x0, t_final=0.1, dt=1e-3, record_every=7)
    np.testing.assert_array_equal(res.t, tr.t)
    assert res.t[-1] == pytest.approx(0.1) and res.x.shape == (1, tr.n_samples, 12)
    assert_close(res.x[0], tr.x, "x")
    assert_close(res.reference, tr.reference, "reference")


# ---------------------------------------------------------------------------------- batches
def test_one_and_seven_vehicles_give_the_same_per_vehicle_results(kernel):
    rng = np.random.default_rng(2)
    vehicles = random_vehicles(rng, 7)
    ctrls = [controller(p, "lqi", 2e-3) for p in vehicles]
    x0 = random_x0(rng, 7)
    gust = Gust1Cosine(amplitude=(0.0, 2.0, 0.0), start=0.1, duration=0.3)
    kw = dict(t_final=0.5, dt=1e-3, controller_dt=2e-3, wind=(rng.uniform(-2, 2, (7, 3)), gust), record_every=5)
    seven = B.simulate_batch(vehicles, ctrls, x0=x0, **kw)
    one_thread = B.simulate_batch(vehicles, ctrls, x0=x0, n_threads=1, **kw)
    steady = kw.pop("wind")[0]
    for i in range(7):
        one = B.simulate_batch(vehicles[i], ctrls[i], x0=x0[i], wind=(steady[i], gust), **kw)
        for name in ("final_state", "final_actuators", "final_z", "x", "u", "u_cmd", "z", "saturation_time",
                     "max_position_error", "thrust_impulse", "max_abs_alpha", "event_time"):
            np.testing.assert_array_equal(getattr(one, name)[0], getattr(seven, name)[i], err_msg=name)
            np.testing.assert_array_equal(getattr(one_thread, name)[i], getattr(seven, name)[i], err_msg=name)


def test_divergence_is_isolated_to_its_vehicle(kernel):
    rng = np.random.default_rng(3)
    n, bad = 7, 3
    ctrl = controller(P0, "lqr")
    # the contrived unstable loop: -20 x the LQR gain designed with 1.5 deg of roll and pitch as
    # maximum deviations (how it blows up, and so the calm stretch compared below, depends on it)
    base = design_default(P0, tq.hover(P0), max_deviation={"phi": np.radians(1.5), "theta": np.radians(1.5)})
    wild = LQRController(dataclasses.replace(base, K=-20.0 * base.K), P0)
    act = Actuators.ideal(P0, saturate=False)
    x0 = random_x0(rng, n)
    ctrls = [wild if i == bad else ctrl for i in range(n)]
    kw = dict(t_final=0.3, dt=1e-3, actuators=act, record_every=1)
    res = B.simulate_batch(P0, ctrls, x0=x0, **kw)
    assert list(res.status) == ["diverged" if i == bad else "completed" for i in range(n)]
    keep = [i for i in range(n) if i != bad]
    rest = B.simulate_batch(P0, [ctrls[i] for i in keep], x0=x0[keep], **kw)
    for name in ("final_state", "x", "u", "max_position_error", "thrust_impulse", "last_time"):
        np.testing.assert_array_equal(getattr(res, name)[keep], getattr(rest, name), err_msg=name)
    tr = tq.simulate(P0, wild, x0=x0[bad], t_final=0.3, dt=1e-3, actuators=act)
    assert tr.status.value == "diverged"
    assert res.event_time[bad] == pytest.approx(tr.events[-1].time, abs=1e-12)
    assert res.last_time[bad] == pytest.approx(tr.t[-1], abs=1e-12)
    # rounding differences grow with the blow-up itself: 1e-12 while the state is moderate
    k = tr.n_samples
    calm = int(np.argmax(np.abs(tr.x).max(axis=1) > 5.0))
    assert 0 < calm < k
    assert_close(res.x[bad, :calm], tr.x[:calm], "diverging trajectory")
    np.testing.assert_array_equal(res.final_state[bad], res.x[bad, k - 1])  # the last good sample
    assert np.isnan(res.x[bad, k:]).all() and np.isfinite(res.final_state).all()
    assert np.isnan(res.event_time[keep]).all()


def test_singular_and_ground_stop_their_vehicle_like_simulate(kernel):
    ctrl = controller(P0, "lqr")
    x0 = np.zeros((3, 12))
    x0[:, 11] = 1.0
    x0[0, 4], x0[0, 1] = math.radians(80.0), 6.0   # pitching through the Euler singularity
    x0[1, 11], x0[1, 8] = 0.05, -3.0                 # falling onto the ground
    res = B.simulate_batch(P0, ctrl, x0=x0, t_final=0.3, dt=1e-3, ground=True, record_every=1)
    assert list(res.status) == ["singular", "ground", "completed"]
    for i in (0, 1):
        tr = tq.simulate(P0, ctrl, x0=x0[i], t_final=0.3, dt=1e-3, ground=True)
        assert tr.status.value == res.status[i]
        assert res.event_time[i] == pytest.approx(tr.events[-1].time, abs=1e-12)
        assert res.last_time[i] == pytest.approx(tr.t[-1], abs=1e-12)
        assert_close(res.final_state[i], tr.x[-1], "stop sample", tr.x)
        assert_close(res.x[i, :tr.n_samples], tr.x, "trajectory")


# ---------------------------------------------------------------------------------- metrics
@pytest.mark.parametrize("name,kind", [("hover-recovery", "lqr"), ("translate-level", "lqr"), ("gust", "lqi"),
                                       ("tilted-hover", "lqr")])
def test_metrics_equal_scenario_metrics_of_simulate(kernel, name, kind):
    rng = np.random.default_rng(4)
    vehicles = [P0] + random_vehicles(rng, 1)
    spec = scenario(name, P0)
    ctrls = [make_controller(kind, p, dt=2e-3) for p in vehicles]
    x0 = np.array([spec.x0, spec.x0 + np.r_[np.zeros(9), 0.05, -0.05, 0.02]])
    res = B.simulate_batch(vehicles, ctrls, x0=x0, t_final=spec.t_final, dt=1e-3, controller_dt=2e-3,
                           reference=spec.reference, wind=spec.wind, scenario=spec)
    got = res.metrics(spec)
    assert res.metrics().keys() == got.keys()
    for i, p in enumerate(vehicles):
        tr = tq.simulate(p, ctrls[i], x0=x0[i], t_final=spec.t_final, dt=1e-3, controller_dt=2e-3,
                         reference=spec.reference, wind=spec.wind)
        want = metrics(tr, spec, p)
        assert got.keys() == want.keys()
        assert_lane_metrics(got, i, want, rel=1e-11, abs=1e-12)


def test_metrics_need_the_scenario(kernel):
    spec = scenario("hover-recovery", P0)
    res = B.simulate_batch(P0, controller(P0, "lqr"), x0=spec.x0, t_final=0.01, dt=1e-3)
    with pytest.raises(InputError, match="scenario=spec"):
        res.metrics(spec)
    other = B.simulate_batch(P0, controller(P0, "lqr"), x0=spec.x0, t_final=0.01, dt=1e-3,
                             scenario=scenario("gust", P0))
    with pytest.raises(InputError, match="differs"):
        other.metrics(spec)


# ---------------------------------------------------------------------------------- backends, cache
def test_numpy_fallback_equals_the_compiled_loop(kernel):
    rng = np.random.default_rng(5)
    vehicles = random_vehicles(rng, 3)
    spec = scenario("translate-level", P0)
    ctrls = [controller(p, "lqi", 2e-3) for p in vehicles]
    x0 = random_x0(rng, 3)
    x0[2, 4], x0[2, 1] = math.radians(85.0), 8.0  # and one singular vehicle
    gust = Gust1Cosine(amplitude=(1.0, -2.0, 0.5), start=0.02, duration=0.05)
    for act, fidelity in (("realistic", "quasi-static"), ("ideal", "quasi-static"), ("realistic", "full")):
        kw = dict(x0=x0, t_final=0.12, dt=1e-3, controller_dt=2e-3, reference=spec.reference, wind=gust,
                  actuators=act, scenario=spec, record_every=4, fidelity=fidelity)
        c = B.simulate_batch(vehicles, ctrls, backend="c", **kw)
        f = B.simulate_batch(vehicles, ctrls, backend="numpy", **kw)
        assert f.backend == "numpy" and list(f.status) == list(c.status) and c.status[2] == "singular"
        for name in ("final_state", "final_actuators", "final_command", "final_z", "x", "u", "u_cmd", "z"):
            a, b = np.nan_to_num(getattr(f, name)), np.nan_to_num(getattr(c, name))
            assert_close(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]), name)
        mc, mf = c.metrics(), f.metrics()
        for key in mc:
            if key != "status":
                np.testing.assert_allclose(mf[key], mc[key], rtol=1e-12, atol=1e-14, err_msg=key)
        np.testing.assert_array_equal(f.event_time, c.event_time)
        np.testing.assert_allclose(f.rms_position_error, c.rms_position_error, rtol=1e-12, atol=1e-15)
        if fidelity == "full":  # the 24-state loop: the servos' tilt rates are states, and move
            assert f.final_state.shape == (3, 12) and np.abs(np.diff(f.u[0, :, 4:], axis=0)).max() > 1e-4


def test_no_compiler_falls_back_to_numpy_with_a_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", "/nonexistent/tq-cc")
    monkeypatch.setenv("TILTQUAD_CACHE", str(tmp_path))
    with pytest.warns(RuntimeWarning, match="numpy fallback.*the compiler CC = '/nonexistent/tq-cc' does not run"):
        res = B.simulate_batch(P0, controller(P0, "lqr"), x0=np.zeros(12), t_final=0.005, dt=1e-3)
    assert res.backend == "numpy" and res.completed.all()
    with pytest.raises(tq.errors.BuildError, match="CC = '/nonexistent/tq-cc' does not run"):
        B.simulate_batch(P0, controller(P0, "lqr"), x0=np.zeros(12), t_final=0.005, dt=1e-3, backend="c")


def test_lane_loops_are_vectorised(kernel):
    meta = kernel.kernel.meta
    # (meta["compiler"] is only the first line of `cc --version`, which need not say "gcc")
    if not meta["vectorization"] or kernel.kernel.variant.trig is Trig.LIBM:
        pytest.skip("vectorisation report only from gcc builds with FMA")
    lines = kernel.kernel.source.splitlines()
    start = next(i for i, ln in enumerate(lines) if "tiltquad.sim.batch" in ln)
    loops = []  # the lane loops with a body of 8 or more lines (the small ones are unrolled and SLP'd)
    for i in range(start, len(lines) - 1):
        head = lines[i + 1]
        if lines[i].strip() == "#pragma GCC ivdep" and re.search(r"for \(int j = 0; j < (B|TQ_BLOCK); j\+\+\) \{$", head):
            indent = len(head) - len(head.lstrip())
            end = next(k for k in range(i + 2, len(lines)) if lines[k] == " " * indent + "}")
            if end - i - 2 >= 8:
                loops.append(i + 2)
    # the update, the ideal pre, the sample, the hold window, 4 + 4 RK4 stages (quasi-static),
    # 4 more RK4 stages for fidelity "full"
    assert len(loops) == 16, loops
    for line in loops:
        assert re.search(rf"tiltquad_kernel\.c:{line}:\d+: optimized: loop vectorized", meta["vectorization"]), line


def test_second_process_loads_the_cache(kernel):
    code = ("from tiltquad.compiled import toolchain; from tiltquad.sim import batch; "
            "k = batch.load_batch_kernel(); print(k.backend.value, k.compiled, toolchain.compile_count())")
    env = dict(os.environ)
    env.pop("TILTQUAD_BACKEND", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["c", "False", "0"], out.stderr


# ---------------------------------------------------------------------------------- inputs
def test_shared_and_broadcast_inputs(kernel):
    ctrl = controller(P0, "lqr")
    x0 = random_x0(np.random.default_rng(6), 4)
    a = B.simulate_batch(P0, ctrl, x0=x0, t_final=0.05, dt=1e-3, wind=[1.0, 0.0, 0.0])
    b = B.simulate_batch([P0] * 4, [ctrl] * 4, x0=x0, t_final=0.05, dt=1e-3, wind=np.tile([1.0, 0.0, 0.0], (4, 1)))
    np.testing.assert_array_equal(a.final_state, b.final_state)
    c = B.simulate_batch(P0, ctrl, x0=x0[0], t_final=0.05, dt=1e-3, wind=tq.ConstantWind((1.0, 0.0, 0.0)))
    np.testing.assert_array_equal(c.final_state[0], a.final_state[0])
    assert a.x is None and a.n == 4 and a.counts()[B.BatchStatus.COMPLETED] == 4


@pytest.mark.parametrize("kwargs,match", [
    (dict(x0=np.zeros((3, 12)), wind=np.zeros((2, 3))), "inconsistent numbers of vehicles"),
    (dict(x0=np.zeros((2, 11))), r"x0 must have shape"),
    (dict(x0=np.full(12, np.nan)), "x0 must be finite"),
    (dict(x0=np.zeros(12), t_final=0.0105), "not an integer multiple"),
    (dict(x0=np.zeros(12), controller_dt=1.5e-3), "not an integer multiple"),
    (dict(x0=np.zeros(12), actuators="magic"), "unknown actuator model"),
    (dict(x0=np.zeros(12), record_every=0), "record_every"),
    (dict(x0=np.zeros(12), n_threads=0), "n_threads"),
    (dict(x0=np.zeros((1000, 12)), record_every=1, max_memory=10**6), r"bytes .* > max_memory"),
    (dict(x0=np.zeros(12), reference="hover"), "reference must be"),
    (dict(x0=np.zeros(12), u0=np.zeros(7)), r"u0 must have shape"),
    (dict(x0=np.zeros((3, 12)), u0=np.zeros((2, 8))), "inconsistent numbers of vehicles"),
    (dict(x0=np.zeros(12), u0=np.full(8, np.inf)), "u0 must be finite"),
    (dict(x0=np.zeros(12), u0=np.zeros(8), actuators="ideal"), "u0 .* realistic actuators only"),
])
def test_bad_inputs_raise_one_line_input_errors(kernel, kwargs, match):
    kw = dict(t_final=0.01, dt=1e-3)
    kw.update(kwargs)
    with pytest.raises(InputError, match=match) as info:
        B.simulate_batch(P0, controller(P0, "lqr"), **kw)
    assert "\n" not in str(info.value)


def test_controllers_must_be_affine_and_alike(kernel):
    with pytest.raises(InputError, match="LQRController"):
        B.simulate_batch(P0, object(), x0=np.zeros(12), t_final=0.01, dt=1e-3)
    # the allocation controller flies with allocator="wls" only (tests/test_batch_alloc.py)
    with pytest.raises(InputError, match="allocator = 'exact'"):
        B.simulate_batch(P0, tq.AllocationController(P0), x0=np.zeros(12), t_final=0.01, dt=1e-3)
    with pytest.raises(InputError, match="same states"):
        B.simulate_batch(P0, [controller(P0, "lqr"), controller(P0, "lqi")], x0=np.zeros(12), t_final=0.01, dt=1e-3)
    with pytest.raises(InputError, match="discrete design"):
        B.simulate_batch(P0, controller(P0, "lqr", 2e-3), x0=np.zeros(12), t_final=0.01, dt=1e-3)


def test_snapshot_time_is_a_number_or_one_per_vehicle_within_the_flight():
    """A (2, 2) table was reshaped into 4 times; a time outside [0, t_final] gave an all-NaN snapshot."""
    ctrl = make_controller("lqr", P0, dt=2e-3)
    x0 = np.tile(tq.hover(P0).x, (4, 1))
    kw = dict(x0=x0, t_final=0.1, dt=1e-3, controller_dt=2e-3, backend="numpy")
    for st, text in ((np.array([[0.0, 0.1], [0.05, 0.02]]), r"snapshot_time has shape \(2, 2\)"),
                     (-1.0, "snapshot_time -1.0 s: must be within the flight"),
                     (1e9, r"snapshot_time 1000000000.0 s: must be within the flight, \[0, t_final = 0.1\] s")):
        with pytest.raises(InputError, match=text) as e:
            B.simulate_batch(P0, ctrl, snapshot_time=st, **kw)
        assert "\n" not in str(e.value)
    r = B.simulate_batch(P0, ctrl, snapshot_time=[0.0, 0.05, 0.1, 0.1], **kw)
    assert np.isfinite(r.snapshot_state).all()
    np.testing.assert_array_equal(r.snapshot_state[0], x0[0])

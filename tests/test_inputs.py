"""Hardening (issue 9): untrusted files and malformed API arguments give one-line TiltquadErrors.

Findings covered here: 4 (non-UTF-8, special and oversized files), 3 (bounded simulation work),
10 (API argument errors name the argument), 11 (physical parameter ranges, truncated echoes).
"""

from __future__ import annotations

import importlib
import json
import math
import os
import threading
import warnings

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import _io
from tiltquad.cli import main
from tiltquad.control.lqr import LQRController, design_default
from tiltquad.errors import SHOWN_MAX, shown
from tiltquad.params import PARAM_RANGES
from tiltquad.sim.scenarios import scenario

simulate_module = importlib.import_module("tiltquad.sim.simulate")  # the module, not tq.sim.simulate

P = tq.VehicleParams.default()
OP = tq.hover(P)
LOADERS = [(tq.load_params, tq.ParamsError, "parameter file"),
           (tq.load_uncertainty, tq.UncertaintyError, "uncertainty file")]


def one_line(exc: pytest.ExceptionInfo, limit: int = 400) -> str:
    text = str(exc.value)
    assert "\n" not in text and "\r" not in text and 0 < len(text) <= limit, text[:500]
    return text


def cli(capsys, *args) -> tuple[int, str]:
    code = main(list(args))
    return code, capsys.readouterr().err


# ====================================================================== finding 4: files
@pytest.mark.parametrize("load, error, what", LOADERS)
@pytest.mark.parametrize("content", [
    "description = 'caf\u00e9'\n".encode("latin-1"),           # Latin-1, not UTF-8
    bytes(range(256)) * 4,                                      # binary
    b"\xff\xfe" + "m = 1\n".encode("utf-16-le"),                # UTF-16 with a BOM
], ids=["latin-1", "binary", "utf-16"])
def test_non_utf8_file_is_one_line_error_naming_the_file(tmp_path, load, error, what, content):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(error) as exc:
        load(path)
    text = one_line(exc)
    assert text.startswith(f"{path}: cannot read {what} (not UTF-8 text: byte 0x")


def test_non_utf8_vehicle_file_via_cli_exits_2_with_one_line(capsys, tmp_path):
    path = tmp_path / "latin.toml"
    path.write_bytes(P.to_toml().replace("# tiltquad", "# caf\u00e9 tiltquad").encode("latin-1"))
    code, err = cli(capsys, "params", str(path))
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert f"{path}: cannot read parameter file (not UTF-8 text: byte 0xe9" in err


def _fifo(tmp_path):
    path = tmp_path / "pipe.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("load, error, what", LOADERS)
@pytest.mark.parametrize("make, kind", [
    (lambda tmp: "/dev/zero", "a character device"),
    (_fifo, "a FIFO"),
    (lambda tmp: tmp, "a folder"),
], ids=["dev-zero", "fifo", "folder"])
def test_special_files_are_refused_without_opening(tmp_path, load, error, what, make, kind):
    path = make(tmp_path)
    result: list = []

    def attempt():
        try:
            load(path)
        except Exception as exc:  # noqa: BLE001 - recorded and checked below
            result.append(exc)

    t = threading.Thread(target=attempt, daemon=True)
    t.start()
    t.join(30.0)  # a FIFO used to block forever, /dev/zero to raise MemoryError
    assert not t.is_alive(), f"reading {path} blocked"
    assert len(result) == 1 and isinstance(result[0], error), result
    text = str(result[0])
    assert text == f"{path}: cannot read {what} (not a regular file: {kind})"


def test_a_fifo_swapped_in_after_the_check_is_caught_by_fstat(tmp_path, monkeypatch):
    # the path is checked, then replaced by a FIFO before it is opened: O_NONBLOCK keeps the open
    # from blocking and fstat on the opened descriptor refuses it
    regular = os.stat(__file__)
    fifo = _fifo(tmp_path)
    real_stat = os.stat
    monkeypatch.setattr(_io.os, "stat", lambda p, *a, **k: regular if str(p) == str(fifo) else real_stat(p, *a, **k))
    with pytest.raises(tq.ParamsError) as exc:
        tq.load_params(fifo)
    assert one_line(exc) == f"{fifo}: cannot read parameter file (not a regular file: a FIFO)"


def test_size_cap(tmp_path):
    cap = _io.TOML_MAX_BYTES
    assert cap == 1 << 20
    body = P.to_toml().encode()
    at_cap = tmp_path / "at-cap.toml"
    at_cap.write_bytes(body + b"#" * (cap - len(body) - 1) + b"\n")
    assert at_cap.stat().st_size == cap
    assert tq.load_params(at_cap) == P
    over = tmp_path / "over.toml"
    over.write_bytes(body + b"#" * (cap - len(body)) + b"\n")
    for load, error, what in LOADERS:
        with pytest.raises(error) as exc:
            load(over)
        assert one_line(exc) == f"{over}: cannot read {what} ({cap + 1} bytes; the limit is {cap})"


def test_a_file_growing_after_the_check_is_read_at_most_to_the_cap(tmp_path, monkeypatch):
    path = tmp_path / "grows.toml"
    path.write_bytes(b"#" * (2 * _io.TOML_MAX_BYTES))
    real_stat, real_fstat = os.stat, os.fstat

    class Small:  # what stat and fstat said before the file grew
        def __init__(self, st):
            self.st_mode, self.st_size = st.st_mode, 10

    monkeypatch.setattr(_io.os, "stat", lambda p, *a, **k: Small(real_stat(p, *a, **k)))
    monkeypatch.setattr(_io.os, "fstat", lambda fd: Small(real_fstat(fd)))
    with pytest.raises(tq.ParamsError) as exc:
        tq.load_params(path)
    assert one_line(exc) == f"{path}: cannot read parameter file (more than 1048576 bytes)"


@pytest.mark.parametrize("text, fragment", [
    ("m = " + "[" * 5000, "nested too deeply"),
    ("m = " + "{a = " * 5000, "nested too deeply"),
    ("m = " + "9" * 5000 + "\n", "not valid TOML (Exceeds the limit (4300 digits)"),
])
def test_pathological_toml_is_one_line(tmp_path, text, fragment):
    path = tmp_path / "deep.toml"
    path.write_text(text)
    for load, error, _ in LOADERS:
        with pytest.raises(error) as exc:
            load(path)
        assert fragment in one_line(exc)


# ====================================================================== finding 3: bounded work
def fly(**kw):
    base = dict(x0=OP.x, t_final=0.01, dt=1e-3, actuators="ideal")
    base.update(kw)
    return tq.simulate(P, tq.AllocationController(P), **base)


def test_simulate_refuses_too_many_steps_naming_dt_t_final_and_count():
    assert simulate_module.MAX_STEPS == 10**8
    with pytest.raises(tq.InputError) as exc:
        fly(t_final=6.0, dt=1e-9)
    assert one_line(exc) == ("dt = 1e-09 s and t_final = 6.0 s make 6e+09 steps; the limit is 1e+08 steps "
                             "(take a larger dt or a shorter t_final)")
    with pytest.raises(tq.InputError, match=r"t_final = 1e\+300 s make 1e\+303 steps"):
        fly(t_final=1e300, dt=1e-3)  # used to overflow in round()


def test_simulate_refuses_dt_below_the_smallest_step():
    assert simulate_module.MIN_DT == 1e-9
    with pytest.raises(tq.InputError) as exc:
        fly(dt=1e-300, t_final=1e-299)
    assert one_line(exc) == "dt = 1e-300 s is below the smallest step 1e-09 s"


def test_simulate_bounds_recorded_samples_and_controller_period():
    with pytest.raises(tq.InputError) as exc:
        fly(t_final=2000.0, dt=1e-3)
    assert one_line(exc) == ("dt = 0.001 s, t_final = 2000.0 s and record_every = 1 record 2000001 samples; "
                             "the limit is 1e+06 (raise record_every or dt)")
    check = importlib.import_module("tiltquad.sim.plan").check_samples
    check(10**6 - 1, 1, 1e-3, 1.0)        # k = 0 .. 999999: exactly 10^6 samples
    check(10**7 - 10, 10, 1e-3, 1.0)      # every 10th step: 0, 10, ..., 10^7 - 10: 10^6 samples
    with pytest.raises(tq.InputError, match="record 1000001 samples"):
        check(10**6, 1, 1e-3, 1.0)
    with pytest.raises(tq.InputError, match="record 1000002 samples"):
        check(10**7 + 1, 10, 1e-3, 1.0)  # 0, 10, ..., 10^7 and the last
    with pytest.raises(tq.InputError) as exc:
        fly(controller_dt=1e300)
    assert one_line(exc) == "controller_dt = 1e+300 s is 1e+303 steps of dt = 0.001 s; the limit is 1e+08"


def test_simulate_dt_via_cli_is_one_line(capsys, tmp_path):
    code, err = cli(capsys, "simulate", "hover-recovery", "--dt", "1e-9", "-o", str(tmp_path / "out"))
    assert code == 2 and err.count("\n") == 1 and "6e+09 steps" in err and "dt = 1e-09 s" in err
    assert not (tmp_path / "out").exists()


# ====================================================================== finding 10: API arguments
NOT_PARAMS = [P.to_dict(), "hummingbird-tilt", None]


@pytest.mark.parametrize("bad", NOT_PARAMS, ids=["dict", "str", "None"])
def test_params_must_be_vehicle_params_everywhere(bad):
    x, u = OP.x, OP.u
    calls = {
        "dynamics": lambda: tq.dynamics(x, u, bad),
        "body_wrench": lambda: tq.body_wrench(x, u, bad),
        "trim": lambda: tq.trim(bad, attitude=(0.0, 0.1, 0.0)),
        "hover": lambda: tq.hover(bad),
        "linearize": lambda: tq.linearize(bad, OP),
        "allocate": lambda: tq.allocate([0.0, 0.0, 6.7], [0.0, 0.0, 0.0], bad),
        "AllocationController": lambda: tq.AllocationController(bad),
        "design_default": lambda: design_default(bad, OP),
        "scenario": lambda: scenario("hover-recovery", bad),
        "simulate": lambda: tq.simulate(bad, tq.AllocationController(P), x0=x, t_final=0.01, dt=1e-3),
    }
    for name, call in calls.items():
        with pytest.raises(tq.InputError) as exc:
            call()
        assert one_line(exc) == f"params must be a VehicleParams, got {type(bad).__name__}", name


def test_linearize_needs_an_operating_point():
    for bad in ("hover", OP.x, {"x": OP.x, "u": OP.u}):
        with pytest.raises(tq.InputError) as exc:
            tq.linearize(P, bad)
        assert one_line(exc).startswith(f"op must be an OperatingPoint (from tiltquad.trim or tiltquad.hover), "
                                        f"got {type(bad).__name__}")
    with pytest.raises(tq.LinearizationError, match=r"states=\['reduced'\]"):
        tq.linearize(P, OP, states=["reduced"])


COMPLEX_X = OP.x + 1e-3j


@pytest.mark.parametrize("name, call", [
    ("x", lambda: tq.dynamics(COMPLEX_X, OP.u, P)),
    ("u", lambda: tq.dynamics(OP.x, OP.u.astype(complex), P)),
    ("wind", lambda: tq.dynamics(OP.x, OP.u, P, wind=[1j, 0, 0])),
    ("x0", lambda: fly(x0=COMPLEX_X)),
    ("u0", lambda: fly(u0=OP.u + 0j, actuators="realistic")),
    ("Setpoint.x", lambda: tq.Setpoint(x=COMPLEX_X, u=OP.u)),
    ("OperatingPoint.x", lambda: tq.OperatingPoint(
        x=COMPLEX_X, u=OP.u, residual=0.0, objective="min-thrust", objective_value=1.0, status="converged",
        message="m", attitude=(0, 0, 0), velocity=(0, 0, 0))),
    ("attitude", lambda: tq.trim(P, attitude=(0.0, 0.1j, 0.0))),
    ("force", lambda: tq.allocate([0.0, 0.0, 6.7j], [0.0, 0.0, 0.0], P)),
    ("x", lambda: tq.AllocationController(P)(0.0, COMPLEX_X, np.zeros(8), tq.Setpoint(x=OP.x, u=OP.u), 1e-3)),
    ("Q", lambda: tq.lqr(tq.linearize(P, OP), Q=np.eye(10) * (1 + 1j))),
])
def test_complex_arrays_are_refused_not_cast(name, call):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning would mean a silent cast to real
        with pytest.raises(tq.InputError) as exc:
            call()
    assert one_line(exc).startswith(name), str(exc.value)


def test_lqr_controller_call_refuses_complex_state_and_a_non_setpoint():
    ctrl = LQRController(design_default(P, OP), P)
    ref = tq.Setpoint(x=OP.x, u=OP.u)
    with pytest.raises(tq.InputError, match="^x = .*complex"):
        ctrl(0.0, COMPLEX_X, np.zeros(0), ref, 1e-3)
    with pytest.raises(tq.InputError, match="^ref must be a Setpoint, got ndarray"):
        ctrl(0.0, OP.x, np.zeros(0), OP.x, 1e-3)
    u, _ = ctrl(0.0, OP.x, np.zeros(0), ref, 1e-3)  # still works, equal to the feedforward at the setpoint
    np.testing.assert_allclose(u, OP.u, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kw, message", [
    (dict(x=np.nan), "Setpoint.x must have shape (12,), got ()"),
    (dict(x=[np.nan] * 12), "Setpoint.x must be finite, got [nan, nan, nan, nan, nan, nan, nan"),
    (dict(u=[0.0] * 7 + [np.inf]), "Setpoint.u must be finite, got [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, inf]"),
    (dict(x="hover"), "Setpoint.x = 'hover': must be real numbers, not str"),
    (dict(u=[[1.0], [2.0, 3.0]]), "Setpoint.u = [[1.0], [2.0, 3.0]]: must be real numbers"),
    (dict(x=[True] * 12), "Setpoint.x = [True, True, True"),
])
def test_setpoint_fields_must_be_finite_real_of_the_right_shape(kw, message):
    args = dict(x=OP.x, u=OP.u)
    args.update(kw)
    with pytest.raises(tq.InputError) as exc:
        tq.Setpoint(**args)
    assert one_line(exc).startswith(message)


def test_dynamics_shape_and_type_errors_name_the_argument():
    cases = [
        (lambda: tq.dynamics(OP.x[:11], OP.u, P), r"x must have shape (..., 12), got (11,)"),
        (lambda: tq.dynamics(OP.x, "u", P), "u = 'u': must be real numbers, not str"),
        (lambda: tq.dynamics(np.zeros((2, 12)), np.zeros((3, 8)), P),
         "the batch axes of x (2, 12), u (3, 8) do not broadcast"),
        (lambda: tq.dynamics(OP.x, OP.u, P, wind=[0.0, 1.0]), "wind must have shape (..., 3), got (2,)"),
        (lambda: tq.dynamics(np.full(12, np.nan), OP.u, P), "x must be finite"),
        (lambda: tq.rotation_matrix([0.1, 0.2]), "euler must have shape (..., 3), got (2,)"),
        (lambda: tq.rotation_matrix([0.1, 0.2j, 0.0]), "euler = [0.1, 0.2j, 0.0]: must be real numbers, not complex"),
    ]
    for call, message in cases:
        with pytest.raises(tq.InputError) as exc:
            call()
        assert one_line(exc).startswith(message)


def test_dynamics_fast_path_keeps_results_and_accepts_lists_and_ints():
    x = np.array(OP.x) + 0.01
    out = tq.dynamics(x, OP.u, P)
    np.testing.assert_array_equal(tq.dynamics(x.tolist(), OP.u.tolist(), P), out)
    np.testing.assert_array_equal(tq.dynamics(np.zeros(12, dtype=int), OP.u, P),
                                  tq.dynamics(np.zeros(12), OP.u, P))
    batch = np.stack([x, x, x])
    np.testing.assert_array_equal(tq.dynamics(batch, OP.u, P), np.stack([out] * 3))


def test_operating_point_and_linear_model_errors_are_input_errors():
    with pytest.raises(tq.InputError, match="^OperatingPoint.status = 'bogus': unknown; choices: 'converged'"):
        tq.OperatingPoint(x=OP.x, u=OP.u, residual=0.0, objective="min-thrust", objective_value=1.0,
                          status="bogus", message="m", attitude=(0, 0, 0), velocity=(0, 0, 0))
    with pytest.raises(tq.InputError, match="^OperatingPoint.residual = 'x': must be a real number"):
        tq.OperatingPoint(x=OP.x, u=OP.u, residual="x", objective="min-thrust", objective_value=1.0,
                          status="converged", message="m", attitude=(0, 0, 0), velocity=(0, 0, 0))
    for text, message in [("[1", "linear model JSON: not valid JSON"), ("[1]", "must be an object, got list"),
                          ('{"A": []}', "missing key 'B'"), ("[" * 100000, "not valid JSON")]:
        with pytest.raises(tq.InputError) as exc:
            tq.LinearModel.from_json(text)
        assert message in one_line(exc)
    d = tq.linearize(P, OP).to_dict()
    d["A"][0] = d["A"][0][:3]  # ragged
    with pytest.raises(tq.InputError, match="^LinearModel.A = .*must be real numbers"):
        tq.LinearModel.from_json(json.dumps(d))
    with pytest.raises(tq.InputError, match="^LinearModel.state_names = 'pq': must be a sequence of strings"):
        tq.LinearModel(A=np.eye(2), B=np.zeros((2, 1)), C=np.eye(2), D=np.zeros((2, 1)), state_names="pq",
                       input_names=("u",), output_names=("p", "q"), x0=np.zeros(2), u0=np.zeros(1))


def test_other_scalar_arguments():
    with pytest.raises(tq.InputError, match="^tilt_deg = 'ten': must be a real number"):
        scenario("tilted-hover", P, tilt_deg="ten")
    with pytest.raises(tq.ParamsError, match="^unknown key 'mass'; known: m, g, l"):
        P.replace(mass=1.0)
    with pytest.raises(tq.ParamsError, match="^dict: must be a table of parameters, got list"):
        tq.VehicleParams.from_dict([1, 2])
    with pytest.raises(tq.InputError, match="^params must be a VehicleParams or None, got dict"):
        tq.lqr(tq.linearize(P, OP), params=P.to_dict())


# ====================================================================== finding 11: ranges, echoes
def test_m_1e308_is_refused_with_its_range():
    with pytest.raises(tq.ParamsError) as exc:
        P.replace(m=1e308)
    assert one_line(exc) == "key 'm' = 1e+308: outside the physically sensible range [0.001, 10000] kg"


@pytest.mark.parametrize("key", sorted(PARAM_RANGES))
def test_every_parameter_has_a_bounded_range(tmp_path, key):
    lo, hi = PARAM_RANGES[key]
    assert 0.0 <= lo < hi < math.inf
    assert lo <= getattr(P, key) <= hi  # the preset is inside
    data = P.to_dict()
    data[key] = hi * 2.0 if key != "alpha_max" else 3.5
    path = tmp_path / "v.toml"
    path.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
    with pytest.raises(tq.ParamsError) as exc:
        tq.load_params(path)
    assert one_line(exc).startswith(f"{path}: key '{key}' = ")
    if lo > 0.0:
        data[key] = lo / 2.0
        path.write_text("\n".join(f"{k} = {v!r}" for k, v in data.items()))
        with pytest.raises(tq.ParamsError, match=f"key '{key}' = .*physically sensible range"):
            tq.load_params(path)


def test_extreme_valid_vehicles_have_finite_derived_quantities():
    ranges = PARAM_RANGES
    worst = [
        P.replace(m=ranges["m"][1], g=ranges["g"][1], kp=ranges["kp"][0]),      # largest hover speed
        P.replace(m=ranges["m"][0], g=1e-3, kp=ranges["kp"][1], omega_max=ranges["omega_max"][1]),
    ]
    for Q in worst:
        assert math.isfinite(Q.hover_speed) and math.isfinite(Q.thrust_to_weight) and Q.thrust_to_weight > 0
    with pytest.raises(tq.ParamsError, match="key 'g' = 5e-324: the hover speed or thrust/weight overflows"):
        P.replace(m=ranges["m"][0], g=5e-324, kp=1.0, omega_max=1e5)
    with pytest.raises(tq.ParamsError) as exc:
        P.replace(m=10**400)  # an int beyond the float range
    assert one_line(exc).startswith("key 'm' = 1000000") and one_line(exc).endswith("…: must be finite")


def test_shown_truncates_and_keeps_one_line():
    assert shown("m") == "'m'" and shown(1.5) == "1.5"
    long = shown("x" * 200_000)
    assert len(long) == SHOWN_MAX + 1 and long.endswith("…") and long.startswith("'xxx")
    assert shown(np.zeros((3, 30))).count("\n") == 0
    assert shown("a\nb") == "'a\\nb'"

    class Hostile:
        def __repr__(self):
            raise RuntimeError("no")

    assert shown(Hostile()) == "<Hostile>"


def test_200_kb_values_are_not_echoed_whole(tmp_path):
    huge = "x" * 200_000
    cases = [
        (tq.load_params, P.to_toml().replace("m = 0.68", f'm = "{huge}"'), "key 'm' = 'xxx"),
        (tq.load_params, P.to_toml() + f'{huge} = 1\n', "unknown key 'xxx"),
        (tq.load_params, P.to_toml() + f'mass = "{huge}"\n', "unknown key 'mass' = 'xxx"),
        (tq.load_uncertainty, f'[params]\nm = {{dist = "normal", std = "{huge}"}}\n', "key 'params.m.std' = 'xxx"),
        (tq.load_uncertainty, f'[params]\n{huge} = 1\n', "unknown key 'params.xxx"),
        (tq.load_uncertainty, f'[initial]\nxE = {{dist = "normal", {huge} = 1}}\n', "key 'initial.xE.xxx"),
        (tq.load_uncertainty, f'{huge} = 1\n', "unknown key 'xxx"),
        (tq.load_uncertainty, f'description = ["{huge}"]\n', "key 'description' = ['xxx"),
    ]
    for i, (load, text, fragment) in enumerate(cases):
        path = tmp_path / f"huge{i}.toml"
        path.write_text(text)
        with pytest.raises(tq.TiltquadError) as exc:
            load(path)
        msg = one_line(exc, limit=len(str(path)) + 400)
        assert fragment in msg and "…" in msg, msg[:300]
    with pytest.raises(tq.InputError) as exc:
        fly(x0=huge)
    assert len(one_line(exc)) < 200


def test_200_kb_value_via_cli_is_one_short_line(capsys, tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text(P.to_toml().replace("m = 0.68", 'm = "' + "y" * 200_000 + '"'))
    code, err = cli(capsys, "params", str(path))
    assert code == 2 and err.count("\n") == 1 and len(err) < len(str(path)) + 250 and "…" in err

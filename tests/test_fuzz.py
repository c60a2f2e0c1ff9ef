"""Fuzz (issue 9): random bytes and mutations of valid vehicle and uncertainty files.

Whatever the file holds, ``tq.load_params`` / ``tq.load_uncertainty`` either succeed or raise a
:class:`~tiltquad.TiltquadError` whose message is one line; ``tiltquad params FILE`` exits 0, or
exits 2 with exactly one line on stderr. Seeded, so every run tries the same files.
"""

from __future__ import annotations

import random
from importlib import resources

import numpy as np
import pytest

import tiltquad as tq
from tiltquad.cli import main

P = tq.VehicleParams.default()
VEHICLE = resources.files("tiltquad").joinpath("presets/hummingbird-tilt.toml").read_bytes()
UNCERTAINTY = resources.files("tiltquad").joinpath("presets/uncertainty-default.toml").read_bytes()
# every distribution form, bounds and wind axes, so mutations reach every branch of the parser
UNCERTAINTY_RICH = b"""description = "every form"
[params]
m = {dist = "normal", rel_std = 0.05, rel_bounds = [-0.1, 0.1]}
kp = {dist = "uniform", low = 8.0e-6, high = 9.0e-6}
b = {dist = "lognormal", sigma = 0.1}
l = {dist = "normal", mean = 0.17, std = 0.001, bounds = [0.169, 0.171]}
kdx = {dist = "uniform", half_width = 0.05}
Jzz = {dist = "lognormal", median = 0.012, sigma = 0.05}
[initial]
theta_deg = {dist = "normal", std = 2.0, bounds = [-5.0, 5.0]}
zE = {dist = "uniform", low = -0.1, high = 0.3}
[wind]
x = {dist = "normal", std = 1.0}
z = {dist = "uniform", half_width = 0.5}
"""
# values a mutation may put in place of another: wrong types, extremes, odd TOML
TOKENS = [b"nan", b"inf", b"-inf", b"-1", b"0", b"1e308", b"-1e308", b"5e-324", b"1" + b"0" * 400,
          b"9" * 5000, b'"x"', b"true", b"[1, 2]", b"[]", b"{}", b"{dist = 'normal'}", b"1979-05-27",
          b"07:32:00", b"0x10", b"'''\n'''", b'"\\u00e9"', b"[[1], [2, [3]]]", b"[" * 300,
          b"{a = {b = {c = 1}}}", b'"' + b"z" * 5000 + b'"', b"\xe9", b"\x00", b"=", b"[params]"]
HEADERS = [b"[params]", b"[initial]", b"[wind]", b"[wind.disc]", b"[[params]]", b"[m]", b"[params.m]"]


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One to three random edits: byte flips, truncation, line deletion/duplication/swap, value
    swaps and replacements, inserted headers or random bytes."""
    for _ in range(rng.randint(1, 3)):
        lines = data.split(b"\n")
        op = rng.randrange(9)
        if op == 0 and data:  # flip bits of a few bytes
            b = bytearray(data)
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        elif op == 1 and data:  # truncate
            data = data[:rng.randrange(len(data))]
        elif op == 2 and len(lines) > 1:  # delete a line
            del lines[rng.randrange(len(lines))]
            data = b"\n".join(lines)
        elif op == 3:  # duplicate a line (duplicate keys)
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
            data = b"\n".join(lines)
        elif op == 4 and len(lines) > 1:  # swap the values of two assignments
            idx = [i for i, ln in enumerate(lines) if b"=" in ln]
            if len(idx) >= 2:
                i, j = rng.sample(idx, 2)
                ki, vi = lines[i].split(b"=", 1)
                kj, vj = lines[j].split(b"=", 1)
                lines[i], lines[j] = ki + b"=" + vj, kj + b"=" + vi
            data = b"\n".join(lines)
        elif op == 5:  # replace a value (or a number inside an inline table) by a token
            idx = [i for i, ln in enumerate(lines) if b"=" in ln]
            if idx:
                i = rng.choice(idx)
                parts = lines[i].split(b"=")
                k = rng.randrange(1, len(parts))
                tail = parts[k].split(b",", 1)
                tail[0] = b" " + rng.choice(TOKENS)
                parts[k] = b",".join(tail) if len(parts) > 2 else tail[0]
                lines[i] = b"=".join(parts)
            data = b"\n".join(lines)
        elif op == 6:  # insert a header or a key
            lines.insert(rng.randrange(len(lines) + 1),
                         rng.choice(HEADERS + [b"zz = 1", b"m = 1", b"description = 3", b"disc = {radius = -1}"]))
            data = b"\n".join(lines)
        elif op == 7:  # insert random bytes
            pos = rng.randrange(len(data) + 1)
            data = data[:pos] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 8))) + data[pos:]
        else:  # swap two lines
            if len(lines) > 1:
                i, j = rng.sample(range(len(lines)), 2)
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
    return data


def cases(seed: int, sources: list[bytes], n: int) -> list[bytes]:
    rng = random.Random(seed)
    out = [bytes(rng.randrange(256) for _ in range(rng.randint(0, 300))) for _ in range(n // 10)]
    out += [bytes(rng.choice(b" =[]{}\"'.,#\nabcmxyz0123456789e-+") for _ in range(rng.randint(1, 200)))
            for _ in range(n // 10)]
    while len(out) < n:
        out.append(mutate(rng, rng.choice(sources)))
    return out


def check_load(load, path, data: bytes) -> str:
    path.write_bytes(data)
    try:
        result = load(path)
    except tq.TiltquadError as exc:
        text = str(exc)
        assert "\n" not in text and "\r" not in text and text, (data[:200], text[:300])
        assert len(text) <= len(str(path)) + 500, (data[:200], text[:600])
        return "error"
    except Exception as exc:  # noqa: BLE001 - the assertion is the point
        pytest.fail(f"{type(exc).__name__}: {str(exc)[:200]} for file {data[:300]!r}")
    if isinstance(result, tq.Uncertainty):
        # what a Monte Carlo run does next with a file that loaded: resolve against the vehicle
        try:
            result.resolve(P)
        except tq.TiltquadError as exc:
            assert "\n" not in str(exc)
        except Exception as exc:  # noqa: BLE001
            pytest.fail(f"resolve: {type(exc).__name__}: {str(exc)[:200]} for file {data[:300]!r}")
    return "ok"


def test_fuzz_vehicle_files(tmp_path):
    outcomes = [check_load(tq.load_params, tmp_path / "v.toml", d) for d in cases(9, [VEHICLE], 600)]
    # the mutations are not all fatal: some files still load, most are refused
    assert outcomes.count("ok") >= 10 and outcomes.count("error") >= 400


def test_fuzz_uncertainty_files(tmp_path):
    outcomes = [check_load(tq.load_uncertainty, tmp_path / "u.toml", d)
                for d in cases(19, [UNCERTAINTY, UNCERTAINTY_RICH], 600)]
    assert outcomes.count("ok") >= 10 and outcomes.count("error") >= 300


def test_fuzz_cli_params(capsys, tmp_path):
    path = tmp_path / "v.toml"
    codes = []
    for data in cases(29, [VEHICLE], 150):
        path.write_bytes(data)
        code = main(["params", str(path)])
        err = capsys.readouterr().err
        assert code in (0, 2), (code, err[:300], data[:200])
        assert "Traceback" not in err
        if code == 2:
            assert err.count("\n") == 1 and err.startswith("tiltquad: error: "), (err[:300], data[:200])
        codes.append(code)
    assert codes.count(2) >= 100 and codes.count(0) >= 2


def test_fuzz_monte_carlo_manifests(tmp_path):
    """Random bytes and mutations of a valid manifest: resuming into the folder gives the campaign's
    table or one TiltquadError line, nothing else (and never a half-adopted folder)."""
    import shutil
    import warnings

    from tiltquad.montecarlo.store import MonteCarloWarning

    kw = dict(n=4, chunk_size=2, seed=1, t_final=0.2, progress=False, plots=False)
    good = tmp_path / "good"
    ref = tq.montecarlo("hover-recovery", out_dir=good, **kw)
    manifest = (good / "manifest.json").read_bytes()
    outcomes = []
    for k, data in enumerate(cases(39, [manifest], 40)):
        folder = tmp_path / f"case{k}"
        shutil.copytree(good, folder)
        (folder / "manifest.json").write_bytes(data)
        try:
            with warnings.catch_warnings():  # a checksum that no longer matches: recomputed, with a warning
                warnings.simplefilter("ignore", MonteCarloWarning)
                res = tq.montecarlo("hover-recovery", out_dir=folder, resume=True, **kw)
        except tq.TiltquadError as exc:
            assert "\n" not in str(exc) and str(exc), (data[:200], str(exc)[:300])
            outcomes.append("error")
            continue
        except Exception as exc:  # noqa: BLE001 - the assertion is the point
            pytest.fail(f"{type(exc).__name__}: {str(exc)[:200]} for manifest {data[:300]!r}")
        assert res.table.column_names == ref.table.column_names  # the same flights, whatever the manifest said
        for name in ref.table.column_names:
            np.testing.assert_array_equal(res.table[name].to_numpy(), ref.table[name].to_numpy(), err_msg=name)
        outcomes.append("ok")
    assert outcomes.count("error") >= 20

"""Strict checks of the JSON files of a result folder (everything in a folder is untrusted input).

Each ``check_*`` function takes the file's path (for the message) and its parsed content and
returns the content unchanged when it has the shape the report relies on; otherwise it raises
:class:`~tiltquad.errors.InputError` with one line naming the file and the key, e.g.
``out/run/linear.json: A[3]: expected a list of 10 numbers, got [1.0, 2.0]``. Keys the report does
not use are kept as they are (they are shown escaped, as text).

Bounds: at most :data:`MAX_DIM` states, inputs or outputs, names of at most :data:`MAX_NAME`
characters, JSON nested at most :data:`MAX_DEPTH` levels. Numbers in matrices, vectors and poles
must be finite.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..errors import InputError, shown

__all__ = ["MAX_DIM", "MAX_NAME", "MAX_DEPTH", "check_depth", "check_linear", "check_analysis", "check_lqr",
           "check_summary", "check_mc_summary", "check_mc_manifest"]

#: Largest number of states, inputs or outputs in linear.json, analysis.json and lqr.json.
MAX_DIM = 64
#: Longest state, input, output or group name, in characters.
MAX_NAME = 100
#: Deepest nesting of JSON arrays and objects.
MAX_DEPTH = 32


def _fail(path: Path, key: str, expected: str, value: Any) -> None:
    raise InputError(f"{path}: {key}: expected {expected}, got {shown(value)}")


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_depth(path: Path, data: Any) -> Any:
    """Refuse JSON nested deeper than :data:`MAX_DEPTH` (checked without recursion)."""
    stack = [(data, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, (list, dict)):
            if d > MAX_DEPTH:
                raise InputError(f"{path}: nested deeper than {MAX_DEPTH} levels")
            stack.extend((c, d + 1) for c in (v.values() if isinstance(v, dict) else v))
    return data


# ------------------------------------------------------------------------------ scalars
def _obj(path, key, v, *, optional=True) -> dict | None:
    if v is None and optional:
        return None
    if not isinstance(v, dict):
        _fail(path, key, "a JSON object", v)
    return v


def _str(path, key, v, *, optional=True, max_len: int | None = None) -> None:
    if v is None and optional:
        return
    if not isinstance(v, str) or (max_len is not None and not 0 < len(v) <= max_len):
        _fail(path, key, "a string" if max_len is None else f"a name of 1 to {max_len} characters", v)


def _real(path, key, v, *, optional=True, finite=True, positive=False) -> None:
    if v is None and optional:
        return
    if not _is_num(v) or (finite and not math.isfinite(v)) or (positive and not v > 0):
        _fail(path, key, "a positive number" if positive else ("a finite number" if finite else "a number"), v)


def _int(path, key, v, *, optional=True, minimum=0) -> None:
    if v is None and optional:
        return
    if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
        _fail(path, key, f"an integer >= {minimum}", v)


def _bool(path, key, v, *, optional=True) -> None:
    if v is None and optional:
        return
    if not isinstance(v, bool):
        _fail(path, key, "true or false", v)


def _scalar(path, key, v) -> None:
    if not (v is None or isinstance(v, (str, bool, int, float))):
        _fail(path, key, "a string, number, true/false or null", v)


# ------------------------------------------------------------------------------ arrays
def _names(path, key, v, *, n: int | None = None, optional=True) -> int | None:
    """A list of distinct names; returns its length."""
    if v is None and optional:
        return None
    want = f"a list of {n} names" if n is not None else f"a list of at most {MAX_DIM} names"
    if not isinstance(v, list) or len(v) > MAX_DIM or (n is not None and len(v) != n):
        _fail(path, key, want, v)
    for k, s in enumerate(v):
        _str(path, f"{key}[{k}]", s, optional=False, max_len=MAX_NAME)
    if len(set(v)) != len(v):
        _fail(path, key, "distinct names", v)
    return len(v)


def _vector(path, key, v, *, n: int | None = None, optional=True) -> int | None:
    if v is None and optional:
        return None
    want = f"a list of {n} finite numbers" if n is not None else f"a list of at most {MAX_DIM} finite numbers"
    if (not isinstance(v, list) or len(v) > MAX_DIM or (n is not None and len(v) != n)
            or not all(_is_num(x) and math.isfinite(x) for x in v)):
        _fail(path, key, want, v)
    return len(v)


def _matrix(path, key, v, *, rows: int | None = None, cols: int | None = None, optional=True) -> tuple | None:
    """A list of equally long rows of finite numbers (``rows`` x ``cols`` when given)."""
    if v is None and optional:
        return None
    if not isinstance(v, list) or not 0 < len(v) <= MAX_DIM or (rows is not None and len(v) != rows):
        _fail(path, key, f"a list of {rows if rows is not None else f'1 to {MAX_DIM}'} rows", v)
    cols = cols if cols is not None else (len(v[0]) if isinstance(v[0], list) else None)
    if cols is None or not 0 <= cols <= MAX_DIM:
        _fail(path, f"{key}[0]", f"a list of at most {MAX_DIM} finite numbers", v[0])
    for k, row in enumerate(v):
        _vector(path, f"{key}[{k}]", row, n=cols, optional=False)
    return len(v), cols


def _complex(path, key, v) -> None:
    """A real number or ``[re, im]``, finite."""
    if _is_num(v) and math.isfinite(v):
        return
    if isinstance(v, list) and len(v) == 2 and all(_is_num(x) and math.isfinite(x) for x in v):
        return
    _fail(path, key, "a finite number or [re, im]", v)


def _complex_list(path, key, v, *, optional=True) -> None:
    if v is None and optional:
        return
    if not isinstance(v, list) or len(v) > MAX_DIM:
        _fail(path, key, f"a list of at most {MAX_DIM} numbers or [re, im] pairs", v)
    for k, z in enumerate(v):
        _complex(path, f"{key}[{k}]", z)


def _weights(path, key, v) -> None:
    """``{name: number}`` (the states out of reach of an input group, a Bryson table)."""
    if _obj(path, key, v) is None:
        return
    if len(v) > MAX_DIM:
        _fail(path, key, f"at most {MAX_DIM} entries", v)
    for name, w in v.items():
        _str(path, f"{key} key", name, optional=False, max_len=MAX_NAME)
        _real(path, f"{key}.{name}", w, optional=False)


# ------------------------------------------------------------------------------ the files
def check_linear(path: Path, d: dict) -> dict:
    """``linear.json`` (:meth:`tiltquad.LinearModel.to_json`): ``state_names``, ``input_names``,
    ``A`` (n x n) and ``B`` (n x m) required; ``output_names``, ``C``, ``D``, ``x0``, ``u0``,
    ``states`` and ``metadata`` checked when present."""
    n = _names(path, "state_names", d.get("state_names"), optional=False)
    m = _names(path, "input_names", d.get("input_names"), optional=False)
    _matrix(path, "A", d.get("A"), rows=n, cols=n, optional=False)
    _matrix(path, "B", d.get("B"), rows=n, cols=m, optional=False)
    p = _names(path, "output_names", d.get("output_names"))
    _matrix(path, "C", d.get("C"), rows=p, cols=n)
    _matrix(path, "D", d.get("D"), rows=p, cols=m)
    _vector(path, "x0", d.get("x0"), n=n)
    _vector(path, "u0", d.get("u0"), n=m)
    _str(path, "states", d.get("states"))
    meta = _obj(path, "metadata", d.get("metadata")) or {}
    for k, v in meta.items():
        _scalar(path, f"metadata.{k}", v)
    return d


def _group(path, key, c, *, names_key: str, modes_key: str, states_key: str, flag: str) -> None:
    _obj(path, key, c, optional=False)
    _names(path, f"{key}.{names_key}", c.get(names_key))
    _str(path, f"{key}.group", c.get("group"))
    _int(path, f"{key}.n", c.get("n"))
    _int(path, f"{key}.rank", c.get("rank"))
    _bool(path, f"{key}.{flag}", c.get(flag))
    _real(path, f"{key}.condition_number", c.get("condition_number"))
    _real(path, f"{key}.tolerance", c.get("tolerance"))
    _complex_list(path, f"{key}.{modes_key}", c.get(modes_key))
    _weights(path, f"{key}.{states_key}", c.get(states_key))


def check_analysis(path: Path, d: dict) -> dict:
    """``analysis.json`` (:meth:`tiltquad.Analysis.to_dict`): ``state_names``, ``eigenvalues``,
    ``controllability`` (``{group: {...}}``) and ``observability``, each checked when present."""
    _names(path, "state_names", d.get("state_names"))
    _complex_list(path, "eigenvalues", d.get("eigenvalues"))
    ctrb = _obj(path, "controllability", d.get("controllability")) or {}
    if len(ctrb) > MAX_DIM:
        _fail(path, "controllability", f"at most {MAX_DIM} input groups", ctrb)
    for g, c in ctrb.items():
        _str(path, "controllability key", g, optional=False, max_len=MAX_NAME)
        _group(path, f"controllability.{g}", c, names_key="inputs", modes_key="uncontrollable_modes",
               states_key="uncontrollable_states", flag="controllable")
    if d.get("observability") is not None:
        _group(path, "observability", d["observability"], names_key="outputs", modes_key="unobservable_modes",
               states_key="unobservable_states", flag="observable")
    return d


def check_lqr(path: Path, d: dict) -> dict:
    """``lqr.json`` (:meth:`tiltquad.control.LQRDesign.to_dict`): ``K`` (m x n) required; names,
    ``poles``, ``Q`` (n x n), ``R`` (m x m), ``S``, ``dt``, ``integral`` and the rest checked when
    present."""
    n = _names(path, "state_names", d.get("state_names"))
    m = _names(path, "input_names", d.get("input_names"))
    m, n = _matrix(path, "K", d.get("K"), rows=m, cols=n, optional=False)
    if n == 0:
        _fail(path, "K[0]", "at least one column", d["K"][0])
    _complex_list(path, "poles", d.get("poles"))
    for key, size in (("Q", n), ("S", n), ("R", m)):
        _matrix(path, key, d.get(key), rows=size, cols=size)
    _real(path, "dt", d.get("dt"), positive=True)
    _str(path, "convention", d.get("convention"))
    _str(path, "states", d.get("states"))
    _names(path, "integral", d.get("integral"))
    _vector(path, "x0", d.get("x0"))
    _vector(path, "u0", d.get("u0"), n=m)
    _weights(path, "max_deviation", d.get("max_deviation"))
    return d


def check_summary(path: Path, d: dict) -> dict:
    """A flight's ``summary.json``: the text fields are strings, ``metrics`` maps names to
    scalars, ``events`` is a list of ``{time, kind, message}``, ``params`` an object (its values
    are checked as a vehicle, and ignored with a note when they are not one)."""
    for key in ("scenario", "description", "controller", "status", "message"):
        _str(path, key, d.get(key))
    for k, v in (_obj(path, "metrics", d.get("metrics")) or {}).items():
        _scalar(path, f"metrics.{k}", v)
    ev = d.get("events")
    if ev is not None:
        if not isinstance(ev, list):
            _fail(path, "events", "a list", ev)
        for k, e in enumerate(ev):
            _obj(path, f"events[{k}]", e, optional=False)
            _real(path, f"events[{k}].time", e.get("time"), finite=False)
            _str(path, f"events[{k}].kind", e.get("kind"))
            _str(path, f"events[{k}].message", e.get("message"))
    _obj(path, "params", d.get("params"))
    _faults(path, d.get("faults"))
    for k, v in (_obj(path, "recovery", d.get("recovery")) or {}).items():
        if isinstance(v, list):
            _vector(path, f"recovery.{k}", v)
        else:
            _scalar(path, f"recovery.{k}", v)
    return d


#: Most actuator faults in one flight's summary.json.
MAX_FAULTS = 8
FAULT_KINDS = ("rotor-failure", "servo-stuck")


def _faults(path, faults) -> None:
    """``faults``: at most :data:`MAX_FAULTS` objects ``{kind, rotor (1..4), time (s, >= 0),
    reconfigured_s (optional)}``."""
    if faults is None:
        return
    if not isinstance(faults, list) or len(faults) > MAX_FAULTS:
        _fail(path, "faults", f"a list of at most {MAX_FAULTS} faults", faults)
    for k, f in enumerate(faults):
        _obj(path, f"faults[{k}]", f, optional=False)
        if f.get("kind") not in FAULT_KINDS:
            _fail(path, f"faults[{k}].kind", "'rotor-failure' or 'servo-stuck'", f.get("kind"))
        r = f.get("rotor")
        if not isinstance(r, int) or isinstance(r, bool) or not 1 <= r <= 4:
            _fail(path, f"faults[{k}].rotor", "a rotor number 1..4", r)
        _real(path, f"faults[{k}].time", f.get("time"), optional=False)
        if f["time"] < 0:
            _fail(path, f"faults[{k}].time", "a time >= 0 s", f["time"])
        _real(path, f"faults[{k}].reconfigured_s", f.get("reconfigured_s"))


def _mc_run(path, key, run) -> None:
    if _obj(path, key, run) is None:
        return
    for k in ("scenario", "controller", "format", "engine", "actuators", "tiltquad_version", "uncertainty_sha256"):
        _str(path, f"{key}.{k}", run.get(k))
    for k in ("n", "seed", "chunk_size"):
        _int(path, f"{key}.{k}", run.get(k))
    unc = _obj(path, f"{key}.uncertainty", run.get("uncertainty"))
    if unc is not None:
        _str(path, f"{key}.uncertainty.description", unc.get("description"))


def _stats(path, key, v) -> None:
    for name, st in (_obj(path, key, v) or {}).items():
        _obj(path, f"{key}.{name}", st, optional=False)
        for k, x in st.items():
            if k == "n_finite":
                _int(path, f"{key}.{name}.n_finite", x)
            else:
                _real(path, f"{key}.{name}.{k}", x, finite=False)


def check_mc_summary(path: Path, d: dict) -> dict:
    """A Monte Carlo ``summary.json`` (:func:`tiltquad.montecarlo.summarize`): ``n``, ``status``
    counts, ``success``, ``percentiles``, ``inputs``, ``worst``, ``run`` and ``timing``, each checked
    when present."""
    _str(path, "scenario", d.get("scenario"))
    _int(path, "n", d.get("n"))
    _int(path, "redraws", d.get("redraws"))
    for st, c in (_obj(path, "status", d.get("status")) or {}).items():
        _int(path, f"status.{st}", c, optional=False)
    succ = _obj(path, "success", d.get("success")) or {}
    _str(path, "success.criterion", succ.get("criterion"))
    _str(path, "success.ci_method", succ.get("ci_method"))
    _int(path, "success.k", succ.get("k"))
    for k in ("tol_m", "rate"):
        _real(path, f"success.{k}", succ.get(k))
    ci = succ.get("ci95")
    if ci is not None:
        if not isinstance(ci, list) or len(ci) != 2:
            _fail(path, "success.ci95", "[low, high]", ci)
        for k, x in enumerate(ci):
            _real(path, f"success.ci95[{k}]", x)
    _stats(path, "percentiles", d.get("percentiles"))
    _stats(path, "inputs", d.get("inputs"))
    worst = d.get("worst")
    if worst is not None:
        if not isinstance(worst, list):
            _fail(path, "worst", "a list", worst)
        for k, w in enumerate(worst):
            for c, v in _obj(path, f"worst[{k}]", w, optional=False).items():
                _scalar(path, f"worst[{k}].{c}", v)
    _mc_run(path, "run", d.get("run"))
    timing = _obj(path, "timing", d.get("timing")) or {}
    _real(path, "timing.elapsed_s", timing.get("elapsed_s"), finite=False)
    return d


def check_mc_manifest(path: Path, d: dict) -> dict:
    """A Monte Carlo ``manifest.json``: ``format`` a string, ``run`` as in the summary,
    ``uncertainty_file`` a string (the chunks are the Monte Carlo reader's business)."""
    _str(path, "format", d.get("format"), optional=False)
    _mc_run(path, "run", d.get("run"))
    _str(path, "uncertainty_file", d.get("uncertainty_file"))
    return d

"""The exact Jacobians as generated Python, cached on disk so a new process needs no SymPy.

:func:`tiltquad.symbolic.jacobian_code` differentiates the symbolic twin and prints the non-zero
entries of ``A`` and ``B`` as one Python function of plain floats (common subexpressions
eliminated, ``math`` functions). That source is stored in the cache folder of
:func:`tiltquad.codegen.cache_dir` under a key of the generator's sources and SymPy's version;
later processes ``exec`` it directly (a few ms instead of about 1.5 s of SymPy). A stale or
corrupt entry is regenerated. The numbers are those of the lambdified SymPy expressions: the
source is exactly what ``sympy.lambdify`` would compile.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import math
import operator
from pathlib import Path

import numpy as np

from ._io import atomic_write_text
from .params import VehicleParams
from .state import MODEL_PARAM_NAMES

__all__ = ["load_jacobian_code", "model_jacobian"]

_get_params = operator.attrgetter(*MODEL_PARAM_NAMES)
_FORMAT = 1
_HEADER = "# tiltquad generated Jacobian code: "


def load_jacobian_code(source: str, index, n: int, m: int, *, filename: str = "<tiltquad-jacobian>"):
    """Turn generated source (one function ``_lambdifygenerated``) into ``jac(x, u, *args) -> (A, B)``.

    ``index`` lists the flat positions (row-major ``A`` then ``B``) of the entries the function
    returns, in order; the other entries are exactly zero.
    """
    namespace = {k: v for k, v in vars(math).items() if not k.startswith("_")}
    namespace["abs"] = abs
    exec(compile(source, filename, "exec"), namespace)
    g = namespace["_lambdifygenerated"]
    index = np.asarray(index, dtype=np.intp)

    def jac(xv, uv, *argv) -> tuple[np.ndarray, np.ndarray]:
        out = np.zeros(n * n + n * m)
        if index.size:
            out[index] = g(xv, uv, *argv)
        return out[: n * n].reshape(n, n), out[n * n:].reshape(n, m)

    return jac


def _key() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256(f"format {_FORMAT} sympy {importlib.metadata.version('sympy')}".encode())
    for name in ("symbolic.py", "state.py", "_generated.py"):  # what the generated source depends on
        h.update((here / name).read_bytes())
    return h.hexdigest()[:20]


def _cached_source() -> tuple[str, list[int], Path]:
    from .codegen import cache_dir

    path = cache_dir() / f"jacobian-{_key()}.py"
    try:
        text = path.read_text("utf-8")
        head, source = text.split("\n", 1)
        meta = json.loads(head[len(_HEADER):])
        if meta.get("format") == _FORMAT and (meta["n"], meta["m"]) == (12, 8):
            return source, meta["index"], path
    except (OSError, ValueError, KeyError):
        pass  # missing, stale or corrupt: regenerate
    from . import symbolic

    source, index = symbolic.model_jacobian_code()
    try:
        atomic_write_text(path, _HEADER + json.dumps({"format": _FORMAT, "n": 12, "m": 8, "index": index}) + "\n" + source)
    except OSError:
        pass  # a read-only cache only costs speed
    return source, index, path


@functools.lru_cache(maxsize=None)
def model_jacobian():
    """``jac(x, u, params, wind=None) -> (A, B)``: exact ``∂f/∂x`` (12, 12) and ``∂f/∂u`` (12, 8)
    of :func:`tiltquad.model.dynamics` at one point (``x`` (12,), ``u`` (8,), ``wind`` (3,) or
    None), float64."""
    source, index, path = _cached_source()
    core = load_jacobian_code(source, index, 12, 8, filename=str(path))
    still_air = (0.0, 0.0, 0.0)

    def jac(x, u, params: VehicleParams, wind=None) -> tuple[np.ndarray, np.ndarray]:
        x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
        if x.shape != (12,) or u.shape != (8,):
            raise ValueError(f"x must have shape (12,) and u shape (8,), got {x.shape} and {u.shape}")
        if wind is None:
            w = still_air
        else:
            w = np.asarray(wind, dtype=np.float64)
            if w.shape != (3,):
                raise ValueError(f"wind must have shape (3,), got {w.shape}")
            w = w.tolist()
        return core(x.tolist(), u.tolist(), _get_params(params), w)

    return jac

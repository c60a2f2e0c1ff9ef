"""Generated Python source (one ``_lambdifygenerated`` function) turned into a Jacobian function.

No SymPy: the source is what :func:`sympy.lambdify` would compile, and runs on the ``math``
functions, so a process that reads it from the cache (:mod:`tiltquad._generated`) never imports
SymPy.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from ..state import MODEL_PARAM_NAMES

__all__ = ["load_jacobian_code", "model_jacobian_from"]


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


def model_jacobian_from(source: str, index, *, filename: str = "<tiltquad-jacobian>"):
    """``jac(x, u, params, wind=None) -> (A, B)`` from the generated source of the model's Jacobians
    (arguments ``(x, u, params, wind)``): exact ``∂f/∂x`` (12, 12) and ``∂f/∂u`` (12, 8) of
    :func:`tiltquad.model.dynamics` at one point (``x`` (12,), ``u`` (8,), ``params`` a
    :class:`~tiltquad.params.VehicleParams`, ``wind`` (3,) m/s or None), float64."""
    core = load_jacobian_code(source, index, 12, 8, filename=filename)
    get_params = operator.attrgetter(*MODEL_PARAM_NAMES)
    still_air = (0.0, 0.0, 0.0)

    def jac(x, u, params, wind=None) -> tuple[np.ndarray, np.ndarray]:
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
        return core(x.tolist(), u.tolist(), get_params(params), w)

    return jac

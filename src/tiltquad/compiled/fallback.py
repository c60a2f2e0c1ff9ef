"""The numpy fallback of the compiled kernels: the same SymPy right-hand side through lambdify.

Used where no C compiler works (``backend == "numpy"``): :func:`numpy_rhs` evaluates
:func:`tiltquad.symbolic.rhs` on rows (state ``(12, N)``, inputs ``(8, N)``, parameters
``(12, N)``, wind ``(3, N)``, float64), :func:`numpy_rk4` takes classical RK4 steps with the
inputs held, in the same arithmetic order as the generated C (equal to rounding).
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["numpy_rhs", "numpy_rk4"]


@functools.lru_cache(maxsize=None)
def numpy_rhs():
    """The same SymPy right-hand side through :func:`sympy.lambdify` (numpy, cse), on rows:
    ``f(x_rows (12, N), u_rows (8, N), p_rows (12, N), w_rows (3, N)) -> (12, N)``."""
    import sympy as sp

    from .. import symbolic

    S = symbolic.symbols()
    f = sp.lambdify((S.state, S.inputs, S.params, S.wind), list(symbolic.rhs()), modules="numpy", cse=True)

    def rhs(x, u, p, w):
        out = np.empty_like(x)
        for k, row in enumerate(f(x, u, p, w)):
            out[k] = row
        return out

    return rhs


def numpy_rk4(x, u, p, w, dt, steps):
    f = numpy_rhs()
    h2, h6 = 0.5 * dt, dt / 6.0
    for _ in range(steps):
        k1 = f(x, u, p, w)
        k2 = f(x + h2 * k1, u, p, w)
        k3 = f(x + h2 * k2, u, p, w)
        k4 = f(x + dt * k3, u, p, w)
        x = x + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x

"""Time integrators of the simulator's augmented ODE ``y' = f(t, y)``.

``rk4`` (default)
    Classical fixed-step fourth-order Runge–Kutta, one step per sample ``dt``, specified exactly
    (so a compiled twin can reproduce it to rounding) by :func:`rk4_step`. The input is held
    constant over each step (it only changes at controller updates, which fall on step
    boundaries), so within each hold interval the right-hand side is smooth (ideal actuators)
    and the method converges at fourth order.

``rk45``, ``dop853`` (``adaptive`` = ``dop853``)
    :func:`scipy.integrate.solve_ivp` with error control (``rtol``, ``atol``), restarted at each
    controller update (the input jumps there) and asked for the state at every sample ``dt``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .._choice import Choice

__all__ = ["Integrator", "rk4_step", "solve_interval"]


class Integrator(Choice):
    """Time integrator of :func:`~tiltquad.sim.simulate`. ``"adaptive"`` means ``dop853``."""

    __label__ = "integrator"
    __aliases__ = {"adaptive": "dop853"}

    RK4 = "rk4"
    RK45 = "rk45"
    DOP853 = "dop853"

    @property
    def adaptive(self) -> bool:
        """True for the error-controlled scipy solvers."""
        return self is not Integrator.RK4


def rk4_step(f: Callable[[float, Sequence[float]], Sequence[float]], t: float, y: Sequence[float], h: float) -> list[float]:
    """One classical RK4 step, on lists of floats, in this exact order of operations::

        k1 = f(t, y)
        k2 = f(t + 0.5*h, y + (0.5*h)*k1)
        k3 = f(t + 0.5*h, y + (0.5*h)*k2)
        k4 = f(t + h,     y + h*k3)
        y+ = y + (h/6) * (((k1 + 2*k2) + 2*k3) + k4)

    (elementwise; ``0.5*h``, ``h/6`` and ``t + 0.5*h``, ``t + h`` are each rounded once).
    """
    hh = 0.5 * h
    th = t + hh
    k1 = f(t, y)
    k2 = f(th, [yi + hh * ki for yi, ki in zip(y, k1)])
    k3 = f(th, [yi + hh * ki for yi, ki in zip(y, k2)])
    k4 = f(t + h, [yi + h * ki for yi, ki in zip(y, k3)])
    h6 = h / 6.0
    return [yi + h6 * (((a + 2.0 * b) + 2.0 * c) + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4)]


def solve_interval(f: Callable[[float, Sequence[float]], Sequence[float]], t_eval: np.ndarray, y0: Sequence[float],
                   method: Integrator, rtol: float, atol: float) -> tuple[np.ndarray, bool, str]:
    """Integrate from ``t_eval[0]`` to ``t_eval[-1]`` with an adaptive scipy solver.

    Returns
    -------
    ys : ndarray (len(t_eval), n)
        The states at ``t_eval`` that were reached (fewer rows if the solver failed).
    ok : bool
    message : str
        The solver's message.
    """
    from scipy.integrate import solve_ivp  # lazily: scipy.integrate costs ~0.3 s to import

    sol = solve_ivp(lambda t, y: f(t, y.tolist()), (float(t_eval[0]), float(t_eval[-1])), np.asarray(y0, dtype=np.float64),
                    method="RK45" if method is Integrator.RK45 else "DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
    return sol.y.T, sol.status == 0, str(sol.message)

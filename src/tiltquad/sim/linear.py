"""Linear vs nonlinear closed loop: does the design model predict the real flight?

For a small perturbation ``δx0`` of an LQR design's operating point, the closed-loop response
of the design's linear model and of the nonlinear model (ideal actuators, same controller,
same zero-order hold) must agree; their difference shrinks quadratically with ``|δx0|``.

The linear response is exact for the sampled loop: between controller updates the plant
``δẋ = A δx + B δu`` is integrated over one period with the matrix exponential of the augmented
system, and each update applies the same law as :class:`~tiltquad.control.lqr.LQRController`
(``δu = -K [δx; z]``, ``z⁺ = z + dt_c δx_I``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..control.base import Setpoint
from ..control.lqr import LQRController
from ..errors import InputError
from ..params import VehicleParams
from ..state import STATE_NAMES
from .simulate import simulate

__all__ = ["LinearComparison", "linear_vs_nonlinear", "plot_linear_vs_nonlinear"]


@dataclass(frozen=True, kw_only=True)
class LinearComparison:
    """Responses sampled at the controller period: ``t`` (N,), ``x_linear`` and ``x_nonlinear``
    (N, n) deviations from the operating point in the design's state order ``state_names``."""

    t: np.ndarray
    state_names: tuple[str, ...]
    x_linear: np.ndarray
    x_nonlinear: np.ndarray

    @property
    def max_error(self) -> float:
        """Largest ``|x_nonlinear - x_linear|`` over time and states (mixed SI units)."""
        return float(np.max(np.abs(self.x_nonlinear - self.x_linear)))

    def columns(self) -> dict[str, np.ndarray]:
        """``t`` and ``<state>_linear`` / ``<state>_nonlinear`` columns (for CSV and the report)."""
        out = {"t": self.t}
        for i, n in enumerate(self.state_names):
            out[f"{n}_linear"] = self.x_linear[:, i]
            out[f"{n}_nonlinear"] = self.x_nonlinear[:, i]
        return out


def linear_vs_nonlinear(params: VehicleParams, controller: LQRController, dx0, *, t_final: float = 3.0,
                        dt: float = 1e-3, controller_dt: float | None = None) -> LinearComparison:
    """Fly ``controller`` from ``x0 + δx0`` on both models.

    Parameters
    ----------
    params : VehicleParams
    controller : LQRController
        Its design's operating point ``(x0, u0)`` is the reference (held constant).
    dx0 : (n,) array
        Initial deviation in the design's state order (seed or full; no integrator entries).
    t_final, dt : float, s
        Duration and nonlinear RK4 step.
    controller_dt : float, s, optional
        Controller period (default: the design's ``dt``, or ``10 dt`` for a continuous design).
    """
    d = controller.design
    names = d.linear_model.state_names
    dx0 = np.asarray(dx0, dtype=np.float64)
    if dx0.shape != (len(names),):
        raise InputError(f"dx0 must have {len(names)} entries ({', '.join(names)}), got shape {dx0.shape}")
    dt_c = d.dt if d.dt is not None else (controller_dt if controller_dt is not None else 10 * dt)
    idx = [STATE_NAMES.index(n) for n in names]
    x_op = np.zeros(12)
    x_op[idx] = d.x0
    ref = Setpoint(x=x_op, u=d.u0)
    x_start = x_op.copy()
    x_start[idx] += dx0
    traj = simulate(params, controller, x0=x_start, t_final=t_final, dt=dt, reference=ref,
                    actuators="ideal", controller_dt=dt_c)
    M = int(round(dt_c / dt))
    samples = traj.x[::M][:, idx] - d.x0
    t = traj.t[::M]

    A, B = d.linear_model.A, d.linear_model.B
    n, m = B.shape
    n_i = len(d.integral)
    I_idx = [names.index(s) for s in d.integral]
    # one period of the linear plant under a held input: [δx; δu] -> expm
    Phi = sla.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * dt_c)
    Ad, Bd = Phi[:n, :n], Phi[:n, n:]
    x, z = dx0.copy(), np.zeros(n_i)
    lin = [x.copy()]
    for _ in range(len(t) - 1):
        du = -d.K @ np.concatenate([x, z])
        z = z + dt_c * x[I_idx] if n_i else z
        x = Ad @ x + Bd @ du
        lin.append(x.copy())
    return LinearComparison(t=t, state_names=tuple(names), x_linear=np.array(lin), x_nonlinear=samples)


def plot_linear_vs_nonlinear(cmp: LinearComparison, *, states=("phi", "theta", "xE", "yE", "zE"), ax=None):
    """Plot the two responses of the chosen states on ``ax`` (a new figure if None); returns ax."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(8, 4))
    for k, s in enumerate(st for st in states if st in cmp.state_names):
        i = cmp.state_names.index(s)
        line, = ax.plot(cmp.t, cmp.x_nonlinear[:, i], label=f"{s} nonlinear")
        ax.plot(cmp.t, cmp.x_linear[:, i], "--", color=line.get_color(), label=f"{s} linear")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("deviation from the operating point [SI]")
    ax.legend(ncol=2, fontsize="small")
    ax.grid(True, alpha=0.3)
    return ax

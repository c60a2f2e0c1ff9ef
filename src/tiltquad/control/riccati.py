"""The regulator's numerics: zero-order-hold discretization and the stabilizing Riccati solution."""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["zoh", "solve"]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization: ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``."""
    import scipy.linalg as sla  # deferred: keeps `import tiltquad` light

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = sla.expm(M * dt)
    return E[:n, :n], E[:n, n:]


#: A spread of R's eigenvalues beyond which a failed solve is blamed on R first.
_R_SPREAD = 1e14


def solve(A, B, Q, R, discrete: bool, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, S, poles)`` of the regulator ``u = -K x``, or InputError if there is no stabilizing solution.

    ``A`` (n, n), ``B`` (n, m), ``Q`` (n, n), ``R`` (m, m); continuous (``A - B K`` Hurwitz) or
    ``discrete`` (``A - B K`` Schur). ``K`` (m, n), ``S`` (n, n) the symmetrized Riccati solution,
    ``poles`` (n,) sorted slowest first. ``what`` names the system in the message.
    """
    import scipy.linalg as sla  # deferred: keeps `import tiltquad` light

    hint = (f"no stabilizing Riccati solution for {what}: (A, B) must be stabilizable and (Q, A) "
            "have no unobservable mode on the stability boundary")
    r = np.linalg.eigvalsh(0.5 * (R + R.T)) if np.size(R) else np.ones(1)
    if r[0] > 0.0 and r[-1] > _R_SPREAD * r[0]:  # a likelier cause, said first
        hint = (f"no stabilizing Riccati solution for {what}: R's eigenvalues span {r[-1] / r[0]:.3g}x "
                f"({r[0]:.3g} to {r[-1]:.3g}; maximum deviations that far apart), or (A, B) is not stabilizable")
    try:
        with np.errstate(all="ignore"):
            if discrete:
                S = sla.solve_discrete_are(A, B, Q, R)
                K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
            else:
                S = sla.solve_continuous_are(A, B, Q, R)
                K = np.linalg.solve(R, B.T @ S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InputError(f"{hint} ({exc})") from None
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(K))):
        raise InputError(hint)
    S = 0.5 * (S + S.T)
    poles = np.linalg.eigvals(A - B @ K)
    if discrete:
        stable = bool(np.all(np.abs(poles) < 1.0))
        poles = poles[np.lexsort((-poles.imag, -np.abs(poles)))]
    else:
        stable = bool(np.all(poles.real < 0.0))
        poles = poles[np.lexsort((-poles.imag, -poles.real))]
    if not stable:
        worst = poles[0]
        raise InputError(f"{hint} (closed-loop pole {worst.real:.4g}{worst.imag:+.4g}j is not stable)")
    return K, S, poles

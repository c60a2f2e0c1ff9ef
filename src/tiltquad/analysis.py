"""Structural analysis of a :class:`~tiltquad.linearize.LinearModel`: eigenvalues, controllability
per input group, observability for chosen outputs.

Numerical rank: a matrix ``M`` has rank ``#{σ_i > tol}`` with ``tol = max(M.shape) · ε · σ_max``
(ε the float64 machine epsilon), numpy's default, stated in every result. Two tests are given:

* the rank of the reachable space, the span of ``[B, AB, …, A^{n-1}B]``, built as an orthonormal
  Krylov basis (:func:`_reach`; its tolerance ``n ε ‖A‖₂``), and the condition number ``σ_1/σ_n``
  of that Kalman matrix (infinite when rank-deficient; it depends on the units of the states,
  here SI);
* the PBH test per distinct eigenvalue λ: the mode is uncontrollable iff
  ``rank [λI - A, B] < n``; here the tolerance is ``√ε · max(1, σ_max)``, because a defective
  eigenvalue (a Jordan chain, e.g. the double integrators at hover) is computed only to about
  ``√ε``, and so is the smallest singular value at it.

The uncontrollable *states* are named from the orthogonal complement of the controllable subspace:
each state's weight is the squared norm of its unit vector projected onto that complement (1 for a
state entirely out of reach, 0 for one fully reachable). Observability is the dual (``Aᵀ, Cᵀ``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ._display import num, summary_html, summary_repr
from .errors import InputError, shown
from .linearize import LinearModel

__all__ = ["INPUT_GROUPS", "Controllability", "Observability", "Analysis", "analyze"]

#: Input groups analysed by default: all 8 inputs, the rotor speeds only, the tilts only.
INPUT_GROUPS: dict[str, tuple[str, ...]] = {
    "all": ("Omega1", "Omega2", "Omega3", "Omega4", "alpha1", "alpha2", "alpha3", "alpha4"),
    "speeds": ("Omega1", "Omega2", "Omega3", "Omega4"),
    "tilts": ("alpha1", "alpha2", "alpha3", "alpha4"),
}

_WEIGHT_NAMED = 1e-2  # a state is named as (un)reachable when its weight exceeds this


@dataclass(frozen=True, kw_only=True)
class Controllability:
    """Controllability of ``(A, B[:, inputs])``.

    ``rank`` of the reachable space, the span of the Kalman matrix (of ``n``), at tolerance
    ``tolerance`` (:func:`_reach`); ``condition_number``
    ``σ_1/σ_n`` of it; ``uncontrollable_modes``: eigenvalues failing the PBH test;
    ``uncontrollable_states``: ``{state: weight}`` for weights > 0.01 (see module docstring).
    """

    group: str
    inputs: tuple[str, ...]
    n: int
    rank: int
    tolerance: float
    condition_number: float
    uncontrollable_modes: tuple[complex, ...]
    uncontrollable_states: dict[str, float]

    @property
    def controllable(self) -> bool:
        return self.rank == self.n

    def to_dict(self) -> dict:
        return {"group": self.group, "inputs": list(self.inputs), "n": self.n, "rank": self.rank,
                "controllable": self.controllable, "tolerance": self.tolerance,
                "condition_number": _json_float(self.condition_number),
                "uncontrollable_modes": [_complex(z) for z in self.uncontrollable_modes],
                "uncontrollable_states": self.uncontrollable_states}


@dataclass(frozen=True, kw_only=True)
class Observability:
    """Observability of ``(A, C_outputs)``; fields as in :class:`Controllability`."""

    outputs: tuple[str, ...]
    n: int
    rank: int
    tolerance: float
    condition_number: float
    unobservable_modes: tuple[complex, ...]
    unobservable_states: dict[str, float]

    @property
    def observable(self) -> bool:
        return self.rank == self.n

    def to_dict(self) -> dict:
        return {"outputs": list(self.outputs), "n": self.n, "rank": self.rank,
                "observable": self.observable, "tolerance": self.tolerance,
                "condition_number": _json_float(self.condition_number),
                "unobservable_modes": [_complex(z) for z in self.unobservable_modes],
                "unobservable_states": self.unobservable_states}


@dataclass(frozen=True, kw_only=True)
class Analysis:
    """Eigenvalues of ``A``, controllability per input group, observability of the outputs."""

    state_names: tuple[str, ...]
    eigenvalues: np.ndarray
    controllability: dict[str, Controllability]
    observability: Observability

    def _summary(self) -> list[tuple[str, str]]:
        eig = np.asarray(self.eigenvalues)
        ctrb = ", ".join(f"{k} {c.rank}/{c.n}" for k, c in self.controllability.items())
        return [("states", str(len(self.state_names))),
                ("max Re(eig)", f"{num(eig.real.max()) if eig.size else '-'} 1/s"),
                ("controllability rank", ctrb),
                ("observability rank", f"{self.observability.rank}/{self.observability.n}")]

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def to_dict(self) -> dict:
        return {"state_names": list(self.state_names),
                "eigenvalues": [_complex(z) for z in self.eigenvalues],
                "controllability": {k: v.to_dict() for k, v in self.controllability.items()},
                "observability": self.observability.to_dict()}


def analyze(lin: LinearModel, *, groups: dict[str, tuple[str, ...]] | None = None,
            outputs: tuple[str, ...] | None = None) -> Analysis:
    """Analyse a linear model.

    Parameters
    ----------
    lin : LinearModel
    groups : dict of name -> input names, optional
        Input groups to test (default :data:`INPUT_GROUPS`, by the model's own input names: the
        commands of a ``fidelity="full"`` model).
    outputs : tuple of state names (or one name), optional
        Measured states for the observability test (default: position and attitude, i.e.
        ``xE yE zE φ θ`` and ``ψ`` when the model has it).
    """
    if not isinstance(lin, LinearModel):
        raise InputError(f"lin = {shown(lin)}: must be a LinearModel (tiltquad.linearize)")
    groups = _default_groups(lin) if groups is None else groups
    if not isinstance(groups, Mapping):
        raise InputError(f"groups = {shown(groups)}: must be a dict of group name -> input names")
    groups = {str(g): _names(v, f"groups[{g!r}]") for g, v in groups.items()}
    names = lin.state_names
    if outputs is None:
        outputs = tuple(n for n in ("phi", "theta", "psi", "xE", "yE", "zE") if n in names)
    outputs = _names(outputs, "outputs")
    for o in outputs:
        if o not in names:
            raise InputError(f"output {o!r} is not a state of this model ({', '.join(names)})")
    eig = np.linalg.eigvals(lin.A)
    ctrb = {}
    for group, inputs in groups.items():
        unknown = [i for i in inputs if i not in lin.input_names]
        if unknown:
            raise InputError(f"input group {group!r}: unknown input {unknown[0]!r}")
        B = lin.B[:, [lin.input_names.index(i) for i in inputs]]
        rank, tol, cond, weights = _reach(lin.A, B)
        ctrb[group] = Controllability(
            group=group, inputs=tuple(inputs), n=len(names), rank=rank, tolerance=tol,
            condition_number=cond, uncontrollable_modes=_pbh(lin.A, B, eig),
            uncontrollable_states=_named(names, weights))
    C = np.eye(len(names))[[names.index(o) for o in outputs]]
    rank, tol, cond, weights = _reach(lin.A.T, C.T)
    obs = Observability(outputs=tuple(outputs), n=len(names), rank=rank, tolerance=tol, condition_number=cond,
                        unobservable_modes=_pbh(lin.A.T, C.T, eig), unobservable_states=_named(names, weights))
    return Analysis(state_names=names, eigenvalues=eig, controllability=ctrb, observability=obs)


def _names(value, what: str) -> tuple[str, ...]:
    """One name or a sequence of names, as a tuple of str; a one-line InputError otherwise."""
    if isinstance(value, str):
        return (value,)
    if isinstance(value, Iterable) and not isinstance(value, (bytes, Mapping)):
        value = tuple(value)
        if all(isinstance(v, str) for v in value):
            return value
    raise InputError(f"{what} = {shown(value)}: must be a name or a sequence of names")


def _default_groups(lin: LinearModel) -> dict[str, tuple[str, ...]]:
    """:data:`INPUT_GROUPS` by name, in the model's own input names (a ``fidelity="full"``
    model's are the commands ``Omega1_cmd ...``); a model with other inputs: one group of all."""
    for suffix in ("", "_cmd"):
        if sorted(lin.input_names) == sorted(n + suffix for n in INPUT_GROUPS["all"]):
            return {g: tuple(n + suffix for n in v) for g, v in INPUT_GROUPS.items()}
    return {"all": tuple(lin.input_names)}


def _reach(A: np.ndarray, B: np.ndarray) -> tuple[int, float, float, np.ndarray]:
    """Rank of the reachable space, its tolerance, the Kalman matrix's condition number, and the
    per-state weight outside the reachable space.

    The reachable space is built as an orthonormal Krylov basis (the controllability staircase):
    ``Q_0`` spans ``B``, each ``Q_{k+1}`` spans ``A Q_k`` with the directions already found taken
    out (twice, for orthogonality), a new direction kept where its singular value exceeds
    ``tol = n ε ‖A‖₂`` (ε the float64 epsilon; ``n ε ‖B‖₂`` for ``B``). The rank of
    ``[B, AB, …]`` itself is not used: its blocks grow like ‖A‖^k, and on the 22-state
    ``fidelity="full"`` model the high powers drowned the rest (rank 12 of 22 where the PBH test
    finds every mode reachable); scaling each block to unit norm instead turned round-off into
    rank (a block that is zero but for 1e-16). ``condition_number``: ``σ_1/σ_n`` of the unscaled
    ``[B, AB, …, A^{n-1} B]`` when the rank is full, else infinite.
    """
    n = A.shape[0]
    eps = np.finfo(float).eps
    tol_a = n * eps * max(float(np.linalg.norm(A, 2)) if A.size else 0.0, np.finfo(float).tiny)
    basis = _orth(B, n * eps * max(float(np.linalg.norm(B, 2)) if B.size else 0.0, np.finfo(float).tiny))
    last = basis
    while last.shape[1] and basis.shape[1] < n:
        W = A @ last
        for _ in range(2):
            W = W - basis @ (basis.T @ W)
        last = _orth(W, tol_a)
        basis = np.hstack([basis, last])
    rank = basis.shape[1]
    cond = float("inf")
    if rank == n:
        blocks = [B]
        for _ in range(n - 1):
            blocks.append(A @ blocks[-1])
        s = np.linalg.svd(np.hstack(blocks), compute_uv=False)
        cond = float(s[0] / s[n - 1]) if s[n - 1] > 0.0 else float("inf")
    return rank, float(tol_a), cond, np.clip(1.0 - np.sum(basis ** 2, axis=1), 0.0, 1.0)


def _orth(W: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal columns spanning ``W``'s directions of singular value above ``tol``."""
    if W.shape[1] == 0:
        return W
    U, s, _ = np.linalg.svd(W, full_matrices=False)
    return U[:, s > tol]


def _pbh(A: np.ndarray, B: np.ndarray, eig: np.ndarray) -> tuple[complex, ...]:
    """Distinct eigenvalues λ of A with rank [λI - A, B] < n."""
    n = A.shape[0]
    failing: list[complex] = []
    for lam in _distinct(eig):
        M = np.hstack([lam * np.eye(n) - A, B])
        s = np.linalg.svd(M, compute_uv=False)
        tol = np.sqrt(np.finfo(float).eps) * max(s[0], 1.0)
        if np.sum(s > tol) < n:
            failing.append(complex(lam))
    return tuple(failing)


def _distinct(eig: np.ndarray, rtol: float = 1e-6) -> list[complex]:
    out: list[complex] = []
    for z in sorted(eig, key=lambda z: (z.real, z.imag)):
        if not any(abs(z - w) <= rtol * max(1.0, abs(w)) for w in out):
            out.append(complex(z))
    return out


def _named(names, weights) -> dict[str, float]:
    return {n: round(float(w), 6) for n, w in zip(names, weights) if w > _WEIGHT_NAMED}


def _complex(z) -> list[float] | float:
    z = complex(z)
    return z.real if z.imag == 0 else [z.real, z.imag]


def _json_float(v: float):
    return v if np.isfinite(v) else None

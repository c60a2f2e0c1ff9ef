"""Exact linearization at an operating point: :func:`linearize` and :class:`LinearModel`.

Why symbolic Jacobians: the model is small and smooth, so SymPy differentiates the vector
derivation of :mod:`tiltquad.symbolic` once, common subexpressions are eliminated, and the
result is compiled to plain Python arithmetic on floats (a few thousand operations). That is exact
to rounding — no step size, unlike python-control's finite-difference ``linearize`` — needs no
extra dependency (automatic differentiation would add JAX or similar), and the same expressions
print as the symbolic hover model. The generated code is cached on disk
(:mod:`tiltquad._generated`), so only the first process on a machine pays for the derivation
(about 1.5 s); later processes load it without SymPy in milliseconds (see ``bench/``).

The linear model is ``δẋ = A δx + B δu``, ``y = C δx + D δu`` about ``(x0, u0)``, with ``C = I``
(every state is an output) and ``D = 0``. States, inputs and outputs are named (SI units).

``fidelity="full"`` linearizes the ``"full"`` model (:mod:`tiltquad.fidelity`) together with the
realistic actuators that give it its input rates (:mod:`tiltquad.actuators`, second-order tilt
servo): the state is ``z = [x, Ω, α, α̇]`` (12 + 4 + 4 + 4 = 24; the actual rotor speeds, tilts
and tilt rates, :data:`ACTUATOR_STATE_NAMES`) and the input the commands ``c``
(:data:`COMMAND_NAMES`). With ``f(x, u, u_rate, α̈)`` the full right-hand side, the motor
``Ω̇ = (c_Ω - Ω) / τ`` and the servo ``α̈ = ω_n² (c_α - α) - 2 ζ ω_n α̇``, the chain rule gives,
from the exact Jacobians of the symbolic twin (:func:`tiltquad.symbolic.full_jacobian_code`)::

    ∂ẋ/∂x = f_x        ∂ẋ/∂Ω = f_Ω - f_Ω̇ / τ     ∂ẋ/∂α = f_α - ω_n² f_α̈
    ∂ẋ/∂α̇ = f_α̇ - 2 ζ ω_n f_α̈       ∂ẋ/∂c_Ω = f_Ω̇ / τ      ∂ẋ/∂c_α = ω_n² f_α̈

At a trim point the command equals the actual input, so the servo's rate limit is inactive
(slope 1). The motor's time constant switches with the sign of the change (``tau_up`` speeding
up, ``tau_down`` slowing down) and has no derivative there: as in
:mod:`tiltquad.robustness.margins`, the linear model takes the **mean** ``τ = (tau_up +
tau_down) / 2``; pass actuators with ``tau_up = tau_down`` for another value.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._generated import model_jacobian
from ._io import atomic_write_bytes, atomic_write_text, loads_json
from ._check import instance, integer, real_array
from ._choice import Choice
from ._display import num, summary_html, summary_repr
from .errors import InputError, LinearizationError, shown
from .fidelity import Fidelity
from .params import VehicleParams
from .state import INPUT_NAMES, MODEL_PARAM_NAMES, REDUCED_INDEX, REDUCED_STATE_NAMES, STATE_NAMES, warn_deprecated
from .trim import OperatingPoint

__all__ = ["Layout", "LinearModel", "linearize", "to_nlsys", "ACTUATOR_STATE_NAMES", "COMMAND_NAMES"]

#: The actuator states of a ``fidelity="full"`` linear model, after the 12 (or 10) body states:
#: actual rotor speeds (rad/s), tilts (rad) and tilt rates (rad/s).
ACTUATOR_STATE_NAMES: tuple[str, ...] = (INPUT_NAMES + tuple(f"alpha_dot{i}" for i in range(1, 5)))
#: The inputs of a ``fidelity="full"`` linear model: the actuator commands (rad/s, rad).
COMMAND_NAMES: tuple[str, ...] = tuple(f"{n}_cmd" for n in INPUT_NAMES)

# |entry| (relative to the largest entry of A) above which a dropped (r, ψ) column counts as
# coupling into the reduced states.
_COUPLING_TOL = 1e-12
#: The state names of a reduced model: quasi-static, and fidelity "full" (with the actuator states).
_REDUCED_LAYOUTS = (REDUCED_STATE_NAMES, REDUCED_STATE_NAMES + ACTUATOR_STATE_NAMES)
_NAME_FIELDS = ("state_names", "input_names", "output_names")
_ARRAY_FIELDS = ("A", "B", "C", "D", "x0", "u0")
_REDUCED = np.array(REDUCED_INDEX)
_REDUCED_IX = np.ix_(_REDUCED, _REDUCED)


def _constant(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


# C = I and D = 0 of every linearized model (12 or 10 states): shared and read-only.
_C12, _D12 = _constant(np.eye(12)), _constant(np.zeros((12, 8)))
_C10, _D10 = _constant(np.eye(10)), _constant(np.zeros((10, 8)))


class Layout(Choice):
    """State layout of a linear model."""

    __label__ = "state layout"
    __aliases__ = {"seed": "reduced"}  # deprecated name of REDUCED (DESIGN §4)

    REDUCED = "reduced"  #: the 10 states of eq. 19, ``p q φ θ u v w xE yE zE`` (no ``r``, ``ψ``)
    FULL = "full"  #: all 12 states, ``p q r φ θ ψ u v w xE yE zE``

    @classmethod
    def _missing_(cls, value: object):
        if isinstance(value, str) and value in cls.__aliases__:
            warn_deprecated(f"states={value!r} is deprecated; use states='reduced' (the same 10 states of eq. 19)")
            return cls(cls.__aliases__[value])
        raise InputError(f"unknown state layout {shown(value)}; choices: 'reduced', 'full'")  # aliases unlisted


@dataclass(frozen=True, kw_only=True)
class LinearModel:
    """A named continuous-time linear state-space model ``δẋ = A δx + B δu``, ``y = C δx + D δu``.

    Attributes
    ----------
    A : (n, n) array, B : (n, 8) array, C : (p, n) array, D : (p, 8) array
        SI units: derivatives of the state rates with respect to states and inputs.
    state_names, input_names, output_names : tuple of str
    x0 : (n,) array, u0 : (8,) array
        The operating point in this model's layout (``x0`` in the reduced or full order).
    states : Layout
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    states: Layout = Layout.FULL
    metadata: dict = field(default_factory=dict, compare=False)

    def _summary(self) -> list[tuple[str, str]]:
        eig = np.linalg.eigvals(self.A) if self.A.size else np.zeros(0)
        names = self.state_names
        if names[-len(ACTUATOR_STATE_NAMES):] == ACTUATOR_STATE_NAMES:  # fidelity "full": body + actuators
            names = names[:-len(ACTUATOR_STATE_NAMES)] + ("+ Omega1..4 alpha1..4 alpha_dot1..4",)
        out = [("states", f"{self.states.value} ({len(self.state_names)}: {' '.join(names)})"),
               ("inputs", str(len(self.input_names))), ("outputs", str(len(self.output_names))),
               ("max Re(eig A)", f"{num(eig.real.max()) if eig.size else '-'} 1/s")]
        if "residual" in self.metadata:
            out.append(("trim residual", num(self.metadata["residual"], 3)))
        if "fidelity" in self.metadata:
            out.append(("fidelity", str(self.metadata["fidelity"])))
        return out

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def __post_init__(self) -> None:
        for name in ("state_names", "input_names", "output_names"):
            names = getattr(self, name)
            if isinstance(names, (str, bytes)) or not isinstance(names, Iterable):
                raise InputError(f"LinearModel.{name} = {shown(names)}: must be a sequence of strings")
            names = tuple(names)
            if not all(isinstance(v, str) for v in names):
                raise InputError(f"LinearModel.{name} = {shown(names)}: must be a sequence of strings")
            twice = next((v for k, v in enumerate(names) if v in names[:k]), None)
            if twice is not None:
                raise InputError(f"LinearModel.{name}: {shown(twice)} appears twice")
            object.__setattr__(self, name, names)
        n, m, p = len(self.state_names), len(self.input_names), len(self.output_names)
        for name, shape in (("A", (n, n)), ("B", (n, m)), ("C", (p, n)), ("D", (p, m)), ("x0", (n,)), ("u0", (m,))):
            a = np.array(real_array(getattr(self, name), f"LinearModel.{name}", finite=False))  # a private copy
            if a.shape != shape:
                raise InputError(f"LinearModel.{name} has shape {a.shape}, expected {shape}")
            if not np.isfinite(a).all():
                raise InputError(f"LinearModel.{name} has non-finite entries")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        try:
            object.__setattr__(self, "states", Layout(self.states))
        except (ValueError, TypeError):
            raise InputError(f"LinearModel.states = {shown(self.states)}: expected one of 'reduced', 'full'") from None
        if self.states is Layout.REDUCED and self.state_names not in _REDUCED_LAYOUTS:
            raise InputError(f"LinearModel.states = 'reduced' needs the states {' '.join(REDUCED_STATE_NAMES)} "
                             f"(then, for fidelity 'full', the actuator states), got {shown(self.state_names)}")
        if not isinstance(self.metadata, dict):
            raise InputError(f"LinearModel.metadata = {shown(self.metadata)}: must be a dict")

    @classmethod
    def _trusted(cls, *, A, B, **fields) -> "LinearModel":
        """Construction for :func:`linearize`'s own arrays: shapes hold by construction, ``A`` and
        ``B`` are fresh and frozen in place, every other array is already read-only; only
        finiteness is checked (the validated path costs ~20 µs, twice the Jacobian)."""
        if not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise LinearizationError("the Jacobians are not finite at this operating point")
        A.flags.writeable = False
        B.flags.writeable = False
        self = object.__new__(cls)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        for name, value in fields.items():
            object.__setattr__(self, name, value)
        return self

    def __eq__(self, other) -> bool:
        """The same layout, names and arrays, element by element (``metadata`` is not compared)."""
        if not isinstance(other, LinearModel):
            return NotImplemented
        return (self.states is other.states and all(getattr(self, n) == getattr(other, n) for n in _NAME_FIELDS)
                and all(np.array_equal(getattr(self, a), getattr(other, a)) for a in _ARRAY_FIELDS))

    def __hash__(self) -> int:  # the arrays are read-only; equal models have equal names
        return hash((self.states, *(getattr(self, n) for n in _NAME_FIELDS)))

    # ------------------------------------------------------------------ exports
    def to_statespace(self, name: str | None = None):
        """A python-control ``StateSpace`` with the state, input and output names.

        Parameters
        ----------
        name : str, optional
            The system's name (python-control picks ``sys[k]`` when omitted).

        Notes
        -----
        The model is in deviations from its operating point (``x0``, ``u0``), as returned by
        :func:`linearize`.
        """
        import control

        if name is not None and not isinstance(name, str):
            raise InputError(f"LinearModel.to_statespace: name must be a string, got {shown(name)}")
        return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names), name=name)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (row-major nested lists, SI units)."""
        return {
            "states": self.states.value,
            "state_names": list(self.state_names), "input_names": list(self.input_names),
            "output_names": list(self.output_names),
            "x0": self.x0.tolist(), "u0": self.u0.tolist(),
            "A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
            "metadata": self.metadata,
        }

    def to_json(self) -> str:
        """JSON text; :meth:`from_json` reads it back to an equal model (floats round-trip).
        Raises :class:`InputError` when ``metadata`` holds what JSON cannot (NaN, objects)."""
        try:
            return json.dumps(self.to_dict(), indent=2, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise InputError(f"LinearModel.metadata cannot be written as JSON ({shown(str(exc), 100)})") from None

    @classmethod
    def from_json(cls, text: str) -> "LinearModel":
        """The model that :meth:`to_json` wrote; malformed text raises :class:`InputError` in one line."""
        try:
            d = loads_json(text)
        except (ValueError, RecursionError) as exc:
            raise InputError(f"linear model JSON: not valid JSON ({shown(str(exc), 120)})") from None
        if not isinstance(d, dict):
            raise InputError(f"linear model JSON: must be an object, got {type(d).__name__}")
        keys = ("A", "B", "C", "D", "state_names", "input_names", "output_names", "x0", "u0", "states")
        missing = [k for k in keys if k not in d]
        if missing:
            raise InputError(f"linear model JSON: missing key {missing[0]!r}")
        for k in _NAME_FIELDS:
            if not isinstance(d[k], list):
                raise InputError(f"linear model JSON: {k!r} = {shown(d[k])}: must be a list of strings")
        return cls(A=d["A"], B=d["B"], C=d["C"], D=d["D"], state_names=d["state_names"],
                   input_names=d["input_names"], output_names=d["output_names"],
                   x0=d["x0"], u0=d["u0"], states=d["states"], metadata=d.get("metadata", {}))

    def save_mat(self, path: str | os.PathLike) -> Path:
        """Write A, B, C, D, x0, u0, the names and ``metadata`` (as the JSON text ``metadata_json``:
        residual, status, a full model's actuator parameters) to a MATLAB ``.mat`` file (v5),
        atomically."""
        import io
        import json

        import scipy.io

        buf = io.BytesIO()
        scipy.io.savemat(buf, {
            "A": self.A, "B": self.B, "C": self.C, "D": self.D,
            "x0": self.x0.reshape(-1, 1), "u0": self.u0.reshape(-1, 1),
            "state_names": np.array(self.state_names, dtype=object),
            "input_names": np.array(self.input_names, dtype=object),
            "output_names": np.array(self.output_names, dtype=object),
            "states": self.states.value,
            "metadata_json": json.dumps(dict(self.metadata), default=float),
        }, do_compression=False, oned_as="column")
        return atomic_write_bytes(path, buf.getvalue())

    def save_json(self, path: str | os.PathLike) -> Path:
        return atomic_write_text(path, self.to_json())

    def to_latex(self, digits: int = 4) -> str:
        """``A`` and ``B`` as LaTeX ``bmatrix`` environments with the state/input order stated,
        ``digits`` (1 to 17) significant digits."""
        digits = integer(digits, "digits", minimum=1, maximum=17)
        def bm(M):
            rows = [" & ".join("0" if v == 0 else f"{v:.{digits}g}" for v in r) for r in M]
            return "\\begin{bmatrix}\n" + " \\\\\n".join(rows) + "\n\\end{bmatrix}"
        xs = ", ".join(_latex_name(n) for n in self.state_names)
        us = ", ".join(_latex_name(n) for n in self.input_names)
        return (f"% x = [{xs}]^T, u = [{us}]^T\n"
                f"A = {bm(self.A)}\n\nB = {bm(self.B)}")


_LATEX = {"phi": r"\phi", "theta": r"\theta", "psi": r"\psi", "xE": "x_E", "yE": "y_E", "zE": "z_E"}


def _latex_name(name: str) -> str:
    if name.endswith("_cmd"):
        return _latex_name(name[:-4]) + "^{\\mathrm{cmd}}"
    if name.startswith("alpha_dot"):
        return "\\dot{\\alpha}_{" + name[-1] + "}"
    if name.startswith("Omega") or name.startswith("alpha"):
        return "\\" + name[:-1] + "_{" + name[-1] + "}"
    return _LATEX.get(name, name)


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` itself when already read-only (an OperatingPoint's arrays), else a read-only copy."""
    if not a.flags.writeable:
        return a
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def linearize(params: VehicleParams, op: OperatingPoint, *, states: Layout | str = Layout.REDUCED,
              fidelity: Fidelity | str = Fidelity.QUASI_STATIC, actuators=None) -> LinearModel:
    """Exact Jacobians of :func:`tiltquad.dynamics` at an operating point.

    Parameters
    ----------
    params : VehicleParams
    op : OperatingPoint
        From :func:`tiltquad.trim` (``x`` (12,), ``u`` (8,)).
    states : {"reduced", "full"}
        ``"reduced"``: the 10 states of eq. 19 (the full state without r and ψ) in that order,
        valid only where the dropped (r, ψ) subsystem does not feed the other ten states at
        ``op``; ``"full"``: all 12 states.
    fidelity : {"quasi-static", "full"}
        ``"quasi-static"`` (default): today's model, inputs ``Ω, α`` (8). ``"full"``: the full
        model with its actuators (module docstring): the 12 (or 10) body states, then the 12
        actuator states :data:`ACTUATOR_STATE_NAMES` (24 or 22 states), inputs the commands
        :data:`COMMAND_NAMES`; ``x0 = [op.x, op.u, 0]``, ``u0 = op.u``.
    actuators : Actuators, optional
        ``fidelity="full"`` only: realistic actuators with the second-order servo (default
        ``Actuators.realistic(params, servo="second-order")``); rotor lag the mean of
        ``tau_up`` and ``tau_down``, servo ``servo_omega_n``, ``servo_zeta``.

    Returns
    -------
    LinearModel
        ``C = I``, ``D = 0``; ``A`` and ``B`` exact to rounding. ``metadata["residual"]``: the
        trim residual on the model linearized (for ``"full"``, ``max |ż - ż_required|`` of the
        24-state model at ``x0, u0``; ``ż_required`` is zero but the position rates, ``v_I``).

    Raises
    ------
    InputError
        If ``params`` is not a :class:`VehicleParams` or ``op`` not an :class:`OperatingPoint`,
        for an unknown ``fidelity``, or for ``actuators`` that are not realistic with the
        second-order servo (or given with ``"quasi-static"``).
    LinearizationError
        For an unknown ``states``, or for ``states="reduced"`` when r or ψ feed the reduced states
        (the message lists the entries).
    """
    instance(params, VehicleParams, "params")
    if not isinstance(op, OperatingPoint):
        raise InputError(f"op must be an OperatingPoint (from tiltquad.trim or tiltquad.hover), "
                         f"got {type(op).__name__}")
    try:
        layout = states if isinstance(states, Layout) else Layout(states)
    except (ValueError, TypeError):  # an unhashable value is a TypeError
        raise LinearizationError(f"states={shown(states)}: expected one of 'reduced', 'full'") from None
    if Fidelity(fidelity) is Fidelity.FULL:
        return _linearize_full(params, op, layout, actuators)
    if actuators is not None:
        raise InputError("linearize: actuators are used by fidelity='full' only (the quasi-static model has none)")
    A, B = model_jacobian()(op.x, op.u, params)
    # the residual on the model linearized, at this point with these params (not op's own: a point
    # trimmed for another vehicle, or an edited one, is not an equilibrium here)
    from .model import dynamics

    required = np.zeros(12)
    required[9:12] = op.velocity
    residual = float(np.abs(dynamics(op.x, op.u, params) - required).max())
    meta = {"residual": residual, "status": str(getattr(op.status, "value", op.status))}
    if layout is Layout.FULL:
        return LinearModel._trusted(A=A, B=B, C=_C12, D=_D12, state_names=STATE_NAMES,
                                    input_names=INPUT_NAMES, output_names=STATE_NAMES, x0=_frozen(op.x),
                                    u0=_frozen(op.u), states=layout, metadata=meta)
    _check_reduced(A, STATE_NAMES, "the reduced 10-state model (eq. 19)")
    return LinearModel._trusted(A=A[_REDUCED_IX], B=B[_REDUCED], C=_C10, D=_D10,
                                state_names=REDUCED_STATE_NAMES, input_names=INPUT_NAMES,
                                output_names=REDUCED_STATE_NAMES, x0=_frozen(op.x[_REDUCED]), u0=_frozen(op.u), states=layout,
                                metadata=meta)


def _check_reduced(A: np.ndarray, names, what: str) -> None:
    """LinearizationError listing where ``r`` or ``ψ`` (columns 2, 5) feed the rate of another state."""
    rows = [i for i in range(len(names)) if i not in (2, 5)]
    feed = A[np.ix_(rows, [2, 5])]  # how r and psi enter the other states' rates
    big = np.abs(feed) > _COUPLING_TOL * max(1.0, float(np.abs(A).max()))
    if big.any():
        coupling = [f"d({names[rows[i]]}_dot)/d({('r', 'psi')[j]}) = {feed[i, j]:.4g}" for i, j in zip(*np.nonzero(big))]
        raise LinearizationError(f"{what} does not hold here: r and psi feed the other states ("
                                 + ", ".join(coupling) + "); use states='full' (command line: --states full)")


def _full_actuators(actuators, params: VehicleParams):
    """The realistic second-order actuators ``fidelity="full"`` is linearized with."""
    from .actuators import ActuatorModel, Actuators, ServoModel

    act = Actuators.resolve("realistic" if actuators is None else actuators, params, servo=ServoModel.SECOND_ORDER)
    if act.kind is not ActuatorModel.REALISTIC or act.servo is not ServoModel.SECOND_ORDER:
        raise InputError(f"linearize(fidelity='full') needs realistic actuators with the second-order tilt servo, got "
                         f"{act.kind.value} actuators with the {act.servo.value} servo")
    return act


def _full_rhs(params: VehicleParams, act, z, c) -> np.ndarray:
    """``ż`` (24,) of the full model with its actuators at state ``z = [x, Ω, α, α̇]`` (24,) and
    command ``c`` (8,), the nonlinear laws of :meth:`Actuators.rates` (saturation included)."""
    from .model import dynamics

    z = np.asarray(z, dtype=np.float64)
    cmd, _ = act.saturate_command(c)
    rates = np.array(act.rates(z[12:].tolist(), cmd))
    body = dynamics(z[:12], z[12:20], params, fidelity="full", u_rate=rates[:8], alpha_accel=rates[8:])
    return np.concatenate([body, rates])


def _linearize_full(params: VehicleParams, op: OperatingPoint, layout: Layout, actuators) -> LinearModel:
    """:func:`linearize` with ``fidelity="full"``: the chain rule of the module docstring."""
    from ._generated import full_model_jacobian

    act = _full_actuators(actuators, params)
    tau, wn, zeta = 0.5 * (act.tau_up + act.tau_down), act.servo_omega_n, act.servo_zeta
    pvals = [getattr(params, k) for k in MODEL_PARAM_NAMES] + [params.JM_t]
    Ax, Bw = full_model_jacobian()(op.x.tolist(), op.u.tolist() + [0.0] * 12, pvals, [0.0, 0.0, 0.0])
    f_u, f_rate, f_acc = Bw[:, :8], Bw[:, 8:16], Bw[:, 16:20]  # ∂f/∂[Ω α], ∂f/∂[Ω̇ α̇], ∂f/∂α̈
    A, B, i4 = np.zeros((24, 24)), np.zeros((24, 8)), np.eye(4)
    A[:12, :12] = Ax
    A[:12, 12:16] = f_u[:, :4] - f_rate[:, :4] / tau
    A[:12, 16:20] = f_u[:, 4:] - wn * wn * f_acc
    A[:12, 20:24] = f_rate[:, 4:] - 2.0 * zeta * wn * f_acc
    A[12:16, 12:16] = -i4 / tau
    A[16:20, 20:24] = i4
    A[20:24, 16:20] = -wn * wn * i4
    A[20:24, 20:24] = -2.0 * zeta * wn * i4
    B[:12, :4] = f_rate[:, :4] / tau
    B[:12, 4:] = wn * wn * f_acc
    B[12:16, :4] = i4 / tau
    B[20:24, 4:] = wn * wn * i4
    z0 = np.concatenate([op.x, op.u, np.zeros(4)])
    required = np.zeros(24)
    required[9:12] = op.velocity
    residual = float(np.abs(_full_rhs(params, act, z0, op.u) - required).max())
    meta = {"residual": residual, "status": str(op.status.value), "fidelity": Fidelity.FULL.value,
            "rotor_tau_s": tau, "servo_omega_n": wn, "servo_zeta": zeta}
    names = STATE_NAMES + ACTUATOR_STATE_NAMES
    if layout is Layout.REDUCED:
        _check_reduced(A, names, "the reduced model (eq. 19 with the actuator states)")
        keep = [i for i in range(24) if i not in (2, 5)]
        A, B, z0, names = A[np.ix_(keep, keep)], B[keep], z0[keep], tuple(names[i] for i in keep)
    n = len(names)
    return LinearModel(A=A, B=B, C=np.eye(n), D=np.zeros((n, 8)), state_names=names, input_names=COMMAND_NAMES,
                       output_names=names, x0=z0, u0=op.u, states=layout, metadata=meta)


def to_nlsys(params: VehicleParams, *, name: str | None = None, wind=None):
    """The nonlinear model as a python-control ``NonlinearIOSystem`` (``control.nlsys``).

    State ``p q r φ θ ψ u v w xE yE zE`` (12, :data:`~tiltquad.state.STATE_NAMES`), input
    ``Ω1..Ω4 α1..α4`` (8, :data:`~tiltquad.state.INPUT_NAMES`), output the full state; the update
    function is :func:`tiltquad.dynamics` (the model's eqs. 1–18, SI units), so
    ``control.linearize(sys, op.x, op.u)`` approximates :func:`linearize` (``states="full"``).

    Parameters
    ----------
    params : VehicleParams
    name : str, optional
        The system's name.
    wind : (3,) array_like, optional
        Constant wind velocity in the inertial frame, m/s (still air when omitted).

    Returns
    -------
    control.NonlinearIOSystem
    """
    import control

    from .model import dynamics

    instance(params, VehicleParams, "params")
    if name is not None and not isinstance(name, str):
        raise InputError(f"to_nlsys: name must be a string, got {shown(name)}")
    w = None if wind is None else np.array(real_array(wind, "wind", 3))

    def update(t, x, u, _params):
        return dynamics(np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64), params, wind=w)

    return control.nlsys(update, None, states=list(STATE_NAMES), inputs=list(INPUT_NAMES),
                         outputs=list(STATE_NAMES), name=name)

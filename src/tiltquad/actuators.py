"""Actuator models: what the rotors and tilt servos actually do with a command.

Two kinds (:class:`ActuatorModel`):

``ideal``
    The source document's assumption: the actual input *is* the (saturated) command, with no lag, and it is
    constant between controller updates (``Ω̇ = α̇ = 0`` within each hold interval; the input
    jumps at the update times). No actuator states are integrated.

``realistic``
    Eight actuator states, the actual ``Ω1..Ω4`` and ``α1..α4``, integrated together with the 12
    body states in one augmented ODE. With ``c`` the saturated command (held constant over the
    controller period):

    * rotor speed, first order with separate time constants (RotorS' motor model)::

          dΩ_i/dt = (c_i - Ω_i) / τ_i,   τ_i = tau_up if |c_i| > |Ω_i| else tau_down

      which, since the spin sign is kept, is ``d|Ω_i|/dt = (|c_i| - |Ω_i|)/τ_i``;
    * tilt servo, first order with time constant ``tau_servo`` and a rate limit::

          dα_i/dt = clip((c_{4+i} - α_i) / tau_servo, -tilt_rate_max, +tilt_rate_max)

      A tilt step larger than ``tilt_rate_max * tau_servo`` (0.2 rad with the defaults) moves at
      the rate limit, then settles exponentially.
    * or (``servo="second-order"``, needed by the ``"full"`` fidelity, whose moment balance uses
      ``α̈``) a second-order tilt servo, a position loop around a rate loop, with four more
      states, the tilt rates ``α̇1..α̇4``::

          dα_i/dt  = α̇_i
          dα̇_i/dt = 2 ζ ω_n (clip(ω_n / (2 ζ) (c_{4+i} - α_i), ±tilt_rate_max) - α̇_i)

      Unclipped this is ``α̈ = ω_n² (c - α) - 2 ζ ω_n α̇``, natural frequency ``servo_omega_n``
      and damping ``servo_zeta``; a large step approaches the rate limit with the rate loop's
      time constant ``1 / (2 ζ ω_n)`` and never exceeds it. ``α̈`` stays finite (at most
      ``2 ζ ω_n · 2 tilt_rate_max``).

Saturation (both kinds, unless ``saturate=False``) acts on the command before the actuator
dynamics: ``|Ω_i| <= omega_max`` with the spin sign kept (rotors 1, 3 have ``Ω >= 0``, rotors 2, 4
``Ω <= 0``; a command of the wrong sign saturates to 0), and ``|α_i| <= alpha_max``. A command is
*clipped* when its saturated value differs from it; the simulator reports the time each actuator
spends clipped. The tilt-rate limit is part of the servo dynamics, not a saturation of the command,
and is not counted.

The time derivative of the rotors' angular momentum (the ``H`` of eqs. 8–11, non-zero when
``Ω`` or ``α`` change) enters the body's moment balance only with ``fidelity="full"``
(:mod:`tiltquad.fidelity`), which takes ``Ω̇``, ``α̇`` and ``α̈`` from these rates; the default
``"quasi-static"`` keeps the source document's assumption (docs/model.md, eqs. 8–11).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from ._check import flag, nonnegative, positive
from ._choice import Choice
from .errors import InputError
from .params import VehicleParams
from .state import ALPHA, OMEGA, SPIN_SIGNS

__all__ = ["ActuatorModel", "ServoModel", "Actuators", "DEFAULT_TAU_SERVO", "DEFAULT_SERVO_OMEGA_N",
           "DEFAULT_SERVO_ZETA", "TILT_RATE"]

#: Default tilt-servo time constant, s. Hobby-grade digital servos settle a small step in a few
#: tens of milliseconds; 20 ms keeps the servo well inside a 1 kHz simulation step and faster than
#: the rotors' 25 ms spin-down, so the rate limit (10 rad/s) dominates for steps above 0.2 rad.
DEFAULT_TAU_SERVO = 0.02
#: Default natural frequency of the second-order tilt servo, rad/s, and its damping ratio. Hobby
#: servos are commonly modelled with ω_n ≈ 30–60 rad/s and ζ ≈ 0.7–1 (issue 13's brief; a
#: second-order fit is the usual model of an RC servo's step response, e.g. the MG995
#: identification of Santana, Maximo and Góes, COBEM 2021); no measurement of this vehicle's
#: servo exists, so the defaults sit in that range: ω_n = 50 rad/s, ζ = 0.8 (about 1.5 %
#: overshoot; the small-step response is close to the 20 ms first-order servo's).
DEFAULT_SERVO_OMEGA_N = 50.0
DEFAULT_SERVO_ZETA = 0.8
#: The tilt rates ``α̇1..α̇4`` (rad/s) in the simulator's augmented state ``y = [x, Ω, α, α̇]``
#: (second-order servo), after :data:`tiltquad.state.ACTUAL`.
TILT_RATE = slice(20, 24)


class ActuatorModel(Choice):
    """Which actuator dynamics the simulator uses (see the module docstring)."""

    __label__ = "actuator model"

    #: Actual input = saturated command, no lag (the source document's ``Ω̇ = α̇ = 0``).
    IDEAL = "ideal"
    #: First-order rotors (tau_up / tau_down) and rate-limited tilt servos (first or second order).
    REALISTIC = "realistic"


class ServoModel(Choice):
    """Order of the realistic tilt servo (see the module docstring)."""

    __label__ = "servo model"

    #: ``α̇ = clip((c - α) / tau_servo, ±tilt_rate_max)``: 4 states.
    FIRST_ORDER = "first-order"
    #: Position loop around a rate loop (``servo_omega_n``, ``servo_zeta``): 8 states, finite ``α̈``.
    SECOND_ORDER = "second-order"


@dataclass(frozen=True, kw_only=True)
class Actuators:
    """Actuator dynamics and limits, validated at construction.

    Attributes
    ----------
    kind : ActuatorModel
        ``ideal`` or ``realistic``.
    omega_max : float
        Largest rotor speed magnitude, rad/s (> 0; ``inf`` for none).
    alpha_max : float
        Largest tilt magnitude, rad (> 0; ``inf`` for none).
    tau_up, tau_down : float
        Rotor time constants when speeding up / slowing down, s (> 0 for ``realistic``; unused
        by ``ideal``).
    tilt_rate_max : float
        Tilt servo rate limit, rad/s (> 0, ``inf`` for none; unused by ``ideal``).
    tau_servo : float
        Tilt servo time constant, s (> 0 for ``realistic``; first-order servo only).
    servo : ServoModel
        ``"first-order"`` (default) or ``"second-order"`` tilt servo (``realistic`` only).
    servo_omega_n : float
        Natural frequency of the second-order servo, rad/s (> 0).
    servo_zeta : float
        Damping ratio of the second-order servo (> 0).
    saturate : bool
        Saturate commands to the limits and spin signs (default). ``False`` passes commands
        through unchanged (e.g. to compare with an unconstrained linear model).
    """

    kind: ActuatorModel
    omega_max: float
    alpha_max: float
    tau_up: float = 0.0
    tau_down: float = 0.0
    tilt_rate_max: float = math.inf
    tau_servo: float = DEFAULT_TAU_SERVO
    saturate: bool = True
    servo: ServoModel = ServoModel.FIRST_ORDER
    servo_omega_n: float = DEFAULT_SERVO_OMEGA_N
    servo_zeta: float = DEFAULT_SERVO_ZETA

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", ActuatorModel(self.kind))
        object.__setattr__(self, "servo", ServoModel(self.servo))
        realistic = self.kind is ActuatorModel.REALISTIC
        for name, strict, allow_inf in (
            ("omega_max", True, True), ("alpha_max", True, True),
            ("tau_up", realistic, False), ("tau_down", realistic, False),
            ("tilt_rate_max", True, True), ("tau_servo", realistic, False),
            ("servo_omega_n", True, False), ("servo_zeta", True, False),
        ):
            check = positive if strict else nonnegative
            object.__setattr__(self, name, check(getattr(self, name), f"Actuators.{name}", finite=not allow_inf))
        flag(self.saturate, "Actuators.saturate")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def ideal(cls, params: VehicleParams, *, saturate: bool = True) -> "Actuators":
        """No lag; limits ``omega_max`` and ``alpha_max`` from ``params``."""
        return cls(kind=ActuatorModel.IDEAL, omega_max=params.omega_max, alpha_max=params.alpha_max,
                   tilt_rate_max=params.tilt_rate_max, saturate=saturate)

    @classmethod
    def realistic(cls, params: VehicleParams, *, tau_servo: float = DEFAULT_TAU_SERVO,
                  saturate: bool = True, servo: "ServoModel | str" = ServoModel.FIRST_ORDER,
                  servo_omega_n: float = DEFAULT_SERVO_OMEGA_N,
                  servo_zeta: float = DEFAULT_SERVO_ZETA) -> "Actuators":
        """Motor lag ``tau_up``/``tau_down``, tilt rate limit and limits from ``params``; servo
        time constant ``tau_servo`` (s, default :data:`DEFAULT_TAU_SERVO`), or with
        ``servo="second-order"`` its natural frequency and damping (defaults
        :data:`DEFAULT_SERVO_OMEGA_N`, :data:`DEFAULT_SERVO_ZETA`)."""
        return cls(kind=ActuatorModel.REALISTIC, omega_max=params.omega_max, alpha_max=params.alpha_max,
                   tau_up=params.tau_up, tau_down=params.tau_down, tilt_rate_max=params.tilt_rate_max,
                   tau_servo=tau_servo, saturate=saturate, servo=servo, servo_omega_n=servo_omega_n,
                   servo_zeta=servo_zeta)

    @classmethod
    def resolve(cls, spec: "Actuators | ActuatorModel | str", params: VehicleParams, *,
                servo: "ServoModel | str" = ServoModel.FIRST_ORDER) -> "Actuators":
        """An :class:`Actuators` as is, or the named model built from ``params`` (a realistic one
        with the given ``servo`` order)."""
        if isinstance(spec, Actuators):
            return spec
        if not isinstance(spec, str):
            raise InputError(f"actuators must be an Actuators or one of 'ideal', 'realistic', got {spec!r}")
        kind = ActuatorModel(spec)
        return cls.ideal(params) if kind is ActuatorModel.IDEAL else cls.realistic(params, servo=servo)

    def replace(self, **changes: Any) -> "Actuators":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Fields as plain values (``kind`` as its string), SI units."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["kind"] = self.kind.value
        d["servo"] = self.servo.value
        return d

    # ------------------------------------------------------------------ behaviour
    @property
    def n_states(self) -> int:
        """Number of integrated actuator states: 0 (``ideal``), 8 (``realistic``: ``Ω, α``) or 12
        (``realistic`` with the second-order servo: ``Ω, α, α̇``)."""
        if self.kind is not ActuatorModel.REALISTIC:
            return 0
        return 12 if self.servo is ServoModel.SECOND_ORDER else 8

    def saturate_command(self, u_cmd) -> tuple[list[float], list[bool]]:
        """Saturated command and which entries were clipped.

        Parameters
        ----------
        u_cmd : 8 finite floats, ``Ω1..Ω4`` (rad/s, signed) and ``α1..α4`` (rad)

        Returns
        -------
        c : list of 8 floats
            ``Ω_i`` with ``s_i Ω_i`` clipped to ``[0, omega_max]`` (``s = +1, -1, +1, -1``) and
            ``α_i`` clipped to ``[-alpha_max, alpha_max]``; ``u_cmd`` itself if not ``saturate``.
        clipped : list of 8 bool
            ``c_i != u_cmd_i``.
        """
        u = [float(v) for v in u_cmd]
        if not self.saturate:
            return u, [False] * 8
        wmax, amax = self.omega_max, self.alpha_max
        c = []
        for s, w in zip(SPIN_SIGNS, u[OMEGA]):
            sw = s * w
            c.append(0.0 if sw < 0.0 else (s * wmax if sw > wmax else w))
        for a in u[ALPHA]:
            c.append(-amax if a < -amax else (amax if a > amax else a))
        return c, [ci != ui for ci, ui in zip(c, u)]

    def rates(self, a, c) -> list[float]:
        """Time derivative of the actuator state (``realistic``), 8 floats.

        Parameters
        ----------
        a : 8 floats (12 with the second-order servo)
            Actual ``Ω1..Ω4`` (rad/s) and ``α1..α4`` (rad) (and ``α̇1..α̇4``, rad/s).
        c : 8 floats
            Saturated command.

        Returns
        -------
        list of 8 floats ``Ω̇, α̇`` (12 with the second-order servo: ``Ω̇, α̇, α̈``)
        """
        up, down, ts, rmax = self.tau_up, self.tau_down, self.tau_servo, self.tilt_rate_max
        out = []
        for i in range(4):
            ci, ai = c[i], a[i]
            out.append((ci - ai) / (up if abs(ci) > abs(ai) else down))
        if self.servo is ServoModel.SECOND_ORDER:
            two_zw, kp = 2.0 * self.servo_zeta * self.servo_omega_n, self.servo_omega_n / (2.0 * self.servo_zeta)
            rate = a[8:12]
            out += list(rate)
            for i in range(4):
                d = kp * (c[4 + i] - a[4 + i])
                d = -rmax if d < -rmax else (rmax if d > rmax else d)
                out.append(two_zw * (d - rate[i]))
            return out
        for i in range(4, 8):
            d = (c[i] - a[i]) / ts
            out.append(-rmax if d < -rmax else (rmax if d > rmax else d))
        return out

"""Closed-loop nonlinear simulation of one vehicle: :func:`simulate`.

The step logic, exactly (a batched or compiled twin must reproduce it):

Grid
    ``N = round(t_final / dt)`` steps (``t_final`` must be a multiple of ``dt``), sample times
    ``t_k = k * dt`` (a product, never an accumulated sum), ``k = 0..N``. The controller period
    is ``dt_c = M * dt`` with an integer ``M >= 1``; updates happen at the steps ``k % M == 0``.

State
    ``y = x`` (12 body states) with ideal actuators, ``y = [x, a]`` (20) with realistic ones,
    ``a = [Ω1..Ω4, α1..α4]`` the actual actuator values.

At an update step k
    1. ``ref = reference(t_k)``; ``u_cmd, z_next = controller(t_k, x_k, z, ref, dt_c)``.
       A non-finite ``u_cmd`` or ``z_next`` ends the run (status ``diverged``) after recording
       sample k with that command.
    2. ``c = actuators.saturate_command(u_cmd)`` (held until the next update); an actuator whose
       command is clipped for the first time adds a ``saturation`` event at ``t_k``.
       Active ``faults`` then override entries of ``c`` (:func:`tiltquad.sim.faults.apply_faults`,
       after step 3 at k = 0): a failed rotor's speed 0, a stuck servo's tilt at its fault step.
    3. At k = 0 with realistic actuators, ``a_0 = u0`` saturated (if given), else
       ``a_0 = ref.u`` saturated: the actuators start at the operating point of the reference at
       ``t_0`` (a scenario's trim input) and lag from there towards the first command, as a vehicle
       flying at that point would (a run that starts at a trim point starts in equilibrium).
    4. ``z <- z_next``.

Every step k -> k+1
    ``y_{k+1} = rk4_step(f, t_k, y_k, dt)`` (:func:`~tiltquad.sim.integrators.rk4_step`) with
    ``f(t, y) = [dynamics(x, u, params, wind=wind(t)), actuator rates]`` where ``u = c`` (ideal)
    or ``u = a`` (realistic, rates from :meth:`Actuators.rates`); ``wind(t)`` is evaluated at
    each stage time, zero without wind. Adaptive integrators instead return the solution of
    ``solve_ivp`` over the whole controller period at the sample times. Then, in this order:

    * any entry of ``y_{k+1}`` non-finite or larger than ``DIVERGENCE_BOUND`` = 1e9 in magnitude
      (or an arithmetic error while stepping): status ``diverged`` at ``t_{k+1}``, the trajectory
      ends at ``t_k`` (the last good state). With an adaptive integrator the same test applies to
      every state the solver visits; a divergence inside a controller period then keeps the
      trajectory up to the start of that period, and more than ``MAX_RHS_EVALUATIONS``
      evaluations in one period end the run with status ``solver-failed``;
    * otherwise the step is kept: each actuator clipped over it accrues ``dt`` of saturation
      time (saturation times count only kept steps);
    * ``|cos θ_{k+1}| < COS_THETA_MIN``: status ``singular``, sample k+1 is recorded and the run
      stops;
    * ``ground`` and ``zE_{k+1} < 0``: status ``ground``, likewise.

Samples
    Sample k holds ``t_k``, ``x_k``, the raw command in effect from ``t_k`` (after the update at
    ``t_k``, if any), the actual input at ``t_k`` (``c`` for ideal actuators, ``a_k`` for
    realistic), ``reference(t_k).x`` and the controller state ``z`` in effect at ``t_k``. Samples
    ``k % record_every == 0`` are kept, and always the last one. The last sample repeats the last
    command.

The simulator adds no hidden randomness (Dryden turbulence is seeded) and its arithmetic is a
fixed sequence of float operations, so a run is bitwise reproducible on one machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..control.base import Controller, Setpoint
from .._check import MAX_STEPS, MIN_DT, real_array, steps_of, time_grid
from ..errors import InputError
from ..params import VehicleParams
from ..state import ACTUAL, BODY, INPUT_NAMES, N_INPUTS, STATE_NAMES, THETA, ZE
from .._scalar import body_rhs
from ..fidelity import Fidelity, scalar_rhs
from ..actuators import TILT_RATE, ActuatorModel, Actuators, ServoModel
from .events import COS_THETA_MIN, DIVERGENCE_BOUND, MAX_RHS_EVALUATIONS, Event, EventKind, SimStatus
from .integrators import Integrator, rk4_step, solve_interval
from .plan import MAX_SAMPLES, Plan, make_plan
from .progress import Progress
from .result import Trajectory
from .wind import ConstantWind

__all__ = ["simulate", "MAX_STEPS", "MAX_SAMPLES", "MIN_DT", "time_grid", "steps_of"]

class _NonFinite(Exception):
    """A state or its derivative is non-finite, or a state is out of bounds (adaptive solver)."""


class _TooMany(Exception):
    """The adaptive solver exceeded MAX_RHS_EVALUATIONS in one controller period."""


def _good(y) -> bool:
    """All entries finite and within DIVERGENCE_BOUND (NaN fails the comparison)."""
    return all(-DIVERGENCE_BOUND <= v <= DIVERGENCE_BOUND for v in y)


def _check_command(u_cmd: Any, z_next: Any, n_z: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    # non-finite values are a divergence (handled by the caller); complex or text is an error
    u = real_array(u_cmd, f"controller u_cmd at t = {t:g} s", finite=False)
    z = real_array(z_next, f"controller z_next at t = {t:g} s", finite=False)
    if u.shape != (8,):
        raise InputError(f"controller returned u_cmd of shape {u.shape} at t = {t:g} s; expected (8,)")
    if z.shape != (n_z,):
        raise InputError(f"controller returned z_next of shape {z.shape} at t = {t:g} s; expected ({n_z},)")
    return u, z


def _names(values, names) -> str:
    return ", ".join(n for v, n in zip(values, names) if not math.isfinite(v))


_Y_NAMES = (STATE_NAMES + tuple(f"{n} (actual)" for n in INPUT_NAMES)
            + tuple(f"alpha_dot{i} (actual)" for i in range(1, 5)))  # [TILT_RATE]: second-order servo


def _divergence(y) -> str:
    """What went wrong with the state y (None: unknown, inside a step or a solver call)."""
    if y is None:
        return f"became non-finite or exceeded {DIVERGENCE_BOUND:g} in magnitude"
    bad = _names(y, _Y_NAMES)
    if bad:
        return f"became non-finite ({bad})"
    big = ", ".join(n for v, n in zip(y, _Y_NAMES) if abs(v) > DIVERGENCE_BOUND)
    return f"exceeded {DIVERGENCE_BOUND:g} in magnitude ({big})"


def simulate(
    params: VehicleParams,
    controller: Controller,
    *,
    x0,
    t_final: float,
    dt: float,
    reference=None,
    wind=None,
    actuators: Actuators | ActuatorModel | str = ActuatorModel.REALISTIC,
    integrator: Integrator | str = Integrator.RK4,
    controller_dt: float | None = None,
    ground: bool = False,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    u0=None,
    record_every: int = 1,
    progress: bool = False,
    fidelity: Fidelity | str = Fidelity.QUASI_STATIC,
    faults=None,
) -> Trajectory:
    """Fly ``controller`` on the nonlinear model from ``x0`` for ``t_final`` seconds.

    Parameters
    ----------
    params : VehicleParams
    controller : Controller
        Called every ``controller_dt`` with ``(t, x, z, ref, controller_dt)``; zero-order hold.
    x0 : 12 floats
        Initial full state (SI). ``|cos θ| >= COS_THETA_MIN``; ``zE >= 0`` if ``ground``.
    t_final : float, s (> 0, a multiple of ``dt``)
    dt : float, s (>= :data:`MIN_DT` = 1e-9 s)
        Integration step (``rk4``) and sample period; ``t_final / dt`` is at most
        :data:`MAX_STEPS` = 10^8.
    reference : Setpoint or callable t -> Setpoint, optional
        Default: level hover at the origin (:func:`tiltquad.trim.hover`).
    wind : callable t -> (3,) m/s, or 3 numbers, optional
        Inertial air velocity (:mod:`tiltquad.sim.wind`); default still air.
    actuators : Actuators or "ideal" / "realistic"
        A name builds :meth:`Actuators.ideal` / :meth:`Actuators.realistic` from ``params``.
    integrator : "rk4" (default), "rk45", "dop853" or "adaptive" (= "dop853")
    controller_dt : float, s, optional
        Controller period, an integer multiple of ``dt`` (default ``dt``).
    ground : bool
        Stop with status ``ground`` when ``zE < 0``.
    rtol, atol : float
        Tolerances of the adaptive integrators (unused by ``rk4``).
    u0 : 8 floats, optional
        Initial actual actuator values ``Ω1..Ω4`` (rad/s), ``α1..α4`` (rad) (realistic actuators
        only; saturated as a command is: a speed of the other spin sign starts at 0); default: the input of the reference at ``t = 0``, ``reference(0).u``
        saturated (the operating point: for a scenario, its trim input).
    record_every : int
        Keep every n-th sample (and always the last); at most :data:`MAX_SAMPLES` = 10^6 samples.
    progress : bool
        Show a progress line on stderr if it is a terminal and the run lasts more than a second.
    fidelity : {"quasi-static", "full"}
        The model's moment balance (:func:`tiltquad.model.dynamics`). ``"full"`` adds the rotor
        and tilt reaction torques with the rates of the actuator states, so it needs realistic
        actuators with the second-order servo (``actuators="realistic"`` builds them then; the
        state is ``y = [x, Ω, α, α̇]``, 24 values).
    faults : list of RotorFailure / ServoStuck, optional
        Actuator faults (:mod:`tiltquad.sim.faults`): from its time (a multiple of the controller
        period, before ``t_final``) a failed rotor is commanded 0 (it spins down with the motor lag) and a stuck
        servo its actual tilt at that time; the recorded raw command is the controller's.

    Returns
    -------
    Trajectory
        Its ``status`` says how the run ended; it is never silent (see the module docstring).

    Raises
    ------
    InputError
        On any malformed option (one line naming the value); also if the controller or the
        reference returns something of the wrong type or shape.
    """
    plan = make_plan(params, controller, x0=x0, t_final=t_final, dt=dt, reference=reference, wind=wind,
                 actuators=actuators, integrator=integrator, controller_dt=controller_dt, ground=ground,
                 rtol=rtol, atol=atol, u0=u0, record_every=record_every, progress=progress, fidelity=fidelity,
                 faults=faults)
    run = _Run(plan)
    bar = Progress(plan.t_final, enabled=plan.progress)
    try:
        run.fly(bar)
    finally:
        bar.close()
    return run.trajectory()


# ---------------------------------------------------------------------------------- right-hand side
def _rhs(plan: Plan, c: list[float]) -> Callable[[float, list[float]], list[float]]:
    """``f(t, y)`` of the augmented ODE with the held saturated command ``c`` (updated in place)."""
    body = body_rhs(plan.params)
    wind_fn = plan.wind
    const_wind = wind_fn.velocity if isinstance(wind_fn, ConstantWind) else None

    def air(t: float) -> tuple[float, float, float]:
        if wind_fn is None:
            return 0.0, 0.0, 0.0
        if const_wind is not None:
            return const_wind
        wx, wy, wz = np.asarray(wind_fn(t), dtype=np.float64).tolist()
        return wx, wy, wz

    if plan.fidelity is Fidelity.FULL:
        rates, full = plan.act.rates, scalar_rhs(plan.params)
        u_rate, accel = slice(0, 8), slice(8, 12)  # of the rates: Ω̇, α̇, then α̈

        def f(t: float, y) -> list[float]:
            wx, wy, wz = air(t)
            a = y[ACTUAL.start:]
            r = rates(a, c)
            return full(y, a, r[u_rate], r[accel], wx, wy, wz) + r
    elif plan.realistic:
        rates = plan.act.rates

        def f(t: float, y) -> list[float]:
            wx, wy, wz = air(t)
            a = y[ACTUAL.start:]
            return body(y, a[:8], wx, wy, wz) + rates(a, c)
    else:
        def f(t: float, y) -> list[float]:
            wx, wy, wz = air(t)
            return body(y, c, wx, wy, wz)
    return f


class _Guarded:
    """``f`` as the adaptive solver calls it: evaluations counted (at most ``MAX_RHS_EVALUATIONS``
    per controller period), the last state kept, a bad state or derivative refused."""

    def __init__(self, f: Callable[[float, list[float]], list[float]]) -> None:
        self.f = f
        self.evaluations = 0
        self.last_y = None

    def __call__(self, t: float, y) -> list[float]:
        self.evaluations += 1
        if self.evaluations > MAX_RHS_EVALUATIONS:
            raise _TooMany
        self.last_y = y
        if not _good(y):
            raise _NonFinite
        out = self.f(t, y)
        if not all(map(math.isfinite, out)):
            raise _NonFinite
        return out


# ---------------------------------------------------------------------------------- the stepper
# One recorded sample: t, x (12), the raw command (8), the actual input (8), reference.x (12).
_T, _X, _U_CMD, _U, _REF = 0, slice(1, 13), slice(13, 21), slice(21, 29), slice(29, 41)
_ROW = 41


class _Run:
    """One run while it steps (module docstring): the state ``y``, the held command ``c``, the
    controller state, the samples and events so far, and how the run ended."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.c: list[float] = [0.0] * N_INPUTS  # held saturated command, overwritten in place at each update
        self.frozen: dict = {}    # stuck servos' tilts (sim.faults.apply_faults)
        self.f = _rhs(plan, self.c)
        self.guarded = _Guarded(self.f)
        self.y: list[float] = plan.x0.tolist()
        self.u_cmd = np.full(N_INPUTS, np.nan)
        self.z = plan.z0          # the state the next update receives
        self.z_held = plan.z0     # the state the last update received
        self.z_next = plan.z0
        self.clipped = [False] * N_INPUTS
        self.ever_clipped = [False] * N_INPUTS
        self.sat_steps = [0] * N_INPUTS
        self.rows: list[list[float]] = []
        self.zs: list[np.ndarray] = []
        self.events: list[Event] = []
        self.status, self.stop_message = SimStatus.COMPLETED, ""
        # adaptive integrators: the states of the current controller period, from step buffer_start
        self.buffer: list[list[float]] = []
        self.buffer_start = 0
        self.buffer_error = ""

    def record(self, t: float, ref: Setpoint | None, z_k: np.ndarray) -> None:
        p = self.plan
        if ref is None:
            ref = p.ref_const if p.ref_const is not None else p.reference(t)
        y = self.y
        actual = y[ACTUAL] if p.realistic else self.c
        self.rows.append([t] + y[BODY] + self.u_cmd.tolist() + list(actual) + ref.x.tolist())
        self.zs.append(z_k)

    def stop(self, status: SimStatus, t: float, message: str, kind: EventKind | None = None) -> None:
        self.status, self.stop_message = status, message
        self.events.append(Event(time=t, kind=kind if kind is not None else EventKind(status.value), message=message))

    def fly(self, bar: Progress) -> None:
        """Step from k = 0 until ``n_steps`` or a stop."""
        p = self.plan
        n_steps, M, dt = p.n_steps, p.M, p.dt
        k = 0
        while True:
            t = k * dt
            ref_now: Setpoint | None = None
            update = k < n_steps and k % M == 0
            if update:
                ref_now = self.update(k, t)
                if ref_now is None:
                    return
            # z at sample k: at an update time, the state the update receives (at a final sample
            # without an update, the one the last update returned); in between, the one the last
            # update received.
            z_k = self.z if k % M == 0 else self.z_held
            recorded = k % p.record_every == 0 or k == n_steps
            if recorded:
                self.record(t, ref_now, z_k)
            if update:
                self.z_held, self.z = self.z, self.z_next
            if k == n_steps:
                return
            bar.update(t)
            t_next = (k + 1) * dt
            y_new, error = self.advance(k, t)
            if error:
                if not recorded:  # keep the last good state
                    self.record(t, ref_now, z_k)
                self.fail(error, y_new, t, t_next)
                return
            self.y = list(y_new)
            for i in range(N_INPUTS):
                if self.clipped[i]:
                    self.sat_steps[i] += 1
            k += 1
            if self.stopped(t_next):
                self.record(t_next, None, self.z if k % M == 0 else self.z_held)
                self.events.append(Event(time=t_next, kind=EventKind(self.status.value), message=self.stop_message))
                return

    def update(self, k: int, t: float) -> Setpoint | None:
        """The controller update at step ``k``: its reference, or None if the run stopped."""
        p = self.plan
        ref_now = p.reference(t)
        x_meas = np.array(self.y[BODY])
        u_cmd, z_next = _check_command(*p.controller(t, x_meas, self.z.copy(), ref_now, p.cdt), len(p.z_names), t)
        self.u_cmd, self.z_next = u_cmd, z_next
        c_new, self.clipped = p.act.saturate_command(u_cmd)
        self.c[:] = c_new
        saturated = list(self.c)  # before faults force a lost actuator's command (not a clip)
        if k == 0 and p.realistic:
            a0 = p.act.saturate_command(ref_now.u if p.u0 is None else p.u0)[0]
            rest = [0.0] * (TILT_RATE.stop - TILT_RATE.start) if p.act.servo is ServoModel.SECOND_ORDER else []
            self.y = self.y[BODY] + list(a0) + rest  # the servos start at rest
        if p.faults:
            from .faults import apply_faults
            apply_faults(p.faults, k, self.c, self.y[ACTUAL] if p.realistic else None, self.frozen)
        if not (np.all(np.isfinite(u_cmd)) and np.all(np.isfinite(z_next))):
            self.record(t, ref_now, self.z)
            which = "command" if not np.all(np.isfinite(u_cmd)) else "internal state"
            bad = _names(u_cmd.tolist(), INPUT_NAMES) if which == "command" else _names(z_next.tolist(), p.z_names)
            self.stop(SimStatus.DIVERGED, t, f"diverged: the controller returned a non-finite {which} ({bad}) at "
                      f"t = {t:.6g} s; trajectory kept up to t = {t:.6g} s")
            return None
        for i in range(N_INPUTS):
            if self.clipped[i] and not self.ever_clipped[i]:
                self.ever_clipped[i] = True
                self.events.append(Event(time=t, kind=EventKind.SATURATION,
                                         message=_clip_message(i, float(u_cmd[i]), saturated[i], t)))
        if p.method.adaptive:
            self.solve_period(k)
        return ref_now

    def solve_period(self, k: int) -> None:
        """Adaptive integrators: the states of the controller period from step ``k``, in the buffer."""
        p = self.plan
        t_eval = np.arange(k, min(k + p.M, p.n_steps) + 1) * p.dt
        g = self.guarded
        g.evaluations = 0
        try:
            ys, ok, msg = solve_interval(g, t_eval, self.y, p.method, p.rtol, p.atol)
            self.buffer_error = "" if ok else f"solver failed: {msg}"
        except (_NonFinite, ArithmeticError, ValueError):
            ys, self.buffer_error = np.zeros((1, len(self.y))), "non-finite"
        except _TooMany:
            ys = np.zeros((1, len(self.y)))
            big = max(map(abs, g.last_y))
            self.buffer_error = (f"solver failed: more than {MAX_RHS_EVALUATIONS} right-hand-side evaluations in "
                                 f"one controller period (stiff or diverging: max |y| = {big:.3g})")
        self.buffer, self.buffer_start = ys[1:].tolist(), k

    def advance(self, k: int, t: float) -> tuple[list[float] | None, str]:
        """``y_{k+1}`` and "" (kept), or the failure: "non-finite" or the solver's message."""
        p = self.plan
        error = ""
        if p.method.adaptive:
            i = k - self.buffer_start
            if i < len(self.buffer):
                y_new = self.buffer[i]
            else:
                y_new, error = None, self.buffer_error
        else:
            try:
                y_new = rk4_step(self.f, t, self.y, p.dt)
            except (ArithmeticError, ValueError):
                y_new, error = None, "non-finite"
        if y_new is not None and not _good(y_new):
            error = "non-finite"
        return y_new, error

    def fail(self, error: str, y_new, t: float, t_next: float) -> None:
        """Stop after a failed step from ``t`` to ``t_next`` (the trajectory ends at the last good state)."""
        p = self.plan
        kept = self.rows[-1][_T]
        if error == "non-finite":
            what = _divergence(y_new)
            if p.method.adaptive:
                s0 = self.buffer_start
                where = f"between t = {s0 * p.dt:.6g} s and {min(s0 + p.M, p.n_steps) * p.dt:.6g} s"
            else:
                where = f"between t = {t:.6g} s and {t_next:.6g} s"
            self.stop(SimStatus.DIVERGED, t_next,
                      f"diverged: the state {what} {where}; trajectory kept up to t = {kept:.6g} s")
        else:
            self.stop(SimStatus.SOLVER_FAILED, t_next,
                      f"{error} between t = {t:.6g} s and {t_next:.6g} s; trajectory kept up to t = {kept:.6g} s")

    def stopped(self, t_next: float) -> bool:
        """After a kept step: the Euler-angle singularity or the ground ends the run (status set)."""
        y = self.y
        cos_theta = math.cos(y[THETA])
        if abs(cos_theta) < COS_THETA_MIN:
            self.status = SimStatus.SINGULAR
            self.stop_message = (f"singular: |cos theta| = {abs(cos_theta):.3g} < {COS_THETA_MIN} (theta = "
                                 f"{math.degrees(y[THETA]):.2f} deg, Euler-angle singularity approached) at "
                                 f"t = {t_next:.6g} s; stopped")
        elif self.plan.ground and y[ZE] < 0.0:
            self.status = SimStatus.GROUND
            self.stop_message = f"ground: contact (zE = {y[ZE]:.3g} m < 0) at t = {t_next:.6g} s; stopped"
        return self.status is not SimStatus.COMPLETED

    def trajectory(self) -> Trajectory:
        p = self.plan
        sat_time = np.array(self.sat_steps, dtype=np.float64) * p.dt
        if self.status is SimStatus.COMPLETED:
            message = (f"completed: {p.t_final:g} s in {p.n_steps} steps of {p.dt:g} s ({p.method.value}, "
                       f"{p.act.kind.value} actuators, controller every {p.cdt:g} s)")
        else:
            message = self.stop_message
        if np.any(sat_time > 0):
            message += "; saturated: " + ", ".join(f"{n} {s:.4g} s" for n, s in zip(INPUT_NAMES, sat_time) if s > 0)
        data = np.array(self.rows, dtype=np.float64).reshape(len(self.rows), _ROW)
        settings = {
            "t_final": p.t_final, "dt": p.dt, "controller_dt": p.cdt, "integrator": p.method.value,
            "actuators": p.act.to_dict(), "ground": p.ground, "record_every": p.record_every,
            "rtol": p.rtol, "atol": p.atol, "wind": repr(p.wind) if p.wind is not None else None,
            "controller": type(p.controller).__name__, "fidelity": p.fidelity.value,
        }
        n_z = len(p.z_names)
        return Trajectory(
            t=data[:, _T], x=data[:, _X], u_cmd=data[:, _U_CMD], u=data[:, _U], reference=data[:, _REF],
            z=np.array(self.zs, dtype=np.float64).reshape(len(self.zs), n_z),
            events=tuple(sorted(self.events, key=lambda e: e.time)), status=self.status, message=message,
            saturation_time=sat_time, z_names=p.z_names, settings=settings,
        )


def _clip_message(i: int, cmd: float, sat: float, t: float) -> str:
    name = INPUT_NAMES[i]
    unit = "rad/s" if i < 4 else "rad"
    why = "wrong spin sign" if i < 4 and sat == 0.0 and cmd != 0.0 else "limit"
    return f"{name} command {cmd:.6g} {unit} clipped to {sat:.6g} {unit} ({why}) at t = {t:.6g} s (first time)"

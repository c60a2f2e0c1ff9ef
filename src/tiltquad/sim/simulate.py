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
    3. At k = 0 with realistic actuators, ``a_0 = u0`` saturated (if given), else ``a_0 = c``:
       the actuators start at the first command, so a run that starts at a trim point starts in
       equilibrium.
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
from .._check import flag, instance, integer, positive, real_array
from ..errors import InputError, shown
from ..params import VehicleParams
from ..state import INPUT_NAMES, STATE_NAMES
from ..trim import hover
from ._scalar import body_rhs
from .actuators import ActuatorModel, Actuators
from .events import COS_THETA_MIN, DIVERGENCE_BOUND, MAX_RHS_EVALUATIONS, Event, EventKind, SimStatus
from .integrators import Integrator, rk4_step, solve_interval
from .progress import Progress
from .result import Trajectory
from .wind import ConstantWind

__all__ = ["simulate", "MAX_STEPS", "MAX_SAMPLES", "MIN_DT"]

_MULTIPLE_RTOL = 1e-9
#: Most integration steps one run may plan (``t_final / dt``; about a minute of RK4 per 10^6).
MAX_STEPS = 10**8
#: Most samples one run may record (``steps / record_every``; 10^6 samples hold about 330 MB).
MAX_SAMPLES = 10**6
#: Smallest integration step, s.
MIN_DT = 1e-9


class _NonFinite(Exception):
    """A state or its derivative is non-finite, or a state is out of bounds (adaptive solver)."""


class _TooMany(Exception):
    """The adaptive solver exceeded MAX_RHS_EVALUATIONS in one controller period."""


def _good(y) -> bool:
    """All entries finite and within DIVERGENCE_BOUND (NaN fails the comparison)."""
    return all(-DIVERGENCE_BOUND <= v <= DIVERGENCE_BOUND for v in y)


# montecarlo's grid check still imports this name; it goes once montecarlo uses _check.positive.
_positive = positive


def steps_of(value: float, dt: float, name: str) -> int:
    """``value`` (s) as a whole number of steps ``dt`` (s), at most ``MAX_STEPS``; InputError if it is not one."""
    ratio = value / dt
    if ratio > MAX_STEPS * (1.0 + _MULTIPLE_RTOL):
        if name == "t_final":
            raise InputError(f"dt = {dt!r} s and t_final = {value!r} s make {ratio:.4g} steps; the limit is "
                             f"{MAX_STEPS:.0e} steps (take a larger dt or a shorter t_final)")
        raise InputError(f"{name} = {value!r} s is {ratio:.4g} steps of dt = {dt!r} s; the limit is {MAX_STEPS:.0e}")
    n = round(ratio)
    if n < 1 or abs(n * dt - value) > _MULTIPLE_RTOL * value:
        raise InputError(f"{name} = {value!r} s is not an integer multiple of dt = {dt!r} s")
    return int(n)


def time_grid(t_final, dt, controller_dt) -> tuple[float, float, int, float, int]:
    """Validated ``(t_final, dt, steps, controller period, steps per controller update)``.

    ``dt >= MIN_DT`` and at most ``MAX_STEPS`` steps (and controller periods of at most that
    many steps), so a typo cannot plan hours of work or exhaust memory.
    """
    t_final = positive(t_final, "t_final")
    dt = positive(dt, "dt")
    if dt < MIN_DT:
        raise InputError(f"dt = {dt!r} s is below the smallest step {MIN_DT:g} s")
    if dt > t_final * (1.0 + _MULTIPLE_RTOL):
        raise InputError(f"dt = {dt!r} s is longer than t_final = {t_final!r} s")
    n_steps = steps_of(t_final, dt, "t_final")
    cdt = dt if controller_dt is None else positive(controller_dt, "controller_dt")
    return t_final, dt, n_steps, cdt, steps_of(cdt, dt, "controller_dt")


# montecarlo/entry.py still imports the old name; it goes once montecarlo imports time_grid.
_time_grid = time_grid


def _check_samples(n_steps: int, record_every: int, dt: float, t_final: float) -> None:
    """At most ``MAX_SAMPLES`` recorded samples (each holds 41 floats and the controller state)."""
    n = n_steps // record_every + 1 + (n_steps % record_every != 0)  # k = 0, r, 2r, ... and the last
    if n > MAX_SAMPLES:
        raise InputError(f"dt = {dt!r} s, t_final = {t_final!r} s and record_every = {record_every} record "
                         f"{n} samples; the limit is {MAX_SAMPLES:.0e} (raise record_every or dt)")


def _reference(reference: Any, params: VehicleParams) -> tuple[Callable[[float], Setpoint], Setpoint | None]:
    """(callable, constant setpoint or None)."""
    if reference is None:
        op = hover(params)
        sp = Setpoint(x=op.x, u=op.u)
        return (lambda t: sp), sp
    if isinstance(reference, Setpoint):
        return (lambda t: reference), reference
    if callable(reference):
        def ref(t: float) -> Setpoint:
            sp = reference(t)
            if not isinstance(sp, Setpoint):
                raise InputError(f"reference({t!r}) returned {type(sp).__name__}, expected a Setpoint")
            return sp
        return ref, None
    raise InputError(f"reference must be a Setpoint or a callable t -> Setpoint, got {type(reference).__name__}")


def _wind(wind: Any) -> Callable[[float], np.ndarray] | None:
    if wind is None:
        return None
    if callable(wind):
        w = real_array(wind(0.0), "wind(0)", finite=False)
        if w.shape != (3,):
            raise InputError(f"wind(0) must return shape (3,), got {w.shape}")
        return wind
    try:
        return ConstantWind(wind)
    except InputError:
        raise InputError(f"wind must be a callable t -> (3,) m/s or 3 numbers, got {shown(wind)}") from None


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


_Y_NAMES = STATE_NAMES + tuple(f"{n} (actual)" for n in INPUT_NAMES)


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
        Initial actual actuator values (realistic actuators only; saturated); default: the
        saturated first command.
    record_every : int
        Keep every n-th sample (and always the last); at most :data:`MAX_SAMPLES` = 10^6 samples.
    progress : bool
        Show a progress line on stderr if it is a terminal and the run lasts more than a second.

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
    # ------------------------------------------------------------------ validation
    instance(params, VehicleParams, "params")
    if not isinstance(controller, Controller):
        raise InputError(f"controller {type(controller).__name__} does not implement tiltquad.control.Controller "
                         "(state_names, initial_state(), __call__)")
    x0 = real_array(x0, "x0", 12)
    t_final, dt, n_steps, cdt, M = time_grid(t_final, dt, controller_dt)
    act = Actuators.resolve(actuators, params)
    if not isinstance(integrator, str):
        raise InputError(f"integrator must be one of 'rk4', 'rk45', 'dop853', 'adaptive', got {shown(integrator)}")
    method = Integrator(integrator)
    ground, progress = flag(ground, "ground"), flag(progress, "progress")
    rtol, atol = positive(rtol, "rtol"), positive(atol, "atol")
    record_every = integer(record_every, "record_every", minimum=1)
    _check_samples(n_steps, record_every, dt, t_final)
    realistic = act.kind is ActuatorModel.REALISTIC
    if u0 is not None:
        if not realistic:
            raise InputError("u0 (initial actuator values) applies to realistic actuators only")
        u0 = real_array(u0, "u0", 8)
    if abs(math.cos(x0[4])) < COS_THETA_MIN:
        raise InputError(f"x0 theta = {x0[4]!r} rad: |cos theta| < {COS_THETA_MIN} (Euler-angle singularity)")
    if ground and x0[11] < 0.0:
        raise InputError(f"x0 zE = {x0[11]!r} m is below the ground (ground=True)")
    ref_fn, ref_const = _reference(reference, params)
    wind_fn = _wind(wind)
    z_names = tuple(str(s) for s in controller.state_names)
    n_z = len(z_names)
    z = real_array(controller.initial_state(), "controller.initial_state()", n_z) if n_z else np.zeros(0)

    # ------------------------------------------------------------------ right-hand side
    body = body_rhs(params)
    c: list[float] = [0.0] * 8  # held saturated command, overwritten in place at each update
    const_wind = wind_fn.velocity if isinstance(wind_fn, ConstantWind) else None

    def air(t: float) -> tuple[float, float, float]:
        if wind_fn is None:
            return 0.0, 0.0, 0.0
        if const_wind is not None:
            return const_wind
        wx, wy, wz = np.asarray(wind_fn(t), dtype=np.float64).tolist()
        return wx, wy, wz

    if realistic:
        rates = act.rates

        def f(t: float, y) -> list[float]:
            wx, wy, wz = air(t)
            a = y[12:20]
            return body(y, a, wx, wy, wz) + rates(a, c)
    else:
        def f(t: float, y) -> list[float]:
            wx, wy, wz = air(t)
            return body(y, c, wx, wy, wz)

    n_eval = [0]
    last_y: list = [None]

    def f_checked(t: float, y) -> list[float]:
        n_eval[0] += 1
        if n_eval[0] > MAX_RHS_EVALUATIONS:
            raise _TooMany
        last_y[0] = y
        if not _good(y):
            raise _NonFinite
        out = f(t, y)
        if not all(map(math.isfinite, out)):
            raise _NonFinite
        return out

    # ------------------------------------------------------------------ loop
    rows: list[list[float]] = []
    zs: list[np.ndarray] = []
    events: list[Event] = []
    sat_steps = [0] * 8
    clipped = [False] * 8
    ever_clipped = [False] * 8
    u_cmd = np.full(8, np.nan)
    z_held = z
    y: list[float] = x0.tolist()
    status, stop_message = SimStatus.COMPLETED, ""
    buffer: list[list[float]] = []
    buffer_start = 0
    buffer_error = ""
    bar = Progress(t_final, enabled=progress)

    def record(t: float, ref: Setpoint | None, z_k: np.ndarray) -> None:
        if ref is None:
            ref = ref_const if ref_const is not None else ref_fn(t)
        actual = y[12:20] if realistic else c
        rows.append([t] + y[:12] + u_cmd.tolist() + list(actual) + ref.x.tolist())
        zs.append(z_k)

    k = 0
    try:
        while True:
            t = k * dt
            ref_now: Setpoint | None = None
            if k < n_steps and k % M == 0:
                ref_now = ref_fn(t)
                x_meas = np.array(y[:12])
                u_cmd, z_next = _check_command(*controller(t, x_meas, z.copy(), ref_now, cdt), n_z, t)
                c_new, clipped = act.saturate_command(u_cmd)
                c[:] = c_new
                if k == 0 and realistic:
                    a0 = c if u0 is None else act.saturate_command(u0)[0]
                    y = y[:12] + list(a0)
                bad_cmd = not (np.all(np.isfinite(u_cmd)) and np.all(np.isfinite(z_next)))
                if bad_cmd:
                    record(t, ref_now, z)
                    which = "command" if not np.all(np.isfinite(u_cmd)) else "internal state"
                    bad = _names(u_cmd.tolist(), INPUT_NAMES) if which == "command" else _names(z_next.tolist(), z_names)
                    status = SimStatus.DIVERGED
                    stop_message = f"diverged: the controller returned a non-finite {which} ({bad}) at t = {t:.6g} s; trajectory kept up to t = {t:.6g} s"
                    events.append(Event(time=t, kind=EventKind.DIVERGED, message=stop_message))
                    break
                for i in range(8):
                    if clipped[i] and not ever_clipped[i]:
                        ever_clipped[i] = True
                        events.append(Event(time=t, kind=EventKind.SATURATION,
                                            message=_clip_message(i, float(u_cmd[i]), c[i], t)))
                if method.adaptive:
                    k_end = min(k + M, n_steps)
                    t_eval = np.arange(k, k_end + 1) * dt
                    n_eval[0] = 0
                    try:
                        ys, ok, msg = solve_interval(f_checked, t_eval, y, method, rtol, atol)
                        buffer_error = "" if ok else f"solver failed: {msg}"
                    except (_NonFinite, ArithmeticError, ValueError):
                        ys, buffer_error = np.zeros((1, len(y))), "non-finite"
                    except _TooMany:
                        ys = np.zeros((1, len(y)))
                        big = max(map(abs, last_y[0]))
                        buffer_error = (f"solver failed: more than {MAX_RHS_EVALUATIONS} right-hand-side evaluations in one "
                                        f"controller period (stiff or diverging: max |y| = {big:.3g})")
                    buffer, buffer_start = ys[1:].tolist(), k
            # z at sample k: at an update time, the state the update receives (at a final sample
            # without an update, the one the last update returned); in between, the one the last
            # update received.
            z_k = z if k % M == 0 else z_held
            recorded = k % record_every == 0 or k == n_steps
            if recorded:
                record(t, ref_now, z_k)
            if k < n_steps and k % M == 0:
                z_held, z = z, z_next
            if k == n_steps:
                break
            bar.update(t)

            # one step
            t_next = (k + 1) * dt
            error = ""
            if method.adaptive:
                i = k - buffer_start
                if i < len(buffer):
                    y_new = buffer[i]
                else:
                    y_new, error = None, buffer_error
            else:
                try:
                    y_new = rk4_step(f, t, y, dt)
                except (ArithmeticError, ValueError):
                    y_new, error = None, "non-finite"
            if y_new is not None and not _good(y_new):
                error = "non-finite"
            if error:
                if not recorded:  # keep the last good state
                    record(t, ref_now, z_k)
                if error == "non-finite":
                    status = SimStatus.DIVERGED
                    what = _divergence(y_new)
                    where = (f"between t = {t:.6g} s and {t_next:.6g} s" if not method.adaptive else
                             f"between t = {buffer_start * dt:.6g} s and {min(buffer_start + M, n_steps) * dt:.6g} s")
                    stop_message = (f"diverged: the state {what} {where}; "
                                    f"trajectory kept up to t = {rows[-1][0]:.6g} s")
                    events.append(Event(time=t_next, kind=EventKind.DIVERGED, message=stop_message))
                else:
                    status = SimStatus.SOLVER_FAILED
                    stop_message = f"{error} between t = {t:.6g} s and {t_next:.6g} s; trajectory kept up to t = {rows[-1][0]:.6g} s"
                    events.append(Event(time=t_next, kind=EventKind.SOLVER_FAILED, message=stop_message))
                break
            y = list(y_new)
            for i in range(8):
                if clipped[i]:
                    sat_steps[i] += 1
            k += 1
            cos_theta = math.cos(y[4])
            if abs(cos_theta) < COS_THETA_MIN:
                status = SimStatus.SINGULAR
                stop_message = (f"singular: |cos theta| = {abs(cos_theta):.3g} < {COS_THETA_MIN} (theta = "
                                f"{math.degrees(y[4]):.2f} deg, Euler-angle singularity approached) at t = {t_next:.6g} s; stopped")
            elif ground and y[11] < 0.0:
                status = SimStatus.GROUND
                stop_message = f"ground: contact (zE = {y[11]:.3g} m < 0) at t = {t_next:.6g} s; stopped"
            if status is not SimStatus.COMPLETED:
                record(t_next, None, z if k % M == 0 else z_held)
                events.append(Event(time=t_next, kind=EventKind(status.value), message=stop_message))
                break
    finally:
        bar.close()

    sat_time = np.array(sat_steps, dtype=np.float64) * dt
    if status is SimStatus.COMPLETED:
        message = (f"completed: {t_final:g} s in {n_steps} steps of {dt:g} s ({method.value}, "
                   f"{act.kind.value} actuators, controller every {cdt:g} s)")
    else:
        message = stop_message
    if np.any(sat_time > 0):
        message += "; saturated: " + ", ".join(f"{n} {s:.4g} s" for n, s in zip(INPUT_NAMES, sat_time) if s > 0)
    data = np.array(rows, dtype=np.float64).reshape(len(rows), 41)
    settings = {
        "t_final": t_final, "dt": dt, "controller_dt": cdt, "integrator": method.value,
        "actuators": act.to_dict(), "ground": ground, "record_every": record_every,
        "rtol": rtol, "atol": atol, "wind": repr(wind_fn) if wind_fn is not None else None,
        "controller": type(controller).__name__,
    }
    return Trajectory(
        t=data[:, 0], x=data[:, 1:13], u_cmd=data[:, 13:21], u=data[:, 21:29], reference=data[:, 29:41],
        z=np.array(zs, dtype=np.float64).reshape(len(zs), n_z), events=tuple(sorted(events, key=lambda e: e.time)),
        status=status, message=message, saturation_time=sat_time, z_names=z_names, settings=settings,
    )


def _clip_message(i: int, cmd: float, sat: float, t: float) -> str:
    name = INPUT_NAMES[i]
    unit = "rad/s" if i < 4 else "rad"
    why = "wrong spin sign" if i < 4 and sat == 0.0 and cmd != 0.0 else "limit"
    return f"{name} command {cmd:.6g} {unit} clipped to {sat:.6g} {unit} ({why}) at t = {t:.6g} s (first time)"

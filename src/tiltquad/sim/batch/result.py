"""The result of :func:`tiltquad.simulate_batch`: :class:`BatchResult` (N flights, vehicle axis first).

Read-only arrays in SI units (s, m, rad, rad/s, N s); per-vehicle final values and metrics
reduced on the fly, trajectories ``(N, T, k)`` only when recorded. :meth:`BatchResult.trajectory`
turns one vehicle's recording into a :class:`~tiltquad.sim.result.Trajectory`,
:meth:`BatchResult.metrics` gives the measures of :func:`tiltquad.sim.scenarios.metrics`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..._choice import Choice
from ..._display import num, summary_html, summary_repr
from ...errors import InputError
from ..events import Event, EventKind, SimStatus
from ..result import Trajectory
from ..scenarios import ScenarioSpec

__all__ = ["BatchResult", "BatchStatus", "STATUS"]


class BatchStatus(Choice):
    """How each vehicle's run ended (the values of :class:`~tiltquad.sim.events.SimStatus`)."""

    __label__ = "batch status"

    COMPLETED = SimStatus.COMPLETED.value
    DIVERGED = SimStatus.DIVERGED.value
    SINGULAR = SimStatus.SINGULAR.value
    GROUND = SimStatus.GROUND.value


#: The status codes of the backends, in this order (0, 1, 2, 3).
STATUS = (BatchStatus.COMPLETED, BatchStatus.DIVERGED, BatchStatus.SINGULAR, BatchStatus.GROUND)


def _readonly(a, dtype=np.float64):
    if a is None:
        return None
    a = np.asarray(a, dtype=dtype)
    if a.flags.writeable:
        a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True, eq=False)
class BatchResult:
    """N closed-loop flights (read-only arrays, SI units; vehicle axis first).

    Attributes
    ----------
    n : int
        Number of vehicles N.
    t_final, dt, controller_dt : float
        s.
    actuators : str
        ``"ideal"`` or ``"realistic"``.
    status : ndarray (N,) of str
        :class:`BatchStatus` values: ``completed``, ``diverged``, ``singular``, ``ground``.
    event_time : ndarray (N,)
        Time of the terminal event, s (as the event of ``tq.simulate``: for a state divergence the
        step's end ``t_{k+1}``, for a non-finite command its update time); NaN when completed.
    last_time : ndarray (N,)
        Time of each vehicle's last sample (``t_final`` when completed), s.
    final_state : ndarray (N, 12)
        Full state at the last sample (the last good state of a diverged vehicle).
    final_actuators : ndarray (N, 8)
        Actual ``Ω1..Ω4, α1..α4`` at the last sample (the held saturated command for ideal
        actuators).
    final_command : ndarray (N, 8)
        The last raw (unsaturated) command.
    final_z : ndarray (N, n_z)
        Controller integrators after the last update.
    saturation_time : ndarray (N, 8)
        Time each actuator's command was clipped, s (kept steps only, as ``tq.simulate``).
    final_position_error, max_position_error : ndarray (N,)
        ``|p - p_ref|`` at the last sample and its maximum over the samples, m.
    last_outside_time : ndarray (N,)
        Last sample time with a position error ``>= SETTLE_BAND`` (2 cm), s; NaN if none.
    max_abs_phi, max_abs_theta : ndarray (N,)
        rad.
    max_abs_alpha : ndarray (N, 4)
        Largest ``|α_i|`` of the actual tilts, rad.
    thrust_impulse : ndarray (N,)
        Trapezoid of ``Σ kp Ω_i²`` over the samples (actual speeds), N s.
    min_altitude : ndarray (N,)
        Lowest ``zE`` over the samples, m.
    snapshot_state : ndarray (N, 12) or None
        The state at each vehicle's ``snapshot_time`` (nearest sample; NaN if it stopped
        before), when ``simulate_batch`` was given one.
    rms_position_error : ndarray (N,)
        ``sqrt(mean |p - p_ref|²)`` over the samples at the controller updates and the last one
        (those ``tq.simulate`` keeps with ``record_every = controller_dt / dt``, as the pose
        scenarios record), m.
    overshoot, hold_position_error, hold_attitude_error : ndarray (N,) or None
        m, m, rad: the scenario metrics of :func:`tiltquad.sim.scenarios.metrics` when
        ``scenario`` was given (else None).
    t : ndarray (T,) or None
        Recorded sample times (``record_every``), s.
    x, u_cmd, u, z : ndarray (N, T, 12 / 8 / 8 / n_z) or None
        Recorded state, raw command, actual input and integrators (as :class:`Trajectory`);
        NaN after a vehicle's last sample.
    reference : ndarray (T, 12), (N, T, 12) or None
        ``reference(t).x`` at the recorded times: vehicle 0's (T, 12), or each vehicle's
        (N, T, 12) when the references differ (faults with ``recovery``; a
        :class:`~tiltquad.reference.JoinedReference` with one offset per vehicle).
    z_names : tuple of str
    backend : str
        ``"c"`` or ``"numpy"``.
    compile_seconds, load_seconds, wall_seconds : float
        Compilation and kernel load in this call (0 when the process had loaded the kernel
        already; compilation also 0 from the disk cache), and the whole call, s.
    settings : dict
        The options of the run (JSON-compatible).
    """

    n: int
    t_final: float
    dt: float
    controller_dt: float
    actuators: str
    status: np.ndarray
    event_time: np.ndarray
    last_time: np.ndarray
    final_state: np.ndarray
    final_actuators: np.ndarray
    final_command: np.ndarray
    final_z: np.ndarray
    saturation_time: np.ndarray
    final_position_error: np.ndarray
    max_position_error: np.ndarray
    last_outside_time: np.ndarray
    max_abs_phi: np.ndarray
    max_abs_theta: np.ndarray
    max_abs_alpha: np.ndarray
    thrust_impulse: np.ndarray
    rms_position_error: np.ndarray | None = None
    min_altitude: np.ndarray | None = None
    snapshot_state: np.ndarray | None = None
    overshoot: np.ndarray | None = None
    hold_position_error: np.ndarray | None = None
    hold_attitude_error: np.ndarray | None = None
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    u_cmd: np.ndarray | None = None
    u: np.ndarray | None = None
    z: np.ndarray | None = None
    reference: np.ndarray | None = None
    z_names: tuple[str, ...] = ()
    backend: str = "c"
    compile_seconds: float = 0.0
    load_seconds: float = 0.0
    wall_seconds: float = 0.0
    settings: dict = field(default_factory=dict)
    _scenario: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                object.__setattr__(self, f.name, _readonly(v, v.dtype))

    def _summary(self) -> list[tuple[str, str]]:
        counts = ", ".join(f"{s.value} {c}" for s, c in self.counts().items() if c)
        return [("n", str(self.n)), ("t_final", f"{self.t_final:g} s"), ("dt", f"{self.dt:g} s"),
                ("actuators", str(self.actuators)), ("status", counts),
                ("final position error", f"max {num(np.max(self.final_position_error))} m" if self.n else "-"),
                ("recorded", "no" if self.t is None else f"{len(self.t)} samples"),
                ("backend", self.backend), ("wall", f"{self.wall_seconds:.3g} s")]

    __repr__ = summary_repr
    _repr_html_ = summary_html

    def counts(self) -> dict[BatchStatus, int]:
        """Number of vehicles per status."""
        return {s: int(np.count_nonzero(self.status == s.value)) for s in BatchStatus}

    @property
    def completed(self) -> np.ndarray:
        """(N,) bool: the vehicles that reached ``t_final``."""
        return self.status == BatchStatus.COMPLETED.value

    @property
    def vehicle_steps(self) -> int:
        """Steps integrated, summed over the vehicles (up to each one's last sample)."""
        return int(np.sum(np.rint(self.last_time / self.dt)))

    def trajectory(self, i: int) -> Trajectory:
        """Vehicle ``i``'s recorded flight as a :class:`~tiltquad.sim.result.Trajectory` (its
        samples up to its last one; the terminal event only, no saturation events).

        Raises
        ------
        InputError
            Without recorded trajectories (``record_every``) or for an index out of range.
        """
        if self.x is None:
            raise InputError("BatchResult.trajectory: nothing recorded (run simulate_batch with record_every)")
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not -self.n <= i < self.n:
            raise InputError(f"vehicle index {i!r} out of range for {self.n} vehicles")
        i = int(i) % self.n
        keep = self.t <= self.last_time[i] + 0.5 * self.dt
        status = SimStatus(str(self.status[i]))
        events = ()
        if status is not SimStatus.COMPLETED:
            events = (Event(time=float(self.event_time[i]), kind=EventKind(status.value),
                            message=f"{status.value} at t = {self.event_time[i]:.6g} s (simulate_batch)"),)
        t_kept = self.t[keep]
        message = (f"{status.value}: vehicle {i} of {self.n} (simulate_batch), last sample at "
                   f"t = {self.last_time[i]:.6g} s")
        if t_kept.size and t_kept[-1] < self.last_time[i] - 0.5 * self.dt:  # between two kept samples
            message += f" (recorded to t = {t_kept[-1]:.6g} s; the state at the stop: BatchResult.final_state)"
        return Trajectory(t=self.t[keep], x=self.x[i, keep], u_cmd=self.u_cmd[i, keep], u=self.u[i, keep],
                          reference=(self.reference[i] if self.reference.ndim == 3 else self.reference)[keep],
                          z=self.z[i, keep], events=events, status=status,
                          message=message, saturation_time=self.saturation_time[i], z_names=self.z_names,
                          settings={**self.settings, "vehicle": i, "n": self.n})

    def metrics(self, spec: ScenarioSpec | None = None) -> dict[str, np.ndarray]:
        """The measures of :func:`tiltquad.sim.scenarios.metrics`, one entry per vehicle.

        Parameters
        ----------
        spec : ScenarioSpec, optional
            The scenario whose hold windows and overshoot direction were reduced on the fly: the
            one passed to :func:`simulate_batch` as ``scenario`` (checked), or None for it.

        Returns
        -------
        dict
            The same keys as :func:`tiltquad.sim.scenarios.metrics`, each an array (N,):
            floats (``settling_time_s`` and the hold errors NaN where that function returns None) and ``status`` as
            str. Equal to ``metrics(tq.simulate(...), spec, params_i)`` for each vehicle to
            rounding.

        Raises
        ------
        InputError
            If the run reduced no scenario windows (``scenario`` not given) or another one.
        """
        used = self._scenario
        if spec is not None:
            if used is None:
                raise InputError("BatchResult.metrics(spec): the run reduced no scenario windows; "
                                 "pass scenario=spec to simulate_batch")
            if not _same_windows(spec, used):
                raise InputError(f"BatchResult.metrics(spec): spec {spec.name!s} differs from the scenario "
                                 f"{used.name!s} the run reduced")
        elif used is None:
            raise InputError("BatchResult.metrics(): pass scenario=spec to simulate_batch to reduce the "
                             "scenario's hold windows and overshoot")
        completed = self.completed
        # held: every hold window holds a sample, its start at or before the last one (metrics' mask)
        held = completed & bool(used.holds)
        for t0, _, _ in used.holds:
            held = held & (self.last_time >= t0 - 1e-12)
        none_outside = np.isnan(self.last_outside_time)
        settled = completed & (none_outside | (self.last_outside_time < self.last_time))
        # sim.scenarios.metrics: t[outside[-1] + 1], the product (k + 1) * dt
        k_out = np.rint(np.where(none_outside, -1.0, self.last_outside_time) / self.dt)
        settling = np.where(settled, np.where(none_outside, 0.0, (k_out + 1.0) * self.dt), np.nan)
        duration = self.last_time
        sat = np.max(self.saturation_time, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            fraction = np.where(duration > 0, sat / np.where(duration > 0, duration, 1.0), 0.0)
        return {
            "final_position_error_m": self.final_position_error.copy(),
            "settling_time_s": settling,
            "overshoot_m": self.overshoot.copy(),
            "max_abs_phi_deg": np.degrees(self.max_abs_phi),
            "max_abs_theta_deg": np.degrees(self.max_abs_theta),
            "max_abs_alpha_deg": np.degrees(np.max(self.max_abs_alpha, axis=1)),
            # NaN where sim.scenarios.metrics says None: ended early, a window not reached, no window
            "hold_position_error_m": np.where(held, self.hold_position_error, np.nan),
            "hold_attitude_error_deg": np.where(held, np.degrees(self.hold_attitude_error), np.nan),
            "peak_position_error_m": self.max_position_error.copy(),
            "control_effort_Ns": self.thrust_impulse.copy(),
            "saturated_fraction": fraction,
            "status": self.status.copy(),
        }


def _same_windows(a: ScenarioSpec, b: ScenarioSpec) -> bool:
    if a is b:
        return True
    if a.name != b.name or len(a.holds) != len(b.holds):
        return False
    if (a.move is None) != (b.move is None) or (a.move is not None and not np.array_equal(a.move, b.move)):
        return False
    if not np.array_equal(a.x0[9:12], b.x0[9:12]):
        return False
    return all(h0 == g0 and h1 == g1 and np.array_equal(hs.x, gs.x) for (h0, h1, hs), (g0, g1, gs) in zip(a.holds, b.holds))

"""Feasibility of a pose trajectory against the attainable wrench set (issue 15, item 1).

Along the trajectory, every ``step`` s and :data:`SEGMENT_SAMPLES` times inside each segment of its
piecewise curves (a segment shorter than ``step`` is not skipped), the *rotor* wrench the trajectory needs (the part of the
body wrench the rotors must supply: ``m (v̇_B + ω × v_B)`` and ``J ω̇ + ω × J ω`` minus drag,
gravity and the gyroscopic moment, :func:`~tiltquad.reference.feedforward.rotor_wrench_needed`,
with the gyroscopic moment at the feedforward's own inputs, its fixed point to 1e-10) is checked against
:func:`tiltquad.wrench_set` (quasi-static, possibly with failed rotors or stuck servos):
``contains`` says whether it is attainable (exactly), ``margin`` by how much (the set's scaled
metric: forces over ``m g``, moments over ``l m g``; positive inside, minus the distance to the
set outside). The tilt-rate limit is not part of the set: :func:`~tiltquad.reference.feedforward.feasibility`
reports it with the allocation's saturation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._check import instance, positive
from ..errors import InputError
from ..params import VehicleParams
from .feedforward import feedforward, rotor_wrench_needed
from .pose import PoseTrajectory

__all__ = ["WrenchFeasibility", "wrench_feasibility", "MAX_SAMPLES", "WRENCH_NAMES"]

#: Most samples of one check.
MAX_SAMPLES = 100_000
WRENCH_NAMES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")


@dataclass(frozen=True, kw_only=True, eq=False)
class WrenchFeasibility:
    """Where a trajectory's needed rotor wrench lies in the attainable set.

    Attributes
    ----------
    times : ndarray (N,)
        Sample times, s.
    wrench : ndarray (N, 6)
        Needed rotor wrench ``[Fx, Fy, Fz, Mx, My, Mz]``, body frame, N and N m.
    inside : ndarray (N,) of bool
        ``WrenchSet.contains`` of each sample.
    margin : ndarray (N,)
        ``WrenchSet.margin`` of each sample (scaled metric, negative outside).
    outside : tuple of (float, float, float, float)
        Each run of consecutive samples outside the set: ``(t_first, t_last, least margin, its time)``, s.
    worst_direction : str
        The wrench component that dominates the boundary normal at the least margin (``"Fz"``, ...).
    """

    times: np.ndarray
    wrench: np.ndarray
    inside: np.ndarray
    margin: np.ndarray
    outside: tuple[tuple[float, float, float, float], ...]
    worst_direction: str

    @property
    def feasible(self) -> bool:
        """Whether every sample's wrench is attainable."""
        return bool(self.inside.all())

    @property
    def least_margin(self) -> float:
        return float(self.margin.min())

    @property
    def least_margin_time(self) -> float:
        return float(self.times[int(np.argmin(self.margin))])

    def summary(self) -> str:
        """One line for people (margins in the set's scaled metric)."""
        where = f"least margin {self.least_margin:.3g} at t = {self.least_margin_time:.3g} s, along {self.worst_direction}"
        if self.feasible:
            return f"the needed rotor wrench stays inside the attainable set ({where})"
        spans = "; ".join(f"{a:.3g}-{b:.3g} s (margin down to {m:.3g} at {tm:.3g} s)" for a, b, m, tm in self.outside[:5])
        more = f"; and {len(self.outside) - 5} more" if len(self.outside) > 5 else ""
        return f"the needed rotor wrench leaves the attainable set during {spans}{more} ({where})"

    def to_dict(self) -> dict:
        """JSON-compatible: ``feasible``, ``least_margin``, ``least_margin_time_s``, ``outside``
        (list of ``{t_first_s, t_last_s, least_margin, least_margin_time_s}``), ``worst_direction``."""
        return {"feasible": self.feasible, "least_margin": self.least_margin,
                "least_margin_time_s": self.least_margin_time, "worst_direction": self.worst_direction,
                "outside": [{"t_first_s": a, "t_last_s": b, "least_margin": m, "least_margin_time_s": tm}
                            for a, b, m, tm in self.outside]}


def _runs(times: np.ndarray, inside: np.ndarray, margin: np.ndarray) -> tuple:
    out = []
    bad = np.flatnonzero(~inside)
    if bad.size:
        breaks = np.flatnonzero(np.diff(bad) > 1)
        for seg in np.split(bad, breaks + 1):
            j = seg[int(np.argmin(margin[seg]))]
            out.append((float(times[seg[0]]), float(times[seg[-1]]), float(margin[j]), float(times[j])))
    return tuple(out)


#: Samples inside each segment of a piecewise curve (its knots), besides the fixed step.
SEGMENT_SAMPLES = 8


def _segment_samples(trajectory: PoseTrajectory, k: int) -> np.ndarray:
    """``k`` evenly spaced interior times of each segment of the trajectory's piecewise curves
    (their ``knots``) that lies within ``[0, duration]``."""
    out = []
    for c in (trajectory.position, trajectory.attitude):
        kn = np.asarray(getattr(c, "knots", ()), dtype=np.float64)
        if kn.size < 2:
            continue
        frac = np.arange(1, k + 1) / (k + 1)
        t = (kn[:-1, None] + (kn[1:] - kn[:-1])[:, None] * frac).ravel()
        out.append(t[(t > 0.0) & (t < trajectory.duration)])
    return np.concatenate(out) if out else np.empty(0)


def wrench_feasibility(params: VehicleParams, trajectory: PoseTrajectory, *, step: float = 0.01, wind=None,
                       failed_rotors=(), stuck_tilts=None, locked_tilts: bool = False) -> WrenchFeasibility:
    """Check ``trajectory`` against the attainable wrench set (module docstring).

    Parameters
    ----------
    params : VehicleParams
    trajectory : PoseTrajectory
        Sampled on ``[0, duration]`` every ``step`` s, the end included.
    step : float, s
    wind : (3,) array, optional
        Steady inertial air velocity, m/s (the drag is on the air-relative velocity).
    failed_rotors, stuck_tilts
        As :func:`tiltquad.wrench_set` (the set of a damaged vehicle).
    locked_tilts : bool
        The standard quadcopter's set (every servo stuck at 0).

    Raises
    ------
    InputError
        A bad argument, or more than :data:`MAX_SAMPLES` samples.
    """
    from ..envelope import wrench_set

    instance(params, VehicleParams, "params")
    instance(trajectory, PoseTrajectory, "trajectory")
    step = positive(step, "step")
    n = int(math.ceil(trajectory.duration / step - 1e-9))
    if n + 1 > MAX_SAMPLES:
        raise InputError(f"step = {step!r} s: {n + 1} samples over {trajectory.duration:g} s, more than {MAX_SAMPLES}")
    times = np.minimum(np.arange(n + 1) * step, trajectory.duration)
    # and inside every segment of a piecewise curve, however short: a 10 ms hop between waypoints
    # 10 ms apart was sampled at its two ends only, at rest, and passed at 75,000 m/s² (a review)
    inner = _segment_samples(trajectory, SEGMENT_SAMPLES)
    if inner.size:
        times = np.unique(np.concatenate([times, inner]))
    if times.size > MAX_SAMPLES:
        raise InputError(f"{times.size} samples (every {step!r} s and {SEGMENT_SAMPLES} inside each of the "
                         f"trajectory's segments), more than {MAX_SAMPLES}")
    if locked_tilts:
        stuck_tilts = {k: 0.0 for k in range(1, 5)}
    ws = wrench_set(params, failed_rotors=failed_rotors, stuck_tilts=stuck_tilts)
    W = np.empty((len(times), 6))
    guess = None
    for k, t in enumerate(times):
        s = trajectory.sample(float(t))
        u = feedforward(params, s, wind=wind, guess=guess, locked_tilts=locked_tilts, tol=1e-10).u
        W[k] = rotor_wrench_needed(params, s, u, wind=wind)
        guess = u
    inside = ws.contains(W)
    margin = ws.margin(W)
    _, normal = ws.nearest_normal(W[int(np.argmin(margin))])
    return WrenchFeasibility(times=times, wrench=W, inside=inside, margin=margin, outside=_runs(times, inside, margin),
                             worst_direction=WRENCH_NAMES[int(np.argmax(np.abs(normal)))])

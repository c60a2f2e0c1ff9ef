"""Pose references: position and attitude trajectories, and their feedforward by inverse dynamics.

* :mod:`~tiltquad.reference.curves` — minimum-snap splines through timed waypoints, harmonics,
  circles and lemniscates, with exact derivatives;
* :mod:`~tiltquad.reference.pose` — :class:`PoseTrajectory`: position and Euler-angle curves,
  sampled into states, body rates and body angular accelerations (eq. 16 kinematics);
* :mod:`~tiltquad.reference.feedforward` — the inputs that fly it exactly
  (:func:`feedforward`), a simulator reference (:class:`TrajectoryReference`) and a
  feasibility check of the allocation (:func:`feasibility`);
* :mod:`~tiltquad.reference.feasibility` — the needed rotor wrench along a trajectory against
  the attainable wrench set (:func:`wrench_feasibility`: where and by how much it leaves it);
* :mod:`~tiltquad.reference.join` — :class:`JoinedReference`: a trajectory joined smoothly
  (to snap) from where the vehicle starts.
"""

from .curves import Harmonic, PiecewisePolynomial, circle, lemniscate, min_snap
from .feasibility import WrenchFeasibility, wrench_feasibility
from .feedforward import TrajectoryReference, feasibility, feedforward, lead_command, rotor_wrench_needed
from .join import JoinedReference
from .pose import MAX_PITCH, PoseSample, PoseTrajectory

__all__ = ["Harmonic", "PiecewisePolynomial", "circle", "lemniscate", "min_snap", "PoseTrajectory", "PoseSample",
           "MAX_PITCH", "feedforward", "lead_command", "TrajectoryReference", "feasibility",
           "rotor_wrench_needed", "WrenchFeasibility", "wrench_feasibility", "JoinedReference"]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

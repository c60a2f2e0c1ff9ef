"""The vehicle's envelope: attainable wrench sets, the strict-hover envelope, hover after failures.

Wrench set
----------
Quasi-static, body frame, rotor wrench only (no gravity, drag or gyroscopic term), order
``[Fx, Fy, Fz, Mx, My, Mz]`` (N, N m). Rotor i's force lies in its tilt plane,
``f_i = X_i e_i + Z_i e_z`` (``e_i`` along arm i), with ``(X_i, Z_i) = T (sin α, cos α)``,
``0 <= T <= Tm = kp omega_max²``, ``|α| <= alpha_max``: a circular sector. Its wrench is linear
in ``(X_i, Z_i)``: ``w_i = G_i [X_i, Z_i]`` with the arm moment ``r_i × f_i = l Z_i (e_i × e_z)``
and the drag torque ``-b Ω_i|Ω_i| n_i = -(b/kp) s_i f_i`` (spin signs ``s = (+1, -1, +1, -1)``).
The set is the Minkowski sum of the images ``G_i C_i``; its support function is the closed-form
sum ``h(d) = Σ σ_i(G_iᵀ d)``, where ``σ`` of the sector at the 2-vector ``g`` is ``Tm |g|`` if the
angle of ``g`` lies within ``±alpha_max``, else ``Tm max(0, g·u₊, g·u₋)`` for the edge rays
``u± = (±sin A, cos A)``. A stuck servo leaves the segment ``T u₀`` (``σ = Tm max(0, g·u₀)``); a
failed rotor contributes nothing. For ``alpha_max > 90°`` the sector is not convex and the set
described is the convex hull of the attainable wrenches (``contains`` tests the hull: each rotor's
hull is the disc cut by the chord ``Z >= Tm cos A``).

Margin metric
-------------
Wrenches are scaled by ``s = [m g, m g, m g, l m g, l m g, l m g]`` (forces by the weight, moments
by the weight at arm length; ``Tm`` replaces ``m g`` when ``g = 0``). ``margin(w)`` is the signed
Euclidean distance, in that scaled metric, from ``w`` to the boundary of the set *relative to its
linear span* ``S``: after a rotor failure the set is lower-dimensional (5-D for one failure: the
drag-torque balance couples ``My`` to ``Fy``, ``Fz`` and ``Mz``), and its relative interior is
what a controller can use. For ``w`` in ``S`` (to 1e-9) the margin is
``min over unit d in S of h(d) - d·w``, positive inside; for ``w`` off the span (or outside) it is
``min over all unit d``, i.e. minus the distance to the set. The minimum over the sphere is found
on the smooth pieces of ``h`` by a Riemannian Newton iteration (:mod:`tiltquad.envelope.margin`).
It is an upper bound on the exact value, exact when the right piece is among the starts
(``test_envelope.py::test_margin_is_the_inscribed_ball``: every point of the ball of radius
``0.999 margin`` tested is inside, the point at ``1.001 margin`` along the found normal is
outside).

Feasibility (``contains`` and the hover maps) is exact instead: ``A v = w`` with the virtual
inputs ``v`` of the working rotors, solved on the nullspace of ``A`` (dimension 2 nominally: the
"squeeze" modes of the opposite pairs, which separate; 1 after a failure or with a stuck servo;
0 for two adjacent failures), each rotor's sector giving one interval of the free coordinate.
A nullspace that does not separate (``b = 0``) falls back to an LP on a 256-gon inner
approximation of each sector.

Hover
-----
A strict hover has zero rates and velocity, so the drag and gyroscopic terms vanish and the rotor
wrench must equal ``(Rᵀ [0, 0, m g], 0)``, which depends on ``(φ, θ)`` only. A relaxed hover
(Mueller & D'Andrea, ICRA 2014) spins at a constant body rate ``ω`` about the thrust axis, which
stays vertical: the net force is zero (``F_T = m g`` along ``ω``) and Euler's equation with the
gyroscopic term of :mod:`tiltquad.model` balances, ``M_T + M_F = ω × (J ω + h)``. The model has no
aerodynamic damping of body rotation, so the rotor torque along ``ω`` must vanish; when the two
remaining rotors are an opposite pair (same spin) it is ``-(b/kp) s |F|² != 0``: no relaxed hover.

Layout: :mod:`.wrench` (the set), :mod:`.margin`, :mod:`.hover` (the strict-hover envelope),
:mod:`.failures` (hover after failures, relaxed hovers).
"""

from .failures import FailureCase, RelaxedHover, failed_hover, failure_table
from .hover import HoverEnvelope, hover_envelope
from .wrench import WrenchSet, wrench_set

__all__ = ["WrenchSet", "wrench_set", "HoverEnvelope", "hover_envelope", "RelaxedHover",
           "FailureCase", "failed_hover", "failure_table"]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

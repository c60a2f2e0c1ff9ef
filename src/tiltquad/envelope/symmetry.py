"""The vehicle's symmetry group, used to solve one failure case per orbit and map it to the others.

A 90° rotation maps rotor k's arm to rotor k+1's, but the spin directions alternate
(``s = (+1, -1, +1, -1)``), so it is *not* a symmetry: rotor 1 (counter-clockwise) would land on
rotor 2's place spinning the wrong way and the drag torques would flip. The symmetries of the
model (``Jxx = Jyy``, equal arms, tilts along the arms) are the Klein four-group

=======  ===================  =====================  ===========
element  body map ``S``       rotors                 ``det S``
=======  ===================  =====================  ===========
e        identity             1 2 3 4                +1
C2       rotation 180° (z)    1↔3, 2↔4               +1
σ        mirror x↔y           1↔2, 3↔4               -1
σ'       mirror x↔-y          1↔4, 2↔3               -1
=======  ===================  =====================  ===========

A mirror reverses the handedness of every spin (rotor speeds, body rates and moments are
pseudovectors: ``v ↦ det(S) S v``), which is exactly what maps a ``+`` rotor onto a ``-`` one. The
group acts transitively on the rotors, so the four single-rotor failures (and the four servos
stuck at a given tilt) are one case each; the adjacent double failures form two orbits,
{1+2, 3+4} and {1+4, 2+3}, and the opposite ones one, {1+3, 2+4}.
"""

from __future__ import annotations

import math

import numpy as np

from ..state import ALPHA, EULER, OMEGA, RATES

__all__ = ["GROUP", "map_case", "representative", "map_state", "map_inputs"]

#: (name, S (3, 3), rotor image: perm[i] is the image of rotor i (0-based))
GROUP = (
    ("e", np.eye(3), (0, 1, 2, 3)),
    ("C2", np.diag([-1.0, -1.0, 1.0]), (2, 3, 0, 1)),
    ("sigma", np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), (1, 0, 3, 2)),
    ("sigma'", np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), (3, 2, 1, 0)),
)


def map_case(failed, stuck, g: int):
    """Image of a case (failed rotor numbers, ``((rotor, tilt), ...)``) under group element ``g``."""
    perm = GROUP[g][2]
    f2 = tuple(sorted(perm[k - 1] + 1 for k in failed))
    s2 = tuple(sorted((perm[k - 1] + 1, a) for k, a in stuck))
    return f2, s2


def representative(failed, stuck):
    """``(g, failed_rep, stuck_rep)``: the orbit's canonical member (the least image) and the
    element mapping it to the given case (every element is its own inverse)."""
    images = [(map_case(failed, stuck, g), g) for g in range(len(GROUP))]
    (f, s), g = min(images, key=lambda t: (t[0], t[1]))
    return g, f, s


def _body_vertical(phi: float, theta: float) -> np.ndarray:
    return np.array([-math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])


def map_state(x: np.ndarray, g: int) -> np.ndarray:
    """Image of a hover state (12,) at yaw 0: body rates ``det(S) S ω``, the attitude whose body
    vertical is ``S`` of the original one (yaw 0), velocity and position unchanged (zero)."""
    S = GROUP[g][1]
    det = round(float(np.linalg.det(S)))
    y = np.array(x, dtype=np.float64)
    y[RATES] = det * (S @ y[RATES])
    b = S @ _body_vertical(y[EULER][0], y[EULER][1])
    theta = -math.asin(max(-1.0, min(1.0, float(b[0]))))
    phi = math.atan2(float(b[1]), float(b[2]))
    e = np.zeros(3)
    e[0], e[1] = phi, theta
    y[EULER] = e
    return y


def map_inputs(u: np.ndarray, g: int) -> np.ndarray:
    """Image of the inputs (8,): rotor i's speed goes to rotor perm[i] times det(S), its tilt as is."""
    S, perm = GROUP[g][1], GROUP[g][2]
    det = round(float(np.linalg.det(S)))
    u = np.asarray(u, dtype=np.float64)
    Om, al = u[OMEGA], u[ALPHA]
    v = np.zeros(8)
    Om2, al2 = np.zeros(4), np.zeros(4)
    for i in range(4):
        Om2[perm[i]] = det * Om[i]
        al2[perm[i]] = al[i]
    v[OMEGA], v[ALPHA] = Om2, al2
    return v

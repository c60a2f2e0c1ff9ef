"""tiltquad: model, trim, exact linearization, control design and simulation of a quadcopter
whose four rotors tilt along their arms (8 inputs: 4 signed rotor speeds, 4 tilt angles).

Nothing runs at import beyond defining names. Typical use::

    import tiltquad as tq
    P = tq.VehicleParams.default()
    xdot = tq.dynamics(x, u, P)
"""

from .errors import LinearizationError, ParamsError, TiltquadError, TrimError
from .model import body_wrench, dynamics, rotation_matrix
from .params import VehicleParams, load_params
from .state import INPUT_NAMES, SEED_STATE_NAMES, STATE_NAMES

__version__ = "0.1.0"

__all__ = [
    "VehicleParams", "load_params",
    "STATE_NAMES", "SEED_STATE_NAMES", "INPUT_NAMES",
    "dynamics", "body_wrench", "rotation_matrix",
    "TiltquadError", "ParamsError", "TrimError", "LinearizationError",
]

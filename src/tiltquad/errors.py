"""Exceptions raised by tiltquad.

Every error the library raises on bad input derives from :class:`TiltquadError`; its message is
one line that names the offending value, so the command line can print it as is (exit code 2).
"""

from __future__ import annotations


class TiltquadError(Exception):
    """Base class of tiltquad's input and feasibility errors."""


class ParamsError(TiltquadError, ValueError):
    """A vehicle parameter (or parameter file) is missing, unknown, mistyped or out of range."""


class TrimError(TiltquadError):
    """No operating point satisfies the request within the vehicle's actuator limits."""


class InputError(TiltquadError, ValueError):
    """An argument is malformed or out of range (a name, a shape, an option)."""


class TrimInputError(InputError):
    """A trim request is malformed: bad attitude, velocity or objective."""


class LinearizationError(TiltquadError):
    """The requested linear model cannot be formed at this operating point."""


class UncertaintyError(TiltquadError, ValueError):
    """An uncertainty file (or mapping) is malformed: unknown, missing, mistyped or out-of-range key."""


class MonteCarloError(TiltquadError):
    """A Monte Carlo output folder cannot be used: another run's manifest or a foreign chunk."""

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


class BuildError(TiltquadError, RuntimeError):
    """The compiled backend was asked for explicitly and cannot be built here (no working compiler,
    a failed build, no private cache folder)."""


#: Characters of an echoed value kept in a message (a longer one is cut and ends in '…').
SHOWN_MAX = 80


def shown(value: object, limit: int = SHOWN_MAX) -> str:
    """``repr(value)`` for a one-line message: on one line, cut to ``limit`` characters + '…'.

    Every error that echoes a value the user gave (a file's value or key, an argument) goes
    through this, so a 200 KB string in a file gives a short line, not 200 KB of output.
    """
    try:
        text = repr(value)
    except Exception:  # a hostile __repr__ must not replace the real error
        text = f"<{type(value).__name__}>"
    # a string's repr escapes its newlines already; other reprs (numpy arrays) wrap lines
    text = " ".join(text.split()) if "\n" in text or "\r" in text else text
    return text if len(text) <= limit else text[:limit] + "…"

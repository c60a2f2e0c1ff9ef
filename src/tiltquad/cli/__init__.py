"""Command line: a thin layer of argument parsing over the library (``tiltquad --help``).

Exit codes: 0 the command completed (a flight reached its final time); 1 a flight ended early
(diverged, singular attitude, ground contact, solver failure) or a Monte Carlo campaign's success
rate is below its ``--require``; 2 bad input (one line on stderr naming the bad value, no
traceback); 130 interrupted; 143 terminated (SIGTERM, the staged output removed). Warnings print as one line ``tiltquad: warning: ...`` on stderr.
"""

from __future__ import annotations

import gc
import signal
import warnings

import click

from ..errors import TiltquadError
from . import design, flights, studies  # noqa: F401  (registers the commands)
from .common import Fail, cli, one_line
from .flights import montecarlo_command

__all__ = ["cli", "console_main", "main", "montecarlo_command"]


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI and turn user errors into one line on stderr with exit code 2."""
    previous = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _run(argv)
    finally:
        warnings.showwarning = previous


def console_main() -> int:
    """The ``tiltquad`` command and ``python -m tiltquad``: :func:`main`, then :func:`gc.freeze`, so
    that the interpreter's exit does not walk every object of matplotlib, scipy and the results
    once more in its final collections (~0.2 s of every command). Only for a process that ends
    right after; :func:`main` leaves the collector alone (tests and notebooks call it in-process)."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminated)
    code = main()
    gc.freeze()
    return code


def _terminated(signum, frame) -> None:
    """SIGTERM ends the command as an exception, so that what it was writing is removed as on
    Ctrl-C (a staged run folder, the plot worker) and the process exits 143 without a traceback
    (SIGKILL cannot be caught: its staged ``.NAME.*.tmp`` folder stays)."""
    raise SystemExit(128 + signum)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line on stderr, with no source line."""
    one_line("warning", message)


def _run(argv: list[str] | None) -> int:
    try:
        # with standalone_mode=False, click returns the code of a click.exceptions.Exit
        code = cli.main(args=argv, prog_name="tiltquad", standalone_mode=False)
        if isinstance(code, int):
            return code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        one_line("error", "aborted")
        return 130
    except click.ClickException as exc:
        one_line("error", exc.format_message())
        return 2
    except (TiltquadError, Fail) as exc:
        one_line("error", exc)
        return 2
    except OSError as exc:
        one_line("error", f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
        return 2
    return 0


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

"""The shared pieces of the command line: the click group, common options, one-line output."""

from __future__ import annotations

import math

import click

from .._io import atomic_write_bytes, atomic_write_text
from ..params import VehicleParams, load_params
from ..sim.scenarios import Scenario


class Fail(Exception):
    """Raised inside commands for a user error; ``main`` prints it on one line."""


#: The scenario names, for the help texts (tiltquad.Scenario).
SCENARIO_LIST = ", ".join(s.value for s in Scenario)


def given_options(*names: str) -> list[str]:
    """The flags (``--tilt-deg``) of the parameters ``names`` (``tilt_deg``) the user gave on the
    command line of the running command, in the order of ``names`` (not those left at their default)."""
    ctx = click.get_current_context()
    flags = {p.name: p.opts[0] for p in ctx.command.params}
    return [flags[n] for n in names if ctx.get_parameter_source(n) is not click.core.ParameterSource.DEFAULT]


def load_vehicle(path: str | None) -> VehicleParams:
    return load_params(path) if path else VehicleParams.default()


params_option = click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
                             help="Vehicle TOML file (default: the hummingbird-tilt preset).")


def triple(text: str, flag: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise Fail(f"{flag} {text!r}: expected three finite numbers separated by commas")
    return values  # type: ignore[return-value]


def integral_names(text: str | None) -> tuple[str, ...] | None:
    """``--integral``: comma-separated state names, or ``none`` (or not given: None) for no integral."""
    if text is None or text.strip().lower() == "none":
        return None
    return tuple(n.strip() for n in text.split(","))


def point_options(f):
    """--params, --attitude-deg, --velocity and --objective: an operating point."""
    from ..trim import Objective

    f = click.option("--objective", type=click.Choice([o.value for o in Objective]), default=Objective.MIN_THRUST.value,
                     show_default=True, help="How to choose among the redundant trim solutions.")(f)
    f = click.option("--velocity", default="0,0,0", show_default=True, metavar="VX,VY,VZ",
                     help="Inertial velocity, m/s.")(f)
    f = click.option("--attitude-deg", default="0,0,0", show_default=True, metavar="PHI,THETA,PSI",
                     help="Roll, pitch, yaw in degrees.")(f)
    return params_option(f)


def operating_point(params_file, attitude_deg, velocity, objective):
    from ..trim import trim

    P = load_vehicle(params_file)
    att = tuple(math.radians(a) for a in triple(attitude_deg, "--attitude-deg"))
    vel = triple(velocity, "--velocity")
    return P, trim(P, attitude=att, velocity=vel, objective=objective)


def emit(text: str | bytes, output: str | None) -> None:
    """Print, or write to OUTPUT atomically and say where."""
    if output is None:
        click.echo(text)
        return
    if isinstance(text, str):
        atomic_write_text(output, text + "\n")
    else:
        atomic_write_bytes(output, text)
    click.echo(f"wrote {output}", err=True)


max_deviation_option = click.option(
    "--max-deviation", default=None, metavar="NAME=VALUE,...",
    help="LQR/LQI tuning: Bryson maximum deviations of states or inputs, SI units "
         "(e.g. xE=0.2,phi=0.1,Omega1=150); the others keep their defaults.")


def parse_max_deviation(text: str | None) -> dict[str, float] | None:
    """``"xE=0.2,phi=0.1"`` -> ``{"xE": 0.2, "phi": 0.1}`` (names and values checked by the design)."""
    if text is None:
        return None
    out = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number):
            raise Fail(f"--max-deviation {item!r}: expected NAME=VALUE with a finite number, e.g. xE=0.2")
        if name.strip() in out:
            raise Fail(f"--max-deviation: {name.strip()!r} is given twice")
        out[name.strip()] = number
    return out


format_option = click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table", show_default=True,
                             help="table for people; json for programs (SI units, names with every vector).")
class _StatesChoice(click.Choice):
    """``reduced`` or ``full``; the deprecated ``seed`` (DESIGN §4) still reads as ``reduced``, with a note."""

    def convert(self, value, param, ctx):
        if value == "seed":
            one_line("warning", "--states seed is deprecated; use --states reduced (the same 10 states)")
            value = "reduced"
        return super().convert(value, param, ctx)


states_option = click.option("--states", type=_StatesChoice(["reduced", "full"]), default="reduced", show_default=True,
                             help="reduced: the 10 states of the source document's eq. 19 (the full state "
                                  "without r, psi); full: all 12 states.")
controller_option = click.option("--controller", type=click.Choice(["lqr", "lqi", "allocation"]), default="lqr",
                                 show_default=True,
                                 help="lqr: LQR at hover with a yaw loop; lqi: the same with integral action on "
                                      "position; allocation: position/attitude loops with exact allocation.")
force_option = click.option("--force", is_flag=True,
                            help="Replace the output folder even if it is not a tiltquad run of this kind.")


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="tiltquad")
def cli() -> None:
    """tiltquad: model, trim, linearize, control and simulate a tilt-rotor quadcopter.

    Exit codes: 0 completed; 1 a flight ended early (diverged, singular, ground, solver failure)
    or a campaign fell below --require; 2 bad input (one line on stderr).
    """



LINE_MAX = 400  # characters of one error or warning line (a huge value in a file is cut, not echoed)


def one_line(kind: str, text: str) -> None:
    text = " ".join(str(text).split())
    if len(text) > LINE_MAX:
        text = text[: LINE_MAX - 1] + "…"
    click.echo(f"tiltquad: {kind}: {text}", err=True)


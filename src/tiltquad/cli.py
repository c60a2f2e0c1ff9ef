"""Command line: a thin layer of argument parsing over the library (``tiltquad --help``).

Every error the user can cause ends in one line on stderr and exit code 2, without a traceback.
"""

from __future__ import annotations

import sys

import click

from . import _format
from .errors import TiltquadError
from .params import PARAM_DESCRIPTIONS, PARAM_UNITS, VehicleParams, load_params


class _Fail(Exception):
    """Raised inside commands for a user error; ``main`` prints it on one line."""


def _params(path: str | None) -> VehicleParams:
    return load_params(path) if path else VehicleParams.default()


params_option = click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
                             help="Vehicle TOML file (default: the hummingbird-tilt preset).")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tiltquad")
def cli() -> None:
    """tiltquad: model, trim, linearize, control and simulate a tilt-rotor quadcopter."""


@cli.command("params")
@click.argument("file", required=False, type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["table", "json", "toml"]), default="table", show_default=True)
def params_cmd(file: str | None, fmt: str) -> None:
    """Validate and print a vehicle parameter FILE (default: the built-in preset)."""
    P = _params(file)
    click.echo(render_params(P, fmt))


def render_params(P: VehicleParams, fmt: str) -> str:
    if fmt == "json":
        return _format.to_json(P.to_dict())
    if fmt == "toml":
        return P.to_toml().rstrip()
    rows = [(k, v, PARAM_UNITS[k], PARAM_DESCRIPTIONS[k]) for k, v in P.to_dict().items()]
    derived = [("hover |Omega|", P.hover_speed, "rad/s", "sqrt(m g / (4 kp))"),
               ("thrust/weight", P.thrust_to_weight, "-", "4 kp omega_max^2 / (m g)")]
    return _format.table(rows + derived, header=("name", "value", "unit", "meaning"))


@cli.command("equations")
@click.option("--format", "fmt", type=click.Choice(["text", "latex"]), default="text", show_default=True)
def equations_cmd(fmt: str) -> None:
    """Print the model's equations 1-18 as implemented, numbered like the seed document."""
    click.echo(render_equations(fmt))


def render_equations(fmt: str) -> str:
    from . import symbolic

    blocks = []
    for number, title, body in symbolic.equations(fmt):
        blocks.append(f"({number}) {title}\n{body}\n")
    return "\n".join(blocks).rstrip()


@cli.command("demo")
@params_option
def demo_cmd(params_file: str | None) -> None:
    """The main job on the default vehicle: parameters, hover point, equations."""
    P = _params(params_file)
    click.echo("== Vehicle parameters (SI) ==")
    click.echo(render_params(P, "table"))
    click.echo("\n== Hover operating point (closed form) ==")
    w = P.hover_speed
    click.echo(f"Omega = [{w:.6g}, {-w:.6g}, {w:.6g}, {-w:.6g}] rad/s, alpha = 0, at rest, level")
    click.echo("\n== Model equations as implemented (docs/model.md has the errata) ==")
    click.echo(render_equations("text"))


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI and turn user errors into one line on stderr with exit code 2."""
    try:
        cli.main(args=argv, prog_name="tiltquad", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("tiltquad: aborted", err=True)
        return 130
    except click.ClickException as exc:
        click.echo(f"tiltquad: error: {exc.format_message()}", err=True)
        return 2
    except (TiltquadError, _Fail) as exc:
        click.echo(f"tiltquad: error: {exc}", err=True)
        return 2
    except OSError as exc:
        click.echo(f"tiltquad: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), err=True)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

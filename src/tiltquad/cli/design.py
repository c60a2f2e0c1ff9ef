"""Commands of the design floor: params, equations, trim, linearize, analyze, lqr (and their renderers)."""

from __future__ import annotations

import math

import click

from .. import _format
from ..params import PARAM_DESCRIPTIONS, PARAM_UNITS, VehicleParams
from .common import (
    Fail,
    cli,
    emit,
    format_option,
    given_options,
    integral_names,
    load_vehicle,
    max_deviation_option,
    one_line,
    operating_point,
    parse_max_deviation,
    point_options,
    states_option,
)


@cli.command("params", short_help="Validate and print a vehicle parameter file.")
@click.argument("file", required=False, type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["table", "json", "toml"]), default="table", show_default=True,
              help="table for people, json for programs (SI), toml to start a vehicle file of your own.")
def params_cmd(file: str | None, fmt: str) -> None:
    """Validate and print a vehicle parameter FILE (default: the built-in preset)."""
    P = load_vehicle(file)
    for line in params_warnings(P):
        one_line("warning", line)
    click.echo(render_params(P, fmt))


def params_warnings(P: VehicleParams) -> list[str]:
    """Why a valid vehicle cannot hover (thrust/weight below 1, hover speed above omega_max)."""
    out = []
    if P.thrust_to_weight < 1.0:
        out.append(f"thrust/weight {P.thrust_to_weight:.3g} < 1: this vehicle cannot hover")
    if P.hover_speed > P.omega_max:
        out.append(f"hover speed {P.hover_speed:.4g} rad/s exceeds omega_max {P.omega_max:.4g} rad/s")
    return out


def render_params(P: VehicleParams, fmt: str) -> str:
    if fmt == "json":
        return _format.to_json(P.to_dict())
    if fmt == "toml":
        return P.to_toml().rstrip()
    rows = [(k, v, PARAM_UNITS[k], PARAM_DESCRIPTIONS[k]) for k, v in P.to_dict().items()]
    derived = [("hover |Omega|", P.hover_speed, "rad/s", "sqrt(m g / (4 kp))"),
               ("thrust/weight", P.thrust_to_weight, "-", "4 kp omega_max^2 / (m g)")]
    return _format.table(rows + derived, header=("name", "value", "unit", "meaning"))


@cli.command("equations", short_help="Print the model's equations 1-18 as implemented.")
@click.option("--format", "fmt", type=click.Choice(["text", "latex"]), default="text", show_default=True,
              help="Plain text (Unicode) or LaTeX.")
def equations_cmd(fmt: str) -> None:
    """Print the model's equations 1-18 as implemented, numbered like the source document (a
    Portuguese text deriving the nonlinear model, eqs. 1-18, and its linearization, eqs. 19-20)."""
    click.echo(render_equations(fmt))


def render_equations(fmt: str) -> str:
    from .. import symbolic

    blocks = []
    for number, title, body in symbolic.equations(fmt):
        blocks.append(f"({number}) {title}\n{body}\n")
    return "\n".join(blocks).rstrip()

@cli.command("trim", short_help="Operating point for an attitude and a velocity.")
@point_options
@format_option
def trim_cmd(params_file, attitude_deg, velocity, objective, fmt) -> None:
    """Find the operating point for an attitude and an inertial velocity."""
    _, op = operating_point(params_file, attitude_deg, velocity, objective)
    click.echo(render_op(op, fmt))


def render_op(op, fmt: str) -> str:
    from ..state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

    if fmt == "json":
        return _format.to_json(op.to_dict())
    rows = [(n, v, unit) for n, v, unit in zip(STATE_NAMES, op.x, STATE_UNITS)]
    rows += [(n, v, unit) for n, v, unit in zip(INPUT_NAMES, op.u, INPUT_UNITS)]
    deg = [(f"{n} [deg]", math.degrees(v), "deg") for n, v in zip(("phi", "theta", "psi"), op.x[3:6])]
    deg += [(f"{n} [deg]", math.degrees(v), "deg") for n, v in zip(INPUT_NAMES[4:], op.u[4:])]
    head = (f"status: {op.status}  ({op.message})\nobjective: {op.objective} = {op.objective_value:.6g}"
            f"\nlargest residual |f(x,u) - xdot_required|: {op.residual:.3g}")
    return head + "\n" + _format.table(rows + deg, header=("name", "value", "unit"))


@cli.command("linearize", short_help="Exact linear model (A, B) at an operating point.")
@point_options
@states_option
@click.option("--format", "fmt", type=click.Choice(["table", "json", "latex", "mat", "text"]), default="table",
              show_default=True, help="'mat' needs -o; 'text' only with --symbolic.")
@click.option("--symbolic", is_flag=True, help="Print the level-hover A, B (12 states) and A_reduced, B_reduced "
                                               "(10) in terms of the parameters (no point options).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, help="Write to this file.")
def linearize_cmd(params_file, attitude_deg, velocity, objective, states, fmt, symbolic, output) -> None:
    """Exact linear model (A, B) at an operating point."""
    if symbolic:
        from .. import symbolic as sym

        if not given_options("fmt"):
            fmt = "text"
        if fmt not in ("latex", "text"):
            raise Fail(f"--format {fmt!r} with --symbolic: expected 'latex' or 'text' (default text)")
        given = given_options("params_file", "attitude_deg", "velocity", "objective", "states")
        if given:
            raise Fail(f"--symbolic is the level hover in terms of the parameters, in both layouts; "
                       f"it takes no {', '.join(given)}")
        from ..state import INPUT_NAMES, REDUCED_STATE_NAMES, STATE_NAMES

        c = "% " if fmt == "latex" else ""
        head = (f"{c}states (A, B): {' '.join(STATE_NAMES)}\n{c}states (A_reduced, B_reduced): "
                f"{' '.join(REDUCED_STATE_NAMES)}\n{c}inputs: {' '.join(INPUT_NAMES)}\n")
        emit(head + sym.hover_linear_model_text(fmt), output)
        return
    from ..linearize import linearize

    P, op = operating_point(params_file, attitude_deg, velocity, objective)
    lin = linearize(P, op, states=states)
    if fmt == "mat":
        if output is None:
            raise Fail("--format mat writes a binary file: give -o FILE")
        lin.save_mat(output)
        click.echo(f"wrote {output}", err=True)
        return
    emit(render_linear(lin, fmt), output)


def render_linear(lin, fmt: str) -> str:
    if fmt == "json":
        return lin.to_json()
    if fmt == "latex":
        return lin.to_latex()
    if fmt == "text":
        raise Fail("--format text is only for --symbolic; use table")
    x0 = ", ".join(f"{n}={v:.6g}" for n, v in zip(lin.state_names, lin.x0))
    u0 = ", ".join(f"{n}={v:.6g}" for n, v in zip(lin.input_names, lin.u0))
    return (f"linear model ({lin.states.value} states) about\n  x0: {x0}\n  u0: {u0}\n\nA =\n"
            + _format.matrix(lin.A, lin.state_names, lin.state_names)
            + "\n\nB =\n" + _format.matrix(lin.B, lin.state_names, lin.input_names))


@cli.command("analyze", short_help="Eigenvalues, controllability, observability.")
@point_options
@states_option
@click.option("--outputs", default=None, metavar="NAMES",
              help="Comma-separated measured states for observability (default: position and attitude).")
@format_option
def analyze_cmd(params_file, attitude_deg, velocity, objective, states, outputs, fmt) -> None:
    """Eigenvalues, controllability per input group, observability."""
    from ..analysis import analyze
    from ..linearize import linearize

    P, op = operating_point(params_file, attitude_deg, velocity, objective)
    lin = linearize(P, op, states=states)
    outs = None if outputs is None else tuple(o.strip() for o in outputs.split(","))
    click.echo(render_analysis(analyze(lin, outputs=outs), fmt))


def render_analysis(an, fmt: str) -> str:
    if fmt == "json":
        return _format.to_json(an.to_dict())
    eig = ", ".join(_format.complex_str(z) for z in an.eigenvalues)
    rows = []
    for c in an.controllability.values():
        modes = ", ".join(_format.complex_str(z) for z in c.uncontrollable_modes) or "-"
        states = ", ".join(c.uncontrollable_states) or "-"
        rows.append((c.group, f"{c.rank}/{c.n}", "yes" if c.controllable else "no", f"{c.condition_number:.3g}",
                     modes, states))
    o = an.observability
    obs = (f"observability from ({', '.join(o.outputs)}): rank {o.rank}/{o.n}, "
           f"{'observable' if o.observable else 'unobservable: ' + ', '.join(o.unobservable_states)}")
    return (f"eigenvalues of A: {eig}\n\n"
            + _format.table(rows, header=("inputs", "rank", "controllable", "cond", "uncontrollable modes (PBH)",
                                          "uncontrollable states"))
            + f"\n(rank tolerance: max(shape) * eps * sigma_max of the Kalman matrix)\n{obs}")


@cli.command("lqr", short_help="LQR / LQI gains and closed-loop poles.")
@point_options
@states_option
@click.option("--integral", default=None, metavar="NAMES", help="Comma-separated states to integrate (LQI), e.g. xE,yE,zE; 'none' (the default) for LQR.")
@click.option("--dt", type=float, default=None, help="Design a digital controller for this period, s (ZOH).")
@max_deviation_option
@format_option
def lqr_cmd(params_file, attitude_deg, velocity, objective, states, integral, dt, max_deviation, fmt) -> None:
    """LQR / LQI gains and closed-loop poles at an operating point (Bryson weights)."""
    from ..control.lqr import design_default

    P, op = operating_point(params_file, attitude_deg, velocity, objective)
    design = design_default(P, op, states=states, integral=integral_names(integral), dt=dt,
                            max_deviation=parse_max_deviation(max_deviation))
    click.echo(render_lqr(design, fmt))


def render_lqr(design, fmt: str) -> str:
    if fmt == "json":
        return _format.to_json(design.to_dict())
    kind = f"discrete, dt = {design.dt:g} s" if design.dt else "continuous"
    poles = ", ".join(_format.complex_str(z) for z in design.poles)
    return (f"LQR ({kind}, {design.states.value} states{', integral on ' + ', '.join(design.integral) if design.integral else ''})"
            f"\nconvention: u = u0 - K (x - x0)\n\nK =\n"
            + _format.matrix(design.K, design.input_names, design.state_names)
            + f"\n\nclosed-loop poles: {poles}")


"""Command line: a thin layer of argument parsing over the library (``tiltquad --help``).

Exit codes: 0 the command completed (a flight reached its final time); 1 a flight ended early
(diverged, singular attitude, ground contact, solver failure) or a Monte Carlo campaign's success
rate is below its ``--require``; 2 bad input (one line on stderr naming the bad value, no
traceback); 130 interrupted. Warnings print as one line ``tiltquad: warning: ...`` on stderr.
"""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import click
import numpy as np

from . import _format
from ._io import atomic_write_bytes, atomic_write_text
from .errors import InputError, MonteCarloError, TiltquadError, shown
from .montecarlo import CHUNK_SIZE_MAX, CHUNKS_MAX, N_MAX, WORKERS_MAX, Engine, montecarlo, render_summary
from .montecarlo.store import read_manifest
from .params import PARAM_DESCRIPTIONS, PARAM_UNITS, VehicleParams, load_params
from .sim.actuators import ActuatorModel
from .sim.scenarios import ControllerKind, Scenario


class _Fail(Exception):
    """Raised inside commands for a user error; ``main`` prints it on one line."""


#: The scenario names, for the help texts (tiltquad.Scenario).
SCENARIO_LIST = ", ".join(s.value for s in Scenario)


def _params(path: str | None) -> VehicleParams:
    return load_params(path) if path else VehicleParams.default()


params_option = click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
                             help="Vehicle TOML file (default: the hummingbird-tilt preset).")


def _triple(text: str, flag: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise _Fail(f"{flag} {text!r}: expected three finite numbers separated by commas")
    return values  # type: ignore[return-value]


def point_options(f):
    """--params, --attitude-deg, --velocity and --objective: an operating point."""
    from .trim import Objective

    f = click.option("--objective", type=click.Choice([o.value for o in Objective]), default=Objective.MIN_THRUST.value,
                     show_default=True, help="How to choose among the redundant trim solutions.")(f)
    f = click.option("--velocity", default="0,0,0", show_default=True, metavar="VX,VY,VZ",
                     help="Inertial velocity, m/s.")(f)
    f = click.option("--attitude-deg", default="0,0,0", show_default=True, metavar="PHI,THETA,PSI",
                     help="Roll, pitch, yaw in degrees.")(f)
    return params_option(f)


def _operating_point(params_file, attitude_deg, velocity, objective):
    from .trim import trim

    P = _params(params_file)
    att = tuple(math.radians(a) for a in _triple(attitude_deg, "--attitude-deg"))
    vel = _triple(velocity, "--velocity")
    return P, trim(P, attitude=att, velocity=vel, objective=objective)


def _emit(text: str | bytes, output: str | None) -> None:
    """Print, or write to OUTPUT atomically and say where."""
    if output is None:
        click.echo(text)
        return
    if isinstance(text, str):
        atomic_write_text(output, text + "\n")
    else:
        atomic_write_bytes(output, text)
    click.echo(f"wrote {output}", err=True)


format_option = click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table", show_default=True,
                             help="table for people; json for programs (SI units, names with every vector).")
class _StatesChoice(click.Choice):
    """``reduced`` or ``full``; the deprecated ``seed`` (DESIGN §4) still reads as ``reduced``, with a note."""

    def convert(self, value, param, ctx):
        if value == "seed":
            click.echo("warning: --states seed is deprecated; use --states reduced (the same 10 states)", err=True)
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


@cli.command("params", short_help="Validate and print a vehicle parameter file.")
@click.argument("file", required=False, type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["table", "json", "toml"]), default="table", show_default=True,
              help="table for people, json for programs (SI), toml to start a vehicle file of your own.")
def params_cmd(file: str | None, fmt: str) -> None:
    """Validate and print a vehicle parameter FILE (default: the built-in preset)."""
    P = _params(file)
    for line in params_warnings(P):
        _one_line("warning", line)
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
    from . import symbolic

    blocks = []
    for number, title, body in symbolic.equations(fmt):
        blocks.append(f"({number}) {title}\n{body}\n")
    return "\n".join(blocks).rstrip()


@cli.command("demo", short_help="The main job, as `make demo` runs it.")
@params_option
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="out", show_default=True,
              help="Folder for the flights' run folders and report.html.")
@force_option
def demo_cmd(params_file: str | None, out_dir: str, force: bool) -> None:
    """The main job: params -> equations -> trim -> linearize -> analyze -> LQR -> fly -> report."""
    from ._rundir import check_target
    from .analysis import analyze
    from .control.lqr import design_default
    from .linearize import linearize
    from .report.run_folder import write_run
    from .sim.scenarios import run_scenario
    from .trim import hover

    P = _params(params_file)
    out = Path(out_dir)
    flights = ("translate-level", "hover-recovery")
    targets = [check_target(out / name, "simulate", force=force) for name in flights]
    name = params_file or "the default vehicle (hummingbird-tilt)"
    click.echo(f"tiltquad demo: {name}: m = {P.m:g} kg, l = {P.l:g} m, thrust/weight {P.thrust_to_weight:.3g}")
    op = hover(P)
    click.echo(f"1. trim       level hover at |Omega| = {abs(op.u[0]):.2f} rad/s, residual {op.residual:.1e} "
               f"(`tiltquad trim`; the model's equations: `tiltquad equations`)")
    lin = linearize(P, op, states="reduced")
    an = analyze(lin)
    groups = ", ".join(f"{c.group} {c.rank}/{c.n}" for c in an.controllability.values())
    click.echo(f"2. linearize  exact A ({lin.A.shape[0]}x{lin.A.shape[1]}), B ({lin.B.shape[0]}x{lin.B.shape[1]}) "
               f"at hover, reduced states; controllability rank: {groups} (`tiltquad analyze`)")
    design = design_default(P, op, states="reduced", dt=2e-3)
    slow = design.continuous_poles()[np.argmax(design.continuous_poles().real)]
    click.echo(f"3. LQR        digital at 500 Hz, slowest closed-loop pole {_format.complex_str(slow)} rad/s "
               f"(`tiltquad lqr`)")
    click.echo("4. fly        nonlinear model, RK4 1 kHz, realistic actuators (rotor lag, tilt-rate limit):")
    folders, rows = [], []
    for flight, target in zip(flights, targets):
        result = run_scenario(flight, P, controller="lqr", progress=True)
        m = result.metrics
        rows.append((flight, m["status"], f"{1e3 * m['final_position_error_m']:.1f}",
                     f"{1e3 * m['peak_position_error_m']:.0f}",
                     f"{max(m['max_abs_phi_deg'], m['max_abs_theta_deg']):.2f}",
                     f"{100 * m['saturated_fraction']:.2f}"))
        folders.append(write_run(result, P, target, force=force))
    click.echo(_format.table(rows, header=("scenario", "status", "final error [mm]", "peak error [mm]",
                                           "max |phi|,|theta| [deg]", "saturated [%]")))
    from .report import build_report

    report = build_report(folders, params=params_file or P, out=out)
    click.echo(f"5. report     {report} ({report.stat().st_size / 1e6:.1f} MB; run folders: "
               f"{', '.join(str(f) for f in folders)})")


@cli.command("trim", short_help="Operating point for an attitude and a velocity.")
@point_options
@format_option
def trim_cmd(params_file, attitude_deg, velocity, objective, fmt) -> None:
    """Find the operating point for an attitude and an inertial velocity."""
    _, op = _operating_point(params_file, attitude_deg, velocity, objective)
    click.echo(render_op(op, fmt))


def render_op(op, fmt: str) -> str:
    from .state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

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
@click.option("--symbolic", is_flag=True, help="Print the level-hover A and B in terms of the parameters.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None, help="Write to this file.")
def linearize_cmd(params_file, attitude_deg, velocity, objective, states, fmt, symbolic, output) -> None:
    """Exact linear model (A, B) at an operating point."""
    if symbolic:
        from . import symbolic as sym

        if fmt not in ("latex", "text"):
            raise _Fail(f"--format {fmt!r} with --symbolic: expected 'latex' or 'text'")
        _emit(sym.hover_linear_model_text(fmt), output)
        return
    from .linearize import linearize

    P, op = _operating_point(params_file, attitude_deg, velocity, objective)
    lin = linearize(P, op, states=states)
    if fmt == "mat":
        if output is None:
            raise _Fail("--format mat writes a binary file: give -o FILE")
        lin.save_mat(output)
        click.echo(f"wrote {output}", err=True)
        return
    _emit(render_linear(lin, fmt), output)


def render_linear(lin, fmt: str) -> str:
    if fmt == "json":
        return lin.to_json()
    if fmt == "latex":
        return lin.to_latex()
    if fmt == "text":
        raise _Fail("--format text is only for --symbolic; use table")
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
    from .analysis import analyze
    from .linearize import linearize

    P, op = _operating_point(params_file, attitude_deg, velocity, objective)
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
@click.option("--integral", default=None, metavar="NAMES", help="Comma-separated states to integrate (LQI), e.g. xE,yE,zE.")
@click.option("--dt", type=float, default=None, help="Design a digital controller for this period, s (ZOH).")
@format_option
def lqr_cmd(params_file, attitude_deg, velocity, objective, states, integral, dt, fmt) -> None:
    """LQR / LQI gains and closed-loop poles at an operating point (Bryson weights)."""
    from .control.lqr import design_default

    P, op = _operating_point(params_file, attitude_deg, velocity, objective)
    names = None if integral is None else tuple(n.strip() for n in integral.split(","))
    design = design_default(P, op, states=states, integral=names, dt=dt)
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


@cli.command("simulate", short_help="Fly a scenario on the nonlinear model.",
             epilog=f"Scenarios: {SCENARIO_LIST}.")
@click.argument("scenario")
@controller_option
@params_option
@click.option("--actuators", type=click.Choice(["realistic", "ideal"]), default="realistic", show_default=True,
              help="realistic: rotor lag, tilt-rate limit and saturation; ideal: inputs as commanded.")
@click.option("--tilt-deg", type=float, default=10.0, show_default=True, help="Attitude of tilted-hover, deg.")
@click.option("--dt", type=float, default=1e-3, show_default=True, help="RK4 step, s.")
@click.option("--controller-dt", type=float, default=2e-3, show_default=True, help="Controller period, s.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for trajectory.csv, summary.json and plots (default out/SCENARIO).")
@format_option
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--max-deviation", default=None, metavar="NAME=VALUE,...",
              help="LQR/LQI tuning: Bryson maximum deviations of states or inputs, SI units "
                   "(e.g. xE=0.2,phi=0.1,Omega1=150); the others keep their defaults.")
@click.option("--design", "design_file", type=click.Path(dir_okay=False), default=None, metavar="LQR.JSON",
              help="Fly a saved design again (the lqr.json of a run folder): its layout, integral states, "
                   "period and weights are redesigned for this vehicle and must give the saved gains.")
@click.option("--record-every", type=int, default=1, show_default=True,
              help="Keep every N-th integration step in the trajectory files.")
@click.option("--fidelity", type=click.Choice(["quasi-static", "full"]), default="quasi-static", show_default=True,
              help="full: rotor and tilt reaction torques, J(alpha), second-order tilt servos (docs/model.md).")
@force_option
def simulate_cmd(scenario, controller, params_file, actuators, tilt_deg, dt, controller_dt, out_dir, fmt, no_plots,
                 max_deviation, design_file, record_every, fidelity, force) -> None:
    """Fly a named SCENARIO on the nonlinear model and write its outputs (exit 1 if it ends early)."""
    from ._rundir import check_target
    from .report.run_folder import write_run
    from .sim.scenarios import Scenario, run_scenario

    name = Scenario(scenario)
    P = _params(params_file)
    weights = _weights(max_deviation)
    saved = None
    if design_file is not None:
        if max_deviation is not None:
            raise _Fail("--design carries its own weights; give either --design or --max-deviation")
        saved, controller, controller_dt, weights = _saved_design(design_file, controller_dt)
    target = check_target(out_dir or f"out/{name.value}", "simulate", force=force)
    result = run_scenario(name, P, controller=controller, actuators=actuators, dt=dt, controller_dt=controller_dt,
                          tilt_deg=tilt_deg, progress=True, max_deviation=weights, record_every=record_every,
                          fidelity=fidelity)
    if saved is not None:
        _check_same_gains(design_file, saved, result.controller_object.design)
    folder = write_run(result, P, target, plots=not no_plots, force=force)
    click.echo(render_metrics(result, fmt))
    click.echo(f"wrote {folder}", err=True)
    _exit_on_early_end(result)


def _weights(text: str | None) -> dict[str, float] | None:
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
            raise _Fail(f"--max-deviation {item!r}: expected NAME=VALUE with a finite number, e.g. xE=0.2")
        out[name.strip()] = number
    return out


def _saved_design(path: str, controller_dt: float):
    """Settings of a saved ``lqr.json``: (the file's data, controller kind, period, weights)."""
    from .report._load import read_design

    d = read_design(path)
    if d.get("states") not in (None, "reduced", "seed"):
        raise _Fail(f"--design {path}: states {d.get('states')!r}: the scenarios fly designs of the reduced layout")
    integral = tuple(d.get("integral") or ())
    if integral not in ((), ("xE", "yE", "zE")):
        raise _Fail(f"--design {path}: integral {list(integral)!r}: the scenarios fly LQR or LQI on xE, yE, zE")
    kind = "lqi" if integral else "lqr"
    dt = d.get("dt")
    if dt is None:
        raise _Fail(f"--design {path}: a continuous design; the scenarios fly digital controllers (dt)")
    return d, kind, float(dt), dict(d.get("max_deviation") or {}) or None


def _check_same_gains(path: str, saved: dict, design) -> None:
    """The redesign must reproduce the saved gains (same vehicle, same settings)."""
    import numpy as np

    K = np.asarray(saved["K"], dtype=np.float64)
    if K.shape != design.K.shape:
        raise _Fail(f"--design {path}: K has shape {K.shape}, the redesign {design.K.shape}")
    err = float(np.max(np.abs(K - design.K)) / max(float(np.max(np.abs(design.K))), 1e-300))
    if err > 1e-9:
        raise _Fail(f"--design {path}: its gains differ from this vehicle's redesign by {err:.3g} (relative); "
                    "was it designed for another vehicle (--params)?")


def _exit_on_early_end(result) -> None:
    """Exit code 1 when the flight stopped before its final time (diverged, singular, ground, ...)."""
    status = result.metrics["status"]
    if status != "completed":
        click.echo(f"tiltquad: flight {result.spec.name.value} ended early: {status} ({result.trajectory.message})",
                   err=True)
        raise click.exceptions.Exit(1)


def render_metrics(result, fmt: str) -> str:
    m = result.metrics
    if fmt == "json":
        return _format.to_json({"scenario": result.spec.name.value, "controller": result.controller,
                                "status": m["status"], "message": result.trajectory.message, "metrics": m})
    rows = [(k, "-" if v is None else v) for k, v in m.items()]
    return (f"{result.spec.name.value} with {result.controller}: {result.spec.description}\n"
            f"status: {m['status']} ({result.trajectory.message})\n" + _format.table(rows, header=("metric", "value")))


@cli.command("report", short_help="One self-contained HTML page of the design and flights.")
@click.option("--from", "from_dirs", multiple=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Rebuild from earlier `simulate` output folders (repeatable); no flying.")
@click.option("--scenario", "scenarios", multiple=True, metavar="NAME",
              help=f"Fly these scenarios first (repeatable; default: translate-level and hover-recovery). "
                   f"Scenarios: {SCENARIO_LIST}.")
@controller_option
@params_option
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="out", show_default=True,
              help="Folder for report.html (and the flown scenarios' run folders).")
@click.option("--static", is_flag=True, help="Also write the figures as PNG and SVG under OUT/figures.")
@force_option
def report_cmd(from_dirs, scenarios, controller, params_file, out_dir, static, force) -> None:
    """Write OUT/report.html: one self-contained page (offline) with the whole design and its flights."""
    from .report import build_report, build_static, is_montecarlo_dir

    out = Path(out_dir)
    P = _params(params_file)
    if from_dirs:
        if scenarios:
            raise _Fail("--from rebuilds from files; give either --from or --scenario")
        folders = [Path(d) for d in from_dirs]
        for d in folders:
            if not (d / "trajectory.csv").is_file() and not is_montecarlo_dir(d):
                raise _Fail(f"--from {str(d)!r}: neither a trajectory.csv nor a Monte Carlo manifest.json there "
                            "(write one with `tiltquad simulate -o DIR` or `tiltquad montecarlo -o DIR`)")
    else:
        from ._rundir import check_target
        from .report.run_folder import write_run
        from .sim.scenarios import Scenario, run_scenario

        names = [Scenario(s) for s in (scenarios or ("translate-level", "hover-recovery"))]
        targets = [check_target(out / name.value, "simulate", force=force) for name in names]
        folders = []
        for name, target in zip(names, targets):
            result = run_scenario(name, P, controller=controller, progress=True)
            folders.append(write_run(result, P, target, force=force))
    path = build_report(folders, params=params_file or P, out=out)
    if static:
        build_static(folders, out / "figures")
    click.echo(str(path))


@cli.command("montecarlo", short_help="Fly N flights of a scenario on uncertain vehicles.",
             epilog=f"Scenarios: {SCENARIO_LIST}.")
@click.argument("scenario")
@click.option("--n", "n", type=int, required=True, help=f"Number of flights (at most {N_MAX:.0e}).")
@click.option("--uncertainty", "uncertainty_file", type=click.Path(dir_okay=False), default=None,
              help="Uncertainty TOML file (default: the shipped uncertainty-default preset).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Random seed of the sampled vehicles, winds and initial offsets (same seed, same campaign).")
@click.option("--controller", type=click.Choice([k.value for k in ControllerKind]), default="lqi", show_default=True,
              help="Designed once for the nominal vehicle. lqi has integral action and holds the reference in "
                   "the sampled steady wind and on heavier or weaker vehicles; lqr and allocation do not (a warning "
                   "says why such a campaign fails).")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="Nominal vehicle TOML file (default: the hummingbird-tilt preset).")
@click.option("--workers", type=int, default=1, show_default=True,
              help=f"Local worker processes (at most {WORKERS_MAX}).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the chunks on this Dask scheduler (tcp://HOST:PORT).")
@click.option("--chunk-size", type=int, default=None,
              help=f"Flights per chunk (default 8192; 16 with --engine loop; at most {CHUNK_SIZE_MAX:.0e} "
                   f"and {CHUNKS_MAX} chunks).")
@click.option("--resume", is_flag=True, help="Continue the run in -o DIR, reusing its complete chunks.")
@force_option
@click.option("--require", "require", type=float, default=None, metavar="RATE",
              help="Exit with status 1 if the success rate is below RATE (in [0, 1]).")
@click.option("--csv", "csv_", is_flag=True, help="Also write results.csv.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default out/montecarlo-SCENARIO).")
@click.option("--engine", type=click.Choice([e.value for e in Engine]), default="auto", show_default=True)
@click.option("--t-final", type=float, default=None, help="Override the scenario's duration, s.")
@click.option("--dt", type=float, default=1e-3, show_default=True, help="RK4 step, s.")
@click.option("--controller-dt", type=float, default=2e-3, show_default=True, help="Controller period, s.")
@click.option("--actuators", type=click.Choice([a.value for a in ActuatorModel]), default="realistic",
              show_default=True)
@click.option("--tilt-deg", type=float, default=10.0, show_default=True, help="Attitude of tilted-hover, deg.")
@click.option("--success-tol", type=float, default=None, help="Success: final position error below this, m.")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@format_option
def montecarlo_command(scenario, n, uncertainty_file, seed, controller, params_file, workers, scheduler, chunk_size,
                       resume, force, require, csv_, out_dir, engine, t_final, dt, controller_dt, actuators, tilt_deg,
                       success_tol, no_plots, fmt) -> None:
    """Fly N closed-loop flights of SCENARIO on uncertain vehicles (nominal-vehicle controller);
    write the per-sample table, summary.json and plots.

    Exit status: 0 the campaign finished (and met --require); 1 it finished, but its success
    rate is below --require (the results are written); 2 bad input, an unusable output folder
    or an unreachable scheduler (one line on stderr, nothing written); 130 interrupted (the
    chunks so far are kept: continue with --resume).
    """
    name = Scenario(scenario).value
    if require is not None and not 0.0 <= require <= 1.0:  # also refuses NaN
        raise InputError(f"--require {shown(require)}: must be a success rate in [0, 1]")
    P = _params(params_file)
    out = Path(out_dir or f"out/montecarlo-{name}")
    try:
        res = montecarlo(name, n=n, uncertainty=uncertainty_file, seed=seed, controller=controller, params=P,
                         out_dir=out, chunk_size=chunk_size, workers=workers, scheduler=scheduler, resume=resume,
                         force=force, progress=True, engine=engine, t_final=t_final, dt=dt, controller_dt=controller_dt,
                         actuators=actuators, tilt_deg=tilt_deg, success_tol=success_tol, csv=csv_,
                         plots=not no_plots)
    except KeyboardInterrupt:
        saved = _saved_chunks(out)
        click.echo(f"interrupted: {saved} saved in {out}; continue with --resume", err=True)
        raise
    if fmt == "json":
        click.echo(_format.to_json({"summary": res.summary, "files": {k: str(v) for k, v in res.files.items()}}))
    else:
        click.echo(render_summary(res.summary))
    click.echo(f"wrote {out}/ ({', '.join(sorted(p.name for p in res.files.values()))})", err=True)
    if require is not None and res.success_rate < require:
        click.echo(f"tiltquad: success rate {res.success_rate:.4f} is below the required {require:g}", err=True)
        raise click.exceptions.Exit(1)


def _saved_chunks(out: Path) -> str:
    """How many chunks an interrupted campaign left in ``out`` (for the message)."""
    try:
        doc = read_manifest(out / "manifest.json")
        return f"{len(doc['chunks'])} of {int(doc['n_chunks'])} chunks"
    except (MonteCarloError, KeyError, TypeError, ValueError):
        return "no chunks"


@cli.command("robustness", short_help="Disk margins, worst case and region of attraction of an LQR/LQI design.")
@params_option
@states_option
@click.option("--integral", default="xE,yE,zE", show_default=True, metavar="NAMES",
              help="Comma-separated states to integrate (LQI); 'none' for LQR.")
@click.option("--dt", type=float, default=None, help="Design a digital controller for this period, s (ZOH).")
@click.option("--uncertainty", "uncertainty_file", type=click.Path(dir_okay=False), default=None,
              help="Uncertainty TOML for the worst case (default: the uncertainty-default preset).")
@click.option("--flights", type=click.IntRange(1000, 10**7), default=65_536, show_default=True,
              help="Initial states flown for the sampled region of attraction.")
@click.option("--worst-samples", type=click.IntRange(5, 10**6), default=128, show_default=True,
              help="Monte Carlo samples seeding the worst-case search.")
@click.option("--worst-generations", type=click.IntRange(0, 10**4), default=20, show_default=True,
              help="Differential-evolution generations of the worst-case search.")
@click.option("--certified-samples", type=click.IntRange(16, 2**24), default=4096, show_default=True,
              help="Samples of the certified region's check.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="out/robustness",
              show_default=True, help="Output folder.")
@click.option("--force", is_flag=True, help="Replace an earlier robustness run in the output folder.")
def robustness_cmd(params_file, states, integral, dt, uncertainty_file, flights, worst_samples, worst_generations,
                   certified_samples, out_dir, force) -> None:
    """Disk margins at the actuators (per channel and simultaneous), the worst vehicle of an
    uncertainty box, the certified and sampled regions of attraction of hover; writes
    robustness.json, margins.txt, disk_margin.png and region_maps.png into -o DIR."""
    from .control.lqr import design_default
    from .montecarlo.uncertainty import load_uncertainty
    from .robustness.run import robustness_run
    from .trim import hover

    P = _params(params_file)
    names = None if integral.strip().lower() == "none" else tuple(n.strip() for n in integral.split(","))
    design = design_default(P, hover(P), states=states, integral=names, dt=dt)
    unc = None if uncertainty_file is None else load_uncertainty(uncertainty_file)
    doc = robustness_run(design, P, out_dir, uncertainty=unc, flights=flights, worst_samples=worst_samples,
                         worst_generations=worst_generations, certified_samples=certified_samples, force=force)
    click.echo(Path(out_dir, "margins.txt").read_text("utf-8").rstrip())
    w = doc["worst_case"]
    click.echo(f"worst disk margin in the uncertainty box: {w['value']:.4g} (worst Monte Carlo sample "
               f"{w['start_value']:.4g})")
    click.echo(f"sampled region: {doc['sampled_region']['fraction']:.1%} of the box recovered; "
               f"certified level c = {doc['certified_region']['c']:.4g}")
    click.echo(f"wrote {out_dir}/", err=True)


@cli.command("fly", short_help="Fly a pose trajectory file (waypoints with times and attitudes).")
@click.argument("trajectory_file", metavar="TRAJECTORY.toml", type=click.Path(dir_okay=False))
@params_option
@click.option("--actuators", type=click.Choice(["realistic", "ideal"]), default="realistic", show_default=True,
              help="realistic: rotor lag, tilt-rate limit and saturation; ideal: inputs as commanded.")
@click.option("--locked-tilts", is_flag=True,
              help="Fly the same position and heading as a standard quadcopter (tilts locked at 0).")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="out/fly", show_default=True,
              help="Run folder (trajectory.csv, summary.json, plots).")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@force_option
def fly_cmd(trajectory_file, params_file, actuators, locked_tilts, out_dir, no_plots, force) -> None:
    """Fly TRAJECTORY.toml (format: tiltquad.reference.trajectory_file) with the exact feedforward
    and gains scheduled over tilted hover; write the run folder and print the tracking errors
    (exit 1 if the flight ends early)."""
    from ._rundir import check_target
    from .reference.feedforward import feasibility
    from .reference.trajectory_file import fly_trajectory, load_trajectory
    from .report.run_folder import write_run

    trajectory = load_trajectory(trajectory_file)
    P = _params(params_file)
    target = check_target(out_dir, "simulate", force=force)
    if not locked_tilts:
        feas = feasibility(P, trajectory, step=0.02)
        if feas["saturated_times"]:
            click.echo(f"tiltquad: warning: the trajectory needs more than the actuators give from t = "
                       f"{feas['saturated_times'][0]:.3g} s ({feas['first_message']})", err=True)
    result = fly_trajectory(trajectory, P, locked_tilts=locked_tilts, actuators=actuators)
    folder = write_run(result, P, target, plots=not no_plots, force=force)
    m = result.metrics
    click.echo(f"status {m['status']}; RMS position error {100 * m['rms_position_error_m']:.4g} cm "
               f"(max {100 * m['max_position_error_m']:.4g}); RMS attitude error {m['rms_attitude_error_deg']:.4g} deg "
               f"(max {m['max_attitude_error_deg']:.4g}); saturated {100 * m['saturated_fraction']:.3g} % of the time")
    click.echo(f"wrote {folder}", err=True)
    _exit_on_early_end(result)


@cli.command("envelope", short_help="Failure table and hover margin maps (wrench-set envelope).")
@params_option
@click.option("--failed-rotor", "failed", type=click.IntRange(1, 4), multiple=True, metavar="K",
              help="A stopped rotor (repeatable); with none and no --stuck-tilt, all 22 standard cases.")
@click.option("--stuck-tilt", "stuck", multiple=True, metavar="K=DEG", help="Servo K frozen at DEG degrees (repeatable).")
@format_option
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Write the (phi, theta) margin maps here (.npz, .csv, .png).")
@click.option("--step-deg", type=click.FloatRange(0.1, 90.0), default=1.0, show_default=True,
              help="Grid step of the margin maps, degrees.")
def envelope_cmd(params_file, failed, stuck, fmt, out_dir, step_deg) -> None:
    """Print the hover-after-failure table (strict / relaxed / none, margin, attitude, inputs) and
    optionally write the strict-hover margin maps."""
    from .envelope.export import cases_for, parse_stuck_tilts, render_cases, write_maps

    P = _params(params_file)
    tilts = parse_stuck_tilts(stuck)
    cases = cases_for(P, failed, tilts)
    click.echo(render_cases(cases, P, fmt))
    if out_dir is not None:
        for path in write_maps(out_dir, P, failed, tilts, step_deg=step_deg, cases=cases):
            click.echo(f"wrote {path}", err=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI and turn user errors into one line on stderr with exit code 2."""
    previous = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _run(argv)
    finally:
        warnings.showwarning = previous


_LINE_MAX = 400  # characters of one error or warning line (a huge value in a file is cut, not echoed)


def _one_line(kind: str, text: str) -> None:
    text = " ".join(str(text).split())
    if len(text) > _LINE_MAX:
        text = text[: _LINE_MAX - 1] + "…"
    click.echo(f"tiltquad: {kind}: {text}", err=True)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line on stderr, with no source line."""
    _one_line("warning", message)


def _run(argv: list[str] | None) -> int:
    try:
        # with standalone_mode=False, click returns the code of a click.exceptions.Exit
        code = cli.main(args=argv, prog_name="tiltquad", standalone_mode=False)
        if isinstance(code, int):
            return code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        _one_line("error", "aborted")
        return 130
    except click.ClickException as exc:
        _one_line("error", exc.format_message())
        return 2
    except (TiltquadError, _Fail) as exc:
        _one_line("error", exc)
        return 2
    except OSError as exc:
        _one_line("error", f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

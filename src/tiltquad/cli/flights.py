"""Commands that fly: demo, simulate, report, montecarlo."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import click
import numpy as np

from .. import _format
from ..errors import InputError, MonteCarloError, shown
from ..montecarlo import (
    CHUNK_SIZE_MAX,
    CHUNKS_MAX,
    N_MAX,
    WORKERS_MAX,
    Engine,
    montecarlo,
    render_summary,
)
from ..montecarlo.store import read_manifest
from ..actuators import ActuatorModel
from ..sim.scenarios import ControllerKind, Scenario, make_controller
from .common import (
    SCENARIO_LIST,
    Fail,
    cli,
    controller_option,
    force_option,
    format_option,
    given_options,
    load_vehicle,
    max_deviation_option,
    params_option,
    parse_max_deviation,
)
from .special_flights import SPECIAL_LIST


@cli.command("demo", short_help="The main job, as `make demo` runs it.")
@params_option
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="out", show_default=True,
              help="Folder for the flights' run folders and report.html.")
@force_option
def demo_cmd(params_file: str | None, out_dir: str, force: bool) -> None:
    """The main job: params -> equations -> trim -> linearize -> analyze -> LQR -> fly -> report."""
    from .._rundir import check_target
    from ..analysis import analyze
    from ..control.lqr import design_default
    from ..linearize import linearize
    from ..report.run_folder import write_run
    from ..sim.scenarios import run_scenario
    from ..trim import hover

    P = load_vehicle(params_file)
    out = Path(_given_folder(out_dir))
    flights = ("translate-level", "hover-recovery")
    targets = [check_target(out / name, "simulate", force=force) for name in flights]
    from ..report.html import check_report_target

    check_report_target(out, force=force)  # before anything flies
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
    from ..report import build_report

    report = build_report(folders, params=params_file, out=out, force=force)  # the runs' vehicle
    click.echo(f"5. report     {report} ({report.stat().st_size / 1e6:.1f} MB; run folders: "
               f"{', '.join(str(f) for f in folders)})")



@cli.command("simulate", short_help="Fly a scenario on the nonlinear model.",
             epilog=f"Scenarios: {SCENARIO_LIST}; {SPECIAL_LIST}.")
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
@max_deviation_option
@click.option("--design", "design_file", type=click.Path(dir_okay=False), default=None, metavar="LQR.JSON",
              help="Fly a saved design again (the lqr.json of a run folder): its layout, integral states, "
                   "period and weights are redesigned for this vehicle and must give the saved gains.")
@click.option("--record-every", type=int, default=1, show_default=True,
              help="Keep every N-th integration step in the trajectory files.")
@click.option("--fidelity", type=click.Choice(["quasi-static", "full"]), default="quasi-static", show_default=True,
              help="full: rotor and tilt reaction torques, J(alpha), second-order tilt servos (docs/model.md).")
@click.option("--rotor", type=int, default=None, metavar="K", help="rotor-failure: the rotor (1..4) that stops at 1 s.")
@click.option("--servo", type=int, default=None, metavar="K", help="servo-stuck: the servo (1..4) that freezes at 1 s.")
@click.option("--detection-delay", type=float, default=None,
              help="rotor-failure, servo-stuck: time from the fault to the reconfiguration, s (default 0.02).")
@click.option("--hover-kind", type=click.Choice(["strict", "relaxed"]), default=None,
              help="rotor-failure, servo-stuck: recover to the strict or the relaxed (spinning) hover "
                   "(default: relaxed after a rotor failure, strict after a stuck servo).")
@click.option("--locked-tilts", is_flag=True, help="pose-circle, pose-inspect: fly as a standard quadcopter.")
@force_option
def simulate_cmd(scenario, controller, params_file, actuators, tilt_deg, dt, controller_dt, out_dir, fmt, no_plots,
                 max_deviation, design_file, record_every, fidelity, rotor, servo, detection_delay, hover_kind,
                 locked_tilts, force) -> None:
    """Fly a named SCENARIO on the nonlinear model and write its outputs (exit 1 if it ends early)."""
    from .._rundir import check_target
    from ..report.run_folder import write_run
    from ..report.static import PlotWorker
    from ..sim.scenarios import Scenario, run_scenario
    from .special_flights import SPECIAL_SCENARIOS, check_special_options, fly_special

    _check_tilt_deg(scenario)
    _check_controller_dt(controller_dt, controller)
    actuator = check_special_options(scenario, rotor=rotor, servo=servo, detection_delay=detection_delay,
                                     hover_kind=hover_kind, locked_tilts=locked_tilts)
    if scenario in SPECIAL_SCENARIOS:
        given = bool(given_options("controller"))
        if max_deviation is not None or design_file is not None or (given and scenario.startswith("pose")):
            raise Fail(f"{scenario}: flies its own controller design (no --max-deviation, --design"
                       f"{', --controller' if scenario.startswith('pose') else ''})")
        P = load_vehicle(params_file)
        target = check_target(f"out/{scenario}" if out_dir is None else out_dir, "simulate", force=force)
        with contextlib.nullcontext() if no_plots else PlotWorker() as worker:
            result, faults = fly_special(scenario, P, actuator=actuator, controller=controller if given else "lqi",
                                         actuators=actuators, dt=dt, controller_dt=controller_dt,
                                         record_every=record_every, fidelity=fidelity,
                                         detection_delay=detection_delay, hover_kind=hover_kind,
                                         locked_tilts=locked_tilts)
            folder = write_run(result, P, target, plots=not no_plots, force=force, faults=faults, plot_worker=worker)
        click.echo(render_metrics(result, fmt))
        click.echo(f"wrote {folder}", err=True)
        exit_on_early_end(result)
        return
    if scenario not in {s.value for s in Scenario}:
        raise Fail(f"unknown scenario {scenario!r}; choices: {', '.join(repr(s.value) for s in Scenario)}, "
                   f"{', '.join(repr(s) for s in SPECIAL_SCENARIOS)}")
    name = Scenario(scenario)
    P = load_vehicle(params_file)
    weights = parse_max_deviation(max_deviation)
    if weights is not None and controller == "allocation":
        raise Fail("--max-deviation: the weights of the LQR family; the allocation controller has none")
    saved = None
    if design_file is not None:
        if max_deviation is not None:
            raise Fail("--design carries its own weights; give either --design or --max-deviation")
        given = given_options("controller", "controller_dt")
        if given:
            raise Fail(f"--design carries its own controller and period; give either --design or {' and '.join(given)}")
        saved, controller, controller_dt, weights = _saved_design(design_file, controller_dt)
        try:  # the file's period and weights, checked (and named as its) before the flight
            make_controller(controller, P, dt=controller_dt, max_deviation=weights)
        except InputError as exc:
            raise Fail(f"--design {design_file}: {exc}") from None
    target = check_target(f"out/{name.value}" if out_dir is None else out_dir, "simulate", force=force)
    # Another process imports matplotlib while this one flies, then draws the plots (two at once).
    with contextlib.nullcontext() if no_plots else PlotWorker() as worker:
        result = run_scenario(name, P, controller=controller, actuators=actuators, dt=dt, controller_dt=controller_dt,
                              tilt_deg=tilt_deg, progress=True, max_deviation=weights, record_every=record_every,
                              fidelity=fidelity)
        if saved is not None:
            _check_same_gains(design_file, saved, result.controller_object.design)
        folder = write_run(result, P, target, plots=not no_plots, force=force, plot_worker=worker)
    click.echo(render_metrics(result, fmt))
    click.echo(f"wrote {folder}", err=True)
    exit_on_early_end(result)


def _relative(path, folder) -> str:
    """``path`` below ``folder`` as a relative path (``plots/x.png``), else as it is."""
    try:
        return Path(path).relative_to(folder).as_posix()
    except ValueError:
        return str(path)


def _given_folder(out_dir: str) -> str:
    """``-o`` as given; an empty one is refused (it read as the default folder)."""
    if not out_dir.strip():
        raise Fail(f"-o {out_dir!r}: an empty path; give a folder")
    return out_dir


def _check_controller_dt(controller_dt: float, controller: str) -> None:
    """``--controller-dt`` checked as itself (the LQR design's error named its ``dt``, which reads
    as ``--dt``)."""
    from ..control.lqr import DT_RANGE

    if not (math.isfinite(controller_dt) and controller_dt > 0.0):
        raise Fail(f"--controller-dt {controller_dt!r}: must be a finite number of seconds > 0")
    if controller in ("lqr", "lqi") and not DT_RANGE[0] <= controller_dt <= DT_RANGE[1]:
        raise Fail(f"--controller-dt {controller_dt!r}: the LQR's period must be from {DT_RANGE[0]:g} to "
                   f"{DT_RANGE[1]:g} s")


def _check_tilt_deg(scenario: str) -> None:
    """``--tilt-deg`` given for a scenario that flies no tilt: a one-line error (never ignored)."""
    if given_options("tilt_deg") and scenario != Scenario.TILTED_HOVER.value:
        raise Fail(f"--tilt-deg: only tilted-hover flies a tilt (not {scenario})")


def _saved_design(path: str, controller_dt: float):
    """Settings of a saved ``lqr.json``: (the file's data, controller kind, period, weights)."""
    from ..report._load import read_design

    d = read_design(path)
    if d.get("states") not in (None, "reduced", "seed"):
        raise Fail(f"--design {path}: states {d.get('states')!r}: the scenarios fly designs of the reduced layout")
    integral = tuple(d.get("integral") or ())
    if integral not in ((), ("xE", "yE", "zE")):
        raise Fail(f"--design {path}: integral {list(integral)!r}: the scenarios fly LQR or LQI on xE, yE, zE")
    kind = "lqi" if integral else "lqr"
    dt = d.get("dt")
    if dt is None:
        raise Fail(f"--design {path}: a continuous design; the scenarios fly digital controllers (dt)")
    return d, kind, float(dt), dict(d.get("max_deviation") or {}) or None


def _check_same_gains(path: str, saved: dict, design) -> None:
    """The redesign must reproduce the saved gains (same vehicle, same settings)."""
    import numpy as np

    K = np.asarray(saved["K"], dtype=np.float64)
    if K.shape != design.K.shape:
        raise Fail(f"--design {path}: K has shape {K.shape}, the redesign {design.K.shape}")
    err = float(np.max(np.abs(K - design.K)) / max(float(np.max(np.abs(design.K))), 1e-300))
    if err > 1e-9:
        raise Fail(f"--design {path}: its gains differ from this vehicle's redesign by {err:.3g} (relative); "
                    "was it designed for another vehicle (--params)?")


def _name(result) -> str:
    return str(getattr(result.spec.name, "value", result.spec.name))


def exit_on_early_end(result) -> None:
    """Exit code 1 when the flight stopped before its final time (diverged, singular, ground, ...)."""
    status = result.metrics["status"]
    if status != "completed":
        click.echo(f"tiltquad: flight {_name(result)} ended early: {status} ({result.trajectory.message})",
                   err=True)
        raise click.exceptions.Exit(1)


def render_metrics(result, fmt: str) -> str:
    m = result.metrics
    if fmt == "json":
        return _format.to_json({"scenario": _name(result), "controller": result.controller,
                                "status": m["status"], "message": result.trajectory.message, "metrics": m})
    rows = [(f"{k}.{j}" if isinstance(v, dict) else k, "-" if w is None else w)
            for k, v in m.items() for j, w in (v.items() if isinstance(v, dict) else [(None, v)])]
    return (f"{_name(result)} with {result.controller}: {result.spec.description}\n"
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
    from ..report import build_report, build_static, is_montecarlo_dir
    from ..report.html import check_report_target

    out = Path(_given_folder(out_dir))
    P = load_vehicle(params_file)
    check_report_target(out, force=force)  # before anything flies
    if from_dirs:
        if scenarios:
            raise Fail("--from rebuilds from files; give either --from or --scenario")
        folders = [Path(d) for d in from_dirs]
        from ..report.allocation_section import is_allocation_dir
        from ..report.envelope_section import is_envelope_dir
        from ..report.robustness_section import is_robustness_dir

        kinds = (is_montecarlo_dir, is_envelope_dir, is_robustness_dir, is_allocation_dir)
        for d in folders:
            if not (d / "trajectory.csv").is_file() and not any(is_kind(d) for is_kind in kinds):
                raise Fail(f"--from {str(d)!r}: no result the report reads there (trajectory.csv, or the "
                           "folder of `tiltquad montecarlo`, `envelope`, `robustness` or an allocation comparison)")
    else:
        from .._rundir import check_target
        from ..report.run_folder import write_run
        from ..sim.scenarios import Scenario, run_scenario

        names = [Scenario(s) for s in (scenarios or ("translate-level", "hover-recovery"))]
        targets = [check_target(out / name.value, "simulate", force=force) for name in names]
        folders = []
        for name, target in zip(names, targets):
            result = run_scenario(name, P, controller=controller, progress=True)
            folders.append(write_run(result, P, target, force=force))
    # the vehicle of the runs (their summary.json), or of the --params file, never the default silently
    path = build_report(folders, params=params_file, out=out, force=force)
    if static and not build_static(folders, out / "figures"):
        click.echo("note: --static: none of the folders is a flight (simulate or fly run); no figures drawn", err=True)
    click.echo(str(path))


@cli.command("montecarlo", short_help="Fly N flights of a scenario on uncertain vehicles.",
             epilog=f"Scenarios: {SCENARIO_LIST}.")
@click.argument("scenario")
@click.option("--n", "n", type=click.IntRange(1, N_MAX), required=True, help=f"Number of flights (at most {N_MAX:.0e}).")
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
@click.option("--workers", type=click.IntRange(1, WORKERS_MAX), default=1, show_default=True,
              help=f"Local worker processes (at most {WORKERS_MAX}).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the chunks on this Dask scheduler (tcp://HOST:PORT).")
@click.option("--chunk-size", type=click.IntRange(1, CHUNK_SIZE_MAX), default=None,
              help=f"Flights per chunk (default 8192; 16 with --engine loop; at most {CHUNK_SIZE_MAX:.0e} "
                   f"and {CHUNKS_MAX} chunks).")
@click.option("--resume", is_flag=True, help="Continue the run in -o DIR, reusing its complete chunks.")
@force_option
@click.option("--require", "require", type=float, default=None, metavar="RATE",
              help="Exit with status 1 if the success rate is below RATE (in [0, 1]).")
@click.option("--csv", "csv_", is_flag=True, help="Also write results.csv.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default out/montecarlo-SCENARIO).")
@click.option("--engine", type=click.Choice([e.value for e in Engine]), default="auto", show_default=True,
              help="batch: the compiled batch simulator over each chunk; loop: one tq.simulate per flight (the "
                   "reference); auto: batch where it flies the controller, else loop.")
@click.option("--t-final", type=click.FloatRange(0.0, min_open=True), default=None,
              help="Override the scenario's duration, s (a multiple of --dt).")
@click.option("--dt", type=float, default=1e-3, show_default=True, help="RK4 step, s.")
@click.option("--controller-dt", type=float, default=2e-3, show_default=True, help="Controller period, s.")
@click.option("--actuators", type=click.Choice([a.value for a in ActuatorModel]), default="realistic",
              show_default=True, help="realistic: rotor lag, tilt-rate limit and saturation; ideal: inputs as commanded.")
@click.option("--tilt-deg", type=float, default=10.0, show_default=True, help="Attitude of tilted-hover, deg.")
@click.option("--success-tol", type=click.FloatRange(0.0, min_open=True), default=None,
              help="Success: final position error below this, m.")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--fidelity", type=click.Choice(["quasi-static", "full"]), default="quasi-static", show_default=True,
              help="full: rotor and tilt reaction torques, J(alpha), second-order tilt servos (docs/model.md); "
                   "part of the run (--resume refuses the other).")
@format_option
def montecarlo_command(scenario, n, uncertainty_file, seed, controller, params_file, workers, scheduler, chunk_size,
                       resume, force, require, csv_, out_dir, engine, t_final, dt, controller_dt, actuators, tilt_deg,
                       success_tol, no_plots, fidelity, fmt) -> None:
    """Fly N closed-loop flights of SCENARIO on uncertain vehicles (nominal-vehicle controller);
    write the per-sample table, summary.json and plots.

    Exit status: 0 the campaign finished (and met --require); 1 it finished, but its success
    rate is below --require (the results are written); 2 bad input, an unusable output folder
    or an unreachable scheduler (one line on stderr, nothing written); 130 interrupted (the
    chunks so far are kept: continue with --resume).
    """
    from .special_flights import SPECIAL_SCENARIOS

    if scenario in SPECIAL_SCENARIOS and scenario != "servo-stuck":
        raise Fail(f"{scenario}: its campaign is `tiltquad montecarlo-special {scenario}`")
    if scenario == "servo-stuck":
        raise Fail("servo-stuck: no Monte Carlo campaign flies it (montecarlo-special has rotor-failure and the "
                   "pose flights); fly it once with `tiltquad simulate servo-stuck --servo K`")
    if resume and force:
        raise Fail("give either --resume (continue the run in -o DIR) or --force (replace what is in it), not both")
    name = Scenario(scenario).value
    _check_tilt_deg(name)
    if require is not None and not 0.0 <= require <= 1.0:  # also refuses NaN
        raise InputError(f"--require {shown(require)}: must be a success rate in [0, 1]")
    P = load_vehicle(params_file)
    out = Path(f"out/montecarlo-{name}" if out_dir is None else _given_folder(out_dir))
    if resume and not out.exists():
        click.echo(f"note: --resume: nothing to resume in {str(out)!r}; starting a new campaign there", err=True)
    try:
        res = montecarlo(name, n=n, uncertainty=uncertainty_file, seed=seed, controller=controller, params=P,
                         out_dir=out, chunk_size=chunk_size, workers=workers, scheduler=scheduler, resume=resume,
                         force=force, progress=True, engine=engine, t_final=t_final, dt=dt, controller_dt=controller_dt,
                         actuators=actuators, tilt_deg=tilt_deg, success_tol=success_tol, csv=csv_,
                         plots=not no_plots, fidelity=fidelity)
    except KeyboardInterrupt:
        saved = _saved_chunks(out)
        click.echo(f"interrupted: {saved} saved in {out}; continue with --resume", err=True)
        raise
    if fmt == "json":
        click.echo(_format.to_json({"summary": res.summary, "files": {k: str(v) for k, v in res.files.items()}}))
    else:
        click.echo(render_summary(res.summary))
    click.echo(f"wrote {out}/ ({', '.join(sorted(_relative(p, out) for p in res.files.values()))})", err=True)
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


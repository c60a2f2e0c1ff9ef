"""Commands of the vehicle studies: robustness, fly (pose trajectories), envelope."""

from __future__ import annotations

from pathlib import Path

import click

from .common import (
    Fail,
    cli,
    force_option,
    format_option,
    given_options,
    integral_names,
    load_vehicle,
    params_option,
    states_option,
)
from .flights import exit_on_early_end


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
@force_option
def robustness_cmd(params_file, states, integral, dt, uncertainty_file, flights, worst_samples, worst_generations,
                   certified_samples, out_dir, force) -> None:
    """Disk margins at the actuators (per channel and simultaneous), the worst vehicle of an
    uncertainty box, the certified and sampled regions of attraction of hover; writes
    robustness.json, margins.txt, disk_margin.png and region_maps.png into -o DIR."""
    from ..control.lqr import design_default
    from ..montecarlo.uncertainty import load_uncertainty
    from ..robustness.run import robustness_run
    from ..trim import hover

    P = load_vehicle(params_file)
    design = design_default(P, hover(P), states=states, integral=integral_names(integral), dt=dt)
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
    from .._rundir import check_target
    from ..reference.trajectory_file import fly_trajectory, load_trajectory
    from ..report.run_folder import write_run
    from .special_flights import check_before_flying

    trajectory = load_trajectory(trajectory_file)
    P = load_vehicle(params_file)
    target = check_target(out_dir, "simulate", force=force)
    check_before_flying(P, trajectory, locked_tilts=locked_tilts)
    result = fly_trajectory(trajectory, P, locked_tilts=locked_tilts, actuators=actuators)
    folder = write_run(result, P, target, plots=not no_plots, force=force)
    m = result.metrics
    click.echo(f"status {m['status']}; RMS position error {100 * m['rms_position_error_m']:.4g} cm "
               f"(max {100 * m['max_position_error_m']:.4g}); RMS attitude error {m['rms_attitude_error_deg']:.4g} deg "
               f"(max {m['max_attitude_error_deg']:.4g}); saturated {100 * m['saturated_fraction']:.3g} % of the time")
    click.echo(f"wrote {folder}", err=True)
    exit_on_early_end(result)


@cli.command("envelope", short_help="Failure table and hover margin maps (wrench-set envelope).")
@params_option
@click.option("--failed-rotor", "failed", type=click.IntRange(1, 4), multiple=True, metavar="K",
              help="A stopped rotor (repeatable); with none and no --stuck-tilt, all 22 standard cases.")
@click.option("--stuck-tilt", "stuck", multiple=True, metavar="K=DEG", help="Servo K frozen at DEG degrees (repeatable).")
@format_option
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Write the (phi, theta) margin maps here (.npz, .csv, .png).")
@click.option("--step-deg", type=click.FloatRange(0.25, 90.0), default=1.0, show_default=True,
              help="Grid step of the margin maps (with -o), degrees.")
@force_option
def envelope_cmd(params_file, failed, stuck, fmt, out_dir, step_deg, force) -> None:
    """Print the hover-after-failure table (strict / relaxed / none, margin, attitude, inputs) and
    optionally write the strict-hover margin maps."""
    from .._rundir import check_target
    from ..envelope.export import (cases_for, check_stuck_tilts, is_envelope_folder, parse_stuck_tilts,
                                   render_cases, write_maps)

    if out_dir is None and given_options("step_deg", "force"):
        raise Fail(f"{', '.join(given_options('step_deg', 'force'))} applies to the margin maps: give -o DIR too")
    P = load_vehicle(params_file)
    tilts = parse_stuck_tilts(stuck)
    check_stuck_tilts(tilts, P)
    if out_dir is not None:
        check_target(out_dir, "envelope", force=force, legacy=is_envelope_folder)  # before the table is computed
    cases = cases_for(P, failed, tilts)
    click.echo(render_cases(cases, P, fmt))
    if out_dir is not None:
        for path in write_maps(out_dir, P, failed, tilts, step_deg=step_deg, cases=cases, force=force):
            click.echo(f"wrote {path}", err=True)



@cli.command("montecarlo-special", short_help="Monte Carlo of a rotor failure or a pose flight (recovery/success rate).")
@click.argument("flight", type=click.Choice(["rotor-failure", "pose-circle", "pose-inspect"]))
@click.option("--n", "n", type=click.IntRange(1, 10**7), required=True, help="Number of flights.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True,
              help="Random seed of the sampled vehicles, winds and initial offsets (same seed, same campaign).")
@params_option
@click.option("--engine", type=click.Choice(["batch", "loop"]), default=None,
              help="rotor-failure: compiled batch (strict hover only) or one tq.simulate per flight "
                   "(default: loop for the relaxed hover, batch for the strict one).")
@click.option("--hover-kind", type=click.Choice(["strict", "relaxed"]), default=None,
              help="rotor-failure: the post-failure hover (default: strict with --engine batch, else relaxed; "
                   "relaxed needs --engine loop).")
@click.option("--workers", type=click.IntRange(1, 256), default=1, show_default=True,
              help="rotor-failure, loop engine: local worker processes.")
@click.option("--fidelity", type=click.Choice(["quasi-static", "full"]), default="full", show_default=True,
              help="pose flights: the model flown (rotor-failure flies quasi-static).")
@click.option("--require", type=click.FloatRange(0.0, 1.0), default=None, metavar="RATE",
              help="Exit with status 1 if the recovery/success rate is below RATE.")
@click.option("--uncertainty", "uncertainty_file", type=click.Path(dir_okay=False), default=None,
              help="Uncertainty TOML (default: the uncertainty-default preset; e.g. one without "
                   "initial.xE/yE/zE to test pose tracking from the trajectory's start).")
# default = montecarlo.special.POSE_JOIN_S (a test checks; the module is imported only when used)
@click.option("--join", "join", type=click.FloatRange(0.0, 60.0), default=2.0, show_default=True,
              metavar="SECONDS", help="pose flights: join the trajectory from each flight's start over this "
                                      "long (JoinedReference, as a planner would); 0: command the trajectory "
                                      "from t = 0 and measure the start offset as tracking error.")
@format_option
def montecarlo_special_cmd(flight, n, seed, params_file, engine, hover_kind, workers, fidelity, require,
                           uncertainty_file, join, fmt) -> None:
    """Fly N flights of FLIGHT on the default uncertainty (or --uncertainty) with a controller
    designed for the nominal vehicle (tiltquad.montecarlo.special) and print the rate with its
    Wilson interval."""
    import importlib

    from .._format import to_json
    from ..montecarlo.uncertainty import load_uncertainty

    given = given_options(*(("engine", "hover_kind", "workers") if flight != "rotor-failure" else ("fidelity", "join")))
    if given:
        raise Fail(f"{flight}: {', '.join(given)} {'is' if len(given) == 1 else 'are'} for "
                   f"{'rotor-failure' if flight != 'rotor-failure' else 'the pose flights'} only")
    special = importlib.import_module("tiltquad.montecarlo.special")
    P = load_vehicle(params_file)
    unc = None if uncertainty_file is None else load_uncertainty(uncertainty_file)
    if flight == "rotor-failure":
        kind = hover_kind or ("strict" if engine == "batch" else "relaxed")  # the engine's own hover by default
        res = special.failure_campaign(n, params=P, seed=seed, engine=engine, hover_kind=kind, uncertainty=unc,
                                       workers=workers)
    else:
        res = special.pose_campaign(n, name=flight, params=P, seed=seed, fidelity=fidelity, uncertainty=unc,
                                    join=join)
    s = res.summary
    if fmt == "json":
        click.echo(to_json(s))
    else:
        lo, hi = s["wilson_95"]
        click.echo(f"{flight}: {s['k']} of {s['n']} {s['success_label']} ({100 * s['rate']:.2f} %, 95 % Wilson "
                   f"[{100 * lo:.2f}, {100 * hi:.2f}] %)")
        if "survived" in s:
            click.echo(f"survived (flying, no ground contact, {s['after_s']:g} s after the failure): "
                       f"{s['survived']['k']} of {s['n']}; per rotor: " + ", ".join(
                           f"{r}: {v['survived']['k']}/{v['survived']['n']}" for r, v in s["per_rotor"].items()))
        else:
            q = s["rms_position_error_m"]
            click.echo(f"joined from each start over {s['join_s']:g} s" if s["join_s"] else
                       "commanded from t = 0 (no join): the start offsets count as tracking error")
            click.echo(f"RMS position error p50 {100 * q['p50']:.3g} cm, p95 {100 * q['p95']:.3g} cm, max "
                       f"{100 * q['max']:.3g} cm; {s['timing']['vehicle_steps_per_s']:.3g} vehicle-steps/s")
            if s.get("success_ceiling"):
                c = s["success_ceiling"]
                click.echo(f"at most {100 * c['rate']:.2f} % can succeed: the start offsets of {c['n'] - c['k']} flights "
                           "put their RMS floor (pose_rms_floor: ideal actuators, free thrust direction) above the tolerance")
    if require is not None and s["rate"] < require:
        click.echo(f"tiltquad: rate {s['rate']:.4f} is below the required {require:g}", err=True)
        raise click.exceptions.Exit(1)

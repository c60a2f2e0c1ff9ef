"""Write a flown scenario to a folder: the files ``tiltquad simulate`` produces and the report reads.

``DIR/trajectory.csv`` (names with units), ``DIR/trajectory.npz`` (exact, for reloading),
``DIR/summary.json`` (scenario, controller, status, events, metrics, parameters, settings), and for
the LQR family the design behind it: ``linear.json`` (the linear model), ``lqr.json`` (gains and
poles), ``analysis.json`` (controllability), ``linear_vs_nonlinear.csv`` (the closed loop of both
models from a small perturbation), and PNG plots under ``DIR/plots/`` (:func:`tiltquad.report.build_static`).
A flight through actuator faults records them in ``summary.json`` (``faults``: kind, rotor, time;
``recovery``: the recovery measures of :func:`tiltquad.sim.faults.run_failure_scenario`); a flight
of a pose trajectory (``tiltquad fly``, ``pose-circle``, ``pose-inspect``) writes the pose it is
judged against, sampled at the trajectory's times, as ``pose_reference.csv`` (``t``, ``xE yE zE``,
``phi theta psi``; for the locked-tilt quadcopter the commanded pose, not the attitude it flies).
The writer lives beside its reader (:mod:`tiltquad.report._load`), so the two keep one format.

The whole folder is written into a temporary sibling and swapped into place at the end
(:func:`tiltquad._rundir.staged_folder`), with the marker ``tiltquad-run.json`` written last: a
reader sees the previous run or this one, never a mixture, no file of an earlier run (another
controller's ``lqr.json``, old plots) survives, and a run killed mid-write leaves the old folder as
it was. A folder that is not empty and is not a ``simulate`` run is refused unless ``force``.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from .._format import to_json
from .._io import atomic_write_text
from .._rundir import check_target, staged_folder
from ..params import VehicleParams
from ..sim.scenarios import ScenarioResult
from ._load import POSE, TRAJECTORY, trajectory_table

__all__ = ["write_run", "PERTURBATION", "POSE_FILE", "POSE_COLUMNS"]

#: The pose reference of a pose flight, and its columns (names with units).
POSE_FILE = POSE
POSE_COLUMNS = ("t [s]", "xE [m]", "yE [m]", "zE [m]", "phi [rad]", "theta [rad]", "psi [rad]")

#: Initial deviation for the linear-vs-nonlinear comparison: 2° of roll and pitch, 5 cm in each axis.
PERTURBATION = {"phi": np.radians(2.0), "theta": np.radians(2.0), "xE": 0.05, "yE": 0.05, "zE": 0.05}


def write_run(result: ScenarioResult, params: VehicleParams, folder: str | os.PathLike, *, plots: bool = True,
              force: bool = False, faults=(), plot_worker=None) -> Path:
    """Write ``result`` as the run folder ``folder`` (replacing an earlier ``simulate`` run there);
    returns the folder. ``faults`` (RotorFailure / ServoStuck, :mod:`tiltquad.sim.faults`) are the
    actuator faults the flight went through, recorded for the report. ``plot_worker``: a
    :class:`~tiltquad.report.static.PlotWorker` that draws the plots meanwhile, the flight's from
    the moment the trajectory is written (the command line lends one; the files are the same).

    Raises :class:`~tiltquad.errors.InputError` when ``folder`` exists, is not empty and is not a
    ``simulate`` run, unless ``force``."""
    folder = check_target(folder, "simulate", force=force)
    with staged_folder(folder, "simulate") as tmp:
        try:
            _write_files(result, params, tmp, plots=plots, faults=tuple(faults), plot_worker=plot_worker)
        except BaseException:
            if plot_worker is not None:  # its children draw into tmp: end them before tmp is removed
                plot_worker.close()
            raise
    return folder


def _fault_records(result: ScenarioResult, faults) -> list[dict]:
    """``summary.json``'s ``faults``: kind, rotor (1..4), time (s), and when the controller
    reconfigured (s, :class:`~tiltquad.sim.faults.ReconfiguringController`)."""
    from ..sim.faults import RotorFailure

    switch = getattr(result.controller_object, "t_switch", None)
    return [{"kind": "rotor-failure" if isinstance(f, RotorFailure) else "servo-stuck", "rotor": int(f.rotor),
             "time": float(f.time), **({"reconfigured_s": float(switch)} if switch is not None else {})}
            for f in faults]


def _write_pose(result: ScenarioResult, folder: Path) -> None:
    """``pose_reference.csv`` for a flight whose reference carries a pose (module docstring)."""
    pose = getattr(result.spec.reference, "pose", None)
    if pose is None:
        return
    t = result.trajectory.t
    rows = np.empty((len(t), 7))
    for k, tk in enumerate(t):
        s = pose.sample(float(tk))
        rows[k, 0], rows[k, 1:4], rows[k, 4:7] = tk, s.position, s.euler
    buf = io.StringIO()
    np.savetxt(buf, rows, delimiter=",", header=",".join(POSE_COLUMNS), comments="", fmt="%.17g")
    atomic_write_text(folder / POSE_FILE, buf.getvalue())


def _write_files(result: ScenarioResult, params: VehicleParams, folder: Path, *, plots: bool, faults=(),
                 plot_worker=None) -> None:
    from ..analysis import analyze
    from ..control.lqr import LQRController
    from ..sim.linear import linear_vs_nonlinear

    traj = result.trajectory
    traj.save(folder / "trajectory.npz")
    # the figures' table, as read_csv will read the CSV written below
    table = trajectory_table(traj, folder / TRAJECTORY) if plots else None
    # Nested measures (a failure flight's "recovery") sit beside the scalar metrics.
    metrics = {k: v for k, v in result.metrics.items() if not isinstance(v, dict)}
    nested = {k: v for k, v in result.metrics.items() if isinstance(v, dict)}
    summary = {
        "scenario": str(getattr(result.spec.name, "value", result.spec.name)), "description": result.spec.description,
        "controller": result.controller, "status": result.metrics["status"], "message": traj.message,
        "metrics": metrics, **nested, "events": [e.to_dict() for e in traj.events],
        "saturation_time_s": dict(zip(traj.input_names, traj.saturation_time.tolist())),
        "params": params.to_dict(), "settings": dict(traj.settings),
    }
    fault_records = {"faults": _fault_records(result, faults)} if faults else {}
    _write_pose(result, folder)
    if plots and plot_worker is not None:  # the flight's figures read the files so far: they start now
        from .static import lend_worker

        atomic_write_text(folder / "summary.json", to_json({**summary, **fault_records}))
        lend_worker(plot_worker, folder, folder / "plots", formats=("png",), trajectory=table)
    traj.to_csv(folder / TRAJECTORY)  # after the lend: the worker reads the .npz, it need not wait for this
    ctrl = result.controller_object
    if isinstance(ctrl, LQRController):
        d = ctrl.design
        lin = d.linear_model
        atomic_write_text(folder / "linear.json", lin.to_json())
        atomic_write_text(folder / "lqr.json", to_json(d.to_dict()))
        atomic_write_text(folder / "analysis.json", to_json(analyze(lin).to_dict()))
        dx0 = np.array([PERTURBATION.get(n, 0.0) for n in lin.state_names])
        cmp = linear_vs_nonlinear(params, ctrl, dx0, t_final=3.0, dt=traj.settings.get("dt", 1e-3))
        cols = cmp.columns()
        buf = io.StringIO()
        np.savetxt(buf, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="",
                   fmt="%.17g")
        atomic_write_text(folder / "linear_vs_nonlinear.csv", buf.getvalue())
        summary["linear_vs_nonlinear_max_error"] = cmp.max_error
    summary.update(fault_records)
    atomic_write_text(folder / "summary.json", to_json(summary))
    if plots:
        from .static import build_static

        build_static([folder], folder / "plots", formats=("png",), subfolders=False, worker=plot_worker,
                     trajectory=table)

"""``tiltquad simulate`` of the scenarios outside :class:`~tiltquad.sim.scenarios.Scenario`: the
failure scenarios (``rotor-failure --rotor K``, ``servo-stuck --servo K``, :mod:`tiltquad.sim.faults`)
and the full-pose ones (``pose-circle``, ``pose-inspect``, :mod:`tiltquad.reference.scenarios`).

The options that only some scenarios take are checked here, each bad one refused in one line
naming it (exit 2).
"""

from __future__ import annotations

from ..sim.faults import DETECTION_DELAY, FAILURE_SCENARIOS, failure_scenario, run_failure_scenario
from ..sim.scenarios import POSE_SCENARIOS
from .common import Fail

__all__ = ["SPECIAL_SCENARIOS", "SPECIAL_LIST", "check_special_options", "fly_special"]

#: Scenario names ``simulate`` flies besides the Scenario enum.
SPECIAL_SCENARIOS = FAILURE_SCENARIOS + POSE_SCENARIOS
SPECIAL_LIST = ("rotor-failure --rotor K (hover at 3 m, rotor K = 1..4 stops at 1 s), servo-stuck --servo K "
                "(servo K freezes at 1 s), pose-circle, pose-inspect (full-pose flights; --locked-tilts for the "
                "standard quadcopter)")


def _actuator(value, flag: str) -> int | None:
    if value is None:
        return None
    if not 1 <= value <= 4:
        raise Fail(f"{flag} {value}: must be a rotor number 1..4")
    return int(value)


def check_special_options(name: str, *, rotor, servo, detection_delay, hover_kind, locked_tilts) -> int | None:
    """The failed actuator's number for ``name`` (None for a pose scenario); Fail on an option
    the scenario does not take or a bad value."""
    rotor, servo = _actuator(rotor, "--rotor"), _actuator(servo, "--servo")
    failure_only = [(rotor is not None, "--rotor"), (servo is not None, "--servo"),
                    (detection_delay is not None, "--detection-delay"), (hover_kind is not None, "--hover-kind")]
    if name not in SPECIAL_SCENARIOS:
        given = [flag for present, flag in failure_only + [(locked_tilts, "--locked-tilts")] if present]
        if given:
            raise Fail(f"{given[0]}: only for the scenarios rotor-failure, servo-stuck (and --locked-tilts for "
                       f"pose-circle, pose-inspect), not {name}")
        return None
    if name in POSE_SCENARIOS:
        given = [flag for present, flag in failure_only if present]
        if given:
            raise Fail(f"{given[0]}: only for rotor-failure and servo-stuck, not {name}")
        return None
    if locked_tilts:
        raise Fail(f"--locked-tilts: only for pose-circle and pose-inspect, not {name}")
    want, other = ("--rotor", servo) if name == "rotor-failure" else ("--servo", rotor)
    k = rotor if name == "rotor-failure" else servo
    if other is not None:
        raise Fail(f"{'--servo' if name == 'rotor-failure' else '--rotor'}: {name} takes {want} K")
    if k is None:
        raise Fail(f"{name} needs {want} K (1..4): which {'rotor stops' if want == '--rotor' else 'servo freezes'}")
    if detection_delay is not None and not 0.0 <= detection_delay <= 1.0:
        raise Fail(f"--detection-delay {detection_delay!r}: must be in [0, 1] s")
    return k


def fly_special(name: str, params, *, actuator: int | None, controller: str, actuators: str, dt: float,
                controller_dt: float, record_every: int, fidelity: str, detection_delay, hover_kind,
                locked_tilts: bool):
    """Fly ``name``; returns ``(ScenarioResult, faults)`` (the faults to record, possibly empty)."""
    if name in POSE_SCENARIOS:
        from ..sim.scenarios import run_pose_scenario

        if record_every != 1:
            raise Fail("--record-every: pose scenarios record every controller period")
        return run_pose_scenario(name, params, locked_tilts=locked_tilts, actuators=actuators, fidelity=fidelity,
                                 dt=dt, controller_dt=controller_dt), ()
    if fidelity != "quasi-static":
        raise Fail(f"--fidelity {fidelity}: the failure scenarios fly the quasi-static model")
    delay = DETECTION_DELAY if detection_delay is None else float(detection_delay)
    _, faults = failure_scenario(name, params, rotor=actuator)
    result = run_failure_scenario(name, params, rotor=actuator, controller=controller, detection_delay=delay,
                                  dt=dt, controller_dt=controller_dt, actuators=actuators, record_every=record_every,
                                  hover_kind=hover_kind)
    return result, tuple(faults)


def check_before_flying(params, trajectory, *, locked_tilts: bool = False, step: float = 0.02) -> None:
    """``tiltquad fly``'s feasibility check, printed before it flies: the needed rotor wrench
    against the attainable set (:func:`tiltquad.reference.wrench_feasibility`; the standard
    quadcopter's set with ``locked_tilts``), and a warning when the feedforward saturates."""
    import click

    from ..reference.feasibility import wrench_feasibility
    from ..reference.feedforward import feasibility

    rep = wrench_feasibility(params, trajectory, step=step, locked_tilts=locked_tilts)
    which = "tilts locked at 0: " if locked_tilts else ""
    click.echo(f"feasibility ({which}wrench set, margin in weight units): {rep.summary()}")
    if not locked_tilts:
        feas = feasibility(params, trajectory, step=step)
        if feas["saturated_times"]:
            click.echo(f"tiltquad: warning: the trajectory needs more than the actuators give from t = "
                       f"{feas['saturated_times'][0]:.3g} s ({feas['first_message']})", err=True)

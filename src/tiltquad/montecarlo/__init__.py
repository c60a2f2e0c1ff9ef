"""Monte Carlo robustness campaigns: many closed-loop flights of a scenario on uncertain vehicles.

``montecarlo(scenario, n=..., uncertainty=..., seed=...) -> MonteCarloResult`` flies ``n``
closed-loop flights of a named :class:`~tiltquad.sim.scenarios.Scenario`, each on a vehicle, an
initial state and a constant wind drawn from an uncertainty file, and measures every flight with
:func:`tiltquad.sim.scenarios.metrics`. The command line is ``tiltquad montecarlo``.

Defaults (the same for the function and the command line)
    ``uncertainty``: the shipped ``uncertainty-default`` (a steady wind up to 2 m/s, +-5 % mass,
    +-10 % thrust coefficient, ...); ``controller``: ``lqi``, the LQR with integral action on
    the position, which holds the reference in that wind (100 % success on every scenario). A
    controller without integral action (``lqr``, ``allocation``) under a steady wind or a
    thrust/weight error warns why its campaign fails (:class:`NoIntegralActionWarning`, one line,
    also in ``summary["warnings"]``). The summary ranks the sampled inputs by their effect on the
    final position error (``summary["drivers"]``, :func:`~tiltquad.montecarlo.stats.drivers`).

One module per concern:

- :mod:`~tiltquad.montecarlo.uncertainty`: the strict uncertainty file (``uncertainty-default``,
  ``presets/uncertainty-default.toml``, is the shipped example);
- :mod:`~tiltquad.montecarlo.sampling`: the distributions (``scipy.stats``) and reproducible draws;
- :mod:`~tiltquad.montecarlo.campaign`: the run's specification, the robustness question, the
  engines, and the flying of one chunk;
- :mod:`~tiltquad.montecarlo.store`: the output folder (Parquet chunks, manifest, resume, lock);
- :mod:`~tiltquad.montecarlo.executors`: local worker processes and Dask;
- :mod:`~tiltquad.montecarlo.stats`: success with Wilson's interval, percentiles, worst samples;
- :mod:`~tiltquad.montecarlo.entry`: :func:`montecarlo` itself (checks, limits, the final files);
- :mod:`~tiltquad.montecarlo.special`: in-memory campaigns of the special flights, a rotor failure
  (:func:`failure_campaign`, the recovery rate) and a pose flight (:func:`pose_campaign`);
- the plots are :mod:`tiltquad.report.montecarlo_figures`.

Exit status of ``tiltquad montecarlo``
    0 finished; 1 finished with a success rate below ``--require RATE`` (results written);
    2 bad input or an unusable folder or scheduler (one line, nothing written); 130 interrupted.
"""

from __future__ import annotations

from ..errors import MonteCarloError, UncertaintyError
from .campaign import DEFAULT_CONTROLLER, Engine, NoIntegralActionWarning, steady_error_warning
from .entry import CHUNK_SIZE_MAX, CHUNKS_MAX, N_MAX, WORKERS_MAX, MonteCarloResult, montecarlo
from .executors import CONNECT_TIMEOUT_S
from .sampling import BLOCK, DistKind, Samples, draw_samples
from .special import SpecialCampaign, failure_campaign, pose_campaign
from .stats import METRIC_NAMES, SUCCESS_TOL, drivers, render_summary, success_mask, summarize, wilson_interval
from .store import MonteCarloWarning
from .uncertainty import Distribution, Uncertainty, load_uncertainty

__all__ = [
    "montecarlo", "MonteCarloResult", "Uncertainty", "Distribution", "DistKind", "load_uncertainty",
    "draw_samples", "Samples", "Engine", "summarize", "success_mask", "wilson_interval", "render_summary",
    "UncertaintyError", "MonteCarloError", "MonteCarloWarning", "SUCCESS_TOL", "BLOCK", "METRIC_NAMES", "N_MAX",
    "CHUNK_SIZE_MAX", "CHUNKS_MAX", "WORKERS_MAX", "CONNECT_TIMEOUT_S", "DEFAULT_CONTROLLER", "NoIntegralActionWarning",
    "steady_error_warning", "drivers", "SpecialCampaign", "failure_campaign", "pose_campaign",
]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

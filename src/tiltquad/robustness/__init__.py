"""Certified robustness of the LQR/LQI loops.

- :mod:`~tiltquad.robustness.loop`: the linear loop broken at the actuator inputs or the states;
- :mod:`~tiltquad.robustness.margins`: disk margins, loop-at-a-time and simultaneous (μ bounds);
- :mod:`~tiltquad.robustness.region`: a certified region of attraction (Lyapunov level set);
- :mod:`~tiltquad.robustness.worst_case`: the worst vehicle inside a Monte Carlo uncertainty box;
- :mod:`~tiltquad.robustness.sampled`: the sampled region of attraction (batch flights);
- :mod:`~tiltquad.robustness.flights`: input-gain flights inside the certified gain interval.
"""

from .loop import LoopAt, LoopModel, loop_model
from .margins import Margins, disk_interval, disk_gain, loop_margins, margins, worst_perturbation
from .region import Region, ClosedLoop, certified_region
from .flights import GainFlights, gain_flights, linear_gain_interval
from .sampled import SampledRegion, sampled_region
from .worst_case import WorstCase, WorstMetric, worst_case

__all__ = ["LoopAt", "LoopModel", "Margins", "Region", "loop_model", "loop_margins", "margins", "worst_perturbation",
           "disk_gain", "certified_region", "WorstCase", "WorstMetric", "worst_case",
           "SampledRegion", "sampled_region", "GainFlights", "gain_flights", "linear_gain_interval"]


from .._lazy import submodules  # noqa: E402

__getattr__ = submodules(__name__)  # submodules on first use (tiltquad._lazy)

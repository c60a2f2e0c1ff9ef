"""Moved to :mod:`tiltquad.montecarlo.uncertainty` (kept until ``tiltquad/__init__.py`` imports from there)."""

from .montecarlo.uncertainty import Distribution, DistKind, Uncertainty, UncertaintyError, load_uncertainty

__all__ = ["Uncertainty", "Distribution", "DistKind", "load_uncertainty", "UncertaintyError"]

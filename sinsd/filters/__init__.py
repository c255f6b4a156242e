"""Filters behind one interface (:class:`sinsd.filters.base.Filter`) and their registry
(:mod:`sinsd.filters.registry`: the kinds, the options each takes, defaults, validation)."""

from __future__ import annotations

from sinsd.filters.base import Filter, FilterError, Gaussian, StepDiagnostics
from sinsd.filters.ekf import EKF
from sinsd.filters.mpf import MPF, MixtureBelief, Partition
from sinsd.filters.pf import PF, ParticleBelief
from sinsd.filters.registry import (
    FILTERS,
    OPTIONS,
    REGISTRY,
    FilterEntry,
    FilterOptionError,
    FilterOptions,
    check_option,
    filter_entry,
    make_filter,
)
from sinsd.filters.sckf import SCKF, SqrtGaussian
from sinsd.filters.sigma import CKF, UKF
from sinsd.models.base import Model

__all__ = [
    "CKF",
    "EKF",
    "FILTERS",
    "MPF",
    "OPTIONS",
    "PF",
    "REGISTRY",
    "SCKF",
    "UKF",
    "Filter",
    "FilterEntry",
    "FilterError",
    "FilterOptionError",
    "FilterOptions",
    "Gaussian",
    "MixtureBelief",
    "Model",
    "ParticleBelief",
    "Partition",
    "SqrtGaussian",
    "StepDiagnostics",
    "check_option",
    "filter_entry",
    "make_filter",
]

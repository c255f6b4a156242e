"""Filters behind one interface (:class:`sinsd.filters.base.Filter`) and a registry."""

from __future__ import annotations

from sinsd.filters.base import Filter, FilterError, Gaussian, StateSpaceModel, StepDiagnostics
from sinsd.filters.ekf import EKF
from sinsd.filters.sckf import SCKF, SqrtGaussian
from sinsd.filters.sigma import CKF, UKF

FILTERS: dict[str, type[Filter]] = {"ekf": EKF, "ukf": UKF, "ckf": CKF, "sckf": SCKF}


def make_filter(name: str, model: StateSpaceModel) -> Filter:
    """Instantiate filter ``name``; an unknown name lists the known ones."""
    try:
        cls = FILTERS[name]
    except KeyError:
        raise ValueError(f"unknown filter {name!r}; expected one of: "
                         f"{', '.join(FILTERS)}") from None
    return cls(model)


__all__ = ["CKF", "EKF", "FILTERS", "SCKF", "UKF", "Filter", "FilterError", "Gaussian",
           "SqrtGaussian", "StepDiagnostics", "make_filter"]

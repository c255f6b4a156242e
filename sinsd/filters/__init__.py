"""Filters behind one interface (:class:`sinsd.filters.base.Filter`) and a registry."""

from __future__ import annotations

from sinsd.filters.base import Filter, FilterError, Gaussian, StateSpaceModel, StepDiagnostics
from sinsd.filters.ekf import EKF
from sinsd.filters.mpf import MPF, MixtureBelief, Partition
from sinsd.filters.pf import PF, ParticleBelief
from sinsd.filters.resampling import RESAMPLERS
from sinsd.filters.sckf import SCKF, SqrtGaussian
from sinsd.filters.sigma import CKF, UKF

FILTERS: dict[str, type[Filter]] = {"ekf": EKF, "ukf": UKF, "ckf": CKF, "sckf": SCKF,
                                    "pf": PF, "mpf": MPF}
# Filters that take the particle options of :func:`make_filter`.
PARTICLE_FILTERS: frozenset[str] = frozenset({"pf", "mpf"})


def make_filter(name: str, model: StateSpaceModel, *, particles: int | None = None,
                resampling: str = "systematic", roughening: float | None = None,
                attitude_jitter: float | None = None) -> Filter:
    """Instantiate filter ``name``; an unknown name or a bad option raises ``ValueError``
    naming the allowed values.

    particles: number of particles (``pf`` default 1000, ``mpf`` default 100); the Kalman
        filters ignore it.
    resampling: ``systematic`` (default), ``stratified``, ``residual`` or ``multinomial``.
    roughening: strength of the move after resampling. ``pf``: Gordon et al.'s K (jitter SD
        K · range · N^(−1/d) on every component), None or 0 = off. ``mpf``: the jitter h of
        the moment-matched resample-move and the pCN step β of the scale factors toward
        their prior (see ``sinsd.filters.mpf``), None = its default 0.5, 0 = both off.
    attitude_jitter: ``mpf`` only: SD (rad/√s) of the rotation-vector random walk added to
        the particles' attitude in the time update (see ``sinsd.filters.mpf``), None = its
        default, 0 = off; the other filters reject a value.
    """
    try:
        cls = FILTERS[name]
    except KeyError:
        raise ValueError(f"unknown filter {name!r}; expected one of: "
                         f"{', '.join(FILTERS)}") from None
    if resampling not in RESAMPLERS:
        raise ValueError(f"unknown resampling scheme {resampling!r}; expected one of: "
                         f"{', '.join(RESAMPLERS)}")
    if particles is not None and (isinstance(particles, bool) or not isinstance(particles, int)
                                  or particles < 1):
        raise ValueError(f"particles must be a positive integer or None, got {particles!r}")
    if roughening is not None and not (isinstance(roughening, int | float)
                                       and 0.0 <= roughening < float("inf")):
        raise ValueError(f"roughening must be a finite number >= 0 or None, got {roughening!r}")
    if attitude_jitter is not None and name != "mpf":
        raise ValueError(f"attitude_jitter applies to mpf only, not {name!r}")
    if name not in PARTICLE_FILTERS:
        return cls(model)
    kw = {"particles": particles, "resampling": resampling, "roughening": roughening}
    if name == "mpf":
        kw["attitude_jitter"] = attitude_jitter
    return cls(model, **kw)  # type: ignore[call-arg]


__all__ = ["CKF", "EKF", "FILTERS", "MPF", "PARTICLE_FILTERS", "PF", "SCKF", "UKF", "Filter",
           "FilterError", "Gaussian", "MixtureBelief", "ParticleBelief", "Partition",
           "SqrtGaussian", "StepDiagnostics", "make_filter"]

"""The filter registry: one entry per filter kind with the options it takes, their defaults
and their validation. The configuration, the runtime, ``sinsd bench`` and the study read it;
nothing else decides which filter takes which option.

Options (see ``docs/filters.md`` and ``docs/mpf.md`` for what they do):

``particles``        number of particles N, an integer >= 1 (``pf``, ``mpf``).
``resampling``       resampling scheme, one of :data:`~sinsd.filters.resampling.RESAMPLERS`
                     (``pf``, ``mpf``).
``roughening``       strength of the move after resampling, a finite number >= 0; 0 = off.
                     ``pf``: Gordon et al.'s K (jitter SD K · range · N^(−1/d) on every
                     component). ``mpf``: the jitter h of the moment-matched resample-move and
                     the pCN step β of the scale factors toward their prior.
``attitude_jitter``  ``mpf`` only: SD (rad/√s) of the rotation-vector random walk added to
                     the particles' attitude in the time update, a number in [0, 1]; 0 = off;
                     default the model's (0 on ``nav``, 1e-2 on ``paper``, 1e-3 on its
                     span-mean variant).
``regularization``   ``pf`` only: bandwidth h in [0, 1] of the Liu–West move after
                     resampling (keeps the cloud's mean and covariance, renews every
                     component); 0 = off; default the model's (1 on ``nav``, 0 on ``paper``).
``resample_threshold``  resample when ESS < τ N, τ a number in (0, 1]; 1 = at every update
                     (``pf``, ``mpf``); default the model's (1 on ``nav``, ½ on ``paper``;
                     ``mpf`` on the span-mean variant: 1 at a GNSS or other measurement
                     update, ½ at the span's own reading). ``mpf``'s ``roughening``
                     defaults likewise: 1 on ``nav`` and the span-mean variant, ½ on ``paper``.

An option left ``None`` takes the kind's default (:attr:`FilterEntry.defaults`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields

from sinsd.filters import pf as _pf
from sinsd.filters.base import Filter
from sinsd.filters.ekf import EKF
from sinsd.filters.mpf import MPF
from sinsd.filters.mpf import filter as _mpf
from sinsd.filters.pf import PF
from sinsd.filters.resampling import RESAMPLERS
from sinsd.filters.sckf import SCKF
from sinsd.filters.sigma import CKF, UKF
from sinsd.models.base import Model

OptionValue = int | float | str


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Option:
    """One filter option: ``expected`` describes the allowed values (used in every error)."""

    name: str
    expected: str
    accepts: Callable[[object], bool]


OPTIONS: dict[str, Option] = {o.name: o for o in (
    Option("particles", "an integer >= 1",
           lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1),
    Option("resampling", "one of: " + ", ".join(RESAMPLERS),
           lambda v: isinstance(v, str) and v in RESAMPLERS),
    Option("roughening", "a finite number >= 0", lambda v: _is_number(v) and v >= 0),
    Option("attitude_jitter", "a number in [0, 1] (rad/√s)",
           lambda v: _is_number(v) and 0 <= v <= 1),
    Option("regularization", "a number in [0, 1]", lambda v: _is_number(v) and 0 <= v <= 1),
    Option("resample_threshold", "a number in (0, 1]",
           lambda v: _is_number(v) and 0 < v <= 1),
)}


class FilterOptionError(ValueError):
    """A bad filter option. ``option`` names it, ``detail`` says what is allowed; the message
    adds the value given."""

    def __init__(self, option: str, detail: str, value: object) -> None:
        self.option = option
        self.detail = detail
        super().__init__(f"{option}: {detail}, got {value!r}")


def check_option(name: str, value: object) -> None:
    """Raise :class:`FilterOptionError` unless ``value`` is allowed for option ``name``
    (``None`` always is: the kind's default)."""
    if name not in OPTIONS:
        raise FilterOptionError(name, "unknown filter option; expected one of: "
                                      + ", ".join(OPTIONS), value)
    opt = OPTIONS[name]
    if value is not None and not opt.accepts(value):
        raise FilterOptionError(name, f"expected {opt.expected}", value)


@dataclass(frozen=True)
class FilterOptions:
    """Values of the options (None = the kind's default), validated on construction."""

    particles: int | None = None
    resampling: str | None = None
    roughening: float | None = None
    attitude_jitter: float | None = None
    regularization: float | None = None
    resample_threshold: float | None = None

    def __post_init__(self) -> None:
        for k, v in self.given().items():
            check_option(k, v)

    def given(self) -> dict[str, OptionValue | None]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def for_kind(self, name: str) -> dict[str, OptionValue | None]:
        """The values of the options filter ``name`` takes (the others are dropped)."""
        entry = filter_entry(name)
        return {k: v for k, v in self.given().items() if entry.takes(k)}


assert tuple(f.name for f in fields(FilterOptions)) == tuple(OPTIONS)


@dataclass(frozen=True)
class FilterEntry:
    """A filter kind: its class and the options its constructor takes, with their defaults
    (``defaults`` has one key per option the kind takes)."""

    name: str
    cls: type[Filter]
    defaults: Mapping[str, OptionValue | None] = field(default_factory=dict)

    @property
    def options(self) -> tuple[str, ...]:
        return tuple(self.defaults)

    def takes(self, option: str) -> bool:
        return option in self.defaults

    @property
    def default_particles(self) -> int | None:
        n = self.defaults.get("particles")
        return n if isinstance(n, int) else None

    def resolve(self, given: Mapping[str, OptionValue | None]
                ) -> dict[str, OptionValue | None]:
        """Every option of this kind: the valid value of ``given`` or the default. An option
        this kind does not take, or a bad value, raises :class:`FilterOptionError`."""
        out = dict(self.defaults)
        for k, v in given.items():
            check_option(k, v)
            if v is None:
                continue
            if k not in self.defaults:
                takes = ", ".join(self.defaults) or "none"
                raise FilterOptionError(k, f"filter {self.name!r} does not take it "
                                           f"(its options: {takes})", v)
            out[k] = v
        return out

    def build(self, model: Model, given: Mapping[str, OptionValue | None]) -> Filter:
        return self.cls(model, **self.resolve(given))  # type: ignore[arg-type]


_PARTICLE = {"resampling": "systematic"}
REGISTRY: dict[str, FilterEntry] = {e.name: e for e in (
    FilterEntry("ekf", EKF),
    FilterEntry("ukf", UKF),
    FilterEntry("ckf", CKF),
    FilterEntry("sckf", SCKF),
    # None: the model's own default (paper and nav differ)
    FilterEntry("pf", PF, {"particles": _pf.DEFAULT_PARTICLES, **_PARTICLE, "roughening": 0.0,
                           "regularization": None, "resample_threshold": None}),
    FilterEntry("mpf", MPF, {"particles": _mpf.DEFAULT_PARTICLES, **_PARTICLE,
                             "roughening": None, "attitude_jitter": None,
                             "resample_threshold": None}),
)}

FILTERS: dict[str, type[Filter]] = {k: e.cls for k, e in REGISTRY.items()}


def filter_entry(name: str) -> FilterEntry:
    """The registry entry of ``name``; an unknown name raises ``ValueError`` naming the
    registered kinds."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown filter {name!r}; expected one of: "
                         f"{', '.join(REGISTRY)}") from None


def make_filter(name: str, model: Model, *, particles: int | None = None,
                resampling: str | None = None, roughening: float | None = None,
                attitude_jitter: float | None = None, regularization: float | None = None,
                resample_threshold: float | None = None) -> Filter:
    """Instantiate filter ``name`` with the options of the module docstring (``None`` = the
    kind's default). An unknown name, a bad value, or an option the kind does not take
    raises ``ValueError`` naming the allowed values."""
    options = FilterOptions(particles=particles, resampling=resampling, roughening=roughening,
                            attitude_jitter=attitude_jitter, regularization=regularization,
                            resample_threshold=resample_threshold)
    return filter_entry(name).build(model, options.given())

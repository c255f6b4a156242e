"""The filter registry: one entry per kind, its options with defaults and validation."""

from __future__ import annotations

import inspect

import pytest

from sinsd.filters import FILTERS, OPTIONS, REGISTRY, FilterOptions, filter_entry, make_filter
from sinsd.models.paper import SinsModel


def test_every_kind_is_registered_with_the_options_its_constructor_takes() -> None:
    assert list(REGISTRY) == ["ekf", "ukf", "ckf", "sckf", "pf", "mpf"] == list(FILTERS)
    for name, entry in REGISTRY.items():
        params = inspect.signature(entry.cls).parameters
        assert set(entry.options) == set(OPTIONS) & set(params), name
        for opt in entry.options:
            assert params[opt].kind is inspect.Parameter.KEYWORD_ONLY


def test_defaults_are_what_the_filter_gets_when_unset() -> None:
    m = SinsModel()
    for name in ("pf", "mpf"):
        entry = REGISTRY[name]
        f = make_filter(name, m)
        for opt, default in entry.defaults.items():
            if default is not None:  # None: the model's own default (below)
                assert getattr(f, opt) == default, (name, opt)
    from sinsd.filters.mpf import filter as mpf
    from sinsd.models.nav import NavModel

    f = make_filter("mpf", m)
    assert (f.roughening, f.attitude_jitter) == (mpf.DEFAULT_ROUGHENING,
                                                 mpf.DEFAULT_ATTITUDE_JITTER)
    f = make_filter("mpf", NavModel())
    assert (f.roughening, f.attitude_jitter) == (mpf.NAV_DEFAULT_ROUGHENING,
                                                 mpf.NAV_DEFAULT_ATTITUDE_JITTER)
    assert REGISTRY["pf"].default_particles == 1000 and REGISTRY["mpf"].default_particles == 100
    assert REGISTRY["sckf"].default_particles is None


def test_errors_name_the_option_and_the_allowed_values() -> None:
    with pytest.raises(ValueError, match="expected one of: ekf, ukf, ckf, sckf, pf, mpf"):
        filter_entry("kf")
    with pytest.raises(ValueError, match="resampling: expected one of: systematic, stratified"):
        FilterOptions(resampling="best")
    with pytest.raises(ValueError, match=r"attitude_jitter: expected a number in \[0, 1\]"):
        FilterOptions(attitude_jitter=1.5)
    with pytest.raises(ValueError, match=r"resample_threshold: expected a number in \(0, 1\]"):
        FilterOptions(resample_threshold=0.0)
    with pytest.raises(ValueError, match=r"regularization: expected a number in \[0, 1\]"):
        FilterOptions(regularization=-0.1)
    with pytest.raises(ValueError, match=r"regularization: filter 'mpf' does not take it"):
        make_filter("mpf", SinsModel(), regularization=0.5)
    with pytest.raises(ValueError, match=r"particles: filter 'ekf' does not take it \(its "
                                         r"options: none\)"):
        make_filter("ekf", SinsModel(), particles=10)


def test_options_for_a_kind_drop_what_it_does_not_take() -> None:
    opts = FilterOptions(particles=50, roughening=0.1, attitude_jitter=0.02)
    assert opts.for_kind("sckf") == {}
    assert opts.for_kind("pf") == {"particles": 50, "resampling": None, "roughening": 0.1,
                                   "regularization": None, "resample_threshold": None}
    assert opts.for_kind("mpf")["attitude_jitter"] == 0.02

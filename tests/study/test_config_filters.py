"""The study's configuration file and the filter rows (particle filters appear when
registered, with '<name>@<N>' labels)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sinsd import filters
from sinsd.filters.sigma import CKF
from sinsd.sensors import TABLE1, TABLE2
from sinsd.study.config import DEFAULT_CONFIG_PATH, StudyConfig, load_config
from sinsd.study.runner import build_filter, resolve_filters, run_seeds


def test_paper_toml_equals_built_in_defaults():
    c = load_config(DEFAULT_CONFIG_PATH)
    assert c == StudyConfig()
    assert c.tables["table1"] == TABLE1 and c.tables["table2"] == TABLE2
    assert c.runs == 100 and c.duration_s == 60.0 and c.rate_hz == 1.0
    assert c.particles["pf"] == (100,)


def test_every_value_says_paper_or_ours():
    for line in DEFAULT_CONFIG_PATH.read_text().splitlines():
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("["):
            continue
        assert re.search(r"#\s*(paper|ours)\b", s), s


def test_unknown_key_is_named(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[tuning]\nq_acel = 1.0\n")
    with pytest.raises(ValueError, match="q_acel"):
        load_config(p)


def test_sensor_table2_reaches_the_model():
    import dataclasses

    c = dataclasses.replace(StudyConfig(), sensor="table2")
    assert c.model_params().sensor.gyro_bias_sd == TABLE2.gyro_bias_sd
    with pytest.raises(ValueError, match="table9"):
        dataclasses.replace(c, sensor="table9").model_params()


def test_seeds_do_not_depend_on_the_selection():
    import dataclasses

    a = StudyConfig()
    b = dataclasses.replace(a, scenarios=("circle",), runs=5)
    sa = run_seeds(a, "circle")[:5]
    sb = run_seeds(b, "circle")
    assert [s.generate_state(2).tolist() for s in sa] == \
        [s.generate_state(2).tolist() for s in sb]


class FakePF(CKF):
    """Stands in for a particle filter: takes ``particles`` like pf/mpf will."""

    name = "fakepf"

    def __init__(self, model, *, particles: int = 250) -> None:
        super().__init__(model)
        self.particles = particles


@pytest.fixture
def with_fake_pf(monkeypatch):
    monkeypatch.setitem(filters.FILTERS, "fakepf", FakePF)
    yield


def test_default_study_skips_unregistered_particle_filters():
    specs, skipped = resolve_filters(StudyConfig().filters, StudyConfig().particles, None,
                                     explicit=False)
    labels = [s.label for s in specs]
    assert labels[:4] == ["ekf", "ukf", "ckf", "sckf"]
    for name in ("pf", "mpf"):
        if name in filters.FILTERS:
            assert any(lbl.startswith(name + "@") for lbl in labels)
        else:
            assert name in skipped


def test_particle_rows(with_fake_pf):
    specs, _ = resolve_filters(("ekf", "fakepf"), {}, None, explicit=True)
    assert [s.label for s in specs] == ["ekf", "fakepf@250"]  # the filter's default N
    specs, _ = resolve_filters(("ekf", "fakepf"), {"fakepf": (100,)}, None, explicit=True)
    assert [s.label for s in specs] == ["ekf", "fakepf@100"]
    specs, _ = resolve_filters(("ekf", "fakepf"), {"fakepf": (100,)}, (10, 1000),
                               explicit=True)
    assert [s.label for s in specs] == ["ekf", "fakepf@10", "fakepf@1000"]
    from sinsd.models.paper import SinsModel

    f = build_filter(specs[2], SinsModel())
    assert isinstance(f, FakePF) and f.particles == 1000


def test_explicit_unknown_filter_raises():
    with pytest.raises(ValueError, match="registered"):
        resolve_filters(("ekf", "nosuch"), {}, None, explicit=True)


def test_config_dict_is_json_ready():
    import json

    d = StudyConfig().to_dict()
    json.dumps(d, allow_nan=False)
    assert d["tables"]["table1"]["gyro_bias_sd"] == 0.003
    assert np.isclose(d["lat_deg"], 56.47)


def test_particle_filter_runs_through_the_worker_task(with_fake_pf):
    """The worker entry point builds a '<name>@<N>' row and hands it a per-run generator."""
    import dataclasses

    from sinsd.models.paper import SinsModel
    from sinsd.study.runner import FilterSpec, FilterTask, make_runs, run_task

    config = dataclasses.replace(StudyConfig(), runs=2, duration_s=3.0)
    runs = make_runs(config, SinsModel(config.model_params()), "accel")
    seen = []

    class Probe(FakePF):
        def step(self, b, dt, y, R, *, rng=None):
            seen.append(rng)
            return super().step(b, dt, y, R, rng=rng)

    filters.FILTERS["fakepf"] = Probe
    spec = FilterSpec("fakepf@7", "fakepf", 7)
    scen, label, res, _ = run_task(FilterTask(config, spec, "accel", (0, 1), tuple(runs)))
    assert (scen, label) == ("accel", "fakepf@7")
    assert [r.failure for r in res] == [None, None]
    assert all(isinstance(g, np.random.Generator) for g in seen)

"""The study's configuration file and the filter rows (from the filter registry; particle
filters with '<name>@<N>' labels)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from sinsd.earth import DEFAULT_ORIGIN
from sinsd.filters import PF, REGISTRY
from sinsd.models.paper import SinsModel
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


def test_default_study_runs_every_registered_filter():
    specs = resolve_filters(StudyConfig().filters, StudyConfig().particles, None)
    assert [s.label for s in specs] == ["ekf", "ukf", "ckf", "sckf", "pf@100", "mpf@100"]
    assert StudyConfig().filters == tuple(REGISTRY)


def test_particle_rows_follow_the_registry():
    specs = resolve_filters(("ekf", "pf", "mpf"), {}, None)
    assert [s.label for s in specs] == [  # the registry's default N
        "ekf", f"pf@{REGISTRY['pf'].default_particles}",
        f"mpf@{REGISTRY['mpf'].default_particles}"]
    specs = resolve_filters(("ekf", "mpf"), {"mpf": (50,)}, None)
    assert [s.label for s in specs] == ["ekf", "mpf@50"]
    specs = resolve_filters(("sckf", "pf"), {"pf": (50,)}, (10, 20))
    assert [s.label for s in specs] == ["sckf", "pf@10", "pf@20"]
    from sinsd.models.paper import SinsModel

    f = build_filter(specs[2], SinsModel())
    assert isinstance(f, PF) and f.particles == 20
    assert build_filter(specs[0], SinsModel()).name == "sckf"


def test_unknown_filter_raises_naming_the_registered_ones():
    with pytest.raises(ValueError, match=r"nosuch.*expected one of: ekf, ukf, ckf, sckf, pf, mpf"):
        resolve_filters(("ekf", "nosuch"), {}, None)


def test_config_dict_is_json_ready():
    import json

    d = StudyConfig().to_dict()
    json.dumps(d, allow_nan=False)
    assert d["tables"]["table1"]["gyro_bias_sd"] == 0.003
    assert np.isclose(d["lat_deg"], DEFAULT_ORIGIN.lat_deg)


def test_particle_filter_runs_through_the_worker_task():
    """The worker entry point builds a '<name>@<N>' row and hands it a per-run generator."""
    import dataclasses

    from sinsd.study.runner import FilterSpec, FilterTask, make_runs, run_task

    config = dataclasses.replace(StudyConfig(), runs=2, duration_s=3.0)
    runs = make_runs(config, SinsModel(config.model_params()), "accel")
    spec = FilterSpec("mpf@40", "mpf", 40)
    scen, label, res, _ = run_task(FilterTask(config, spec, "accel", (0, 1), tuple(runs)))
    assert (scen, label) == ("accel", "mpf@40")
    assert [r.failure for r in res] == [None, None]
    assert all(r.ess is not None for r in res)  # particle diagnostics: it ran with particles

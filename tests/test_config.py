"""The TOML configuration: every example loads, and bad files fail naming the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sinsd.config import Config, ConfigError, load_config, parse_config
from sinsd.earth import DEFAULT_ORIGIN

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "config").glob("*.toml"))


def test_there_are_examples() -> None:
    names = {p.name for p in EXAMPLES}
    assert {"sitl.toml", "sinsd.toml"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_loads(path: Path) -> None:
    cfg = load_config(path)
    assert isinstance(cfg, Config)


def test_embedded_default_is_the_sitl_example() -> None:
    embedded = ROOT / "sinsd" / "data" / "sitl.toml"
    # config/sitl.toml is a link to the one packaged file, not a second copy.
    assert (ROOT / "config" / "sitl.toml").resolve() == embedded.resolve()
    assert load_config(None) == load_config(ROOT / "config" / "sitl.toml")


def test_sitl_contents() -> None:
    cfg = load_config(None)
    assert cfg.imu.source == "sim" and cfg.imu.sim.via == "can"
    assert cfg.imu.can.interface == "virtual"
    # Aided navigation out of the box: the simulated receiver of the simulated truth.
    assert cfg.gnss.source == "sim" and cfg.gnss.aiding and cfg.filter.model == "nav"
    assert cfg.imu.sim.scenario == "circle" and cfg.gnss.sim.rate_hz == 5.0
    assert (cfg.gnss.config.lat_deg, cfg.gnss.config.lon_deg, cfg.gnss.config.alt_m) == (
        DEFAULT_ORIGIN)
    assert cfg.filter.kind == "sckf"
    assert cfg.zenoh.mode == "peer" and cfg.zenoh.listen == ["tcp/127.0.0.1:7447"]
    assert cfg.zenoh.config_file == ""


def test_flight_example_contents() -> None:
    cfg = load_config(ROOT / "config" / "sinsd.toml")
    assert (cfg.imu.source, cfg.imu.can.interface, cfg.imu.can.channel,
            cfg.imu.can.bitrate) == ("can", "socketcan", "can0", 1_000_000)
    assert cfg.gnss.source == "mavlink"
    assert cfg.gnss.mavlink.url == "udpin:127.0.0.1:14550"
    assert cfg.zenoh.mode == "peer"


def test_defaults_are_table1_and_prefix_follows_vehicle() -> None:
    cfg = parse_config({"vehicle": {"id": "hexa-7"}})
    assert cfg.prefix == "sinsd/hexa-7"
    s = cfg.sensor
    assert s.accel_noise_sd == (0.00170,) * 3 and s.gyro_noise_sd == (0.00375,) * 3
    assert s.accel_bias_mean == (-0.02,) * 3 and s.gyro_bias_sd == (0.003,) * 3
    assert s.tau_bias_s == 3 * 3600.0
    assert parse_config({"zenoh": {"prefix": "fleet/a"}}).prefix == "fleet/a"


def test_sensor_defaults_match_the_model_table1() -> None:
    from sinsd.sensors import TABLE1

    s = parse_config({}).sensor
    for name in ("accel_noise_sd", "gyro_noise_sd", "accel_scale_mean", "gyro_scale_mean",
                 "accel_bias_mean", "gyro_bias_mean", "accel_scale_sd", "gyro_scale_sd",
                 "accel_bias_sd", "gyro_bias_sd"):
        assert getattr(s, name) == (getattr(TABLE1, name),) * 3, name
    assert (s.tau_scale_s, s.tau_bias_s) == (TABLE1.tau_scale_s, TABLE1.tau_bias_s)


def test_scalar_or_triple() -> None:
    s = parse_config({"sensor": {"accel_bias_mean": [0.1, 0.2, 0.3],
                                 "gyro_bias_mean": 0.5}}).sensor
    assert s.accel_bias_mean == (0.1, 0.2, 0.3)
    assert s.gyro_bias_mean == (0.5, 0.5, 0.5)


def _error(data: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return info.value


@pytest.mark.parametrize(("data", "key", "fragment"), [
    ({"filter": {"kind": "kf"}}, "filter.kind", "expected one of: ekf, ukf, ckf, sckf, pf, mpf"),
    ({"filter": {"fallback": "x"}}, "filter.fallback", "expected one of: ekf, ukf"),
    ({"filter": {"on_overrun": "panic"}}, "filter.on_overrun",
     "expected one of: warn, skip, fallback"),
    ({"imu": {"source": "spi"}}, "imu.source", "expected one of: can, mavlink, replay, sim"),
    ({"gnss": {"source": "gps"}}, "gnss.source", "expected one of: mavlink, config, sim"),
    ({"zenoh": {"mode": "server"}}, "zenoh.mode", "expected one of: peer, client, router"),
    ({"imu": {"can": {"bitrat": 5}}}, "imu.can.bitrat",
     "unknown key; allowed keys: interface, channel, bitrate, options"),
    ({"bogus": {}}, "bogus", "allowed keys: vehicle, imu, gnss, sensor, filter, zenoh"),
    ({"filter": {"rate_hz": 0}}, "filter.rate_hz", "greater than 0"),
    ({"filter": {"rate_hz": float("nan")}}, "filter.rate_hz", "finite"),
    ({"filter": {"particles": 0}}, "filter.particles", "expected an integer >= 1 (got 0)"),
    ({"filter": {"particles": 2.5}}, "filter.particles", "expected an integer >= 1"),
    ({"filter": {"resampling": "best"}}, "filter.resampling",
     "expected one of: systematic, stratified, residual, multinomial (got 'best')"),
    ({"filter": {"roughening": -1.0}}, "filter.roughening", "expected a finite number >= 0"),
    ({"filter": {"attitude_jitter": -0.01}}, "filter.attitude_jitter", "in [0, 1]"),
    ({"filter": {"attitude_jitter": float("inf")}}, "filter.attitude_jitter", "in [0, 1]"),
    ({"filter": {"attitude_jitter": 2.0}}, "filter.attitude_jitter", "in [0, 1]"),
    ({"filter": {"regularization": 1.5}}, "filter.regularization", "in [0, 1]"),
    ({"filter": {"resample_threshold": 0.0}}, "filter.resample_threshold", "in (0, 1]"),
    ({"filter": {"on_overrun": "fallback", "fallback": "sckf"}}, "filter.fallback",
     "must differ"),
    ({"imu": {"replay": {"speed": "fast"}}}, "imu.replay.speed", "expected one of: max"),
    ({"imu": {"source": "replay"}}, "imu.replay.path", "required"),
    ({"imu": {"source": "sim", "can": {"interface": "socketcan"}}}, "imu.can.interface",
     "virtual"),
    ({"imu": {"can": {"options": {"channel": "x"}}}}, "imu.can.options", "[imu.can]"),
    ({"imu": {"mavlink": {"source_system": 0}}}, "imu.mavlink.source_system", "greater"),
    ({"gnss": {"config": {"lat_deg": 91}}}, "gnss.config.lat_deg", "less than or equal"),
    ({"gnss": {"config": {"velocity_ned_mps": [1, 2]}}}, "gnss.config.velocity_ned_mps",
     "3 elements"),
    ({"gnss": {"config": {"euler_deg": [0, 0, "x"]}}}, "gnss.config.euler_deg[2]", "number"),
    ({"sensor": {"gyro_noise_sd": -1.0}}, "sensor.gyro_noise_sd", "> 0"),
    ({"sensor": {"mounting": {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}}},
     "sensor.mounting.matrix", "rotation"),
    ({"sensor": {"mounting": {"euler_deg": [0, 0, 0],
                              "matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}}},
     "sensor.mounting", "not both"),
    ({"zenoh": {"listen": ["127.0.0.1:7447"]}}, "zenoh.listen[0]", "tcp/127.0.0.1:7447"),
    ({"zenoh": {"prefix": "sinsd/**"}}, "zenoh.prefix", "no wildcards"),
    ({"zenoh": {"mode": "client"}}, "zenoh.connect", "at least one endpoint"),
    ({"vehicle": {"id": "a/b"}}, "vehicle.id", "one Zenoh key chunk"),
    ({"runtime": {"stale_timeout_s": -1}}, "runtime.stale_timeout_s", "greater than 0"),
    ({"filter": {"model": "ins"}}, "filter.model", "expected one of: paper, nav (got 'ins')"),
    ({"sensor": {"sample_kind": "avg"}}, "sensor.sample_kind",
     "expected one of: point, mean"),
    ({"sensor": {"noise_rate_hz": 0}}, "sensor.noise_rate_hz", "greater than 0"),
])
def test_bad_values_name_the_key(data: dict, key: str, fragment: str) -> None:
    err = _error(data)
    keys = [k for k, _ in err.problems]
    assert key in keys, str(err)
    msg = dict(err.problems)[key]
    assert fragment in msg, msg
    assert key in str(err) and fragment in str(err)


def test_every_problem_is_reported() -> None:
    err = _error({"filter": {"kind": "kf", "rate_hz": -1}, "zenoh": {"nope": 1}})
    assert {k for k, _ in err.problems} == {"filter.kind", "filter.rate_hz", "zenoh.nope"}


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[filter]\nkind = "ekf"\nrate_hz = \n')
    with pytest.raises(ConfigError, match=r"bad\.toml.*TOML syntax"):
        load_config(bad)
    with pytest.raises(ConfigError, match=r"missing\.toml.*cannot read"):
        load_config(tmp_path / "missing.toml")
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[filter]\nkind = "kalman"\n')
    with pytest.raises(ConfigError, match=r"wrong\.toml.*filter\.kind"):
        load_config(wrong)


def test_config_is_frozen() -> None:
    cfg = load_config(None)
    with pytest.raises(ValueError, match="frozen"):
        cfg.filter.kind = "ekf"  # type: ignore[misc]


def test_mounting_rotation() -> None:
    assert np.array_equal(parse_config({}).sensor.mounting.rotation(), np.eye(3))
    c = parse_config({"sensor": {"mounting": {"euler_deg": [0, 0, 90]}}}).sensor.mounting
    # yaw +90°: the sensor's x axis points along body y (FRD, z down).
    np.testing.assert_allclose(c.rotation() @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    m = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    c = parse_config({"sensor": {"mounting": {"matrix": m}}}).sensor.mounting
    np.testing.assert_array_equal(c.rotation(), m)


def test_can_options_pass_through() -> None:
    options = {"tty_baudrate": 115200, "sleep_after_open": 0.0, "receive_own_messages": False}
    cfg = parse_config({"imu": {"can": {"interface": "slcan", "channel": "/dev/pts/3",
                                        "options": options}}})
    assert cfg.imu.can.options == options
    assert type(cfg.imu.can.options["receive_own_messages"]) is bool


def test_parse_section_uses_the_same_messages() -> None:
    from sinsd.config import ZenohConfig, parse_section

    with pytest.raises(ConfigError) as info:
        parse_section(ZenohConfig, {"mode": "mesh", "connect": ["x"]}, path="zenoh")
    problems = dict(info.value.problems)
    assert "expected one of: peer, client, router" in problems["zenoh.mode"]
    assert "tcp/127.0.0.1:7447" in problems["zenoh.connect[0]"]
    assert parse_section(ZenohConfig, {"connect": ["tcp/127.0.0.1:1"]}).connect == [
        "tcp/127.0.0.1:1"]


def test_attitude_jitter_reaches_the_mpf() -> None:
    from sinsd.models.paper import SinsModel
    from sinsd.runtime.pipeline import default_filter_factory
    from sinsd.runtime.settings import settings_from_config

    st = settings_from_config(parse_config({"filter": {"model": "paper", "kind": "mpf",
                                                       "attitude_jitter": 0.02}}))
    f = default_filter_factory("mpf", SinsModel(), st)
    assert f.attitude_jitter == 0.02  # type: ignore[attr-defined]
    st = settings_from_config(parse_config({"filter": {"model": "paper", "kind": "mpf"}}))
    assert default_filter_factory("mpf", SinsModel(), st).attitude_jitter == 1e-2  # type: ignore[attr-defined]
    assert default_filter_factory("sckf", SinsModel(), st).name == "sckf"


def test_resampling_options_reach_the_particle_filters() -> None:
    from sinsd.models.nav import NavModel
    from sinsd.runtime.pipeline import default_filter_factory
    from sinsd.runtime.settings import settings_from_config

    st = settings_from_config(parse_config({"filter": {"kind": "pf", "regularization": 0.3,
                                                       "resample_threshold": 0.6}}))
    f = default_filter_factory("pf", NavModel(), st)
    assert (f.regularization, f.resample_threshold) == (0.3, 0.6)  # type: ignore[attr-defined]
    g = default_filter_factory("mpf", NavModel(), st)  # takes the threshold, not h
    assert g.resample_threshold == 0.6  # type: ignore[attr-defined]


def test_defaults_come_from_their_one_home() -> None:
    """[sensor] defaults are the paper's Table 1, the initial fix is the default origin, the
    filter kinds are the registry's and the particle count is the kind's registry default."""
    from sinsd.filters.registry import REGISTRY
    from sinsd.models.paper import SinsModel
    from sinsd.runtime.pipeline import default_filter_factory
    from sinsd.runtime.settings import sensor_errors, settings_from_config
    from sinsd.sensors import TABLE1, SensorErrors, vec3

    cfg = parse_config({})
    got = sensor_errors(cfg)
    for name in SensorErrors.__dataclass_fields__:
        assert (vec3(getattr(got, name)) == vec3(getattr(TABLE1, name))).all(), name
    g = cfg.gnss.config
    assert (g.lat_deg, g.lon_deg, g.alt_m) == DEFAULT_ORIGIN
    err = _error({"filter": {"kind": "kf"}})
    assert dict(err.problems)["filter.kind"].startswith("expected one of: " + ", ".join(REGISTRY))
    for kind in ("pf", "mpf"):
        st = settings_from_config(parse_config({"filter": {"model": "paper", "kind": kind}}))
        f = default_filter_factory(kind, SinsModel(), st)
        assert f.particles == REGISTRY[kind].default_particles  # type: ignore[attr-defined]
    st = settings_from_config(parse_config({"filter": {"model": "paper", "kind": "pf",
                                                       "particles": 7,
                                                       "resampling": "residual",
                                                       "attitude_jitter": 0.02}}))
    f = default_filter_factory("pf", SinsModel(), st)  # takes what it has, ignores the rest
    assert (f.particles, f.resampling) == (7, "residual")  # type: ignore[attr-defined]
    assert default_filter_factory("sckf", SinsModel(), st).name == "sckf"


def test_model_defaults_to_nav_and_reaches_the_runtime() -> None:
    from sinsd.runtime.settings import settings_from_config

    cfg = parse_config({})
    assert cfg.filter.model == "nav"
    assert (cfg.sensor.noise_rate_hz, cfg.sensor.sample_kind) == (819.2, "point")
    st = settings_from_config(cfg)
    assert (st.model, st.sample_rate_hz, st.sample_kind) == ("nav", 819.2, "point")
    st = settings_from_config(parse_config({"filter": {"model": "paper", "kind": "pf"},
                                            "sensor": {"noise_rate_hz": 200.0,
                                                       "sample_kind": "mean"}}))
    assert (st.model, st.kind, st.sample_rate_hz, st.sample_kind) == ("paper", "pf", 200.0,
                                                                      "mean")
    for path in EXAMPLES:  # every example says which model it runs
        assert "model = " in path.read_text(encoding="utf-8"), path.name

"""The config -> sources adapter and the replay configuration (nothing opened)."""

from __future__ import annotations

import pytest

from sinsd.cli.replay import replay_config
from sinsd.config import ConfigError, load_config, parse_config
from sinsd.daemon.inputs import make_sources


def _cfg(**tables):
    return parse_config(tables)


def test_embedded_default_is_the_simulated_bridge():
    (role, src), = make_sources(load_config(None))
    assert role == "imu" and src.kind == "sim"


def test_one_mavlink_link_serves_imu_and_gnss():
    url = "udpin:127.0.0.1:14999"
    srcs = make_sources(_cfg(imu={"source": "mavlink", "mavlink": {"url": url}},
                             gnss={"source": "mavlink", "mavlink": {"url": url}}))
    assert [r for r, _ in srcs] == ["imu"]
    srcs = make_sources(_cfg(imu={"source": "can"},
                             gnss={"source": "mavlink", "mavlink": {"url": url}}))
    assert [(r, s.kind) for r, s in srcs] == [("imu", "can"), ("gnss", "mavlink")]


def test_gnss_sim_needs_the_simulated_imu():
    with pytest.raises(ConfigError, match=r"gnss\.source"):
        make_sources(_cfg(imu={"source": "can"}, gnss={"source": "sim"}))


def test_slcan_bus_malformed_lines_reach_the_counters():
    """The block-reading slcan bus serves ``interface = "sinsd_slcan"`` and its malformed
    lines are counted with the sources' counters (so they reach health.counters)."""
    import os
    import tty

    from drivers.slcan_bus import BufferedSlcanBus
    from sinsd.daemon.inputs import Inputs

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        inp = Inputs.open(_cfg(imu={"source": "can", "can": {
            "interface": "sinsd_slcan", "channel": os.ttyname(slave)}}))
        try:
            assert isinstance(inp.sources[0][1].bus, BufferedSlcanBus)
            assert inp.counters()["imu.slcan.malformed"] == 0
            os.read(master, 100)  # the opening sequence
            os.write(master, b"nonsense\rt0A19ZZ\r")
            for _ in range(20):
                inp.poll(0.05)
                if inp.counters()["imu.slcan.malformed"] == 2:
                    break
            assert inp.counters()["imu.slcan.malformed"] == 2
        finally:
            inp.close()
    finally:
        for fd in (master, slave):
            os.close(fd)


def test_replay_config_takes_gnss_from_a_tlog_or_the_config(tmp_path):
    flight = load_config("config/sinsd.toml")
    r = replay_config(flight, "x.tlog", "max")
    assert (r.imu.source, r.imu.replay.path, r.imu.replay.speed) == ("replay", "x.tlog", "max")
    assert r.gnss.source == "mavlink" and r.record.path == ""
    assert replay_config(flight, "x.tlog.gz", "2").gnss.source == "mavlink"
    assert replay_config(flight, "x.blf", "1").gnss.source == "config"
    with pytest.raises(ConfigError, match="--speed"):
        replay_config(flight, "x.blf", "fast")
    (role, src), = make_sources(replay_config(flight, "x.blf", "max"))
    assert role == "imu" and src.kind == "replay"


class _Listed:
    def __init__(self, kind, items):
        self.kind, self._items, self.counters = kind, list(items), {"received": len(items)}

    def poll(self, timeout_s=0.0):
        out, self._items = self._items, []
        return out


def test_imu_samples_on_the_gnss_link_are_dropped_and_counted():
    """An autopilot streaming SCALED_IMU on the GNSS link must not feed a second time base
    into the epochs: only the IMU source's samples pass, the others are counted."""
    import numpy as np

    from drivers.samples import GnssFix, ImuSample
    from sinsd.daemon.inputs import Inputs

    def imu(t, src):
        return ImuSample(t, np.zeros(3), np.zeros(3), 20.0, frozenset(), int(t * 100), src)

    fix = GnssFix(0.5, 56.47, 84.95, 150.0, np.zeros(3), 1.0, 2.0, 0.1, 3)
    inp = Inputs([("imu", _Listed("can", [imu(0.01, "BRIDGE"), imu(0.02, "BRIDGE")])),
                  ("gnss", _Listed("mavlink", [imu(0.5, "SCALED_IMU"), fix,
                                               imu(0.6, "SCALED_IMU")]))])
    items = inp.poll(0.0)
    # the fix waits for its link's clock to be mapped onto the IMU's (sinsd/daemon/timebase)
    assert [getattr(i, "source", "fix") for i in items] == ["BRIDGE", "BRIDGE"]
    c = inp.counters()
    assert c["gnss.mavlink.imu_ignored"] == 2 and c["gnss.mavlink.received"] == 3
    assert c["gnss.mavlink.time_unmapped"] == 1
    assert "imu.can.imu_ignored" not in c


def test_replay_config_with_a_gnss_log():
    cfg = replay_config(load_config(None), "imu.blf", "max", "gnss.tlog")
    assert cfg.imu.replay.gnss_path == "gnss.tlog" and cfg.gnss.source == "mavlink"
    (role, src), = make_sources(cfg)  # one merged source, no live GNSS link
    assert role == "imu" and src.kind == "replay" and str(src.gnss_path) == "gnss.tlog"
    with pytest.raises(ConfigError, match=r"--gnss.*\.tlog"):
        replay_config(load_config(None), "imu.blf", "max", "gnss.blf")


def _mav_packets(key=None):
    from drivers.mavlink import mavlink

    out = []
    for sysid in (1, 2):
        mav = mavlink.MAVLink(None, sysid, 1)
        if key is not None and sysid == 1:
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.timestamp = 1
        for i in range(3):
            m = mavlink.MAVLink_scaled_imu_message(i, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
            out.append(bytes(m.pack(mav)))
    return out


def test_mavlink_link_reads_only_the_configured_system():
    (_, src), = make_sources(_cfg(imu={"source": "mavlink",
                                       "mavlink": {"url": "udpin:127.0.0.1:14998",
                                                   "source_system": 2}}))
    got = [it for p in _mav_packets() for it in src.decoder.feed(p)]
    assert len(got) == 3
    assert src.counters.rejected == {"other_system": 3}


def test_allow_unsigned_is_wired_to_the_decoder(tmp_path):
    key = bytes(range(32))
    kf = tmp_path / "key"
    kf.write_bytes(key)
    for allow, n in ((False, 3), (True, 6)):
        (_, src), = make_sources(_cfg(imu={"source": "mavlink", "mavlink": {
            "url": "udpin:127.0.0.1:14998", "source_component": 0, "source_system": 1,
            "signing_key_file": str(kf), "allow_unsigned": allow}}))
        src.decoder.source_system = None  # both systems: one signed, one not
        got = [it for p in _mav_packets(key) for it in src.decoder.feed(p)]
        assert len(got) == n
        assert src.counters.get("unsigned", 0) == (3 if allow else 0)
    with pytest.raises(ConfigError, match="allow_unsigned"):
        _cfg(imu={"mavlink": {"allow_unsigned": True}})


def test_sim_via_direct_needs_no_virtual_bus():
    cfg = _cfg(imu={"source": "sim", "can": {"interface": "socketcan"},
                    "sim": {"via": "direct", "realtime": False}})
    (_, src), = make_sources(cfg)
    assert src.kind == "sim" and src.via == "direct"
    src.open()
    try:
        assert len(src.poll(0.0)) > 0 and src._tx is None
    finally:
        src.close()

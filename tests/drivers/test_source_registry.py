"""The SOURCES registry and the sources' poll/reconnect behaviour (clock injected)."""

from __future__ import annotations

import can
import numpy as np
import pytest

from drivers import SOURCES, get_source
from drivers.can_source import CanBridgeSource
from drivers.samples import Counters, GnssFix, ImuSample
from sinsd.earth import DEFAULT_ORIGIN
from sinsd.sim.bridge import SimBridge, SimSource


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += max(dt, 0.0)


def test_registry_names_and_error():
    assert set(SOURCES) == {"can", "mavlink", "replay"}
    for name in SOURCES:
        cls = get_source(name)
        assert all(hasattr(cls, a) for a in ("open", "poll", "close", "counters"))
    with pytest.raises(ValueError, match="known sources: can, mavlink, replay"):
        get_source("socketcan")


def test_keyword_only_configuration():
    with pytest.raises(TypeError):
        CanBridgeSource("socketcan")  # type: ignore[misc]


class FlakyBus:
    """Fails on recv every other incarnation; records shutdowns."""

    made = 0

    def __init__(self, frames, **kwargs):
        FlakyBus.made += 1
        self.kwargs = kwargs
        self.frames = frames
        self.n = FlakyBus.made

    def recv(self, timeout=None):
        if self.n % 2 == 1:
            raise can.CanOperationError("ENETDOWN")
        return self.frames.pop(0) if self.frames else None

    def shutdown(self):
        pass


def test_bus_errors_reconnect_with_backoff_never_raise():
    clk = FakeClock()
    frames = SimBridge(scenario="static", seed=0).messages_until(0.1)
    made = []

    def factory(**kw):
        if len(made) == 1:
            made.append("refused")
            raise can.CanInitializationError("no such device")
        b = FlakyBus(frames, **kw)
        made.append(b)
        return b

    FlakyBus.made = 0
    src = CanBridgeSource(interface="socketcan", channel="can9", bitrate=500_000,
                          bus_options={"fd": False, "receive_own_messages": False},
                          backoff_initial_s=0.1, backoff_max_s=0.4, clock=clk, sleep=clk.sleep,
                          bus_factory=factory)
    src.open()
    assert made[0].kwargs == {"interface": "socketcan", "channel": "can9", "bitrate": 500_000,
                              "fd": False, "receive_own_messages": False}
    items = []
    for _ in range(40):
        items += src.poll(0.05)
    c = src.counters
    assert c["bus_errors"] >= 2 and c.reconnects >= 1
    assert len(items) > 0 and all(isinstance(s, ImuSample) for s in items)
    assert max(clk.sleeps) <= 0.05 + 1e-12  # poll never sleeps past its timeout
    src.close()
    assert src.poll(0.1) == []


def test_given_bus_is_used_and_not_closed():
    tx = can.Bus(interface="virtual", channel="given-bus")
    rx = can.Bus(interface="virtual", channel="given-bus")
    src = CanBridgeSource(bus=rx)
    src.open()
    for m in SimBridge(scenario="static", seed=0).messages_until(0.05):
        tx.send(m)
    got = src.poll(0.5)
    src.close()
    assert len(got) == 41
    tx.send(can.Message(arbitration_id=0x0B2, data=bytes(8), is_extended_id=False))
    assert rx.recv(1.0) is not None  # still open
    tx.shutdown()
    rx.shutdown()


def test_sim_source_paced_by_injected_clock():
    clk = FakeClock()
    src = SimSource(scenario="circle", seed=1, speed=1.0, duration_s=3.0, clock=clk,
                    sleep=clk.sleep)
    src.open()
    items = []
    while not src.eof:
        clk.t += 0.25
        items += src.poll(0.0)
    src.close()
    imu = [s for s in items if isinstance(s, ImuSample)]
    fixes = [f for f in items if isinstance(f, GnssFix)]
    assert len(imu) == round(3.0 * 819.2)
    # the simulated receiver's default: 5 Hz
    assert len(fixes) == 15 and abs(fixes[0].lat_deg - DEFAULT_ORIGIN.lat_deg) < 1e-3
    assert isinstance(src.counters, Counters) and not src.counters.rejected


def test_sim_source_as_fast_as_possible():
    src = SimSource(scenario="static", seed=0, speed=None, duration_s=1.0, gnss=False)
    src.open()
    n = 0
    while not src.eof:
        n += len(src.poll(0.0))
    src.close()
    assert n == 820  # k / 819.2 < 1 s for k = 0..819


def test_mavlink_source_bad_url_counts_and_retries():
    clk = FakeClock()
    src = get_source("mavlink")(url="tcp:127.0.0.1:1", clock=clk, sleep=clk.sleep,
                                backoff_initial_s=0.1)
    src.open()
    for _ in range(5):
        assert src.poll(0.05) == []
    assert src.counters["bus_errors"] >= 2
    src.close()


def test_mavlink_source_reads_a_tlog_file(tmp_path):
    from drivers.mavlink import mavlink
    from drivers.tlog import TlogWriter

    mav = mavlink.MAVLink(None, 1, 1)
    with TlogWriter(tmp_path / "f.tlog") as w:
        for i in range(10):
            w.write(mavlink.MAVLink_scaled_imu_message(i, 0, 0, -1000, 0, 0, 0, 0, 0, 0).pack(mav),
                    t_s=float(i))
    src = get_source("mavlink")(url=str(tmp_path / "f.tlog"))
    src.open()
    items = src.poll(0.0)
    assert len(items) == 10 and src.eof


def test_bench_functions_return_figures():
    from sinsd.bench.io import bench_bridge_decode, bench_mavlink_parse

    b = bench_bridge_decode(3000, repeats=2, with_cantools=True)
    assert b["frames"] == 3000 and b["frames_per_s"]["median"] > 0
    assert b["speedup_vs_cantools"] > 0
    m = bench_mavlink_parse(300, repeats=2)
    assert set(m["messages_per_s"]) == {"unsigned", "signed"}


def test_backoff_doubles_to_the_cap_and_resets_on_success():
    from drivers.backoff import Backoff

    clk = FakeClock()
    b = Backoff(initial_s=0.1, max_s=0.5, clock=clk)
    assert b.wait_s() == 0.0
    waits, logged = [], []
    for _ in range(5):
        logged.append(b.failed())
        waits.append(round(b.wait_s(), 9))
    assert waits == [0.1, 0.2, 0.4, 0.5, 0.5]
    assert logged == [True, True, False, True, False]  # 1st, 2nd, 4th failure
    assert b.succeeded() == 5 and b.failures == 0
    b.failed()
    assert round(b.wait_s(), 9) == 0.1
    with pytest.raises(ValueError, match="backoff_max_s"):
        Backoff(initial_s=1.0, max_s=0.5)


def test_mavlink_source_takes_a_decoder_and_records_through_it(tmp_path):
    from drivers.mavlink import MavlinkDecoder, mavlink
    from drivers.tlog import TlogWriter, iter_tlog

    mav1, mav2 = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 2, 1)
    with TlogWriter(tmp_path / "f.tlog") as w:
        for i in range(10):
            m = mavlink.MAVLink_scaled_imu_message(i, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
            w.write(m.pack(mav1 if i % 2 else mav2), t_s=float(i))
    dec = MavlinkDecoder(source_system=1)
    rec = tmp_path / "rec.tlog"
    src = get_source("mavlink")(url=str(tmp_path / "f.tlog"), decoder=dec,
                                record_path=str(rec))
    src.open()
    items = src.poll(0.0)
    src.close()
    assert len(items) == 5 and src.counters is dec.counters
    assert dec.counters.rejected == {"other_system": 5}
    assert len(list(iter_tlog(rec.read_bytes()))) == 10  # every packet, as received
    with pytest.raises(ValueError, match="on_packet"):
        get_source("mavlink")(url="udpin:127.0.0.1:0", record_path=str(rec),
                              decoder=MavlinkDecoder(on_packet=print))


def test_sim_source_direct_gives_the_samples_of_the_virtual_bus(tmp_path):
    def run(via, **kw):
        src = SimSource(scenario="circle", seed=2, speed=None, duration_s=1.5, via=via,
                        gnss=True, **kw)
        src.open()
        items = []
        while not src.eof:
            items += src.poll(0.0)
        src.close()
        return items, src.counters

    (a, ca), (b, cb) = run("can"), run("direct", record_path=str(tmp_path / "d.asc"))
    ia = [s for s in a if isinstance(s, ImuSample)]
    ib = [s for s in b if isinstance(s, ImuSample)]
    assert len(ib) == len(ia) > 1200
    assert [s.t_s for s in ia] == [s.t_s for s in ib]
    assert all(np.array_equal(x.gyro_radps, y.gyro_radps) for x, y in zip(ia, ib, strict=True))
    assert sum(isinstance(f, GnssFix) for f in b) == 8  # 5 Hz for 1.5 s
    assert ca.as_dict() == cb.as_dict()
    # what the direct source recorded replays to the same samples
    from drivers.replay import ReplaySource

    rp = ReplaySource(path=tmp_path / "d.asc")
    rp.open()
    again = []
    while not rp.eof:
        again += rp.poll()
    assert [s.t_s for s in again] == [s.t_s for s in ib]
    with pytest.raises(ValueError, match="via"):
        SimSource(via="spi")  # type: ignore[arg-type]

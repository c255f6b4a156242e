"""The daemon's one counter sink: the sources', the publisher's and the daemon's own counters
all reach health.counters, and stay monotonic across a reload that replaces them."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from drivers.samples import Counters
from sinsd.config import load_config
from sinsd.daemon.inputs import Inputs
from sinsd.daemon.sdnotify import Notifier
from sinsd.daemon.wiring import Daemon
from sinsd.publish.zenoh_pub import Publisher
from sinsd.runtime.counters import CounterSink
from sinsd.runtime.pipeline import Runtime
from sinsd.runtime.settings import settings_from_config
from tests.runtime.fakes import samples


class _ListSource:
    """Static IMU samples in batches of 0.25 s of sensor time; rejects one frame in the
    third batch; ``eof`` once all are out."""

    kind = "replay"

    def __init__(self, seconds: float) -> None:
        ss = samples(0.0, seconds)
        self._batches = [ss[i:i + 25] for i in range(0, len(ss), 25)]
        self.counters = Counters()
        self._n = 0

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def poll(self, timeout_s: float = 0.0) -> list:
        time.sleep(0.05)  # a live source's pace: the publisher's thread runs meanwhile
        self._n += 1
        if self._n == 3:
            self.counters.reject("crc")
        return self._batches.pop(0) if self._batches else []

    @property
    def eof(self) -> bool:
        return not self._batches


class _BrokenPut:
    """A zenoh publisher whose puts raise (pose) or block until released (bias)."""

    def __init__(self, inner, *, block: threading.Event | None) -> None:
        self.inner, self.block = inner, block

    def put(self, data: bytes) -> None:
        if self.block is None:
            raise RuntimeError("network down")
        self.block.wait(30.0)

    def undeclare(self) -> None:
        self.inner.undeclare()


class _Daemon(Daemon):
    def __init__(self, listen_cfg, release: threading.Event) -> None:
        cfg = load_config(None)
        # The test's IMU list has no GNSS: start from the config's initial conditions.
        cfg = cfg.model_copy(update={"gnss": cfg.gnss.model_copy(update={"source": "config"})})
        super().__init__(cfg, notifier=Notifier(None))
        self._zcfg = listen_cfg.model_copy(update={"queue_size": 8})
        self._release = release

    def _open_inputs(self, cfg):
        return Inputs([("imu", _ListSource(8.0))])

    def _open_publisher(self, cfg):
        pub = Publisher.open(self._zcfg, prefix="sinsd/wiring")
        pub._publishers["pose"] = _BrokenPut(pub._publishers["pose"], block=None)
        pub._publishers["bias"] = _BrokenPut(pub._publishers["bias"], block=self._release)
        return pub


def test_publisher_drops_errors_and_source_rejections_reach_health(listen_cfg) -> None:
    release = threading.Event()
    d = _Daemon(listen_cfg, release)
    seen: list[dict[str, int]] = []
    emit = d.emit

    def capture(out):
        seen.append(out.counters)
        emit(out)

    d.emit = capture  # type: ignore[method-assign]
    timer = threading.Timer(20.0, release.set)  # a broken test must not hang
    timer.start()
    try:
        assert d.run() == 0
    finally:
        release.set()
        timer.cancel()
    last = seen[-1]
    assert last["publish.errors"] >= 1  # the pose put raised
    assert last["publish.dropped"] >= 1  # the bias put blocked and the queue overflowed
    assert last["publish.published"] > last["publish.sent"]
    assert last["imu.replay.rejected.crc"] == 1
    assert last["degraded.source_rejections"] == 1
    assert last["reloads.ok"] == 0 and last["publish.rejected"] == 0  # exist before counting


def test_sink_folds_replaced_counters_and_sums_shared_names() -> None:
    sink = CounterSink()
    src = Counters()
    sink.attach_source(lambda: src, prefix="imu.can.")
    src.reject("crc", 2)
    assert sink.snapshot()["imu.can.rejected.crc"] == 2 and sink.rejections() == 2
    sink.fold(src, prefix="imu.can.")  # the source goes away on a reload ...
    src = Counters()  # ... and a new one counts from zero
    src.reject("crc")
    assert sink.snapshot()["imu.can.rejected.crc"] == 3 and sink.rejections() == 3
    with pytest.raises(KeyError):
        sink["never.counted"]


def test_reload_of_a_replay_keeps_deriving_the_replay_config(tmp_path) -> None:
    """SIGHUP during ``sinsd replay``: the reloaded file goes through the same derivation as
    at start (imu.source = replay of the same log), so the sources are not reopened from the
    file's own ``[imu]`` (a live bus) and a changed filter setting still applies."""
    from sinsd.cli.replay import replay_config

    src = Path("config/replay-minimal.toml").read_text()
    path = tmp_path / "replay.toml"
    path.write_text(src)

    def derive(c):
        return replay_config(c, "flight.blf", "max", explicit=True)

    opened: list[str] = []

    class _D(Daemon):
        def _open_inputs(self, cfg):
            opened.append(cfg.imu.source)
            return Inputs([("imu", _ListSource(1.0))])

        def _open_publisher(self, cfg):
            raise AssertionError("the zenoh section did not change")

    d = _D(derive(load_config(path)), config_path=path, notifier=Notifier(None), derive=derive)
    d.inputs = d._open_inputs(d.cfg)
    d.runtime = Runtime(settings_from_config(d.cfg), clock=time.monotonic, counters=d.counters)
    opened.clear()
    path.write_text(src + '\n[filter]\nkind = "ukf"\n')
    assert d.reload()
    assert d.cfg.imu.source == "replay" and d.cfg.imu.replay.path == "flight.blf"
    assert opened == []  # the same replay input: not reopened
    assert d.runtime.settings.kind == "ukf"
    # without the derivation the file's own [imu] (the live bus) would have been opened
    d2 = _D(derive(load_config(path)), config_path=path, notifier=Notifier(None))
    d2.inputs = d2._open_inputs(d2.cfg)
    d2.runtime = Runtime(settings_from_config(d2.cfg), clock=time.monotonic,
                         counters=d2.counters)
    opened.clear()
    assert d2.reload() and opened == ["can"]

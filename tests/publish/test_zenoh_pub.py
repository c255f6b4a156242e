"""The Zenoh publisher on two loopback sessions: keys, payloads, status, liveliness, queueing."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from sinsd.config import ConfigError, ZenohConfig
from sinsd.publish import payloads as P
from sinsd.publish.schemas import SCHEMA_DIR, validate
from sinsd.publish.zenoh_pub import Publisher, session_config
from tests.conftest import free_port, wait_for
from tests.publish import samples

PREFIX = "sinsd/test1"


def test_session_config_defaults_scouting_off(listen_cfg: ZenohConfig) -> None:
    zc = session_config(listen_cfg)
    assert json.loads(zc.get_json("scouting/multicast/enabled")) is False
    assert json.loads(zc.get_json("scouting/gossip/enabled")) is False
    assert json.loads(zc.get_json("mode")) == "peer"
    assert json.loads(zc.get_json("listen/endpoints")) == listen_cfg.listen
    assert json.loads(zc.get_json("connect/endpoints")) == []


def test_session_config_file_is_base_and_toml_overrides(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] },\n'
                 '  scouting: { multicast: { enabled: false } }, // TLS/ACL would go here\n'
                 '  queries_default_timeout: 1234 }\n')
    cfg = ZenohConfig.model_validate({"config_file": str(f), "connect": ["tcp/127.0.0.1:2"]})
    zc = session_config(cfg)
    assert json.loads(zc.get_json("queries_default_timeout")) == 1234  # kept from the file
    assert json.loads(zc.get_json("mode")) == "client"  # not written in the TOML: file wins
    assert json.loads(zc.get_json("connect/endpoints")) == ["tcp/127.0.0.1:2"]  # TOML wins
    bad = ZenohConfig(config_file=str(tmp_path / "missing.json5"))
    with pytest.raises(ConfigError, match=r"zenoh\.config_file"):
        session_config(bad)


def _received(client_session) -> tuple[dict[str, list[bytes]], object, object]:
    got: dict[str, list[bytes]] = {t: [] for t in P.TOPICS}
    encodings: set[str] = set()
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got[str(sample.key_expr).rsplit("/", 1)[1]].append(sample.payload.to_bytes())
            encodings.add(str(sample.encoding))

    sub = client_session.declare_subscriber(f"{PREFIX}/**", on_sample)
    return got, encodings, sub


def test_subscriber_receives_every_key_with_valid_payloads(listen_cfg, client_session) -> None:
    got, encodings, _sub = _received(client_session)
    pub = Publisher.open(listen_cfg, prefix=PREFIX)
    epoch = iter(range(10_000))

    def publish_epoch() -> None:
        e = next(epoch)
        for make in samples.ALL.values():
            pub.publish(make(e))

    try:
        assert wait_for(lambda: all(len(v) >= 3 for v in got.values()), action=publish_epoch)
    finally:
        stats = pub.close()
    assert stats.errors == 0 and stats.dropped == 0
    assert encodings == {"application/json"}
    for topic, blobs in got.items():
        schema = json.loads((SCHEMA_DIR / f"{topic}.json").read_text())
        for blob in blobs:
            payload = P.parse_payload(blob)
            assert isinstance(payload, P.TOPICS[topic])
            assert validate(json.loads(blob), schema) == []
        epochs = [json.loads(b)["epoch"] for b in blobs]
        assert epochs == sorted(epochs)  # one session, one thread: order is kept


def test_status_queryable_answers_the_latest(listen_cfg, client_session) -> None:
    clock = iter(float(x) for x in range(100, 10_000))
    with Publisher.open(listen_cfg, prefix=PREFIX, version="9.9.9",
                        clock=lambda: next(clock)) as pub:

        def get_status() -> list[P.Status]:
            replies = client_session.get(f"{PREFIX}/status", timeout=2.0)
            return [P.Status.model_validate_json(r.ok.payload.to_bytes())
                    for r in replies if r.ok is not None]

        assert wait_for(lambda: len(get_status()) == 1)
        empty = get_status()[0]
        assert empty.pose is None and empty.health is None and empty.version == "9.9.9"
        for e in range(5):
            pub.publish(samples.pose(e))
            pub.publish(samples.health(e))
        pub.publish(samples.timing(2))
        (status,) = get_status()
    assert status.pose == samples.pose(4)
    assert status.health == samples.health(4)
    assert status.timing == samples.timing(2)
    assert status.bias is None
    assert status.uptime_s > 0
    schema = json.loads((SCHEMA_DIR / "status.json").read_text())
    assert validate(json.loads(P.to_json(status)), schema) == []


def test_liveliness_token_seen_then_gone_after_close(listen_cfg, client_session) -> None:
    import zenoh

    events: list[tuple[str, str]] = []

    def on_token(s) -> None:
        kind = "PUT" if s.kind == zenoh.SampleKind.PUT else "DELETE"
        events.append((str(s.key_expr), kind))

    client_session.liveliness().declare_subscriber(f"{PREFIX}/alive", on_token, history=True)
    pub = Publisher.open(listen_cfg, prefix=PREFIX)
    assert wait_for(lambda: (f"{PREFIX}/alive", "PUT") in events)
    alive = list(client_session.liveliness().get(f"{PREFIX}/alive", timeout=2.0))
    assert [str(r.ok.key_expr) for r in alive if r.ok] == [f"{PREFIX}/alive"]
    pub.close()
    assert wait_for(lambda: (f"{PREFIX}/alive", "DELETE") in events)
    assert events.count((f"{PREFIX}/alive", "PUT")) == 1


class _StalledPut:
    """Wraps a zenoh publisher; the first put blocks until released (a stuck network)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.entered = threading.Event()
        self.release = threading.Event()
        self.released_by_timeout = False
        self.sent: list[int] = []

    def put(self, data: bytes) -> None:
        self.entered.set()
        if not self.release.wait(30.0):
            self.released_by_timeout = True
        self.sent.append(json.loads(data)["epoch"])
        self.inner.put(data)

    def undeclare(self) -> None:
        self.inner.undeclare()


def test_publish_never_waits_for_a_stalled_drain(listen_cfg) -> None:
    queue_size, n = 8, 500
    pub = Publisher.open(listen_cfg.model_copy(update={"queue_size": queue_size}),
                         prefix=PREFIX)
    stalled = _StalledPut(pub._publishers["pose"])
    pub._publishers["pose"] = stalled
    try:
        pub.publish(samples.pose(0))
        assert stalled.entered.wait(10.0)  # the drain thread is now stuck inside put
        returned = 0
        for e in range(1, n + 1):
            pub.publish(samples.pose(e))
            returned += 1
        stats = pub.stats()
        # Every call returned while the drain was still stuck; the queue kept the newest.
        assert returned == n and not stalled.release.is_set()
        assert stats.queued == queue_size
        assert stats.dropped == n - queue_size
        assert stats.sent == 0
        assert pub.status().pose == samples.pose(n)  # the queryable sees the newest at once
    finally:
        stalled.release.set()
        final = pub.close(timeout_s=10.0)
    assert not stalled.released_by_timeout
    assert stalled.sent == [0, *range(n - queue_size + 1, n + 1)]  # oldest were dropped
    assert final.sent == 1 + queue_size and final.dropped == n - queue_size
    assert final.published == n + 1 and final.queued == 0


def test_close_gives_up_on_a_stuck_put_and_counts_unsent(listen_cfg) -> None:
    pub = Publisher.open(listen_cfg.model_copy(update={"queue_size": 4}), prefix=PREFIX)
    stalled = _StalledPut(pub._publishers["bias"])
    pub._publishers["bias"] = stalled
    try:
        for e in range(4):
            pub.publish(samples.bias(e))
        assert stalled.entered.wait(10.0)
        final = pub.close(timeout_s=0.05)
    finally:
        stalled.release.set()
    assert final.dropped == 3 and final.sent == 0  # 1 in flight, 3 never sent
    pub.publish(samples.bias(9))  # after close: dropped, no exception
    assert pub.stats().dropped == 4
    assert pub.close().dropped == 4  # idempotent


def test_two_publishers_cannot_share_a_port() -> None:
    port = free_port()
    cfg = ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    with Publisher.open(cfg, prefix=PREFIX), pytest.raises(RuntimeError, match=str(port)):
        Publisher.open(cfg, prefix="sinsd/other")

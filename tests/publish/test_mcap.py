"""``sinsd replay --mcap``: a simulated flight's .tlog replayed in process, without Zenoh, into
an MCAP file that the ``mcap`` reader reads back: every epoch, in order, with the schemas."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sinsd.cli import subcommand_main
from sinsd.publish.schemas import SCHEMA_DIR, validate

PREFIX = "sinsd/uav1"  # the embedded config's vehicle
PROTOBUF = {"fix": "foxglove.LocationFix", "pose": "foxglove.PoseInFrame",
            "tf": "foxglove.FrameTransform"}
JSON = {"nav": "sinsd.pose/1", "bias": "sinsd.bias/1", "timing": "sinsd.timing/1",
        "health": "sinsd.health/1", "state": "sinsd.view.state/1"}


@pytest.fixture(scope="module")
def replayed(tmp_path_factory) -> tuple[Path, list[dict]]:
    """A 6-s car run as a .tlog (``sinsd sim --out``), replayed at full speed with
    ``--mcap`` and ``--estimates``; Zenoh sessions are refused, so none is opened."""
    import sinsd.publish.zenoh_pub as zp

    d = tmp_path_factory.mktemp("mcap")
    log, mcap, est = d / "car.tlog", d / "car.mcap", d / "est.jsonl"
    assert subcommand_main("sim", ["--out", str(log), "--duration", "6",
                                   "--scenario", "car"]) == 0
    mp = pytest.MonkeyPatch()
    mp.setattr(zp, "open_session", lambda *a, **k: pytest.fail("replay --mcap opened Zenoh"))
    try:
        assert subcommand_main("replay", [str(log), "--speed", "max", "--mcap", str(mcap),
                                          "--estimates", str(est),
                                          "--log-level", "WARNING"]) == 0
    finally:
        mp.undo()
    epochs = [json.loads(line) for line in est.read_text().splitlines()]
    return mcap, epochs


def _read(mcap: Path):
    from mcap.reader import make_reader

    with mcap.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch.name, sch.encoding, ch.message_encoding, m.log_time, m.data)
                for sch, ch, m in reader.iter_messages(log_time_order=False)]
    return summary, msgs


def test_mcap_holds_every_epoch_in_order_with_the_schemas(replayed) -> None:
    mcap, epochs = replayed
    assert len(epochs) >= 3, "the replay produced too few epochs to test"
    summary, msgs = _read(mcap)
    root = f"/{PREFIX}"
    by_topic: dict[str, list] = {}
    for topic, schema, sch_enc, msg_enc, log_time, data in msgs:
        by_topic.setdefault(topic, []).append((schema, sch_enc, msg_enc, log_time, data))
    for name, schema in PROTOBUF.items():
        assert {(s, e, me) for s, e, me, *_ in by_topic[f"{root}/{name}"]} == \
            {(schema, "protobuf", "protobuf")}
    # the well-known schemas are the SDK's own definitions, byte for byte
    from foxglove import messages as fm

    stored = {sc.name: sc.data for sc in summary.schemas.values()}
    for schema in PROTOBUF.values():
        assert stored[schema] == getattr(fm, schema.split(".")[1]).get_schema().data, schema
    for name, schema in JSON.items():
        assert {(s, e, me) for s, e, me, *_ in by_topic[f"{root}/{name}"]} == \
            {(schema, "jsonschema", "json")}

    nav = [json.loads(data) for *_, data in by_topic[f"{root}/nav"]]
    # written in order: the file's message order is the epochs' order, as the estimates'
    assert [(p["epoch"], p["t"]) for p in nav] == [(e["epoch"], e["t"]) for e in epochs]
    assert [lt for *_, lt, _ in by_topic[f"{root}/nav"]] == [round(e["t"] * 1e9) for e in epochs]
    n = len(epochs)
    for name in ("fix", "pose", "bias", "timing"):
        assert len(by_topic[f"{root}/{name}"]) == n, name
    assert len(by_topic[f"{root}/tf"]) == 2 * n
    # every epoch, those before the first estimate included, has its health, in order
    health = [json.loads(d)["epoch"] for *_, d in by_topic[f"{root}/health"]]
    assert health == list(range(len(health))) and health[-1] == epochs[-1]["epoch"]
    assert [json.loads(d)["epoch"] for *_, d in by_topic[f"{root}/state"]] == health
    assert [json.loads(d)["epoch"] for *_, d in by_topic[f"{root}/bias"]] == \
        [e["epoch"] for e in epochs]
    assert summary.statistics.message_count == len(msgs)

    pose_schema = json.loads((SCHEMA_DIR / "pose.json").read_text())
    assert all(validate(p, pose_schema) == [] for p in nav)
    inn = by_topic.get(f"{root}/innovations", [])
    assert inn, "the car run fused no GNSS fix"
    records = sum(len(json.loads(d)["records"]) for *_, d in inn)
    per_kind = sum(len(v) for k, v in by_topic.items() if k.startswith(f"{root}/innovation/"))
    assert per_kind == records


def test_replay_mcap_to_a_folder_that_does_not_exist_fails_cleanly(tmp_path, capsys) -> None:
    log = tmp_path / "x.tlog"
    log.write_bytes(b"")
    rc = subcommand_main("replay", [str(log), "--mcap", str(tmp_path / "no" / "x.mcap"),
                                    "--log-level", "ERROR"])
    assert rc != 0
    assert "x.mcap" in capsys.readouterr().err


def test_a_reload_keeps_writing_the_same_file_with_exact_counts(tmp_path) -> None:
    """What ``replay --mcap`` does on a reload: the publisher is replaced by a new segment
    of the same file (here under a new prefix); each segment counts from its start."""
    from sinsd.publish.mcap import McapPublisher
    from tests.publish import samples

    sink = McapPublisher(tmp_path / "r.mcap", prefix="sinsd/a")
    first = sink.segment("sinsd/a")
    for e in range(3):
        first.publish(samples.pose(e))
    assert first.close().published == 3
    second = sink.segment("sinsd/b")
    second.publish(samples.pose(3))
    second.publish(samples.bias(3))
    assert first.counters() == {"published": 3, "sent": 3, "dropped": 0, "errors": 0}
    assert second.counters() == {"published": 2, "sent": 2, "dropped": 0, "errors": 0}
    sink.close()
    sink.close()  # idempotent
    _, msgs = _read(tmp_path / "r.mcap")
    nav = [(t, json.loads(d)["epoch"]) for t, *_, d in msgs if t.endswith("/nav")]
    assert nav == [("/sinsd/a/nav", 0), ("/sinsd/a/nav", 1), ("/sinsd/a/nav", 2),
                   ("/sinsd/b/nav", 3)]

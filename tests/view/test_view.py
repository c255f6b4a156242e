"""``sinsd view`` end to end on loopback: a daemon (its own loop, in process) publishing over
Zenoh, a second vehicle, the view bridging both to a Foxglove WebSocket server and an MCAP
file, and a WebSocket client speaking the Foxglove protocol that decodes what it receives."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
from pathlib import Path

import pytest

from sinsd.config import ZenohConfig
from sinsd.publish.zenoh_pub import Publisher, open_session
from tests.conftest import free_port, wait_for
from tests.publish import samples
from tests.view.support import Decoder, LoopbackDaemon

A, B = "sinsd/uavA", "sinsd/uavB"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Vehicle A: the daemon's loop; vehicle B: a publisher of sample payloads; the view
    subscribed to both prefixes, serving on a free port and recording an MCAP file."""
    from sinsd.view.live import View

    pa, pb = free_port(), free_port()
    daemon = LoopbackDaemon(ZenohConfig(listen=[f"tcp/127.0.0.1:{pa}"]), A).start()
    b_session = open_session(ZenohConfig(listen=[f"tcp/127.0.0.1:{pb}"]))
    b = Publisher(b_session, prefix=B)
    v_session = open_session(ZenohConfig(listen=[], connect=[f"tcp/127.0.0.1:{pa}",
                                                             f"tcp/127.0.0.1:{pb}"]))
    mcap = tmp_path_factory.mktemp("view") / "view.mcap"
    view = View(v_session, prefixes=[A, B], port=0, mcap=mcap)
    yield {"daemon": daemon, "b": b, "b_session": b_session, "view": view, "mcap": mcap}
    view.close()
    v_session.close()
    b.close()
    daemon.stop()


async def _foxglove_client(port: int, want: dict[str, int], *, publish=None,
                           timeout_s: float = 20.0):
    """Connect, subscribe to the topics of ``want`` (topic -> messages wanted) as they are
    advertised, and collect binary message data until each has its count."""
    import websockets

    channels: dict[int, dict] = {}
    info: dict = {}
    got: dict[str, list[bytes]] = {t: [] for t in want}
    sub_topic: dict[int, str] = {}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
        subprotocol = ws.subprotocol
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while any(len(got[t]) < n for t, n in want.items()):
            if publish is not None:
                publish()
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.01, min(0.2, deadline - loop.time())))
            except TimeoutError:
                if loop.time() > deadline:
                    break
                continue
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "serverInfo":
                    info.update(m)
                if m["op"] == "advertise":
                    subs = []
                    for c in m["channels"]:
                        channels[c["id"]] = c
                        if c["topic"] in want:
                            sid = len(sub_topic) + 1
                            sub_topic[sid] = c["topic"]
                            subs.append({"id": sid, "channelId": c["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif msg[0] == 0x01:  # message data: opcode, u32 subscription, u64 log time
                sid, _log_time = struct.unpack_from("<IQ", msg, 1)
                got[sub_topic[sid]].append(bytes(msg[13:]))
    return subprotocol, info, {c["topic"]: c for c in channels.values()}, got


def test_foxglove_client_receives_the_daemons_location_and_pose(rig) -> None:
    daemon, view = rig["daemon"], rig["view"]
    b_epoch = iter(range(10_000))

    def publish_b() -> None:
        rig["b"].publish(samples.pose(next(b_epoch)))

    want = {f"/{A}/fix": 2, f"/{A}/pose": 2, f"/{A}/tf": 2, f"/{A}/nav": 1, f"/{B}/fix": 1}
    subprotocol, info, adv, got = asyncio.run(
        _foxglove_client(view.port, want, publish=publish_b))
    assert subprotocol in SUBPROTOCOLS
    # read-only: no client publishing, parameters or services offered to whoever connects
    assert info["name"] == "sinsd view" and info.get("capabilities", []) == []
    assert {t: len(v) >= want[t] for t, v in got.items()} == {t: True for t in want}
    assert adv[f"/{A}/fix"]["schemaName"] == "foxglove.LocationFix"
    assert adv[f"/{A}/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert adv[f"/{A}/tf"]["schemaName"] == "foxglove.FrameTransform"
    assert adv[f"/{A}/nav"]["schemaName"] == "sinsd.pose/1"
    assert adv[f"/{A}/nav"]["schemaEncoding"] == "jsonschema"
    assert {adv[f"/{p}/fix"]["encoding"] for p in (A, B)} == {"protobuf"}

    dec = Decoder()
    for c in adv.values():
        if c["schemaEncoding"] == "protobuf":
            dec.add_schema(base64.b64decode(c["schema"]))
    poses = list(daemon.poses)
    assert poses, "the daemon published no pose"
    for data in got[f"/{A}/fix"]:
        m = dec.message("foxglove.LocationFix", data)
        lat, lon, alt = dec.doubles("foxglove.LocationFix", data,
                                    "latitude", "longitude", "altitude")
        cov = struct.unpack("<9d", m["position_covariance"][0])
        match = [p for p in poses if (p.lat_deg, p.lon_deg, p.alt_m) == (lat, lon, alt)]
        assert match, f"no published pose at {lat}, {lon}, {alt}"
        sn, se, sd = match[-1].position_sigma_m
        assert cov == pytest.approx([se**2, 0, 0, 0, sn**2, 0, 0, 0, sd**2], rel=1e-12)
        assert m["position_covariance_type"] == [2]  # DIAGONAL_KNOWN
        assert m["frame_id"][0].decode() == f"{A}/body"
    for data in got[f"/{A}/pose"]:
        m = dec.message("foxglove.PoseInFrame", data)
        assert m["frame_id"][0].decode() == f"{A}/ned"
        pose = dec.message("foxglove.Pose", m["pose"][0])
        xyz = dec.vector("foxglove.Vector3", pose["position"][0])
        q = dec.vector("foxglove.Quaternion", pose["orientation"][0], "xyzw")
        match = [p for p in poses if list(p.position_ned_m) == xyz]
        assert match, f"no published pose at NED {xyz}"
        w, x, y, z = match[-1].quaternion
        assert q == [x, y, z, w]
    frames = {(dec.message("foxglove.FrameTransform", d)["parent_frame_id"][0].decode(),
               dec.message("foxglove.FrameTransform", d)["child_frame_id"][0].decode())
              for d in got[f"/{A}/tf"]}
    assert frames <= {(f"{A}/enu", f"{A}/ned"), (f"{A}/ned", f"{A}/body")} and frames
    nav = json.loads(got[f"/{A}/nav"][0])
    assert nav["schema"] == "sinsd.pose/1" and nav["epoch"] in {p.epoch for p in poses}
    lat, lon = dec.doubles("foxglove.LocationFix", got[f"/{B}/fix"][0], "latitude", "longitude")
    assert (lat, lon) == (samples.pose().lat_deg, samples.pose().lon_deg)
    assert view.stats().rejected == 0


def test_a_sample_that_is_not_a_sinsd_payload_is_counted_and_dropped(rig) -> None:
    view = rig["view"]
    before = view.stats()
    nan = samples.pose(1).model_dump_json().replace('"t":1.0', '"t":NaN')
    assert "NaN" in nan
    bad = [b'{"schema": "sinsd.pose/1", "t": "soon"}', b"\xff\xfe\x00", b"[]", b"null",
           b'{"schema": "sinsd.pose/1"}', b'{"schema": "sinsd.pose/2"}', nan.encode()]
    for data in bad:
        rig["b_session"].put(f"{B}/pose", data)
    rig["b_session"].put(f"{B}/bias", samples.pose(1).model_dump_json())  # wrong key
    assert wait_for(lambda: view.stats().rejected >= before.rejected + len(bad) + 1)
    # the view goes on: a good pose of B after the bad ones is handled
    seen: list[tuple[str, int]] = []
    handle = view.bridge.handle

    def spy(prefix, payload, **kw):
        seen.append((prefix, payload.epoch))
        return handle(prefix, payload, **kw)

    view.bridge.handle = spy
    try:
        rig["b_session"].put(f"{B}/pose", samples.pose(4242).model_dump_json())
        assert wait_for(lambda: (B, 4242) in seen)
    finally:
        view.bridge.handle = handle


def test_view_mcap_holds_both_vehicles_with_their_schemas(rig) -> None:
    from mcap.reader import make_reader

    stats = rig["view"].close()  # finishes the file; the fixture's close is then a no-op
    assert stats.handled > 0
    with Path(rig["mcap"]).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schema_of = {c.topic: summary.schemas[c.schema_id].name
                     for c in summary.channels.values()}
        counts = {summary.channels[cid].topic: n
                  for cid, n in summary.statistics.channel_message_counts.items()}
    for p in (A, B):
        assert schema_of[f"/{p}/fix"] == "foxglove.LocationFix"
        assert schema_of[f"/{p}/pose"] == "foxglove.PoseInFrame"
        assert counts[f"/{p}/fix"] >= 1 and counts[f"/{p}/fix"] == counts[f"/{p}/nav"]
    assert schema_of[f"/{A}/state"] == "sinsd.view.state/1"
    assert counts[f"/{A}/tf"] == 2 * counts[f"/{A}/fix"]


def test_enu_frame_rotation_maps_ned_to_east_north_up() -> None:
    """The fixed ENU←NED rotation of the 3-D frames: v_ENU = R(q) v_NED = (E, N, −D)."""
    from sinsd.view.bridge import ENU_FROM_NED_XYZW

    x, y, z, w = ENU_FROM_NED_XYZW
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0)
    R = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    ned = [3.0, 5.0, 7.0]
    enu = [sum(R[i][j] * ned[j] for j in range(3)) for i in range(3)]
    assert enu == pytest.approx([5.0, 3.0, -7.0], abs=1e-12)


def test_location_fix_covariance_is_east_north_up() -> None:
    from foxglove.messages import LocationFix

    from sinsd.view.bridge import location_fix

    pose = samples.pose(3).model_copy(update={"position_sigma_m": [2.0, 3.0, 5.0],
                                              "valid": False})
    dec = Decoder()
    dec.add_schema(LocationFix.get_schema().data)
    data = location_fix(pose, A, 1_500_000_000).encode()
    m = dec.message("foxglove.LocationFix", data)
    assert struct.unpack("<9d", m["position_covariance"][0]) == (9, 0, 0, 0, 4, 0, 0, 0, 25)
    ts = dec.message("google.protobuf.Timestamp", m["timestamp"][0])
    assert (ts["seconds"], ts["nanos"]) == ([1], [500_000_000])
    red = dec.doubles("foxglove.Color", m["color"][0], "r", "g")
    assert red[0] > red[1]  # an invalid pose is drawn red


def _topics_on_disk(path: Path) -> list[str]:
    """The topics of the messages an MCAP file holds so far (no summary needed: a file
    still being written, or left by a killed view)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    out: list[str] = []
    try:
        with path.open("rb") as f:
            for rec in StreamReader(f).records:  # chunks are opened into their records
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append(topics[rec.channel_id])
    except (McapError, EOFError, struct.error):
        pass  # the unfinished tail
    return out


def test_a_view_started_between_epochs_shows_the_latest_from_status_and_sees_the_stop(
        tmp_path) -> None:
    """The pose put before the view started reaches Foxglove through the status query made
    when the vehicle's liveliness token is seen; the token's withdrawal is seen too. The
    recording is on disk before the view closes (the periodic flush)."""
    from sinsd.view.live import View

    port = free_port()
    c_session = open_session(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]))
    pub = Publisher(c_session, prefix="sinsd/uavC")
    v_session = open_session(ZenohConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        pub.publish(samples.pose(7))
        assert wait_for(lambda: pub.stats().sent == 1)
        mcap = tmp_path / "c.mcap"
        with View(v_session, prefixes=["sinsd/uavC"], port=0, mcap=mcap,
                  flush_s=0.05) as view:
            assert wait_for(lambda: view.stats().seeded == 1, timeout_s=10)
            st = view.stats()
            assert (st.alive, st.handled, st.messages) == (1, 0, 5)  # nav, fix, pose, 2 tf
            assert view.alive == ["sinsd/uavC"]
            assert wait_for(lambda: "/sinsd/uavC/fix" in _topics_on_disk(mcap))
            # the seeded pose arriving live is not logged twice; the next one is logged
            pub.publish(samples.pose(7))
            pub.publish(samples.pose(8))
            assert wait_for(lambda: view.stats().handled == 2)
            assert view.stats().messages == 10
            pub.close()
            assert wait_for(lambda: view.stats().alive == 0, timeout_s=10)
    finally:
        pub.close()
        v_session.close()
        c_session.close()

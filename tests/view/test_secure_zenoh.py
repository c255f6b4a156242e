"""The secure link of ``config/zenoh/`` with real sessions on loopback: the daemon's publisher
on the vehicle config (a router, TLS, user/password, access control) and ground-station
clients from the ground config, both example files used as shipped except for the
certificate paths, the endpoint and the password (certificates made here, per run)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from sinsd.cli import subcommand_main
from sinsd.config import ZenohConfig
from sinsd.publish.payloads import parse_payload
from sinsd.publish.zenoh_pub import Publisher, open_session
from tests.conftest import REPO, free_port, wait_for
from tests.publish import samples
from tests.view.support import make_certificates

PREFIX = "sinsd/uav1"
EXAMPLES = REPO / "config" / "zenoh"
PASSWORDS = {"ground": "ground-pw-test", "guest": "guest-pw-test"}


@pytest.fixture(scope="module")
def link(tmp_path_factory):
    """The vehicle's publisher on the shipped vehicle config (listening on a free port, the
    TOML ``listen`` overriding the file's), publishing poses every 20 ms, and a factory of
    ground config files."""
    d = tmp_path_factory.mktemp("zenoh-tls")
    certs = make_certificates(d)
    (d / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    files = {"/etc/sinsd/zenoh/vehicle.pem": certs["cert"],
             "/run/credentials/sinsd.service/vehicle-key.pem": certs["key"],
             "/run/credentials/sinsd.service/users.txt": d / "users.txt"}
    text = (EXAMPLES / "vehicle.json5").read_text()
    for shipped, path in files.items():
        assert f'"{shipped}"' in text
        text = text.replace(f'"{shipped}"', json.dumps(str(path)))
    vehicle = d / "vehicle.json5"
    vehicle.write_text(text)
    port = free_port()
    pub = Publisher.open(ZenohConfig(config_file=str(vehicle),
                                     listen=[f"tls/127.0.0.1:{port}"]), prefix=PREFIX)
    stop = threading.Event()

    def feed() -> None:
        e = 0
        while not stop.is_set():
            pub.publish(samples.pose(e))
            pub.publish(samples.health(e))
            e += 1
            time.sleep(0.02)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()

    def ground_file(user: str | None = "ground", password: str | None = None, *,
                    ca: Path = certs["ca"], name: str = "ground") -> Path:
        g = (EXAMPLES / "ground.json5").read_text()
        g = g.replace("/etc/sinsd/zenoh/ca.pem", str(ca))
        g = g.replace("tls/vehicle.local:7447", f"tls/localhost:{port}")
        if user is None:
            g = g.replace('usrpwd: { user: "ground", password: "CHANGE-ME" }', "usrpwd: {}")
        else:
            g = g.replace('user: "ground"', f'user: "{user}"')
            g = g.replace("CHANGE-ME", password or PASSWORDS[user])
        f = d / f"{name}.json5"
        f.write_text(g)
        return f

    yield {"pub": pub, "ground_file": ground_file, "certs": certs, "port": port}
    stop.set()
    feeder.join(2.0)
    pub.close()


@pytest.fixture(scope="module")
def ground(link):
    s = open_session(ZenohConfig(config_file=str(link["ground_file"]())))
    yield s
    s.close()


def _collect(session, key: str = "sinsd/**"):
    got: list[str] = []
    lock = threading.Lock()

    def on(sample) -> None:
        with lock:
            got.append(str(sample.key_expr))

    return got, session.declare_subscriber(key, on)


def _status(session, timeout_s: float) -> list[bytes]:
    replies = session.get(f"{PREFIX}/status", timeout=timeout_s)
    return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


def test_ground_station_receives_poses_over_tls_with_sinsd_echo(link, capsys) -> None:
    rc = subcommand_main("echo", ["--zenoh-config", str(link["ground_file"](name="echo")),
                                  "--count", "3", "--json", "--timeout", "10", f"{PREFIX}/pose"])
    out = capsys.readouterr().out.splitlines()
    assert rc == 0 and len(out) == 3
    for line in out:
        rec = json.loads(line)
        assert rec["key"] == f"{PREFIX}/pose"
        assert parse_payload(json.dumps(rec["payload"])).schema_ == "sinsd.pose/1"


def test_sinsd_view_over_tls_sees_the_vehicle_its_status_and_its_poses(ground) -> None:
    """The view's liveliness watch and status query pass the vehicle's access control (the
    reply arrives; whether it seeds anything depends on whether live samples beat it)."""
    from sinsd.view.live import View

    with View(ground, prefixes=[PREFIX], port=0) as view:
        assert wait_for(lambda: view.stats().handled >= 2 and view.stats().status_replies >= 1,
                        timeout_s=20.0)
        st = view.stats()
    assert (st.alive, st.rejected) == (1, 0)


def test_ground_station_may_query_the_status(ground) -> None:
    replies = _status(ground, 5.0)
    assert len(replies) == 1
    assert json.loads(replies[0])["schema"] == "sinsd.status/1"


@pytest.mark.parametrize("who", ["wrong password", "no credentials", "untrusted CA"])
def test_a_client_without_the_secret_cannot_connect(link, who) -> None:
    make = link["ground_file"]
    f = {"wrong password": lambda: make("ground", "not-the-password", name="wrong"),
         "no credentials": lambda: make(None, name="anonymous"),
         "untrusted CA": lambda: make(ca=link["certs"]["other_ca"], name="untrusted")}[who]()
    with pytest.raises(RuntimeError, match="cannot open Zenoh session"):
        open_session(ZenohConfig(config_file=str(f))).close()


def test_plain_tcp_is_not_served(link) -> None:
    cfg = ZenohConfig(mode="client", connect=[f"tcp/127.0.0.1:{link['port']}"])
    with pytest.raises(RuntimeError, match="cannot open Zenoh session"):
        open_session(cfg).close()


def test_a_user_without_permission_gets_nothing_and_nobody_puts_into_the_daemons_keys(
        link, ground) -> None:
    guest = open_session(ZenohConfig(config_file=str(link["ground_file"]("guest",
                                                                         name="guest"))))
    try:
        guest_got, _gsub = _collect(guest)
        ground_got, _sub = _collect(ground)
        # Delivery to the authorised subscriber shows the samples flow meanwhile.
        assert wait_for(lambda: len(ground_got) >= 10)
        assert guest_got == []
        assert _status(guest, 0.5) == []  # its query is refused too

        # Puts into the daemon's keys, from the guest and from the ground station, reach no
        # subscriber on the vehicle. Each session's status query, sent after its put on the
        # same link, returns (ground) or times out (guest) after the router handled the put.
        # (The vehicle's subscriber also sees the daemon's own puts: the intruders' carry an
        # epoch the feeder never reaches.)
        vehicle_got: list[tuple[str, bytes]] = []
        _vsub = link["pub"]._session.declare_subscriber(
            "sinsd/**", lambda smp: vehicle_got.append((str(smp.key_expr),
                                                        smp.payload.to_bytes())))
        forged = samples.pose(987_654).model_dump_json().encode()
        for s in (guest, ground):
            s.put(f"{PREFIX}/pose", forged)
            s.put(f"{PREFIX}/config", b'{"filter": {"kind": "pf"}}')
        assert len(_status(ground, 5.0)) == 1
        _status(guest, 0.3)
        time.sleep(0.05)
        assert vehicle_got, "the vehicle's own puts reach its subscriber"
        assert [k for k, data in vehicle_got if data == forged or k.endswith("/config")] == []
    finally:
        guest.close()


def test_the_daemon_declares_no_subscriber_and_sends_no_query() -> None:
    """The daemon's code (wiring, publisher, runtime, its commands) never subscribes or
    queries on a Zenoh session: nothing reaches it over Zenoh (docs/zenoh.md)."""
    import ast

    files = [*(REPO / "sinsd" / "daemon").glob("*.py"), *(REPO / "sinsd" / "publish").glob("*.py"),
             *(REPO / "sinsd" / "runtime").glob("*.py"),
             REPO / "sinsd" / "cli" / "run.py", REPO / "sinsd" / "cli" / "replay.py"]
    assert len(files) > 10
    found = []
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                name, recv = node.func.attr, ast.unparse(node.func.value)
                if name in ("declare_subscriber", "declare_querier") or (
                        name == "get" and "session" in recv.lower()):
                    found.append(f"{f.name}:{node.lineno} {recv}.{name}")
    declared = {n.func.attr for f in files for n in ast.walk(ast.parse(f.read_text()))
                if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
    assert {"declare_publisher", "declare_queryable", "declare_token"} <= declared
    assert found == []

"""``sinsd view``'s command line in process: a clean run for a duration that leaves a valid
MCAP file, and the errors that exit 2 (a bad prefix, a port in use, a bad config file)."""

from __future__ import annotations

import socket
import threading
import time

from sinsd.cli import subcommand_main
from sinsd.config import ZenohConfig
from sinsd.publish.zenoh_pub import Publisher
from tests.conftest import free_port
from tests.publish import samples


def test_view_runs_for_a_duration_and_finishes_its_mcap(tmp_path, capsys) -> None:
    from mcap.reader import make_reader

    port = free_port()
    pub = Publisher.open(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]), prefix="sinsd/uav7")
    stop = threading.Event()

    def feed() -> None:
        e = 0
        while not stop.is_set():
            pub.publish(samples.pose(e))
            e += 1
            time.sleep(0.02)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    out = tmp_path / "v.mcap"
    try:
        rc = subcommand_main("view", ["--connect", f"tcp/127.0.0.1:{port}", "--port", "0",
                                      "--prefix", "sinsd/uav7", "--duration", "0.6",
                                      "--mcap", str(out), "--log-level", "WARNING"])
    finally:
        stop.set()
        feeder.join(2.0)
        pub.close()
    assert rc == 0
    assert "ws://127.0.0.1:" in capsys.readouterr().out
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[cid].topic: n
              for cid, n in summary.statistics.channel_message_counts.items()}
    assert counts["/sinsd/uav7/fix"] >= 1
    assert counts["/sinsd/uav7/fix"] == counts["/sinsd/uav7/pose"] == counts["/sinsd/uav7/nav"]


def test_bad_arguments_exit_2(tmp_path, capsys) -> None:
    ep = ["--connect", f"tcp/127.0.0.1:{free_port()}", "--log-level", "ERROR"]
    assert subcommand_main("view", [*ep, "--prefix", "sinsd/*"]) == 2
    assert "--prefix" in capsys.readouterr().err
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    assert subcommand_main("view", ["--zenoh-config", str(bad), "--log-level", "ERROR"]) == 2
    assert "zenoh.config_file" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert subcommand_main("view", [*ep, "--port", str(port), "--duration", "0.1"]) == 2
    assert f"127.0.0.1:{port}" in capsys.readouterr().err


def test_a_view_that_hears_nothing_says_so_once(caplog) -> None:
    from types import SimpleNamespace

    from sinsd.cli.view import _wait

    quiet = SimpleNamespace(stats=lambda: SimpleNamespace(received=0, alive=0),
                            prefixes=["sinsd/uav9"])
    heard = SimpleNamespace(stats=lambda: SimpleNamespace(received=3, alive=1), prefixes=[])
    with caplog.at_level("WARNING", logger="sinsd.cli.view"):
        _wait(quiet, threading.Event(), 0.1, endpoints=["tcp/127.0.0.1:1"], quiet_s=0.02)
        _wait(heard, threading.Event(), 0.1, endpoints=["tcp/127.0.0.1:2"], quiet_s=0.02)
    warned = [r.getMessage() for r in caplog.records if "nothing received" in r.getMessage()]
    assert len(warned) == 1 and "tcp/127.0.0.1:1" in warned[0] and "sinsd/uav9/*" in warned[0]

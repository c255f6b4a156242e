"""``sinsd view``'s process: Zenoh subscriptions -> a Foxglove WebSocket server (+ MCAP).

:class:`View` subscribes to ``<P>/*`` for each vehicle prefix ``P`` it is given (or to
``sinsd/**`` when given none, each key's vehicle being the key without its last chunk),
decodes and validates every sample (``parse_payload``: schema name, closed objects, finite
numbers) and logs it through a :class:`~sinsd.view.bridge.FoxgloveBridge` on a private
``foxglove.Context`` whose sinks are the WebSocket server and, with ``mcap``, an MCAP
writer. Samples that are not sinsd payloads, or whose key does not match their ``schema``,
are counted as ``rejected`` and dropped.

The server binds ``host`` (default 127.0.0.1: a Foxglove app on the same machine; bind
another address only on a trusted network, the protocol has no authentication). Header
stamps and log times are the receive time (``docs/view.md``).

The daemon keeps no history on its put keys, so the view also watches each vehicle's
liveliness token ``<P>/alive`` (history on: the tokens already declared count): when one
appears (at the view's start, or when a daemon starts or restarts) the view logs it and
queries ``<P>/status``, and logs the reply's latest payloads of each kind that no live
sample has superseded since (and does not log again the same payload arriving live just
after), so the panels show the vehicle at once instead of after its next epoch; when a
token disappears (a clean stop or a lost link) it logs a warning. Samples keep flowing
after a restart without any action (the Zenoh session reconnects).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sinsd.publish.payloads import Status, parse_payload, topic_of
from sinsd.view.bridge import FoxgloveBridge

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

DEFAULT_KEY = "sinsd/**"
DEFAULT_PORT = 8765
STATUS_TIMEOUT_S = 2.0
MCAP_FLUSH_S = 5.0
# The daemon's order within an epoch (docs/zenoh.md): the status reply is logged in it.
STATUS_ORDER = ("pose", "bias", "timing", "innovations", "health")


@dataclass(frozen=True)
class ViewStats:
    """Counts since start: Zenoh samples ``received``, ``rejected`` (not a sinsd payload,
    or under the wrong key), ``handled``, Foxglove ``messages`` logged, ``vehicles`` seen,
    payloads ``seeded`` from status replies (those no live sample had already brought),
    ``status_replies`` accepted, vehicles ``alive`` now (liveliness tokens)."""

    received: int
    rejected: int
    handled: int
    messages: int
    vehicles: int
    seeded: int = 0
    alive: int = 0
    status_replies: int = 0


class View:
    """Bridges one Zenoh session's sinsd samples to Foxglove.

    Args:
        session: an open ``zenoh.Session`` (not closed by :meth:`close`).
        prefixes: vehicle key prefixes (e.g. ``sinsd/uav1``); empty: discover under
            ``sinsd/**``.
        port: the WebSocket port (0: any free one, see :attr:`port`).
        host: the address the server binds.
        mcap: also write every message to this MCAP file (replaced if it exists).
        clock_ns: wall-clock nanoseconds, the receive time.
        watch: follow the vehicles' liveliness tokens and seed from ``status`` (above).
        flush_s: with ``mcap``, finish the current chunk and flush the file this often (s),
            so a view that is killed or loses power loses at most that much of the
            recording (the file then lacks its index; ``docs/view.md``).
    """

    def __init__(self, session: zenoh.Session, *, prefixes: list[str] | tuple[str, ...] = (),
                 port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 mcap: str | Path | None = None, name: str = "sinsd view",
                 clock_ns: Any = time.time_ns, watch: bool = True,
                 flush_s: float = MCAP_FLUSH_S) -> None:
        import foxglove

        self._session = session
        self._clock_ns = clock_ns
        self._lock = threading.Lock()  # the counts
        self._handling = threading.Lock()  # one payload at a time, none after close
        self._received = self._rejected = self._handled = 0
        self._seeded = 0
        self._status_replies = 0
        self._alive: set[str] = set()
        self._live_kinds: set[tuple[str, str]] = set()  # (prefix, kind) since the token
        # (prefix, kind) -> (epoch, t) of a payload logged from a status reply: the same
        # payload arriving live just after is not logged twice
        self._from_status: dict[tuple[str, str], tuple[int, float]] = {}
        self.context = foxglove.Context()
        self.bridge = FoxgloveBridge(self.context)
        self._writer = (foxglove.open_mcap(Path(mcap), allow_overwrite=True,
                                           context=self.context) if mcap else None)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port,
                                                context=self.context)
        except Exception:
            if self._writer is not None:
                self._writer.close()
            raise
        self.prefixes = [p.strip("/") for p in prefixes]
        for p in self.prefixes:
            self.bridge.vehicle(p)  # advertised at once, before the first sample
        keys = [f"{p}/*" for p in self.prefixes] or [DEFAULT_KEY]
        self._closed = False
        self._stop_flush = threading.Event()
        self._flusher: threading.Thread | None = None
        if self._writer is not None and flush_s > 0:
            self._flusher = threading.Thread(target=self._flush_loop, args=(flush_s,),
                                             name="sinsd-view-mcap-flush", daemon=True)
            self._flusher.start()
        self._subscribers = [session.declare_subscriber(k, self._on_sample) for k in keys]
        if watch:
            alive = [f"{p}/alive" for p in self.prefixes] or [f"{DEFAULT_KEY}/alive"]
            self._subscribers += [session.liveliness().declare_subscriber(
                k, self._on_alive, history=True) for k in alive]

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return int(self.server.port)

    def _on_sample(self, sample: Any) -> None:
        # Runs on a Zenoh thread, which swallows exceptions: count and log them here.
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        with self._lock:
            self._received += 1
        try:
            payload = parse_payload(data)
            prefix, _, kind = key.rpartition("/")
            if not prefix or topic_of(payload) != kind:
                raise ValueError(f"key {key!r} does not carry a {payload.schema_} payload")
            with self._handling:
                if self._closed:
                    return
                seeded = self._from_status.pop((prefix, kind), None)
                if seeded != (payload.epoch, payload.t):
                    self.bridge.handle(prefix, payload, stamp_ns=self._clock_ns(), raw=data)
                self._live_kinds.add((prefix, kind))
        except Exception as exc:
            with self._lock:
                self._rejected += 1
                first = self._rejected == 1
            (log.warning if first else log.debug)("%s: sample rejected: %s", key, exc)
            return
        with self._lock:
            self._handled += 1

    def _flush_loop(self, period_s: float) -> None:
        while not self._stop_flush.wait(period_s):
            with self._handling:  # between two payloads, never inside one
                if self._closed or self._writer is None:
                    return
                try:
                    self._writer.flush()
                except Exception:
                    log.exception("MCAP flush failed")

    @property
    def alive(self) -> list[str]:
        """The vehicles whose liveliness token is declared now."""
        with self._lock:
            return sorted(self._alive)

    def _on_alive(self, sample: Any) -> None:
        # A liveliness token ``<P>/alive`` appeared (PUT) or went (DELETE); Zenoh thread.
        import zenoh

        prefix = str(sample.key_expr).removesuffix("/alive")
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            (self._alive.add if up else self._alive.discard)(prefix)
        if not up:
            log.warning("vehicle %s gone (its daemon stopped or the link is lost)", prefix)
            return
        log.info("vehicle %s up: querying %s/status", prefix, prefix)
        with self._handling:
            self._live_kinds = {pk for pk in self._live_kinds if pk[0] != prefix}
            self._from_status = {pk: v for pk, v in self._from_status.items()
                                 if pk[0] != prefix}
        try:
            self._session.get(f"{prefix}/status", self._on_status, timeout=STATUS_TIMEOUT_S)
        except Exception as exc:
            log.warning("%s/status: query failed: %s", prefix, exc)

    def _on_status(self, reply: Any) -> None:
        # One reply to a status query (Zenoh thread): its payloads not superseded live.
        try:
            key = str(reply.ok.key_expr)
            status = parse_payload(reply.ok.payload.to_bytes())
            if not isinstance(status, Status):
                raise ValueError(f"not a status reply: {status.schema_}")
        except Exception as exc:
            log.warning("status reply rejected: %s", exc)
            return
        prefix = key.removesuffix("/status")
        n = 0
        with self._handling:
            if self._closed:
                return
            for kind in STATUS_ORDER:
                payload = getattr(status, kind)
                if payload is not None and (prefix, kind) not in self._live_kinds:
                    self.bridge.handle(prefix, payload, stamp_ns=self._clock_ns())
                    self._from_status[(prefix, kind)] = (payload.epoch, payload.t)
                    n += 1
        with self._lock:
            self._seeded += n
            self._status_replies += 1
        log.info("vehicle %s: %d latest payloads from its status (uptime %.1f s)", prefix, n,
                 status.uptime_s)

    def stats(self) -> ViewStats:
        with self._lock:
            return ViewStats(received=self._received, rejected=self._rejected,
                             handled=self._handled, messages=self.bridge.stats.messages,
                             vehicles=self.bridge.stats.vehicles, seeded=self._seeded,
                             alive=len(self._alive), status_replies=self._status_replies)

    def close(self) -> ViewStats:
        """Undeclare the subscriptions, stop the server, finish the MCAP file. Idempotent."""
        with self._handling:  # a payload being logged is logged whole
            was_closed, self._closed = self._closed, True
        if not was_closed:
            for s in self._subscribers:
                try:
                    s.undeclare()
                except Exception:
                    log.exception("undeclare failed")
            self.server.stop()
            self._stop_flush.set()
            if self._flusher is not None:
                self._flusher.join(2.0)
            if self._writer is not None:
                self._writer.close()
        return self.stats()

    def __enter__(self) -> View:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

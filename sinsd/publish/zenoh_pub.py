"""The Zenoh side of the daemon (``docs/zenoh.md``): publishers, the status queryable, liveliness.

:class:`Publisher` owns one session. ``publish(payload)`` is all the filter loop ever calls and
it never waits for the network: it stores the payload as the latest of its kind (for the
``status`` queryable) and appends it to a bounded queue that one background thread drains —
serialising to JSON and ``put``-ting it. When the queue is full the *oldest* payload is
dropped and counted: a subscriber wants the newest estimate, not a backlog.

Keys under ``prefix`` (default ``sinsd/<vehicle.id>``)::

    <prefix>/pose | bias | timing | health   application/json, one put per epoch
    <prefix>/status                          queryable: the latest of the four + uptime, version
    <prefix>/alive                           liveliness token while the publisher is open

Sessions come from ``[zenoh]`` by :func:`session_config`: with no ``config_file`` scouting
(multicast and gossip) is off and only the configured endpoints are used; a json5
``config_file`` (TLS, auth, ACL) is the base that the keys written in the TOML override.
zenoh is imported only when a session is configured or opened.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sinsd import __version__
from sinsd.config import ConfigError, ZenohConfig
from sinsd.publish.payloads import TOPICS, Payload, Status, to_json, topic_of

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)


def session_config(cfg: ZenohConfig) -> zenoh.Config:
    """The ``zenoh.Config`` for a ``[zenoh]`` table (see the module docstring)."""
    import zenoh

    explicit = cfg.model_fields_set
    if cfg.config_file:
        try:
            zc = zenoh.Config.from_file(cfg.config_file)
        except Exception as exc:  # zenoh raises ZError; the message says what is wrong
            raise ConfigError([("zenoh.config_file", f"cannot load {cfg.config_file!r}: {exc}")],
                              source="zenoh") from None
    else:
        zc = zenoh.Config()
        zc.insert_json5("scouting/multicast/enabled", "false")
        zc.insert_json5("scouting/gossip/enabled", "false")
        explicit = {"mode", "listen", "connect"}  # the TOML defaults are the whole story
    overridden = sorted({"mode", "listen", "connect"} & explicit)
    if cfg.config_file and overridden:
        log.info("zenoh: [zenoh] %s override %s", ", ".join(overridden), cfg.config_file)
    if "mode" in explicit:
        zc.insert_json5("mode", json.dumps(cfg.mode))
    if "listen" in explicit:
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    if "connect" in explicit:
        zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    return zc


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session for ``[zenoh]``; a failure (a port in use, a certificate that cannot
    be read) names the endpoints in effect, and the config file when there is one."""
    import zenoh

    zc = session_config(cfg)
    try:
        return zenoh.open(zc)
    except Exception as exc:
        where = (f"mode {cfg.mode}, listen {cfg.listen}, connect {cfg.connect}"
                 if not cfg.config_file else
                 f"zenoh.config_file {cfg.config_file!r}: mode {zc.get_json('mode')}, listen "
                 f"{zc.get_json('listen/endpoints')}, connect {zc.get_json('connect/endpoints')}")
        raise RuntimeError(f"cannot open Zenoh session ({where}): {exc}") from exc


@dataclass(frozen=True)
class PublisherStats:
    """Counts since open. ``queued``: waiting now; ``dropped``: discarded (queue full, or
    published after close, or left unsent by a close that timed out); ``errors``: puts or
    serialisations that raised."""

    published: int
    sent: int
    dropped: int
    errors: int
    queued: int


class Publisher:
    """Publishes sinsd payloads on one Zenoh session that it owns (and closes).

    Args:
        session: an open ``zenoh.Session`` (see :meth:`open`).
        prefix: key prefix, e.g. ``sinsd/uav1``.
        queue_size: payloads waiting to be sent before the oldest is dropped.
        version: reported in ``status``.
        clock: monotonic seconds, for ``uptime_s``.
    """

    def __init__(self, session: zenoh.Session, *, prefix: str, queue_size: int = 64,
                 version: str = __version__,
                 clock: Callable[[], float] = time.monotonic) -> None:
        import zenoh

        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.prefix = prefix
        self._session = session
        self._version = version
        self._clock = clock
        self._t0 = clock()
        self._cond = threading.Condition()
        self._queue: collections.deque[Payload] = collections.deque()
        self._queue_size = queue_size
        self._latest: dict[str, Payload] = {}
        self._published = self._sent = self._dropped = self._errors = 0
        self._closing = False
        self._closed = False

        self._publishers: dict[str, Any] = {
            topic: session.declare_publisher(
                f"{prefix}/{topic}", encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP, express=True)
            for topic in TOPICS
        }
        self._queryable = session.declare_queryable(f"{prefix}/status", self._on_status_query)
        # The token lives as long as this reference: dropping it undeclares it.
        self._token = session.liveliness().declare_token(f"{prefix}/alive")
        self._thread = threading.Thread(target=self._drain, name="sinsd-zenoh-pub", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, cfg: ZenohConfig, *, prefix: str, version: str = __version__,
             clock: Callable[[], float] = time.monotonic) -> Publisher:
        """Open a session from ``[zenoh]`` and declare everything on it."""
        session = open_session(cfg)
        try:
            return cls(session, prefix=prefix, queue_size=cfg.queue_size, version=version,
                       clock=clock)
        except BaseException:
            session.close()
            raise

    # --- the filter loop's side: never waits ---------------------------------------------

    def publish(self, payload: Payload) -> None:
        """Hand a payload over for sending. Returns at once; never raises for I/O."""
        topic = topic_of(payload)
        with self._cond:
            self._latest[topic] = payload
            self._published += 1
            if self._closing:
                self._dropped += 1
                return
            if len(self._queue) >= self._queue_size:
                self._queue.popleft()
                self._dropped += 1
            self._queue.append(payload)
            self._cond.notify()

    def status(self) -> Status:
        """The ``status`` payload: the latest of each kind handed to :meth:`publish`."""
        with self._cond:
            latest = dict(self._latest)
        return Status(uptime_s=max(0.0, self._clock() - self._t0), version=self._version,
                      **latest)

    def stats(self) -> PublisherStats:
        with self._cond:
            return PublisherStats(published=self._published, sent=self._sent,
                                  dropped=self._dropped, errors=self._errors,
                                  queued=len(self._queue))

    @property
    def dropped(self) -> int:
        return self.stats().dropped

    def counters(self) -> dict[str, int]:
        """The monotonic counts of :meth:`stats` by name (``published``, ``sent``,
        ``dropped``, ``errors``), for the daemon's counter sink."""
        st = self.stats()
        return {"published": st.published, "sent": st.sent, "dropped": st.dropped,
                "errors": st.errors}

    # --- background ------------------------------------------------------------------------

    def _drain(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                payload = self._queue.popleft()
            try:
                self._publishers[topic_of(payload)].put(to_json(payload))
            except Exception:
                log.exception("Zenoh put failed for %s/%s", self.prefix, topic_of(payload))
                with self._cond:
                    self._errors += 1
            else:
                with self._cond:
                    self._sent += 1

    def _on_status_query(self, query: zenoh.Query) -> None:
        # Runs on a Zenoh thread, which swallows exceptions: log them here.
        try:
            import zenoh

            query.reply(query.key_expr, to_json(self.status()),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            log.exception("status query failed")

    # --- shutdown --------------------------------------------------------------------------

    def close(self, timeout_s: float = 1.0) -> PublisherStats:
        """Send what is queued (waiting at most ``timeout_s``), withdraw the liveliness token
        and close the session. Idempotent. Payloads still queued after the timeout count as
        dropped."""
        if self._closed:
            return self.stats()
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            with self._cond:
                left = len(self._queue)
                self._queue.clear()
                self._dropped += left
            log.warning("Zenoh publisher: close timed out after %.1f s, %d payloads unsent",
                        timeout_s, left)
        self._closed = True
        for entity in (self._token, self._queryable, *self._publishers.values()):
            try:
                entity.undeclare()
            except Exception:
                log.exception("undeclare failed")
        self._session.close()
        return self.stats()

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

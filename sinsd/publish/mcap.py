"""An MCAP file in place of the Zenoh publisher: ``sinsd replay --mcap FILE``.

:class:`McapPublisher` has the publisher's interface the daemon loop uses (``publish``,
``counters``, ``stats``, ``close``) and writes every payload, through the foxglove-sdk, as
the Foxglove channels of ``sinsd.view.bridge`` (map, 3-D, plots) into one MCAP file that
Foxglove opens. The file is written synchronously in the filter loop (a buffered local
write, no network), so it holds every payload handed over, in order.

Log times and header stamps are the payloads' sensor time ``t`` (ns), so playback in
Foxglove runs at the flight's pace whatever the replay's speed; an innovation record is
logged at its own measurement time.
"""

from __future__ import annotations

import logging
from pathlib import Path

from sinsd.publish.payloads import Payload
from sinsd.publish.zenoh_pub import PublisherStats

log = logging.getLogger(__name__)


class McapPublisher:
    """Writes payloads of vehicle ``prefix`` to the MCAP file ``path`` (replaced if it
    exists; OSError naming it when it cannot be created). ``errors`` counts payloads that
    could not be written (logged)."""

    def __init__(self, path: str | Path, *, prefix: str) -> None:
        import foxglove

        from sinsd.view.bridge import FoxgloveBridge

        self.path = Path(path)
        self.prefix = prefix
        self._context = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(self.path, allow_overwrite=True,
                                              context=self._context)
        except Exception as exc:  # the SDK raises its own error for an unwritable path
            raise OSError(f"cannot write the MCAP file {str(self.path)!r}: {exc}") from None
        self._bridge = FoxgloveBridge(self._context)
        self._bridge.vehicle(prefix)
        log.info("MCAP %s: topics under /%s (the committed layout reads sinsd/uav1; for "
                 "this prefix: python -m sinsd.view.layout --prefix %s FILE)", self.path,
                 prefix.strip("/"), prefix.strip("/"))
        self._published = self._sent = self._errors = 0
        self._closed = False

    def publish(self, payload: Payload, *, prefix: str | None = None) -> None:
        """Write one payload of vehicle ``prefix`` (default: the writer's) at its sensor
        time ``t``."""
        from sinsd.view.bridge import time_ns

        self._published += 1
        if self._closed:
            return
        try:
            self._bridge.handle(prefix or self.prefix, payload, stamp_ns=time_ns(payload.t))
        except Exception:
            self._errors += 1
            log.exception("MCAP write failed for %s", type(payload).__name__)
        else:
            self._sent += 1

    def stats(self) -> PublisherStats:
        dropped = self._published - self._sent - self._errors
        return PublisherStats(published=self._published, sent=self._sent, dropped=dropped,
                              errors=self._errors, queued=0)

    def counters(self) -> dict[str, int]:
        """``published``, ``sent``, ``dropped``, ``errors``, as the Zenoh publisher's."""
        st = self.stats()
        return {"published": st.published, "sent": st.sent, "dropped": st.dropped,
                "errors": st.errors}

    def close(self, timeout_s: float = 1.0) -> PublisherStats:
        """Finish the file (summary and index). Idempotent; ``timeout_s`` is unused."""
        if not self._closed:
            self._closed = True
            self._writer.close()
            log.info("MCAP %s: %d payloads, %d messages", self.path, self._sent,
                     self._bridge.stats.messages)
        return self.stats()

    def __enter__(self) -> McapPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def segment(self, prefix: str) -> McapSegment:
        """A publisher writing into this file under ``prefix`` whose ``close`` leaves the
        file open: what a daemon reload replaces, while the run keeps one file."""
        return McapSegment(self, prefix)


class McapSegment:
    """One stretch of a run in an :class:`McapPublisher`'s file: publishes under its prefix,
    counts from its start (so a reload's folded counts stay exact), and ``close`` only ends
    the stretch. The owner closes the file."""

    def __init__(self, sink: McapPublisher, prefix: str) -> None:
        self.sink = sink
        self.prefix = prefix
        self._base = sink.counters()
        self._final: dict[str, int] | None = None

    def publish(self, payload: Payload) -> None:
        self.sink.publish(payload, prefix=self.prefix)

    def counters(self) -> dict[str, int]:
        if self._final is not None:
            return dict(self._final)
        now = self.sink.counters()
        return {k: now[k] - self._base[k] for k in now}

    def stats(self) -> PublisherStats:
        c = self.counters()
        return PublisherStats(queued=0, **c)

    def close(self, timeout_s: float = 1.0) -> PublisherStats:
        if self._final is None:
            self._final = self.counters()
        return self.stats()

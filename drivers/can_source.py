"""ADIS16354 through the SPI-to-CAN bridge on any python-can bus (``socketcan`` on the flight
computer, ``virtual`` in-process, ``slcan`` on a pty across processes)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

from numpy.typing import ArrayLike

from drivers.adis16354 import AdisScale
from drivers.backoff import Backoff
from drivers.bridge import BridgeDecoder, BridgeStatus
from drivers.samples import Counters, Item

_log = logging.getLogger(__name__)


class CanBridgeSource:
    """Polls a python-can bus and decodes bridge frames (``BridgeDecoder``).

    Either pass an open ``bus`` (not closed by ``close()``, never recreated), or the bus
    configuration: ``interface``, ``channel``, ``bitrate`` and ``bus_options`` (passed through
    to ``can.Bus`` unchanged). On a bus error (``CanOperationError``, an interface going down,
    a pty closing) an owned bus is shut down and recreated with exponential back-off from
    ``backoff_initial_s`` to ``backoff_max_s`` (``drivers.backoff``); errors count
    ``bus_errors``, successful reopens ``reconnects``; nothing raises out of ``poll``.
    ``record_path`` logs every received frame with python-can's ``Logger`` (format by
    extension: .asc .blf .log .trc .csv).
    """

    kind = "can"

    def __init__(self, *, bus: Any | None = None, interface: str = "socketcan",
                 channel: str | int = "can0", bitrate: int | None = 1_000_000,
                 bus_options: Mapping[str, Any] | None = None,
                 scale: AdisScale | None = None, mounting: ArrayLike | None = None,
                 sample_rate_sps: float | None = None, record_path: str | None = None,
                 max_batch: int = 4096, backoff_initial_s: float = 0.1,
                 backoff_max_s: float = 5.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep,
                 bus_factory: Callable[..., Any] | None = None) -> None:
        self.decoder = BridgeDecoder(scale=scale, mounting=mounting,
                                     sample_rate_sps=sample_rate_sps)
        self._bus = bus
        self._owns_bus = bus is None
        self._bus_kwargs = dict(bus_options or {})
        self._bus_kwargs.update(interface=interface, channel=channel)
        if bitrate is not None:
            self._bus_kwargs["bitrate"] = bitrate
        self._factory = bus_factory
        self.record_path = record_path
        self._logger = None
        self.max_batch = max_batch
        self._backoff = Backoff(initial_s=backoff_initial_s, max_s=backoff_max_s, clock=clock)
        self._sleep = sleep
        self._opened_once = bus is not None
        self._closed = False

    @property
    def counters(self) -> Counters:
        return self.decoder.counters

    @property
    def status(self) -> BridgeStatus:
        return self.decoder.status

    @property
    def bus(self):
        return self._bus

    def open(self) -> None:
        """Open the bus (if not given) and the recorder. A bus that fails to open is retried
        from ``poll``; ``open`` raises only for a recorder path that cannot be written."""
        if self.record_path and self._logger is None:
            import can

            self._logger = can.Logger(self.record_path)
        if self._bus is None:
            self._connect()

    def _connect(self) -> bool:
        try:
            if self._factory is not None:
                self._bus = self._factory(**self._bus_kwargs)
            else:
                import can

                self._bus = can.Bus(**self._bus_kwargs)
        except Exception as e:
            self.counters.inc("bus_errors")
            self._bus = None
            if self._backoff.failed():
                _log.warning("CAN bus %s/%s cannot be opened (%s: %s); retrying with "
                             "back-off (failure %d)", self._bus_kwargs.get("interface"),
                             self._bus_kwargs.get("channel"), type(e).__name__, e,
                             self._backoff.failures)
            return False
        failures = self._backoff.succeeded()
        if failures:
            _log.info("CAN bus %s/%s open after %d failures",
                      self._bus_kwargs.get("interface"), self._bus_kwargs.get("channel"),
                      failures)
        if self._opened_once:
            self.counters.inc("reconnects")
        self._opened_once = True
        return True

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        """Wait up to ``timeout_s`` for a frame, then drain up to ``max_batch`` frames."""
        if self._closed:
            return []
        wait = self._backoff.wait_s()
        if self._bus is None or wait > 0:
            if wait > 0:
                self._sleep(min(wait, timeout_s))
                return []
            if self._bus is None and not self._connect():
                return []
        msgs: list = []
        try:
            bus = self._bus
            drain = getattr(bus, "drain", None)  # a bus that hands over its frames at once
            if drain is not None:
                drain(timeout_s, self.max_batch, msgs)
            else:
                m = bus.recv(timeout_s)
                while m is not None:
                    msgs.append(m)
                    if len(msgs) >= self.max_batch:
                        break
                    m = bus.recv(0.0)
        except Exception:
            self.counters.inc("bus_errors")
            self._on_bus_error()
        if self._logger is not None:
            for m in msgs:
                self._logger(m)
        return self.decoder.feed_messages(msgs)  # type: ignore[return-value]

    def _release_bus(self) -> None:
        """Shut down a bus this source opened (a bus passed in is the caller's to close)."""
        if self._owns_bus and self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception:
                pass
            self._bus = None

    def _on_bus_error(self) -> None:
        self._release_bus()
        self._backoff.failed()

    def close(self) -> None:
        self._closed = True
        self._release_bus()
        if self._logger is not None:
            self._logger.stop()
            self._logger = None

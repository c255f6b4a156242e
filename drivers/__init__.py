"""Sensor sources for sinsd: bytes and frames in, typed values (``drivers.samples``) out.

Every source has the same small interface, polled by the daemon from its own loop (no threads
in the sources)::

    src = get_source("can")(interface="socketcan", channel="can0")   # keyword-only config
    src.open()
    items = src.poll(timeout_s)   # list[ImuSample | GnssFix | AttitudePrior], maybe empty
    src.counters                  # drivers.samples.Counters (received, rejected.<reason>, ...)
    src.eof                       # replay/sim/file sources: True once exhausted
    src.close()

``poll`` never raises for bad input or a failing link; it counts. Decoders (``BridgeDecoder``,
``MavlinkDecoder``) are pure objects used by both the live sources and replay.

``SOURCES`` maps a name to (module, class), imported on first use so that choosing the CAN
source does not import pymavlink (python-can's ``BACKENDS`` does the same).
"""

from __future__ import annotations

import importlib

SOURCES: dict[str, tuple[str, str]] = {
    "can": ("drivers.can_source", "CanBridgeSource"),
    "mavlink": ("drivers.mavlink_source", "MavlinkSource"),
    "replay": ("drivers.replay", "ReplaySource"),
}


def get_source(name: str) -> type:
    """The source class registered as ``name``."""
    try:
        module, cls = SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown source {name!r}; known sources: {', '.join(SOURCES)}"
                         ) from None
    return getattr(importlib.import_module(module), cls)

"""The ground station's side: the daemon's payloads as Foxglove messages (``docs/view.md``).

``bridge`` turns sinsd payloads into Foxglove channels (well-known schemas for the map and
the 3-D panel, JSON channels for the Plot panel); ``live`` is ``sinsd view``'s process: a
Zenoh subscriber feeding a Foxglove WebSocket server and, optionally, an MCAP file. The
foxglove-sdk is imported only here and in ``sinsd.publish.mcap``.
"""

INSTALL_HINT = "pip install 'sinsd[view]'  (the foxglove-sdk)"


def require_foxglove(what: str) -> str | None:
    """None if the foxglove-sdk imports, else the message saying ``what`` needs it."""
    try:
        import foxglove  # noqa: F401
    except ImportError as exc:
        return f"{what} needs the foxglove-sdk ({exc}): {INSTALL_HINT}"
    return None

"""systemd's sd_notify protocol, without a dependency (sd_notify(3)).

A :class:`Notifier` sends newline-separated ``KEY=VALUE`` assignments as one datagram to the
AF_UNIX socket systemd names in ``$NOTIFY_SOCKET`` (a path, or an abstract name written with a
leading ``@``). Without a socket every call is a no-op that returns False, so the daemon runs
the same under systemd and in a terminal.

The environment is read once, by :meth:`Notifier.from_env` (or :func:`watchdog_interval`);
the constructor takes explicit values so tests need no environment.

Protocol as the daemon uses it (``docs/daemon.md``): ``READY=1`` once sources and Zenoh are
open; ``WATCHDOG=1`` from the epoch loop at about half of ``WATCHDOG_USEC``; on SIGHUP
``RELOADING=1`` with ``MONOTONIC_USEC=…`` then ``READY=1``; ``STOPPING=1`` on SIGTERM;
``STATUS=…`` free text for ``systemctl status``.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends notifications to one socket address (None = disabled).

    ``address``: a filesystem path, or ``@name`` for the abstract namespace.
    """

    def __init__(self, address: str | None) -> None:
        self.address = address or None
        self._sock: socket.socket | None = None
        self._warned = False

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """A notifier for ``$NOTIFY_SOCKET`` (disabled when unset or empty)."""
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET") or None)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` lines as one datagram. True if sent; False if disabled or the
        send failed (logged once: a lost notification must not stop navigation)."""
        if self.address is None:
            return False
        for a in assignments:
            if "=" not in a or "\n" in a:
                raise ValueError(f"not a single KEY=VALUE assignment: {a!r}")
        data = "\n".join(assignments).encode()
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(data, target)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %s failed: %s", self.address, exc)
                self._warned = True
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (optionally with a STATUS line)."""
        return self.notify("READY=1", *([_status(status)] if status is not None else []))

    def reloading(self, *, monotonic_usec: int | None = None) -> bool:
        """``RELOADING=1`` with ``MONOTONIC_USEC`` = CLOCK_MONOTONIC in µs (now by default)."""
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000 if monotonic_usec is None \
            else monotonic_usec
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={int(usec)}")

    def stopping(self) -> bool:
        """``STOPPING=1``."""
        return self.notify("STOPPING=1")

    def status(self, text: str) -> bool:
        """``STATUS=text`` (newlines become spaces)."""
        return self.notify(_status(text))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the keep-alive ping."""
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _status(text: str) -> str:
    return "STATUS=" + " ".join(text.splitlines())


def watchdog_interval(environ: Mapping[str, str] | None = None, *,
                      pid: int | None = None) -> float | None:
    """Seconds between ``WATCHDOG=1`` pings: half of ``$WATCHDOG_USEC``, as sd_watchdog_enabled(3)
    advises. None when the watchdog is off: WATCHDOG_USEC unset, zero or malformed, or
    ``$WATCHDOG_PID`` set to another process than ``pid`` (default: this one)."""
    env = os.environ if environ is None else environ
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if usec <= 0:
        return None
    wpid = env.get("WATCHDOG_PID")
    if wpid:
        try:
            if int(wpid) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    return usec / 2e6


def notify(*assignments: str) -> bool:
    """One-shot ``sd_notify``: reads ``$NOTIFY_SOCKET`` now; no-op (False) when unset."""
    with Notifier.from_env() as n:
        return n.notify(*assignments)

"""The reconnect back-off shared by the live sources (CAN bus, MAVLink link).

After the n-th consecutive failure the next attempt is due ``min(initial_s · 2ⁿ⁻¹, max_s)``
seconds later (0.1, 0.2, 0.4, … capped at 5 s by default); a success resets the delay to
``initial_s``. Time comes from an injected clock, so tests run without waiting.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Backoff:
    """Exponential back-off between reconnect attempts (seconds, on ``clock``)."""

    def __init__(self, *, initial_s: float = 0.1, max_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not initial_s > 0:
            raise ValueError(f"backoff_initial_s must be > 0, not {initial_s!r}")
        if not max_s >= initial_s:
            raise ValueError(f"backoff_max_s must be >= backoff_initial_s ({initial_s!r}), "
                             f"not {max_s!r}")
        self.initial_s, self.max_s = float(initial_s), float(max_s)
        self._clock = clock
        self._delay = self.initial_s
        self._retry_at = -float("inf")
        self.failures = 0  # consecutive failures since the last success

    def failed(self) -> bool:
        """Record a failure and schedule the next attempt. True on the 1st, 2nd, 4th, 8th…
        consecutive failure: when a caller that logs failures should log this one."""
        self._retry_at = self._clock() + self._delay
        self._delay = min(self._delay * 2.0, self.max_s)
        self.failures += 1
        return self.failures & (self.failures - 1) == 0

    def succeeded(self) -> int:
        """Record a success: the delay starts again from ``initial_s``. Returns how many
        consecutive failures this success ends."""
        n, self.failures = self.failures, 0
        self._delay = self.initial_s
        return n

    def wait_s(self) -> float:
        """Seconds until the next attempt is due (0 when it is due now)."""
        return max(0.0, self._retry_at - self._clock())

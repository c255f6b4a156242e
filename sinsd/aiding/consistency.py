"""An online check that the filter's covariance is not too small: the GNSS innovations'
normalised squared size over a sliding window of sensor time.

A consistent filter's innovation ν of an m-component measurement has ν ~ N(0, S) with S its
own predicted covariance, so its NIS νᵀS⁻¹ν is χ²(m). The monitor divides each GNSS
measurement's NIS (fused or rejected: position, velocity, horizontal velocity) by the median
of χ²(m),

    ρᵢ = NISᵢ / med χ²(mᵢ)          (med χ²(3) = 2.366, med χ²(2) = 1.386)

and reports ρ̃ = the median of ρᵢ over the records of the last ``window_s`` seconds, once it
holds at least ``min_count`` of them. ρ̃ ≈ 1 for a consistent filter; a filter whose S is c
times too small in every direction gives ρ̃ ≈ c. ``ratio() > max_ratio`` is the daemon's
``overconfident`` reason. The median, not the mean, so that a GNSS glitch (a few seconds of
outliers, rejected by the gate) does not raise it, while persistent overconfidence (most
records far out) does.

What it cannot see: errors the innovations do not show (a sensor-error state whose σ is too
small while the position and velocity stay at the fixes), and anything during an outage (no
records: the window empties and the ratio is None)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

from scipy.stats import chi2

GNSS_KINDS = ("position", "velocity", "velocity_ne")
_MEDIAN = {m: float(chi2.median(m)) for m in (1, 2, 3)}


class ConsistencyMonitor:
    """ρ̃ over the last ``window_s`` s of GNSS innovation records (module docstring).

    ``window_s`` (s, > 0), ``min_count`` (≥ 1) records before a ratio is reported,
    ``max_ratio`` (> 0, or ``math.inf`` to disable) above which :meth:`overconfident` holds.
    """

    def __init__(self, window_s: float = 30.0, min_count: int = 30,
                 max_ratio: float = 4.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"consistency window must be a positive number of seconds, "
                             f"got {window_s!r}")
        if min_count < 1:
            raise ValueError(f"consistency min_count must be >= 1, got {min_count!r}")
        if not max_ratio > 0:
            raise ValueError(f"consistency max_ratio must be > 0, got {max_ratio!r}")
        self.window_s = float(window_s)
        self.min_count = int(min_count)
        self.max_ratio = float(max_ratio)
        self._recs: deque[tuple[float, float]] = deque()

    def clear(self) -> None:
        """Forget every record (a re-initialised filter starts a new window)."""
        self._recs.clear()

    def offer(self, records: Iterable[object], now: float) -> None:
        """Take the GNSS records among ``records`` (duck-typed :class:`Innovation`: ``t``,
        ``kind``, ``innovation``, ``nis``) with a finite NIS, then drop those older than
        ``now − window_s`` (``now``: the estimate's sensor time, s)."""
        for r in records:
            kind = getattr(r, "kind", None)
            if kind not in GNSS_KINDS:
                continue
            nis = float(r.nis)
            m = len(r.innovation)
            if not math.isfinite(nis) or m not in _MEDIAN:
                continue
            self._recs.append((float(r.t), max(nis, 0.0) / _MEDIAN[m]))
        cut = now - self.window_s
        if self._recs and min(t for t, _ in self._recs) < cut:
            self._recs = deque(r for r in self._recs if r[0] >= cut)

    @property
    def count(self) -> int:
        """Records in the window."""
        return len(self._recs)

    def ratio(self) -> float | None:
        """ρ̃, the median of the window's ρᵢ, or None with fewer than ``min_count`` records."""
        n = len(self._recs)
        if n < self.min_count:
            return None
        vals = sorted(v for _, v in self._recs)
        mid = n // 2
        return vals[mid] if n % 2 else 0.5 * (vals[mid - 1] + vals[mid])

    def overconfident(self) -> bool:
        """Whether ρ̃ exceeds ``max_ratio`` (False while there is no ratio)."""
        r = self.ratio()
        return r is not None and r > self.max_ratio

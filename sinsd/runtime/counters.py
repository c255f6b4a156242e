"""The one counter sink of the daemon, and the typed reasons of a DEGRADED epoch. No I/O.

Every counter the daemon keeps is a monotonic integer under a dotted name (the names are
listed in ``docs/counters.md``). The sink holds the counters written through :meth:`inc` and
reads, at each :meth:`CounterSink.snapshot`, those that other parts keep themselves: the epoch
builder, the initializer, the deadline monitor, the sources (through :meth:`attach_source`),
the publisher. A snapshot is what ``health.counters`` carries.

Whether an epoch saw new source rejections comes from the sources' typed rejection totals
(:attr:`drivers.samples.Counters.rejections`, counted by ``Counters.reject``), never from the
counters' names.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import StrEnum

from drivers.samples import Counters

CounterReader = Callable[[], Mapping[str, int]]


class Reason(StrEnum):
    """Why an epoch is DEGRADED; each is also counted as ``degraded.<reason>``."""

    NO_SAMPLES = "no_samples"  # the epoch had no valid sample: a prediction only
    FEW_SAMPLES = "few_samples"  # fewer valid samples than min_sample_fraction of nominal
    REJECTED_SAMPLES = "rejected_samples"  # the epoch builder dropped samples
    GAP = "gap"  # a gap in sensor time, or a partial epoch
    SOURCE_REJECTIONS = "source_rejections"  # a source rejected frames or messages
    SKIPPED_UPDATE = "skipped_update"  # on_overrun = "skip" dropped this epoch's update
    REINIT = "reinit"  # the filter was re-initialised from the last good estimate
    REPAIRS = "repairs"  # the filter repaired its covariance
    OVERRUN = "overrun"  # the step took longer than the budget
    GNSS_OUTAGE = "gnss_outage"  # aiding configured, but no fix fused for outage_after_s
    OVERCONFIDENT = "overconfident"  # GNSS innovations far larger than the covariance says


class CounterSink:
    """Counters by dotted name: written ones (:meth:`inc`) and attached readers. Where a name
    comes from several places the values add up (e.g. a closed publisher's totals
    :meth:`fold`-ed in and the current one's)."""

    def __init__(self) -> None:
        self._own: dict[str, int] = {}
        self._readers: list[tuple[str, CounterReader]] = []
        self._sources: list[tuple[str, Callable[[], Counters]]] = []
        self._folded_rejections = 0

    def declare(self, *keys: str) -> None:
        """Counters that exist (at 0) before they first count."""
        for k in keys:
            self._own.setdefault(k, 0)

    def inc(self, key: str, n: int = 1) -> None:
        self._own[key] = self._own.get(key, 0) + n

    def __getitem__(self, key: str) -> int:
        """A written counter's value (``KeyError`` if it never counted)."""
        return self._own[key]

    def get(self, key: str, default: int = 0) -> int:
        return self._own.get(key, default)

    def attach(self, read: CounterReader, *, prefix: str = "") -> None:
        """Counters kept elsewhere, read (and prefixed) at every snapshot."""
        self._readers.append((prefix, read))

    def attach_source(self, read: Callable[[], Counters], *, prefix: str = "") -> None:
        """A source's counters: like :meth:`attach`, and its rejections count as source
        rejections (:meth:`rejections`)."""
        self._sources.append((prefix, read))

    def fold(self, counters: Mapping[str, int], *, prefix: str = "") -> None:
        """Add the final values of counters whose keeper goes away (a source or publisher
        replaced on reload), so the totals stay monotonic."""
        for k, v in counters.items():
            self.inc(prefix + k, int(v))
        if isinstance(counters, Counters):
            self._folded_rejections += counters.rejections

    def rejections(self) -> int:
        """Frames or messages the sources rejected, in total since start."""
        return self._folded_rejections + sum(read().rejections for _, read in self._sources)

    def snapshot(self) -> dict[str, int]:
        """Every counter, by name."""
        out: dict[str, int] = {}
        groups = [(p, r()) for p, r in self._readers] + [(p, r()) for p, r in self._sources]
        for prefix, group in [("", self._own), *groups]:
            for k, v in group.items():
                key = prefix + k
                out[key] = out.get(key, 0) + int(v)
        return out
